//! `fauna serve`: the HTTP fitting service (src/service/) on an embedded
//! SQLite file or a PostgreSQL server; `fauna worker`: a process that only
//! runs fits, beside a `fauna serve` on the same PostgreSQL database.

use anyhow::{Context, Result};
use clap::Args;
use fauna::service::{self, auth::Tokens, blobs::BlobLocation, db::Location, Config};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// What the API and the worker processes share: where the data is, and
/// how fits hold their jobs and build tet meshes.
#[derive(Debug, Args)]
pub struct StoreArgs {
    /// The database: a SQLite file (created if absent) or a PostgreSQL
    /// server's `postgres://user:password@host:port/database`.
    #[arg(long, default_value = "fauna.db", value_parser = parse_db)]
    db: Location,
    /// Local scratch (uploads being prepared, fits being written) and,
    /// without --store, the store of uploaded meshes, prepared tet meshes,
    /// photos, results and priors.
    #[arg(long, default_value = "fauna-data")]
    data_dir: PathBuf,
    /// Where the files are stored instead of the data directory: a
    /// directory, or `s3://BUCKET[/PREFIX]` on any S3-compatible server
    /// (endpoint and credentials from AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID,
    /// AWS_SECRET_ACCESS_KEY, AWS_REGION; AWS_ALLOW_HTTP=true for http://).
    /// Processes on hosts without a shared file system need one bucket.
    #[arg(long, value_parser = BlobLocation::parse)]
    store: Option<BlobLocation>,
    /// A worker's lease on its job, seconds (renewed every third of it).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    lease_secs: u64,
    /// Wall-clock limit of one upload's tet meshing (its child process is
    /// killed beyond it: 503 `mesh_limit`), seconds.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    prepare_timeout_secs: u64,
    /// Address-space limit of the tet mesher's child process, MiB.
    #[arg(long, default_value_t = 8192, value_parser = clap::value_parser!(u64).range(256..=1 << 30))]
    prepare_memory_mb: u64,
}

impl StoreArgs {
    fn config(&self, addr: SocketAddr) -> Config {
        let mut config = Config::new(addr, self.db.clone(), self.data_dir.clone());
        config.store = self.store.clone();
        config.lease = Duration::from_secs(self.lease_secs);
        config.reap_interval = Duration::from_secs(self.lease_secs.div_ceil(3).max(1));
        config.mesher.wall = Some(Duration::from_secs(self.prepare_timeout_secs));
        config.mesher.memory_bytes = Some(self.prepare_memory_mb << 20);
        config
    }
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    #[command(flatten)]
    store: StoreArgs,
    /// Address to listen on (port 0 picks a free port; the address is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// Fits running at once in this process; 0 (PostgreSQL only): the API
    /// alone, with `fauna worker` processes running the fits.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(0..=64))]
    workers: u32,
    /// Bearer tokens, one `read TOKEN` or `write TOKEN` per line; without it
    /// the server listens on loopback addresses only.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// A browser origin allowed by CORS (repeatable; `*` for any).
    #[arg(long = "cors-origin")]
    cors_origins: Vec<String>,
    /// Largest template upload, MiB.
    #[arg(long, default_value_t = 64)]
    max_upload_mb: usize,
    /// Largest JSON body, MiB.
    #[arg(long, default_value_t = 8)]
    max_json_mb: usize,
    /// Timeout of non-streaming requests, seconds.
    #[arg(long, default_value_t = 300)]
    request_timeout_secs: u64,
    /// Attempts before a job whose worker keeps dying is failed.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(i64).range(1..=100))]
    max_attempts: i64,
    /// Uploads prepared at once; beyond, 503 `busy` with Retry-After.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    max_concurrent_prepares: u32,
    /// Threads of the live previews (`POST /v1/templates/{id}/preview`),
    /// which never wait behind the fits; previews beyond them wait their turn.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    preview_threads: u32,
}

#[derive(Debug, Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    store: StoreArgs,
    /// Fits running at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    jobs: u32,
    /// Threads the fits share (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1024))]
    threads: Option<u32>,
}

fn parse_db(text: &str) -> Result<Location, std::convert::Infallible> {
    Ok(Location::parse(text))
}

fn init_logging() {
    service::limit_heap_arenas();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=info,sqlx=warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// Runs `start`'s server until SIGINT or SIGTERM, then stops it gracefully
/// (running fits give their jobs back to the queue).
fn run_until_signal<F>(verb: &str, start: F) -> Result<()>
where
    F: std::future::Future<Output = Result<service::Server>>,
{
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let server = start.await?;
        match server.addr {
            Some(addr) => println!("fauna {verb}: listening on http://{addr}"),
            None => println!("fauna {verb}: running"),
        }
        std::io::stdout().flush().ok();
        let stop = server.stopper();
        let verb = verb.to_string();
        tokio::spawn(async move {
            service::shutdown_signal().await;
            eprintln!("fauna {verb}: shutting down (running fits stop at their next iteration)");
            let _ = stop.send(true);
        });
        server.wait().await
    })
}

pub fn run(args: &ServeArgs) -> Result<()> {
    init_logging();
    let tokens = args.token_file.as_deref().map(Tokens::load).transpose()?;
    if tokens.is_none() {
        eprintln!("fauna serve: no --token-file, so no authentication: listening on loopback only");
    }
    let mut config = args.store.config(args.addr);
    config.workers = args.workers as usize;
    config.tokens = tokens;
    config.cors_origins = args.cors_origins.clone();
    config.max_upload_bytes = args.max_upload_mb << 20;
    config.max_json_bytes = args.max_json_mb << 20;
    config.request_timeout = Duration::from_secs(args.request_timeout_secs);
    config.max_attempts = args.max_attempts;
    config.max_concurrent_prepares = args.max_concurrent_prepares as usize;
    config.preview_threads = args.preview_threads as usize;
    run_until_signal("serve", service::start(config))
}

pub fn run_worker(args: &WorkerArgs) -> Result<()> {
    init_logging();
    let mut config = args.store.config(SocketAddr::from(([127, 0, 0, 1], 0)));
    config.workers = args.jobs as usize;
    config.fit_threads = args.threads.map(|n| n as usize);
    config.preview_threads = 1;
    run_until_signal("worker", service::start_worker(config))
}
