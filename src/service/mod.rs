//! `fauna serve`: the HTTP fitting service (docs/design.md §4), a thin shell over
//! the library: the API ([`api`]) stores templates, annotation sets, jobs and
//! priors in SQLite or PostgreSQL ([`db`]) and files ([`store`]); workers ([`worker`]) claim
//! jobs and run [`crate::fit::fit`] on low-priority threads ([`pool`]), writing exactly what
//! `fauna fit` writes ([`crate::fit::output::write_fit`]).
//! Both share one [`state::AppState`].
//!
//! Nothing outside this module depends on it.

pub mod api;
pub mod auth;
pub mod blobs;
pub mod client;
pub mod db;
pub mod error;
mod malformed;
pub mod metrics;
pub mod pool;
pub mod preview_tokens;
pub mod state;
pub mod store;
pub mod worker;

pub use state::Config;

use sqlx::postgres::PgListener;
use state::AppState;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use tokio::sync::{broadcast, watch, Notify, Semaphore};

/// A server started by [`start`], or a worker process by [`start_worker`].
pub struct Server {
    /// Where the API listens; `None` for a worker process.
    pub addr: Option<SocketAddr>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Server {
    /// Stops accepting, lets running fits reach a checkpoint and release their
    /// leases, then returns.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        self.task.await?
    }

    /// Waits for the server to end (after a signal, see [`shutdown_signal`]).
    pub async fn wait(self) -> anyhow::Result<()> {
        self.task.await?
    }

    /// A handle that stops the server when sent `true`.
    pub fn stopper(&self) -> watch::Sender<bool> {
        self.stop.clone()
    }
}

/// Opens the database and data directory, recovers jobs left running by a
/// dead process, binds, and serves with `config.workers` workers and the reaper.
pub async fn start(config: Config) -> anyhow::Result<Server> {
    use anyhow::Context;
    if config.tokens.is_none() && !config.addr.ip().is_loopback() {
        anyhow::bail!(
            "refusing to serve {} without --token-file: without tokens fauna serves loopback addresses only",
            config.addr
        );
    }
    if config.workers == 0 && config.db.has_one_owner() {
        anyhow::bail!(
            "--workers 0 needs a database that `fauna worker` processes can share: a postgres:// URL, not the SQLite file {}",
            config.db
        );
    }
    let (state, stop, changes) = open(config).await?;
    let listener = tokio::net::TcpListener::bind(state.config.addr)
        .await
        .with_context(|| format!("binding {}", state.config.addr))?;
    let addr = listener.local_addr()?;
    if state.config.tokens.is_none() {
        tracing::warn!("no --token-file: no authentication, serving on loopback only");
    }
    let task = tokio::spawn(serve(state, changes, Some(listener)));
    Ok(Server {
        addr: Some(addr),
        stop,
        task,
    })
}

/// `fauna worker`: `config.workers` workers and the reaper on a shared
/// (PostgreSQL) database, serving no HTTP.
pub async fn start_worker(config: Config) -> anyhow::Result<Server> {
    if config.db.has_one_owner() {
        anyhow::bail!(
            "fauna worker needs a database that several processes share: a postgres:// URL, not the SQLite file {} (`fauna serve` runs its own workers)",
            config.db
        );
    }
    let (state, stop, changes) = open(config).await?;
    let task = tokio::spawn(serve(state, changes, None));
    Ok(Server {
        addr: None,
        stop,
        task,
    })
}

/// The shared state of a new process on `config`'s database and data
/// directory, after recovering the jobs a dead process left running, and
/// on PostgreSQL the database's job notifications ([`db::Db::listen`]).
async fn open(config: Config) -> anyhow::Result<Opened> {
    use anyhow::Context;
    if let Some(dir) = config.db.local_dir() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let db = db::Db::open(&config.db, 8)
        .await
        .with_context(|| format!("opening the database {}", config.db))?;
    let shared = !config.db.has_one_owner();
    let store = store::Store::open(
        &config.data_dir,
        config.store.as_ref(),
        config.mesher.clone(),
        shared,
    )
    .await
    .with_context(|| match &config.store {
        Some(blobs) => format!(
            "opening the store {blobs} and the data directory {}",
            config.data_dir.display()
        ),
        None => format!("opening the data directory {}", config.data_dir.display()),
    })?;
    // A server that owns its database (SQLite) requeues whatever was running:
    // it belonged to a process that died. On a shared one (PostgreSQL) other
    // processes run jobs, and only expired leases are requeued.
    for (id, status) in db::jobs::reap(&db, config.db.has_one_owner()).await? {
        tracing::warn!(
            job = id,
            status = status.name(),
            "recovered a job left running by a dead process"
        );
    }
    let changes = db
        .listen()
        .await
        .context("listening for the database's notifications")?;
    let fit_pool = pool::fit_pool(config.fit_threads).context("starting the fit threads")?;
    let (stop, shutdown) = watch::channel(false);
    let prepares = Arc::new(Semaphore::new(config.max_concurrent_prepares));
    let preview_threads = config.preview_threads.max(1);
    let state = Arc::new(AppState {
        config,
        db,
        store,
        metrics: metrics::Metrics::default(),
        events: broadcast::channel(1024).0,
        queue: Notify::new(),
        running: Mutex::new(HashMap::new()),
        fit_pool,
        shutdown,
        prepares,
        preview_pool: pool::preview_pool(preview_threads)
            .context("starting the preview threads")?,
        previews: Arc::new(Semaphore::new(preview_threads)),
        preview_tokens: Default::default(),
    });
    Ok((state, stop, changes))
}

type Opened = (Arc<AppState>, watch::Sender<bool>, Option<PgListener>);

/// Runs the workers, the reaper, the relay of the database's notifications
/// and (given a listener) the API until shutdown.
async fn serve(
    state: Arc<AppState>,
    changes: Option<PgListener>,
    listener: Option<tokio::net::TcpListener>,
) -> anyhow::Result<()> {
    let relay = changes.map(|changes| tokio::spawn(worker::relay(state.clone(), changes)));
    let workers: Vec<_> = (0..state.config.workers)
        .map(|i| tokio::spawn(worker::run(state.clone(), i)))
        .collect();
    let reaper = tokio::spawn(worker::reaper(state.clone()));
    let mut stop = state.shutdown.clone();
    let stopped = async move {
        let _ = stop.wait_for(|s| *s).await;
    };
    match listener {
        Some(listener) => {
            let app = api::router(state.clone());
            axum::serve(malformed::JsonParseErrors(listener), app)
                .with_graceful_shutdown(stopped)
                .await?;
        }
        None => stopped.await,
    }
    for w in workers {
        let _ = w.await;
    }
    reaper.abort();
    // The relay holds one of the pool's connections until it ends, and
    // closing the pool waits for every connection.
    if let Some(relay) = relay {
        let _ = relay.await;
    }
    state.db.close().await;
    tracing::info!("stopped");
    Ok(())
}

/// This process among those sharing a database: `<host>-pid-<pid>`.
pub fn process_name() -> String {
    format!("{}-pid-{}", host_name(), std::process::id())
}

/// This machine's name (`?` when unknown).
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|name| name.trim().to_string())
        .unwrap_or_else(|_| "?".into())
}

/// The most heap arenas of glibc's allocator in a server process.
pub const HEAP_ARENAS: i32 = 2;

/// Caps glibc's heap arenas at [`HEAP_ARENAS`] (call first thing). By
/// default every thread that meets contention gets an arena of its own, up
/// to 8 per core, and memory freed in one arena is not reused by another:
/// under `fauna bench soak` the server's resident memory grew from 70 to
/// 118 MiB in nine minutes with the default, and from 61.5 to 67.4 MiB,
/// levelling off, with 2 (EXPERIMENTS.md). `MALLOC_ARENA_MAX`, when set,
/// wins.
pub fn limit_heap_arenas() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt takes two integers and changes only the
        // allocator's own settings.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, HEAP_ARENAS);
        }
    }
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let terminate = async {
            match term.as_mut() {
                Some(t) => {
                    t.recv().await;
                }
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = interrupt => {},
            _ = terminate => {},
        }
    }
    #[cfg(not(unix))]
    let _ = interrupt.await;
}
