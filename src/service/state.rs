//! What the handlers and the workers share: the server's [`Config`], the
//! database, the file store, the metrics and the fits running in this process.

use super::{auth, blobs, db, metrics, preview_tokens, store};
use crate::prepare::ChildLimits;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch, Notify, Semaphore};

/// How `fauna serve` (or `fauna worker`) runs.
#[derive(Debug, Clone)]
pub struct Config {
    pub addr: SocketAddr,
    /// A SQLite file or a PostgreSQL URL.
    pub db: db::Location,
    /// Local scratch (uploads being staged, fits being written), and the
    /// store of files unless `store` names another.
    pub data_dir: PathBuf,
    /// Where templates, photos, results and priors are stored; `None`: the
    /// data directory.
    pub store: Option<blobs::BlobLocation>,
    /// Fits running at once in this process.
    pub workers: usize,
    /// Threads of the fit pool ([`super::pool::fit_pool`]); `None`: one per core.
    pub fit_threads: Option<usize>,
    pub tokens: Option<auth::Tokens>,
    /// Allowed browser origins (`*` for any); none: no CORS headers.
    pub cors_origins: Vec<String>,
    pub max_upload_bytes: usize,
    pub max_json_bytes: usize,
    /// Non-streaming requests are answered within this (503 `timeout`).
    pub request_timeout: Duration,
    /// A worker's lease on its job; the heartbeat renews it every third.
    pub lease: Duration,
    /// How often the reaper looks for expired leases.
    pub reap_interval: Duration,
    pub max_attempts: i64,
    /// The tet mesher's child process: its executable and limits (the store
    /// gives it its scratch folder: [`super::store::Store::mesher`]).
    pub mesher: ChildLimits,
    /// Uploads prepared at once; beyond, 503 `busy` with Retry-After.
    pub max_concurrent_prepares: usize,
    /// Threads of the live previews ([`super::pool::preview_pool`]).
    pub preview_threads: usize,
}

impl Config {
    pub fn new(addr: SocketAddr, db: impl Into<db::Location>, data_dir: PathBuf) -> Config {
        Config {
            addr,
            db: db.into(),
            data_dir,
            store: None,
            workers: 1,
            fit_threads: None,
            tokens: None,
            cors_origins: Vec::new(),
            max_upload_bytes: 64 << 20,
            max_json_bytes: 8 << 20,
            request_timeout: Duration::from_secs(300),
            lease: Duration::from_secs(30),
            reap_interval: Duration::from_secs(5),
            max_attempts: 3,
            mesher: ChildLimits {
                wall: Some(Duration::from_secs(300)),
                memory_bytes: Some(8 << 30),
                ..ChildLimits::unlimited()
            },
            max_concurrent_prepares: 2,
            preview_threads: 2,
        }
    }
}

/// A running fit that this process can stop.
pub struct RunningFit {
    pub attempt: i64,
    pub cancel: Arc<AtomicBool>,
}

/// What the handlers and workers share.
pub struct AppState {
    pub config: Config,
    pub db: db::Db,
    pub store: store::Store,
    pub metrics: metrics::Metrics,
    /// Job ids whose event log grew (wakes the SSE streams).
    pub events: broadcast::Sender<i64>,
    /// Wakes idle workers when a job is queued.
    pub queue: Notify,
    pub running: Mutex<HashMap<i64, RunningFit>>,
    /// Where the workers' fits run ([`super::pool::fit_pool`]).
    pub fit_pool: rayon::ThreadPool,
    /// Becomes true when the server shuts down.
    pub shutdown: watch::Receiver<bool>,
    /// One permit per upload being prepared (`Config::max_concurrent_prepares`).
    pub prepares: Arc<Semaphore>,
    /// Where the live previews run, at the default priority: ahead of the fits.
    pub preview_pool: rayon::ThreadPool,
    /// One permit per preview thread: a preview waits for one, so that it
    /// never queues inside the pool behind previews whose clients left.
    pub previews: Arc<Semaphore>,
    /// Previews kept for their refinement, by token.
    pub preview_tokens: preview_tokens::PreviewTokens,
}

impl AppState {
    /// Wakes the event streams of job `id`.
    pub fn job_changed(&self, id: i64) {
        let _ = self.events.send(id);
    }
}
