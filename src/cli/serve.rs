//! `fauna serve`: the HTTP fitting service (src/service/) on an embedded SQLite file.

use anyhow::{Context, Result};
use clap::Args;
use fauna::service::{self, auth::Tokens, Config};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port; the address is printed).
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// The SQLite database (created if absent).
    #[arg(long, default_value = "fauna.db")]
    db: PathBuf,
    /// Fits running at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    workers: u32,
    /// Uploaded meshes, prepared tet meshes, results and priors.
    #[arg(long, default_value = "fauna-data")]
    data_dir: PathBuf,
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
    /// A worker's lease on its job, seconds (renewed every third of it).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    lease_secs: u64,
    /// Attempts before a job whose worker keeps dying is failed.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(i64).range(1..=100))]
    max_attempts: i64,
    /// Wall-clock limit of one upload's tet meshing (its child process is
    /// killed beyond it: 503 `mesh_limit`), seconds.
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    prepare_timeout_secs: u64,
    /// Address-space limit of the tet mesher's child process, MiB.
    #[arg(long, default_value_t = 8192, value_parser = clap::value_parser!(u64).range(256..=1 << 30))]
    prepare_memory_mb: u64,
    /// Uploads prepared at once; beyond, 503 `busy` with Retry-After.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    max_concurrent_prepares: u32,
    /// Threads of the live previews (`POST /v1/templates/{id}/preview`),
    /// which never wait behind the fits; previews beyond them wait their turn.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    preview_threads: u32,
}

pub fn run(args: &ServeArgs) -> Result<()> {
    service::limit_heap_arenas();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=info,sqlx=warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let tokens = args.token_file.as_deref().map(Tokens::load).transpose()?;
    if tokens.is_none() {
        eprintln!("fauna serve: no --token-file, so no authentication: listening on loopback only");
    }
    let mut config = Config::new(args.addr, args.db.clone(), args.data_dir.clone());
    config.workers = args.workers as usize;
    config.tokens = tokens;
    config.cors_origins = args.cors_origins.clone();
    config.max_upload_bytes = args.max_upload_mb << 20;
    config.max_json_bytes = args.max_json_mb << 20;
    config.request_timeout = Duration::from_secs(args.request_timeout_secs);
    config.lease = Duration::from_secs(args.lease_secs);
    config.reap_interval = Duration::from_secs(args.lease_secs.div_ceil(3).max(1));
    config.max_attempts = args.max_attempts;
    config.mesher.wall = Some(Duration::from_secs(args.prepare_timeout_secs));
    config.mesher.memory_bytes = Some(args.prepare_memory_mb << 20);
    config.max_concurrent_prepares = args.max_concurrent_prepares as usize;
    config.preview_threads = args.preview_threads as usize;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let server = service::start(config).await?;
        println!("fauna serve: listening on http://{}", server.addr);
        std::io::stdout().flush().ok();
        let stop = server.stopper();
        tokio::spawn(async move {
            service::shutdown_signal().await;
            eprintln!("fauna serve: shutting down (running fits stop at their next iteration)");
            let _ = stop.send(true);
        });
        server.wait().await
    })
}
