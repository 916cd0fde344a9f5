//! PostgreSQL only: the API and the fits in separate processes, as on
//! separate machines (`fauna serve --workers 0` and `fauna worker`), sharing
//! the database and either a data directory (processes of one host) or an
//! S3-compatible store (hosts of their own, no file system shared).

use crate::service::common::spawn_command;
use crate::service::harness::*;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The workers' leases: short, for a lost job to be re-run soon, yet long
/// enough for a heartbeat on a machine loaded by the other tests.
const LEASE_SECS: &str = "5";

/// `fauna` child processes, each logging to a file of its own; killed when
/// dropped, and on a failed test the tail of every log is printed.
struct Processes {
    dir: PathBuf,
    children: Vec<(String, Child)>,
    /// The `--store` of the API and the workers (`None`: their data
    /// directory), and the `AWS_*` variables that reach it.
    store: Option<(String, Vec<(String, String)>)>,
}

impl Processes {
    fn new(dir: &Path) -> Processes {
        Processes {
            dir: dir.to_path_buf(),
            children: Vec::new(),
            store: None,
        }
    }

    /// What the API and the workers share: the database, the leases, and the
    /// store; and their data directory `data`.
    fn store_args(&self, db: &str, data: &str) -> Vec<String> {
        let mut args: Vec<String> = ["--lease-secs", LEASE_SECS, "--db", db, "--data-dir", data]
            .map(String::from)
            .into();
        if let Some((url, _)) = &self.store {
            args.extend(["--store".to_string(), url.clone()]);
        }
        args
    }

    /// Starts `fauna args` as `name`, in the network namespace `host` if
    /// given (`ip netns exec` replaces itself with fauna: the child is
    /// fauna); returns the first line it prints.
    fn spawn(&mut self, host: Option<&str>, name: &str, args: &[&str]) -> String {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        let fauna = env!("CARGO_BIN_EXE_fauna");
        let mut command = match host {
            Some(host) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", host, fauna]);
                c
            }
            None => Command::new(fauna),
        };
        command.args(args);
        if let Some((_, env)) = &self.store {
            command.envs(env.iter().map(|(k, v)| (k, v)));
        }
        let (child, line) = spawn_command(command, Stdio::from(log));
        self.children.push((name.to_string(), child));
        line
    }

    /// A `fauna serve --workers 0` API on `db` with `args` (its `--addr`,
    /// …); returns the base URL it announces.
    fn api(
        &mut self,
        host: Option<&str>,
        name: &str,
        db: &str,
        data: &str,
        args: &[&str],
    ) -> String {
        let shared = self.store_args(db, data);
        let shared: Vec<&str> = shared.iter().map(String::as_str).collect();
        let line = self.spawn(
            host,
            name,
            &[&["serve", "--workers", "0"], &shared[..], args].concat(),
        );
        line.strip_prefix("fauna serve: listening on ")
            .unwrap_or_else(|| panic!("{name}: unexpected first line {line:?}"))
            .to_string()
    }

    /// A `fauna worker` on `db`, running one fit at a time.
    fn worker(&mut self, host: Option<&str>, name: &str, db: &str, data: &str) {
        let shared = self.store_args(db, data);
        let shared: Vec<&str> = shared.iter().map(String::as_str).collect();
        let line = self.spawn(host, name, &[&["worker"], &shared[..]].concat());
        assert_eq!(line, "fauna worker: running", "{name}");
    }

    /// Which of the processes `names` holds the lease of job `id`.
    async fn holder<'a>(&mut self, db: &str, id: i64, names: &[&'a str]) -> &'a str {
        let owner = lease_owner(db, id).await;
        names
            .iter()
            .copied()
            .find(|&name| owner.contains(&format!("-pid-{}-", self.child(name).id())))
            .unwrap_or_else(|| panic!("none of {names:?} holds {owner}"))
    }

    fn child(&mut self, name: &str) -> &mut Child {
        let (_, child) = self.children.iter_mut().find(|(n, _)| n == name).unwrap();
        child
    }

    fn signal(&mut self, name: &str, signal: &str) {
        let pid = self.child(name).id().to_string();
        let ok = std::process::Command::new("kill")
            .args(["-s", signal, &pid])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -s {signal} {name}");
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        for (name, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
            if std::thread::panicking() {
                let log = std::fs::read_to_string(self.dir.join(format!("{name}.log")))
                    .unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(20).collect();
                eprintln!("--- {name}'s last log lines:");
                for line in tail.iter().rev() {
                    eprintln!("{line}");
                }
            }
        }
    }
}

/// (status, attempt) of every `state` event of the job, in order.
async fn states(api: &Api, id: i64) -> Vec<(String, i64)> {
    api.follow(id, None)
        .await
        .iter()
        .filter(|e| e.1 == "state")
        .map(|e| {
            (
                e.2["status"].as_str().unwrap().to_string(),
                e.2["attempt"].as_i64().unwrap(),
            )
        })
        .collect()
}

/// The attempts of job `id`, checking its states: queued, then each attempt
/// k running once and, but for the last, queued again (its worker was lost
/// or gave it back), the last one succeeded.
async fn attempts(api: &Api, id: i64) -> i64 {
    let states = states(api, id).await;
    let n = states.last().map_or(0, |s| s.1);
    let mut expected = vec![("queued".to_string(), 0)];
    for k in 1..=n {
        expected.push(("running".to_string(), k));
        expected.push((if k < n { "queued" } else { "succeeded" }.to_string(), k));
    }
    assert_eq!(states, expected, "job {id}");
    n
}

/// The job's result files but its timings (progress.jsonl, report.json):
/// (name, bytes), sorted by name.
async fn result_files(api: &Api, id: i64) -> Vec<(String, Vec<u8>)> {
    let r = api.get(&format!("/v1/jobs/{id}/results")).await;
    assert_eq!(
        r.status,
        200,
        "job {id}: {}",
        String::from_utf8_lossy(&r.body)
    );
    let mut files = Vec::new();
    for file in r.json()["files"].as_array().unwrap() {
        let name = file["name"].as_str().unwrap();
        if name == "progress.jsonl" || name == "report.json" {
            continue;
        }
        files.push((
            name.to_string(),
            api.get(file["url"].as_str().unwrap()).await.body,
        ));
    }
    files.sort();
    files
}

/// The jobs of the test: a long one that is interrupted, then short fits of
/// every kind the workers share between them.
fn job_bodies(template: i64, set: i64) -> Vec<Value> {
    let mut bodies = vec![long_job(template, set, 600)];
    for mode in ["unbounded", "proposed", "uniform"] {
        bodies.push(json!({
            "template_id": template, "annotation_set_id": set, "mode": mode,
            "params": { "steps": 2, "max_iter": 3 }
        }));
    }
    bodies
}

/// One API and worker processes on one PostgreSQL database: a worker
/// SIGKILLed mid-fit loses its job to another after the lease (a new attempt),
/// a worker stopped with SIGTERM gives its job back at once, every job
/// succeeds once, and each job's result files are byte-identical to the
/// same job's on a single `fauna serve` (SQLite, its own workers).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_in_other_processes_share_the_queue_and_survive_being_killed() {
    let dir = tempfile::tempdir().unwrap();
    let Some(db) = fresh_db(dir.path()).await else {
        return;
    };
    let data = dir.path().join("data").display().to_string();
    let mut procs = Processes::new(dir.path());
    let loopback = ["--addr", "127.0.0.1:0"];
    let api = Api::new(&procs.api(None, "api", &db, &data, &loopback));
    procs.worker(None, "worker-a", &db, &data);

    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let mut bodies = job_bodies(tid, set);
    let killed = started(&api, &bodies[0], "kill").await;
    procs.signal("worker-a", "KILL");
    procs.child("worker-a").wait().unwrap();

    procs.worker(None, "worker-b", &db, &data);
    procs.worker(None, "worker-c", &db, &data);
    let mut ids = vec![killed];
    for body in &bodies[1..] {
        ids.push(api.submit(body).await["id"].as_i64().unwrap());
    }
    // A second API process on the same database sees the same jobs.
    let api2 = Api::new(&procs.api(None, "api-2", &db, &data, &loopback));
    let runs = all_succeed(&api2, &ids).await;
    assert!(runs[0] >= 2, "the killed job was re-run");

    // SIGTERM mid-fit: the worker gives the job back and exits; the other
    // worker runs it again.
    bodies.push(long_job(tid, set, 600));
    let stopped = started(&api, &bodies[bodies.len() - 1], "stop").await;
    let victim = procs.holder(&db, stopped, &["worker-b", "worker-c"]).await;
    procs.signal(victim, "TERM");
    let status = procs.child(victim).wait().unwrap();
    assert!(status.success(), "{victim} stopped with {status}");
    assert!(
        all_succeed(&api, &[stopped]).await[0] >= 2,
        "the stopped job was re-run"
    );
    ids.push(stopped);

    same_as_on_a_single_server(&mut procs, dir.path(), &api, &ids, &bodies).await;
}

/// Submits `body` and waits until it runs (not past it: it is to be
/// interrupted by the `what`); returns its id.
async fn started(api: &Api, body: &Value, what: &str) -> i64 {
    let id = api.submit(body).await["id"].as_i64().unwrap();
    let job = api.wait_for(id, &["running", "succeeded"]).await;
    assert_eq!(job["status"], "running", "the fit ended before the {what}");
    id
}

/// Waits for the jobs `ids` to end, each succeeded; their [`attempts`].
async fn all_succeed(api: &Api, ids: &[i64]) -> Vec<i64> {
    let mut runs = Vec::new();
    for &id in ids {
        let job = api
            .wait_for(id, &["succeeded", "failed", "cancelled"])
            .await;
        assert_eq!(job["status"], "succeeded", "{job}");
        runs.push(attempts(api, id).await);
    }
    runs
}

/// Runs `bodies` (of template 1 and set 1) again, one after the other, on
/// one `fauna serve` (SQLite, its own workers) of the same template and
/// annotations; each job's result files must be byte-identical to those of
/// the job in `ids` at the same place, served by `api`.
async fn same_as_on_a_single_server(
    procs: &mut Processes,
    dir: &Path,
    api: &Api,
    ids: &[i64],
    bodies: &[Value],
) {
    let single_dir = dir.join("single");
    std::fs::create_dir(&single_dir).unwrap();
    let single_db = single_dir.join("fauna.db").display().to_string();
    let single_data = single_dir.join("data").display().to_string();
    let line = procs.spawn(
        None,
        "single",
        &[
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--db",
            &single_db,
            "--data-dir",
            &single_data,
        ],
    );
    let single = Api::new(line.strip_prefix("fauna serve: listening on ").unwrap());
    let tid = single.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = single.annotate(tid, &[0, 1]).await;
    assert_eq!((tid, set), (1, 1), "the same ids as the bodies'");
    for (&id, body) in ids.iter().zip(bodies) {
        let sid = single.submit(body).await["id"].as_i64().unwrap();
        let job = single.wait_for(sid, &["succeeded", "failed"]).await;
        assert_eq!(job["status"], "succeeded", "{job}");
        let ours = result_files(api, id).await;
        let theirs = result_files(&single, sid).await;
        let names = |files: &[(String, Vec<u8>)]| -> Vec<String> {
            files.iter().map(|f| f.0.clone()).collect()
        };
        assert_eq!(names(&ours), names(&theirs), "job {id}");
        for ((name, a), (_, b)) in ours.iter().zip(&theirs) {
            assert!(a == b, "job {id}: {name} differs from a single server's");
        }
    }
}

/// Hosts on one machine: network namespaces `<tag>-<host>` joined by a
/// bridge in a namespace of its own (whose firewall is empty, whatever this
/// machine's is), this machine at `<subnet>.1` on it. Removed when dropped.
struct Network {
    tag: String,
    subnet: String,
    hosts: Vec<String>,
}

/// Runs `ip args`, panicking with its error output if it fails.
fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip runs");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Network {
    /// `None` when network namespaces cannot be made here (not root, or no
    /// iproute2).
    fn new() -> Option<Network> {
        let tag = format!("fn{}", std::process::id() % 100_000);
        let probe = format!("{tag}-probe");
        let made = Command::new("ip")
            .args(["netns", "add", &probe])
            .output()
            .is_ok_and(|o| o.status.success());
        if !made {
            return None;
        }
        ip(&["netns", "del", &probe]);
        let switch = format!("{tag}-switch");
        ip(&["netns", "add", &switch]);
        ip(&["-n", &switch, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &switch, "link", "set", "br0", "up"]);
        let subnet = format!(
            "10.{}.{}",
            200 + std::process::id() % 50,
            std::process::id() % 250
        );
        let here = format!("{tag}-up");
        ip(&[
            "link", "add", &here, "type", "veth", "peer", "name", "up0", "netns", &switch,
        ]);
        ip(&["-n", &switch, "link", "set", "up0", "master", "br0", "up"]);
        ip(&["addr", "add", &format!("{subnet}.1/24"), "dev", &here]);
        ip(&["link", "set", &here, "up"]);
        Some(Network {
            tag,
            subnet,
            hosts: vec![switch],
        })
    }

    /// A new host at `<subnet>.<number>`; returns its namespace.
    fn host(&mut self, name: &str, number: u8) -> String {
        let ns = format!("{}-{name}", self.tag);
        let port = format!("{}-{number}", self.tag);
        ip(&["netns", "add", &ns]);
        self.hosts.push(ns.clone());
        ip(&[
            "link", "add", &port, "type", "veth", "peer", "name", "eth0", "netns", &ns,
        ]);
        ip(&["link", "set", &port, "netns", &self.hosts[0]]);
        ip(&[
            "-n",
            &self.hosts[0],
            "link",
            "set",
            &port,
            "master",
            "br0",
            "up",
        ]);
        ip(&[
            "-n",
            &ns,
            "addr",
            "add",
            &format!("{}/24", self.addr(number)),
            "dev",
            "eth0",
        ]);
        ip(&["-n", &ns, "link", "set", "eth0", "up"]);
        ip(&["-n", &ns, "link", "set", "lo", "up"]);
        ns
    }

    fn addr(&self, number: u8) -> String {
        format!("{}.{number}", self.subnet)
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for ns in &self.hosts {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
        let _ = Command::new("ip")
            .args(["link", "del", &format!("{}-up", self.tag)])
            .status();
    }
}

/// A throwaway server of a `.ci/` script (`postgres`, `s3`: `SCRIPT start
/// DIR ARGS…` prints its URL, `SCRIPT stop DIR` stops it) in the namespace
/// `host`; stopped when dropped.
struct CiServer {
    script: PathBuf,
    dir: PathBuf,
}

impl CiServer {
    /// Starts `.ci/<script>` with `args`; returns it and its URL.
    fn start(script: &str, host: &str, args: &[&str]) -> (CiServer, String) {
        let dir = PathBuf::from(format!("/tmp/fauna-netns-{script}-{}", std::process::id()));
        let script = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(".ci")
            .join(script);
        let out = Command::new("ip")
            .args(["netns", "exec", host])
            .arg(&script)
            .arg("start")
            .arg(&dir)
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let url = String::from_utf8(out.stdout).unwrap().trim().to_string();
        (CiServer { script, dir }, url)
    }
}

impl Drop for CiServer {
    fn drop(&mut self) {
        let _ = Command::new(&self.script)
            .arg("stop")
            .arg(&self.dir)
            .status();
    }
}

/// What a data directory holds but its scratch (`tmp/`).
fn kept_outside_tmp(data: &Path) -> Vec<String> {
    std::fs::read_dir(data)
        .map(|entries| {
            entries
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .filter(|name| name != "tmp")
                .collect()
        })
        .unwrap_or_default()
}

/// As on separate machines: PostgreSQL, one API and three workers each in
/// a network namespace of its own (`ip netns`, veth, a bridge), this test
/// a client from outside; 30 jobs, one worker SIGKILLed mid-fit. Every job
/// succeeds, each attempt once; the killed job is re-run by another worker;
/// each job's result files are byte-identical to the same job's on a single
/// `fauna serve`. No file system is shared: each process has a data
/// directory of its own, which keeps nothing but its scratch, and the files
/// go to an S3-compatible server on the database's host. Without namespaces
/// (not root) it is skipped, saying
/// so (it fails instead with `FAUNA_REQUIRE_NETNS=1`, as in `.ci/run`): the
/// test above runs the processes on loopback.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_api_and_three_workers_on_hosts_of_their_own_run_thirty_jobs() {
    let Some(mut net) = Network::new() else {
        assert!(
            std::env::var("FAUNA_REQUIRE_NETNS").as_deref() != Ok("1"),
            "FAUNA_REQUIRE_NETNS=1 but network namespaces cannot be made here"
        );
        eprintln!("skipped: network namespaces need root and iproute2 (`ip netns add`)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let data = |name: &str| dir.path().join(format!("{name}-data"));
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, "write a-write-token-of-some-length\n").unwrap();
    let db_host = net.host("db", 2);
    let (addr, clients) = (net.addr(2), format!("{}.0/24", net.subnet));
    let (_postgres, server) = CiServer::start("postgres", &db_host, &["5432", &addr, &clients]);
    let db = fauna::service::db::create_postgres_database(&server, "fauna_hosts")
        .await
        .unwrap_or_else(|e| panic!("{server}: {e}"));
    // moto's server (MOTO_VENV, installed by .ci/run)
    let (_s3, endpoint) = CiServer::start("s3", &db_host, &["9000", &addr]);
    let mut procs = Processes::new(dir.path());
    let credentials = [
        ("AWS_ENDPOINT_URL", endpoint.as_str()),
        ("AWS_ACCESS_KEY_ID", "fauna-test"),
        ("AWS_SECRET_ACCESS_KEY", "fauna-test-secret"),
        ("AWS_REGION", "us-east-1"),
        ("AWS_ALLOW_HTTP", "true"),
    ];
    procs.store = Some((
        "s3://fauna/hosts".into(),
        credentials
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .into(),
    ));
    let api_host = net.host("api", 10);
    let listen = format!("{}:8080", net.addr(10));
    let tokens = tokens.to_str().unwrap();
    let args = ["--addr", &listen, "--token-file", tokens];
    let api_data = data("api").display().to_string();
    let base = procs.api(Some(&api_host), "api", &db, &api_data, &args);
    assert_eq!(base, format!("http://{listen}"));
    let api = Api::new(&base).with_token("a-write-token-of-some-length");
    let workers = ["worker-1", "worker-2", "worker-3"];
    for (k, name) in (1..).zip(workers) {
        let host = net.host(&format!("w{k}"), 10 + k);
        let worker_data = data(name).display().to_string();
        procs.worker(Some(&host), name, &db, &worker_data);
    }

    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let mut bodies = vec![long_job(tid, set, 600)];
    for k in 0..29 {
        let mode = ["unbounded", "proposed", "uniform"][k % 3];
        bodies.push(json!({
            "template_id": tid, "annotation_set_id": set, "mode": mode,
            "params": { "steps": 2, "max_iter": 2 }
        }));
    }
    let killed = started(&api, &bodies[0], "kill").await;
    let mut ids = vec![killed];
    for body in &bodies[1..] {
        ids.push(api.submit(body).await["id"].as_i64().unwrap());
    }
    let victim = procs.holder(&db, killed, &workers).await;
    procs.signal(victim, "KILL");
    procs.child(victim).wait().unwrap();
    let runs = all_succeed(&api, &ids).await;
    assert!(runs[0] >= 2, "the killed job was re-run");
    for name in ["api"].into_iter().chain(workers) {
        assert_eq!(
            kept_outside_tmp(&data(name)),
            Vec::<String>::new(),
            "{name}"
        );
    }
    same_as_on_a_single_server(&mut procs, dir.path(), &api, &ids, &bodies).await;
}

/// The lease owner of a running job, read from the database.
async fn lease_owner(db: &str, id: i64) -> String {
    use sqlx::Connection;
    let mut conn = sqlx::PgConnection::connect(db).await.unwrap();
    let (owner,): (Option<String>,) = sqlx::query_as("SELECT lease_owner FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_one(&mut conn)
        .await
        .unwrap();
    owner.expect("a running job has a lease owner")
}

/// A commit that appends a job event is announced on the database's
/// notification channel with the job's id: what wakes idle workers and the
/// event streams of every API process.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_job_is_announced_to_listeners() {
    let Some(server) = TestServer::start(|c| c.workers = 0).await else {
        return;
    };
    let mut listener = server
        .open_db()
        .await
        .listen()
        .await
        .unwrap()
        .expect("PostgreSQL has notifications");
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0]).await;
    let id = api.submit(&long_job(tid, set, 10)).await["id"]
        .as_i64()
        .unwrap();
    // a generous bound against a hung test, not a timing assertion
    let note = tokio::time::timeout(Duration::from_secs(60), listener.recv())
        .await
        .expect("a notification")
        .unwrap();
    assert_eq!(note.payload(), id.to_string());
}
