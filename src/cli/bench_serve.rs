//! `fauna bench serve`: an in-process server on a temporary database, the
//! synthetic animal uploaded, `--fits` long fits running, then (1) the
//! latency of `GET /v1/jobs/{id}` from `--concurrency` clients on open
//! connections (each client's first `--warmup` requests, which connect, are
//! not timed) and (2) job submissions per second. Loopback only, bounded request counts.

use anyhow::{bail, Context, Result};
use clap::Args;
use fauna::annotations::Annotations;
use fauna::mesh::io::obj_string;
use fauna::mesh::SurfaceMesh;
use fauna::service::client::Client;
use fauna::service::{self, Config, Server};
use fauna::synth::{generate, SynthParams};
use serde_json::{json, Value};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct ServeBench {
    /// Fits kept running while measuring (the workers).
    #[arg(long, default_value_t = 2)]
    fits: usize,
    /// Concurrent clients.
    #[arg(long, default_value_t = 200)]
    concurrency: usize,
    /// Timed GET requests per client.
    #[arg(long, default_value_t = 250)]
    requests: usize,
    /// Untimed GET requests per client first, which open its connection.
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Job submissions in all (sent by the same clients).
    #[arg(long, default_value_t = 2000)]
    submissions: usize,
    #[arg(long, default_value_t = 300)]
    target_tets: usize,
}

pub(super) fn check(reply: &fauna::service::client::Reply, status: u16, what: &str) -> Result<()> {
    if reply.status != status {
        bail!(
            "{what}: status {} ({})",
            reply.status,
            String::from_utf8_lossy(&reply.body)
        );
    }
    Ok(())
}

pub(super) fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Uploads the OBJ `mesh` as a template (`target_tets`, or the server's
/// default); returns its id.
pub(super) async fn upload_template(
    client: &Client,
    mesh: &SurfaceMesh,
    target_tets: Option<usize>,
) -> Result<i64> {
    let query = target_tets.map_or(String::new(), |n| format!("&target_tets={n}"));
    let t = client
        .send(
            axum::http::Method::POST,
            &format!("/v1/templates?name=bench{query}"),
            &[("content-type", "model/obj")],
            obj_string(mesh).into_bytes(),
        )
        .await
        .map_err(anyhow::Error::msg)?;
    check(&t, 201, "uploading the template")?;
    t.json()["id"].as_i64().context("template id")
}

/// Posts `annotations` on `template`; returns the set's id.
pub(super) async fn post_annotations(
    client: &Client,
    template: i64,
    annotations: &Annotations,
) -> Result<i64> {
    let a = client
        .post_json(
            &format!("/v1/templates/{template}/annotations"),
            &serde_json::to_value(annotations)?,
        )
        .await
        .map_err(anyhow::Error::msg)?;
    check(&a, 201, "posting the annotations")?;
    a.json()["id"].as_i64().context("annotation set id")
}

pub(super) async fn submit(client: &Client, body: &Value) -> Result<i64> {
    let r = client
        .post_json("/v1/jobs", body)
        .await
        .map_err(anyhow::Error::msg)?;
    check(&r, 202, "submitting a job")?;
    r.json()["id"].as_i64().context("job id")
}

/// Polls job `id` until its status is `status`; fails if it ends otherwise
/// or is not there within `limit`.
pub(super) async fn wait_for(
    client: &Client,
    id: i64,
    status: &str,
    limit: Duration,
) -> Result<()> {
    let deadline = Instant::now() + limit;
    loop {
        let job = client
            .get(&format!("/v1/jobs/{id}"))
            .await
            .map_err(anyhow::Error::msg)?
            .json();
        if job["status"] == status {
            return Ok(());
        }
        if ["failed", "cancelled", "succeeded"].contains(&job["status"].as_str().unwrap_or("")) {
            bail!("job {id} ended {} ({})", job["status"], job["error"]);
        }
        if Instant::now() > deadline {
            bail!("job {id} is not {status} after {} s", limit.as_secs());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

pub fn run(args: &ServeBench) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(bench(args))
}

/// An in-process server on a temporary database and data directory (kept
/// while the returned directory lives) with `workers` workers, and a client.
pub(super) async fn start_server(workers: usize) -> Result<(tempfile::TempDir, Server, Client)> {
    let dir = tempfile::tempdir()?;
    let mut config = Config::new(
        "127.0.0.1:0".parse()?,
        dir.path().join("fauna.db"),
        dir.path().join("data"),
    );
    config.workers = workers.max(1);
    let server = service::start(config).await?;
    let client = Client::new(&format!(
        "http://{}",
        server.addr.expect("fauna serve listens")
    ));
    Ok((dir, server, client))
}

async fn bench(args: &ServeBench) -> Result<()> {
    let (_dir, server, client) = start_server(args.fits).await?;
    let data = generate(&SynthParams {
        images: 4,
        ..SynthParams::default()
    })?;
    let started = Instant::now();
    let template = upload_template(&client, &data.template.mesh, Some(args.target_tets)).await?;
    println!(
        "template prepared in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let set = post_annotations(&client, template, &data.annotations).await?;
    // Long unbounded fits: tolerance 0 runs every iteration until cancelled.
    let long = json!({
        "template_id": template, "annotation_set_id": set, "mode": "unbounded",
        "params": { "max_iter": 100000, "tolerance": 0.0 }
    });
    let mut running = Vec::new();
    for _ in 0..args.fits {
        running.push(submit(&client, &long).await?);
    }
    for &id in &running {
        wait_for(&client, id, "running", Duration::from_secs(120)).await?;
    }
    println!("{} fits running", running.len());

    let path = format!("/v1/jobs/{}", running[0]);
    let started = Instant::now();
    let tasks: Vec<_> = (0..args.concurrency)
        .map(|_| {
            let client = client.clone();
            let path = path.clone();
            let (n, warmup) = (args.requests, args.warmup);
            tokio::spawn(async move {
                let mut times = Vec::with_capacity(n);
                for k in 0..warmup + n {
                    let t = Instant::now();
                    let r = client.get(&path).await;
                    if !matches!(r, Ok(ref r) if r.status == 200) {
                        return Err(format!("GET {path} failed"));
                    }
                    if k >= warmup {
                        times.push(t.elapsed());
                    }
                }
                Ok(times)
            })
        })
        .collect();
    let mut times = Vec::new();
    for t in tasks {
        times.extend(t.await?.map_err(anyhow::Error::msg)?);
    }
    let wall = started.elapsed();
    let sent = args.concurrency * (args.warmup + args.requests);
    times.sort();
    println!(
        "GET /v1/jobs/{{id}}: {} requests ({} timed) from {} clients in {:.2} s ({:.0}/s) with {} fits running: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        sent,
        times.len(),
        args.concurrency,
        wall.as_secs_f64(),
        sent as f64 / wall.as_secs_f64(),
        running.len(),
        percentile(&times, 0.5).as_secs_f64() * 1e3,
        percentile(&times, 0.99).as_secs_f64() * 1e3,
        times.last().copied().unwrap_or_default().as_secs_f64() * 1e3,
    );

    let quick = json!({ "template_id": template, "annotation_set_id": set, "mode": "unbounded" });
    let per_client = args.submissions.div_ceil(args.concurrency.max(1));
    let started = Instant::now();
    let tasks: Vec<_> = (0..args.concurrency)
        .map(|_| {
            let client = client.clone();
            let body = quick.clone();
            tokio::spawn(async move {
                let mut times = Vec::with_capacity(per_client);
                for _ in 0..per_client {
                    let t = Instant::now();
                    match client.post_json("/v1/jobs", &body).await {
                        Ok(r) if r.status == 202 => times.push(t.elapsed()),
                        _ => return Err("POST /v1/jobs failed".to_string()),
                    }
                }
                Ok(times)
            })
        })
        .collect();
    let mut times = Vec::new();
    for t in tasks {
        times.extend(t.await?.map_err(anyhow::Error::msg)?);
    }
    let wall = started.elapsed();
    times.sort();
    println!(
        "POST /v1/jobs: {} submissions from {} clients in {:.2} s: {:.0} submissions/s, p50 {:.2} ms, p99 {:.2} ms",
        times.len(),
        args.concurrency,
        wall.as_secs_f64(),
        times.len() as f64 / wall.as_secs_f64(),
        percentile(&times, 0.5).as_secs_f64() * 1e3,
        percentile(&times, 0.99).as_secs_f64() * 1e3,
    );
    server.shutdown().await?;
    Ok(())
}
