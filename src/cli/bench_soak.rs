//! `fauna bench soak`: a real `fauna serve` (this binary, as a child process,
//! on a temporary database and data directory, with read and write tokens)
//! under `--clients` clients for `--duration-secs`. Each client mixes reads,
//! downloads, annotation and template uploads, job submissions, cancels,
//! event streams, requests it drops half-way and requests that are wrong,
//! while the server's workers run fits.
//!
//! Every answer is checked against the statuses its request may get, and
//! every error must be the JSON error object. The report: requests and
//! latency per kind, what was unexpected (any 5xx but 503 `busy` is), the
//! server's resident memory over the run, and, after a clean stop, that the
//! database passes `PRAGMA integrity_check` and that no staging file is left.
//! The verb fails when anything was unexpected.

use anyhow::{bail, Context, Result};
use axum::http::Method;
use clap::Args;
use fauna::mesh::io::obj_string;
use fauna::service::client::{Client, Error as ClientError, Reply};
use fauna::synth::{generate, SynthParams};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct SoakBench {
    /// Concurrent clients.
    #[arg(long, default_value_t = 200)]
    clients: usize,
    /// How long the clients send requests, seconds.
    #[arg(long, default_value_t = 600)]
    duration_secs: u64,
    /// A client's mean pause between two requests, ms (uniform in 0..2×).
    #[arg(long, default_value_t = 100)]
    think_ms: u64,
    /// The server's fit workers.
    #[arg(long, default_value_t = 2)]
    workers: u32,
    /// How often the server's resident memory is sampled, seconds.
    #[arg(long, default_value_t = 10)]
    sample_secs: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// What a client does in one turn, with its weight in the mix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    ReadJob,
    ListJobs,
    ReadTemplate,
    DownloadMesh,
    Results,
    ResultFile,
    Probe,
    PostAnnotations,
    UploadTemplate,
    DeleteTemplate,
    Submit,
    Cancel,
    Events,
    Dropped,
    MalformedJson,
    InvalidParams,
    UnknownRoute,
    WrongToken,
    LongUri,
}

const MIX: [(Kind, u32); 17] = [
    (Kind::ReadJob, 20),
    (Kind::ListJobs, 8),
    (Kind::ReadTemplate, 5),
    (Kind::DownloadMesh, 4),
    (Kind::Results, 6),
    (Kind::Probe, 3),
    (Kind::PostAnnotations, 6),
    (Kind::UploadTemplate, 2),
    (Kind::Submit, 6),
    (Kind::Cancel, 4),
    (Kind::Events, 2),
    (Kind::Dropped, 1),
    (Kind::MalformedJson, 2),
    (Kind::InvalidParams, 2),
    (Kind::UnknownRoute, 1),
    (Kind::WrongToken, 1),
    (Kind::LongUri, 1),
];

impl Kind {
    /// The statuses this request may get.
    fn expected(self) -> &'static [u16] {
        match self {
            Kind::ReadJob | Kind::ListJobs | Kind::ReadTemplate | Kind::DownloadMesh => &[200],
            Kind::ResultFile | Kind::Probe | Kind::Events => &[200],
            Kind::Results => &[200, 409],
            Kind::PostAnnotations => &[201],
            // 503 `busy`: as many uploads as the server prepares at once.
            Kind::UploadTemplate | Kind::Dropped => &[201, 503],
            Kind::DeleteTemplate => &[204],
            Kind::Submit => &[202],
            // 200 a queued job, 202 a running one (it stops at its next
            // iteration), 409 a finished one.
            Kind::Cancel => &[200, 202, 409],
            Kind::MalformedJson => &[400],
            Kind::InvalidParams => &[422],
            Kind::UnknownRoute => &[404],
            Kind::WrongToken => &[401],
            Kind::LongUri => &[414],
        }
    }
}

/// What the clients share: the server, the fixtures and the highest job id.
struct Fixture {
    addr: std::net::SocketAddr,
    reader: Client,
    writer: Client,
    template: i64,
    set: i64,
    annotations: serde_json::Value,
    last_job: AtomicI64,
}

/// One answered request.
struct Sample {
    kind: Kind,
    status: u16,
    latency: Duration,
}

/// What a client saw that it should not have.
#[derive(Default)]
struct Tally {
    samples: Vec<Sample>,
    /// (kind, status or 0 for a failed request) → count and the first body.
    unexpected: BTreeMap<(Kind, u16), (usize, String)>,
}

impl Tally {
    fn record(&mut self, kind: Kind, started: Instant, reply: &Result<Reply, String>) {
        let latency = started.elapsed();
        let (status, problem) = match reply {
            Ok(r) => (r.status, unexpected_reply(kind, r)),
            Err(e) => (0, Some(e.clone())),
        };
        self.samples.push(Sample {
            kind,
            status,
            latency,
        });
        if let Some(problem) = problem {
            let entry = self
                .unexpected
                .entry((kind, status))
                .or_insert((0, problem));
            entry.0 += 1;
        }
    }
}

/// Why `reply` is not an answer `kind` may get, if it is not.
fn unexpected_reply(kind: Kind, reply: &Reply) -> Option<String> {
    let body = String::from_utf8_lossy(&reply.body);
    if !kind.expected().contains(&reply.status) {
        return Some(body.chars().take(300).collect());
    }
    if reply.status >= 400 {
        let json = reply.json();
        if reply.header("content-type") != Some("application/json")
            || !json["error"]["code"].is_string()
            || !json["error"]["message"].is_string()
        {
            return Some(format!("not the JSON error object: {body:.300}"));
        }
        if reply.status == 503 && json["error"]["code"] != "busy" {
            return Some(body.chars().take(300).collect());
        }
        if reply.status == 503 && reply.header("retry-after").is_none() {
            return Some("503 busy without Retry-After".into());
        }
    }
    None
}

const READ_TOKEN: &str = "soak-read-0123456789";
const WRITE_TOKEN: &str = "soak-write-0123456789";

const OCTAHEDRON: &str = "v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1\n\
f 1 3 5\nf 3 2 5\nf 2 4 5\nf 4 1 5\nf 3 1 6\nf 2 3 6\nf 4 2 6\nf 1 4 6\n";

/// One client's turns until `until`.
async fn client(fixture: Arc<Fixture>, seed: u64, think: Duration, until: Instant) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let total: u32 = MIX.iter().map(|(_, w)| w).sum();
    let mut tally = Tally::default();
    let mut uploaded: Vec<i64> = Vec::new();
    let mut submitted: Vec<i64> = Vec::new();
    let (t, set) = (fixture.template, fixture.set);
    while Instant::now() < until {
        let pause = think.mul_f64(2.0 * rng.random::<f64>());
        tokio::time::sleep(pause).await;
        let mut pick = rng.random_range(0..total);
        let mut kind = MIX[0].0;
        for &(k, w) in &MIX {
            if pick < w {
                kind = k;
                break;
            }
            pick -= w;
        }
        let last = fixture.last_job.load(Ordering::Relaxed);
        if last == 0
            && matches!(
                kind,
                Kind::ReadJob | Kind::Results | Kind::Events | Kind::Cancel
            )
        {
            kind = Kind::ListJobs;
        }
        let job = rng.random_range(1..=last.max(1));
        let (r, w) = (&fixture.reader, &fixture.writer);
        let started = Instant::now();
        let reply = match kind {
            Kind::ReadJob => r.get(&format!("/v1/jobs/{job}")).await,
            Kind::ListJobs => r.get("/v1/jobs?limit=50").await,
            Kind::ReadTemplate => r.get(&format!("/v1/templates/{t}")).await,
            Kind::DownloadMesh => r.get(&format!("/v1/templates/{t}/mesh.glb")).await,
            Kind::Results => {
                let reply = r.get(&format!("/v1/jobs/{job}/results")).await;
                if let Ok(index) = &reply {
                    let files = index.json()["files"]
                        .as_array()
                        .cloned()
                        .unwrap_or_default();
                    if !files.is_empty() {
                        let url = files[rng.random_range(0..files.len())]["url"]
                            .as_str()
                            .unwrap_or("")
                            .to_string();
                        let reply = reply.as_ref().map_err(|e| e.to_string()).cloned();
                        tally.record(kind, started, &reply);
                        let started = Instant::now();
                        let file = r.get(&url).await.map_err(|e| e.to_string());
                        tally.record(Kind::ResultFile, started, &file);
                        continue;
                    }
                }
                reply
            }
            Kind::Probe => {
                let path = ["/healthz", "/readyz", "/metrics"][rng.random_range(0..3)];
                r.get(path).await
            }
            Kind::PostAnnotations => {
                w.post_json(
                    &format!("/v1/templates/{t}/annotations"),
                    &fixture.annotations,
                )
                .await
            }
            Kind::UploadTemplate if uploaded.len() >= 2 => {
                let id = uploaded.swap_remove(0);
                let reply = w.delete(&format!("/v1/templates/{id}")).await;
                let reply = reply.map_err(|e| e.to_string());
                tally.record(Kind::DeleteTemplate, started, &reply);
                continue;
            }
            Kind::UploadTemplate | Kind::Dropped => {
                let target = if kind == Kind::Dropped { 20_000 } else { 50 };
                let path = format!("/v1/templates?name=soak&target_tets={target}");
                let send = w.send(
                    Method::POST,
                    &path,
                    &[("content-type", "model/obj")],
                    OCTAHEDRON.as_bytes().to_vec(),
                );
                let reply = if kind == Kind::Dropped {
                    // The client gives up half-way, unless answered first;
                    // the server must stop the work.
                    let wait = Duration::from_millis(rng.random_range(5..400));
                    match tokio::time::timeout(wait, send).await {
                        Ok(reply) => reply,
                        Err(_) => {
                            tally.samples.push(Sample {
                                kind,
                                status: 0,
                                latency: started.elapsed(),
                            });
                            continue;
                        }
                    }
                } else {
                    send.await
                };
                if let Ok(reply) = &reply {
                    if let Some(id) = reply.json()["id"].as_i64().filter(|_| reply.status == 201) {
                        uploaded.push(id);
                    }
                }
                reply
            }
            Kind::Submit => {
                let (mode, steps) =
                    [("unbounded", 2), ("proposed", 2), ("uniform", 1)][rng.random_range(0..3)];
                let body = json!({
                    "template_id": t, "annotation_set_id": set, "mode": mode,
                    "params": { "steps": steps, "max_iter": 3 }
                });
                let reply = w.post_json("/v1/jobs", &body).await;
                if let Ok(reply) = &reply {
                    if let Some(id) = reply.json()["id"].as_i64() {
                        fixture.last_job.fetch_max(id, Ordering::Relaxed);
                        submitted.push(id);
                    }
                }
                reply
            }
            Kind::Cancel => {
                let id = submitted.pop().unwrap_or(job);
                w.send(
                    Method::POST,
                    &format!("/v1/jobs/{id}/cancel"),
                    &[],
                    Vec::new(),
                )
                .await
            }
            Kind::Events => {
                let path = format!("/v1/jobs/{job}/events");
                match r.events(&path, &[]).await {
                    Ok((status, headers, mut events)) => {
                        let wait = Duration::from_millis(rng.random_range(10..2000));
                        let _ = tokio::time::timeout(wait, events.next()).await;
                        Ok(Reply {
                            status,
                            headers,
                            body: Vec::new(),
                        })
                    }
                    Err(e) => Err(e),
                }
            }
            Kind::MalformedJson => {
                w.send(
                    Method::POST,
                    "/v1/jobs",
                    &[("content-type", "application/json")],
                    b"{\"template_id\": ".to_vec(),
                )
                .await
            }
            Kind::InvalidParams => {
                let body = json!({
                    "template_id": t, "annotation_set_id": set, "mode": "proposed",
                    "params": { "eta_min": 0.9, "eta_max": 0.1 }
                });
                w.post_json("/v1/jobs", &body).await
            }
            Kind::UnknownRoute => r.get("/v1/no-such-thing").await,
            Kind::WrongToken => {
                r.with_token(Some("not-a-token"))
                    .get(&format!("/v1/jobs/{job}"))
                    .await
            }
            Kind::LongUri => {
                let query = "x".repeat(rng.random_range(70_000..100_000));
                let request = format!("GET /v1/jobs?q={query} HTTP/1.1\r\nhost: soak\r\n\r\n");
                raw(&fixture.addr, request.into_bytes()).await
            }
            Kind::ResultFile | Kind::DeleteTemplate => unreachable!("chosen inside another kind"),
        };
        tally.record(kind, started, &reply.map_err(|e| e.to_string()));
    }
    tally
}

/// Sends `request` on a connection of its own and reads the answer until the
/// server closes it (for requests hyper's client will not write).
async fn raw(addr: &std::net::SocketAddr, request: Vec<u8>) -> Result<Reply, ClientError> {
    use std::io::{Read, Write};
    let addr = *addr;
    let answer = tokio::task::spawn_blocking(move || -> std::io::Result<Vec<u8>> {
        let mut stream = std::net::TcpStream::connect(addr)?;
        // The server may answer and close before it has read the whole request.
        let _ = stream.write_all(&request);
        let mut answer = Vec::new();
        stream.read_to_end(&mut answer)?;
        Ok(answer)
    })
    .await??;
    let end = answer
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or("an answer without a head")?;
    let head = String::from_utf8_lossy(&answer[..end]);
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or("an answer without a status")?;
    let mut headers = axum::http::HeaderMap::new();
    for line in head.lines().skip(1) {
        if let Some((name, value)) = line.split_once(':') {
            if let (Ok(n), Ok(v)) = (
                axum::http::HeaderName::try_from(name.trim()),
                axum::http::HeaderValue::try_from(value.trim()),
            ) {
                headers.append(n, v);
            }
        }
    }
    Ok(Reply {
        status,
        headers,
        body: answer[end + 4..].to_vec(),
    })
}

/// The server's memory (Linux `/proc/PID/status`), MiB.
#[derive(Debug, Clone, Copy)]
struct Memory {
    /// Resident, …
    rss: f64,
    /// … of which anonymous (the heap) and file-backed or shared (SQLite's
    /// files), …
    anon: f64,
    file: f64,
    /// … and the peak resident so far.
    peak: f64,
}

fn memory_mib(pid: u32) -> Option<Memory> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .map(|kib| kib / 1024.0)
    };
    Some(Memory {
        rss: field("VmRSS:")?,
        anon: field("RssAnon:")?,
        file: field("RssFile:")? + field("RssShmem:")?,
        peak: field("VmHWM:")?,
    })
}

/// Starts `fauna serve` and reads the address it prints.
fn start_server(dir: &std::path::Path, workers: u32) -> Result<(Child, String)> {
    let exe = std::env::current_exe().context("finding this executable")?;
    let tokens = dir.join("tokens");
    std::fs::write(&tokens, format!("read {READ_TOKEN}\nwrite {WRITE_TOKEN}\n"))?;
    let mut child = Command::new(exe)
        .arg("serve")
        .args(["--addr", "127.0.0.1:0", "--workers", &workers.to_string()])
        .arg("--db")
        .arg(dir.join("fauna.db"))
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--token-file")
        .arg(&tokens)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(dir.join("serve.log"))?)
        .spawn()
        .context("starting fauna serve")?;
    let stdout = child.stdout.take().context("the server's stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    let addr = loop {
        let Some(line) = lines.next() else {
            let log = std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default();
            bail!("fauna serve exited before listening: {}", log.trim());
        };
        if let Some(addr) = line?.strip_prefix("fauna serve: listening on ") {
            break addr.to_string();
        }
    };
    // Keep reading the server's stdout so that it never blocks on it.
    std::thread::spawn(move || lines.for_each(drop));
    Ok((child, addr))
}

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e3
}

pub fn run(args: &SoakBench) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let dir = tempfile::tempdir()?;
    let (mut server, addr) = start_server(dir.path(), args.workers)?;
    let outcome = runtime.block_on(soak(args, &addr, server.id()));
    // A clean stop: SIGTERM, and the server must exit by itself.
    let pid = rustix::process::Pid::from_raw(server.id() as i32).context("the server's pid")?;
    rustix::process::kill_process(pid, rustix::process::Signal::TERM)?;
    let stopped = Instant::now();
    let status = loop {
        if let Some(status) = server.try_wait()? {
            break status;
        }
        if stopped.elapsed() > Duration::from_secs(60) {
            server.kill()?;
            bail!("fauna serve did not stop within 60 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let unexpected = outcome?;
    println!(
        "stopped in {:.1} s: {status}",
        stopped.elapsed().as_secs_f64()
    );
    let integrity = runtime.block_on(integrity_check(&dir.path().join("fauna.db")))?;
    println!("PRAGMA integrity_check: {integrity}");
    let staging = match std::fs::read_dir(dir.path().join("data/tmp")) {
        Ok(entries) => entries.count(),
        Err(_) => 0,
    };
    println!("staging entries left in the data directory's tmp/: {staging}");
    if !status.success() || integrity != "ok" || staging > 0 || unexpected > 0 {
        bail!("the soak failed: {unexpected} unexpected answers, exit {status}, integrity {integrity}, {staging} staging entries");
    }
    Ok(())
}

async fn integrity_check(db: &std::path::Path) -> Result<String> {
    use sqlx::Connection;
    let options = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(db)
        .read_only(true);
    let mut connection = sqlx::SqliteConnection::connect_with(&options).await?;
    let (result,): (String,) = sqlx::query_as("PRAGMA integrity_check")
        .fetch_one(&mut connection)
        .await?;
    Ok(result)
}

/// The load itself; returns how many answers were unexpected.
async fn soak(args: &SoakBench, addr: &str, pid: u32) -> Result<usize> {
    let base = Client::new(addr);
    let writer = base.with_token(Some(WRITE_TOKEN));
    let data = generate(&SynthParams {
        images: 4,
        ..SynthParams::default()
    })?;
    let obj = obj_string(&data.template.mesh).into_bytes();
    let upload = writer
        .send(
            Method::POST,
            "/v1/templates?name=soak&target_tets=300",
            &[("content-type", "model/obj")],
            obj,
        )
        .await
        .map_err(anyhow::Error::msg)?;
    let template = upload.json()["id"]
        .as_i64()
        .with_context(|| format!("uploading the template: {}", upload.status))?;
    let annotations = serde_json::to_value(&data.annotations)?;
    let set = writer
        .post_json(
            &format!("/v1/templates/{template}/annotations"),
            &annotations,
        )
        .await
        .map_err(anyhow::Error::msg)?;
    let set = set.json()["id"]
        .as_i64()
        .context("posting the annotations")?;
    let fixture = Arc::new(Fixture {
        addr: addr.trim_start_matches("http://").parse()?,
        reader: base.with_token(Some(READ_TOKEN)),
        writer,
        template,
        set,
        annotations,
        last_job: AtomicI64::new(0),
    });

    let memory = Arc::new(Mutex::new(Vec::new()));
    let started = Instant::now();
    let until = started + Duration::from_secs(args.duration_secs);
    let sampler = {
        let memory = memory.clone();
        let every = Duration::from_secs(args.sample_secs.max(1));
        tokio::spawn(async move {
            loop {
                if let Some(m) = memory_mib(pid) {
                    memory.lock().unwrap().push((started.elapsed(), m));
                }
                tokio::time::sleep(every).await;
            }
        })
    };
    println!(
        "{} clients for {} s against {addr} ({} fit workers, pause {} ms on average)",
        args.clients, args.duration_secs, args.workers, args.think_ms
    );
    let think = Duration::from_millis(args.think_ms);
    let clients: Vec<_> = (0..args.clients)
        .map(|i| {
            let seed = args.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
            tokio::spawn(client(fixture.clone(), seed, think, until))
        })
        .collect();
    let mut tally = Tally::default();
    for c in clients {
        let t = c.await?;
        tally.samples.extend(t.samples);
        for (key, (n, body)) in t.unexpected {
            tally.unexpected.entry(key).or_insert((0, body)).0 += n;
        }
    }
    let wall = started.elapsed();
    if let Some(m) = memory_mib(pid) {
        memory.lock().unwrap().push((wall, m));
    }
    sampler.abort();
    report(&tally, wall, &memory.lock().unwrap(), &fixture);
    Ok(tally.unexpected.values().map(|(n, _)| n).sum())
}

fn report(tally: &Tally, wall: Duration, memory: &[(Duration, Memory)], fixture: &Fixture) {
    let mut by_kind: BTreeMap<Kind, Vec<Duration>> = BTreeMap::new();
    let mut statuses: BTreeMap<Kind, BTreeMap<u16, usize>> = BTreeMap::new();
    for s in &tally.samples {
        by_kind.entry(s.kind).or_default().push(s.latency);
        *statuses
            .entry(s.kind)
            .or_default()
            .entry(s.status)
            .or_default() += 1;
    }
    println!(
        "{} requests in {:.0} s ({:.0}/s)",
        tally.samples.len(),
        wall.as_secs_f64(),
        tally.samples.len() as f64 / wall.as_secs_f64()
    );
    println!("| kind | requests | statuses | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|---|---|");
    let mut all = Vec::new();
    for (kind, mut times) in by_kind {
        times.sort();
        let counts: Vec<String> = statuses[&kind]
            .iter()
            .map(|(s, n)| match s {
                0 => format!("dropped {n}"),
                s => format!("{s} {n}"),
            })
            .collect();
        println!(
            "| {kind:?} | {} | {} | {:.1} | {:.1} | {:.1} |",
            times.len(),
            counts.join(", "),
            percentile(&times, 0.5),
            percentile(&times, 0.99),
            percentile(&times, 1.0),
        );
        if !matches!(kind, Kind::Events | Kind::Dropped) {
            all.extend(times);
        }
    }
    all.sort();
    println!(
        "all requests but event streams and dropped ones: p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        percentile(&all, 0.5),
        percentile(&all, 0.99),
        percentile(&all, 1.0)
    );
    let fives = tally.unexpected.keys().filter(|(_, s)| *s >= 500).count();
    println!(
        "unexpected answers: {} ({} kinds of them 5xx)",
        tally.unexpected.values().map(|(n, _)| n).sum::<usize>(),
        fives
    );
    for ((kind, status), (n, body)) in &tally.unexpected {
        println!("  {kind:?} → {status} ×{n}: {body}");
    }
    println!(
        "jobs submitted: {} (the highest id)",
        fixture.last_job.load(Ordering::Relaxed)
    );
    let minute = Duration::from_secs(60);
    let mut shown = Duration::ZERO;
    for (i, (at, m)) in memory.iter().enumerate() {
        if i == 0 || i + 1 == memory.len() || *at >= shown + minute {
            println!(
                "server memory at {:>4.0} s: resident {:.1} MiB ({:.1} anonymous, {:.1} file and shared; peak so far {:.1} MiB)",
                at.as_secs_f64(),
                m.rss,
                m.anon,
                m.file,
                m.peak
            );
            shown = *at;
        }
    }
}
