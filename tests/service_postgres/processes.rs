//! PostgreSQL only: the API and the fits in separate processes, as on
//! separate machines (`fauna serve --workers 0` and `fauna worker`), sharing
//! the database and, until blobs move to an object store, the data directory.

use crate::service::common::spawn_fauna;
use crate::service::harness::*;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

/// `fauna` child processes, each logging to a file of its own; killed when
/// dropped, and on a failed test the tail of every log is printed.
struct Processes {
    dir: PathBuf,
    children: Vec<(String, Child)>,
}

impl Processes {
    fn new(dir: &Path) -> Processes {
        Processes {
            dir: dir.to_path_buf(),
            children: Vec::new(),
        }
    }

    /// Starts `fauna args` as `name`; returns the first line it prints.
    fn spawn(&mut self, name: &str, args: &[&str]) -> String {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        let (child, line) = spawn_fauna(args, Stdio::from(log));
        self.children.push((name.to_string(), child));
        line
    }

    /// A `fauna serve --workers 0` API on `db`; returns its client.
    fn api(&mut self, name: &str, db: &str, data: &str) -> Api {
        let line = self.spawn(
            name,
            &[
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--workers",
                "0",
                "--lease-secs",
                "3",
                "--db",
                db,
                "--data-dir",
                data,
            ],
        );
        let base = line
            .strip_prefix("fauna serve: listening on ")
            .unwrap_or_else(|| panic!("{name}: unexpected first line {line:?}"));
        Api::new(base)
    }

    /// A `fauna worker` on `db`, running one fit at a time.
    fn worker(&mut self, name: &str, db: &str, data: &str) {
        let line = self.spawn(
            name,
            &[
                "worker",
                "--lease-secs",
                "3",
                "--db",
                db,
                "--data-dir",
                data,
            ],
        );
        assert_eq!(line, "fauna worker: running", "{name}");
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

fn attempts(states: &[(&str, i64)]) -> Vec<(String, i64)> {
    states.iter().map(|&(s, a)| (s.to_string(), a)).collect()
}

/// The states of a job whose first attempt was interrupted.
fn requeued_once() -> Vec<(String, i64)> {
    attempts(&[
        ("queued", 0),
        ("running", 1),
        ("queued", 1),
        ("running", 2),
        ("succeeded", 2),
    ])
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
/// SIGKILLed mid-fit loses its job to another after the lease (attempt 2),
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
    let api = procs.api("api", &db, &data);
    procs.worker("worker-a", &db, &data);

    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let bodies = job_bodies(tid, set);
    let killed = api.submit(&bodies[0]).await["id"].as_i64().unwrap();
    let running = api.wait_for(killed, &["running", "succeeded"]).await;
    assert_eq!(
        running["status"], "running",
        "the fit ended before the kill"
    );
    procs.signal("worker-a", "KILL");
    procs.child("worker-a").wait().unwrap();

    procs.worker("worker-b", &db, &data);
    procs.worker("worker-c", &db, &data);
    let mut ids = vec![killed];
    for body in &bodies[1..] {
        ids.push(api.submit(body).await["id"].as_i64().unwrap());
    }
    // A second API process on the same database sees the same jobs.
    let api2 = procs.api("api-2", &db, &data);
    for &id in &ids {
        let job = api2
            .wait_for(id, &["succeeded", "failed", "cancelled"])
            .await;
        assert_eq!(job["status"], "succeeded", "{job}");
    }
    assert_eq!(states(&api, killed).await, requeued_once());
    for &id in &ids[1..] {
        assert_eq!(
            states(&api2, id).await,
            attempts(&[("queued", 0), ("running", 1), ("succeeded", 1)])
        );
    }

    // SIGTERM mid-fit: the worker gives the job back and exits; the other
    // worker runs it again.
    let stopped = api.submit(&long_job(tid, set, 600)).await["id"]
        .as_i64()
        .unwrap();
    let job = api.wait_for(stopped, &["running", "succeeded"]).await;
    assert_eq!(job["status"], "running", "the fit ended before the stop");
    let owner = lease_owner(&db, stopped).await;
    let victim = if owner.contains(&format!("-pid-{}-", procs.child("worker-b").id())) {
        "worker-b"
    } else {
        "worker-c"
    };
    procs.signal(victim, "TERM");
    let status = procs.child(victim).wait().unwrap();
    assert!(status.success(), "{victim} stopped with {status}");
    let job = api
        .wait_for(stopped, &["succeeded", "failed", "cancelled"])
        .await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(states(&api, stopped).await, requeued_once());
    ids.push(stopped);

    // The same jobs on one `fauna serve` with its own workers.
    let single_dir = dir.path().join("single");
    std::fs::create_dir(&single_dir).unwrap();
    let single_db = single_dir.join("fauna.db").display().to_string();
    let single_data = single_dir.join("data").display().to_string();
    let line = procs.spawn(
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
    let stid = single.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let sset = single.annotate(stid, &[0, 1]).await;
    let mut single_bodies = job_bodies(stid, sset);
    single_bodies.push(long_job(stid, sset, 600));
    for (&id, body) in ids.iter().zip(&single_bodies) {
        let sid = single.submit(body).await["id"].as_i64().unwrap();
        let job = single.wait_for(sid, &["succeeded", "failed"]).await;
        assert_eq!(job["status"], "succeeded", "{job}");
        let ours = result_files(&api, id).await;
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
