//! `fauna bench queue`: the job queue with 1, 2 and 3 workers, on SQLite
//! (one `fauna serve --workers N` process) and, given `--postgres`, on
//! PostgreSQL (`fauna serve --workers 0` and N `fauna worker` processes),
//! and, given `--store` too, on PostgreSQL with the files in an
//! S3-compatible bucket and a data directory of each process's own, as on
//! hosts sharing no file system; in the same run: jobs completed per hour from a burst of submissions,
//! the API's latency while the workers are busy, and the claim latency
//! (created → running, read from the database) of jobs submitted one at a
//! time to idle workers. Every process runs on this machine, so throughput
//! is capped by its cores, whatever the number of workers.

use super::bench_serve::{percentile, post_annotations, submit, upload_template, wait_for};
use anyhow::{bail, Context, Result};
use clap::Args;
use fauna::service::client::Client;
use fauna::service::db::{create_postgres_database, Conn, Db, Location};
use fauna::synth::{generate, SynthParams};
use serde_json::json;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct QueueBench {
    /// A PostgreSQL server (`postgres://user@host:port/database`) to measure
    /// on as well: a fresh database is created on it, and dropped after.
    #[arg(long)]
    postgres: Option<String>,
    /// With --postgres, a bucket (`s3://BUCKET[/PREFIX]`, reached through the
    /// `AWS_*` variables, as `fauna serve --store`) to measure on as well.
    #[arg(long, requires = "postgres")]
    store: Option<String>,
    /// The numbers of workers to measure.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    workers: Vec<usize>,
    /// Jobs submitted at once, for the throughput.
    #[arg(long, default_value_t = 20)]
    jobs: usize,
    /// Jobs submitted one at a time to idle workers, for the claim latency.
    #[arg(long, default_value_t = 30)]
    claims: usize,
    /// Clients polling `GET /v1/jobs/{id}` during the burst.
    #[arg(long, default_value_t = 8)]
    clients: usize,
    #[arg(long, default_value_t = 300)]
    target_tets: usize,
}

pub fn run(args: &QueueBench) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    if args.jobs == 0 || args.claims == 0 || args.workers.contains(&0) {
        bail!("--jobs, --claims and --workers must be at least 1");
    }
    runtime.block_on(async {
        println!(
            "{} jobs at once (proposed, 2 steps × 3 iterations, {} target tets, 2 views), {} jobs one at a time, on {} cores",
            args.jobs,
            args.target_tets,
            args.claims,
            std::thread::available_parallelism().map_or(0, |n| n.get())
        );
        for &workers in &args.workers {
            measure(args, None, None, workers).await?;
            if let Some(server) = &args.postgres {
                measure(args, Some(server), None, workers).await?;
                if let Some(store) = &args.store {
                    measure(args, Some(server), Some(store), workers).await?;
                }
            }
        }
        Ok(())
    })
}

/// `fauna` processes sharing a database, killed when dropped.
struct Cluster {
    dir: tempfile::TempDir,
    children: Vec<Child>,
}

impl Cluster {
    /// Starts `fauna args`, logging to `<name>.log`; returns its first line.
    fn spawn(&mut self, name: &str, args: &[&str]) -> Result<String> {
        let exe = std::env::current_exe().context("finding this executable")?;
        let log = self.dir.path().join(format!("{name}.log"));
        let mut child = Command::new(exe)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log)?)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let mut lines = BufReader::new(child.stdout.take().context("stdout")?).lines();
        self.children.push(child);
        match lines.next() {
            Some(line) => Ok(line?),
            None => bail!(
                "{name} exited: {}",
                std::fs::read_to_string(log).unwrap_or_default().trim()
            ),
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

async fn drop_database(server: &str, name: &str) -> Result<()> {
    use sqlx::Connection;
    let mut admin = sqlx::PgConnection::connect(server).await?;
    sqlx::query(&format!("DROP DATABASE {name} WITH (FORCE)"))
        .execute(&mut admin)
        .await?;
    Ok(())
}

/// One row: `workers` workers on SQLite, or on the PostgreSQL server
/// `postgres` with the files in a data directory they share, or in the
/// bucket `store` and a data directory each.
async fn measure(
    args: &QueueBench,
    postgres: Option<&str>,
    store: Option<&str>,
    workers: usize,
) -> Result<()> {
    let name = format!(
        "fauna_bench_queue_{}_{workers}{}",
        std::process::id(),
        if store.is_some() { "_s3" } else { "" }
    );
    let dir = tempfile::tempdir()?;
    let db = match postgres {
        Some(server) => create_postgres_database(server, &name)
            .await
            .with_context(|| format!("creating a database on {}", Location::parse(server)))?,
        None => dir.path().join("fauna.db").display().to_string(),
    };
    let data = |process: &str| {
        let own = if store.is_some() { process } else { "shared" };
        dir.path().join(format!("data-{own}")).display().to_string()
    };
    let (api_data, store) = (data("api"), store.map(|s| format!("{s}/{name}")));
    let store_args: Vec<&str> = match &store {
        Some(url) => vec!["--store", url],
        None => Vec::new(),
    };
    let worker_data: Vec<String> = (0..workers).map(|k| data(&format!("worker-{k}"))).collect();
    let mut cluster = Cluster {
        dir,
        children: Vec::new(),
    };
    let n = workers.to_string();
    let serve = [
        &[
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--db",
            &db,
            "--data-dir",
            &api_data,
        ],
        &store_args[..],
    ]
    .concat();
    let line = match postgres {
        None => cluster.spawn("serve", &[&serve[..], &["--workers", &n]].concat())?,
        Some(_) => {
            let line = cluster.spawn("serve", &[&serve[..], &["--workers", "0"]].concat())?;
            for (k, data) in worker_data.iter().enumerate() {
                let worker = ["worker", "--db", &db, "--data-dir", data];
                let first = cluster.spawn(
                    &format!("worker-{k}"),
                    &[&worker[..], &store_args[..]].concat(),
                )?;
                if first != "fauna worker: running" {
                    bail!("worker {k}: unexpected first line {first:?}");
                }
            }
            line
        }
    };
    let base = line
        .strip_prefix("fauna serve: listening on ")
        .with_context(|| format!("unexpected first line {line:?}"))?;
    let client = Client::new(base);
    let figures = run_jobs(args, &client, &db).await;
    drop(cluster);
    if let Some(server) = postgres {
        drop_database(server, &name).await?;
    }
    let f = figures?;
    println!(
        "{:<10} {} worker{}: {} jobs in {:.1} s = {:.0} jobs/h; claim p50 {:.0} ms, p99 {:.0} ms; GET /v1/jobs/{{id}} while busy p50 {:.2} ms, p99 {:.2} ms ({} requests)",
        match (postgres, &store) {
            (None, _) => "SQLite",
            (Some(_), None) => "PostgreSQL",
            (Some(_), Some(_)) => "PG + S3",
        },
        workers,
        if workers == 1 { "" } else { "s" },
        args.jobs,
        f.burst.as_secs_f64(),
        args.jobs as f64 * 3600.0 / f.burst.as_secs_f64(),
        f.claim_p50_ms,
        f.claim_p99_ms,
        percentile(&f.gets, 0.5).as_secs_f64() * 1e3,
        percentile(&f.gets, 0.99).as_secs_f64() * 1e3,
        f.gets.len(),
    );
    Ok(())
}

struct Figures {
    burst: Duration,
    claim_p50_ms: f64,
    claim_p99_ms: f64,
    gets: Vec<Duration>,
}

async fn run_jobs(args: &QueueBench, client: &Client, db: &str) -> Result<Figures> {
    let data = generate(&SynthParams {
        images: 2,
        ..SynthParams::default()
    })?;
    let template = upload_template(client, &data.template.mesh, Some(args.target_tets)).await?;
    let set = post_annotations(client, template, &data.annotations).await?;
    let fit = json!({
        "template_id": template, "annotation_set_id": set, "mode": "proposed",
        "params": { "steps": 2, "max_iter": 3 }
    });

    // One job at a time, each submitted when every worker is idle (the
    // workers that take them also prepare the template before the burst).
    let quick = json!({
        "template_id": template, "annotation_set_id": set, "mode": "unbounded",
        "params": { "steps": 1, "max_iter": 1 }
    });
    let mut claims = Vec::new();
    for _ in 0..args.claims {
        let id = submit(client, &quick).await?;
        wait_for(client, id, "succeeded", Duration::from_secs(600)).await?;
        claims.push(id);
    }
    // The burst, with clients reading a job all along.
    let started = Instant::now();
    let mut burst = Vec::new();
    for _ in 0..args.jobs {
        burst.push(submit(client, &fit).await?);
    }
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let readers: Vec<_> = (0..args.clients)
        .map(|_| {
            let (client, done) = (client.clone(), done.clone());
            let path = format!("/v1/jobs/{}", burst[burst.len() - 1]);
            tokio::spawn(async move {
                let mut times = Vec::new();
                while !done.load(std::sync::atomic::Ordering::Relaxed) {
                    let t = Instant::now();
                    match client.get(&path).await {
                        Ok(r) if r.status == 200 => times.push(t.elapsed()),
                        _ => return Err(format!("GET {path} failed")),
                    }
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
                Ok(times)
            })
        })
        .collect();
    for &id in &burst {
        wait_for(client, id, "succeeded", Duration::from_secs(600)).await?;
    }
    let burst_time = started.elapsed();
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let mut gets = Vec::new();
    for r in readers {
        gets.extend(r.await?.map_err(anyhow::Error::msg)?);
    }
    gets.sort();

    let mut latencies = claim_latencies(db, &claims).await?;
    latencies.sort_by(f64::total_cmp);
    let at = |p: f64| latencies[((latencies.len() - 1) as f64 * p).round() as usize];
    Ok(Figures {
        burst: burst_time,
        claim_p50_ms: at(0.5),
        claim_p99_ms: at(0.99),
        gets,
    })
}

/// started_at − created_at of the jobs `ids`, ms, from the database.
async fn claim_latencies(db: &str, ids: &[i64]) -> Result<Vec<f64>> {
    let db = Db::open(&Location::parse(db), 1).await?;
    let sql = "SELECT created_at, started_at FROM jobs WHERE id = $1";
    let mut out = Vec::new();
    for &id in ids {
        let (created, started): (i64, i64) = match db.reader() {
            Conn::Sqlite(pool) => sqlx::query_as(sql).bind(id).fetch_one(pool).await,
            Conn::Postgres(pool) => sqlx::query_as(sql).bind(id).fetch_one(pool).await,
        }?;
        out.push((started - created) as f64);
    }
    db.close().await;
    Ok(out)
}
