//! The SQLite store: one write connection (every write transaction opened
//! with `BEGIN IMMEDIATE`, so writers queue in the pool instead of failing
//! on a lock upgrade) and a pool of read connections, WAL mode, a busy
//! timeout, foreign keys, and the migrations of `migrations/` applied at
//! open. One module per table holds its row type and statements; the job
//! queue's (claim, heartbeat, attempt-checked writes, reaper) are [`jobs`].
//! Rows are decoded with `try_get`, so a column that does not parse is a
//! decoding error, not a panic.
//!
//! Job rows are also kept in memory as last read ([`JobCache`]), for the
//! `GET /v1/jobs/{id}` that front-ends poll: every committed write
//! transaction empties it, and a read that raced a commit does not fill it.

pub mod annotation_sets;
pub mod jobs;
pub mod photos;
pub mod priors;
pub mod results;
pub mod templates;

use futures_util::future::BoxFuture;
use sqlx::error::BoxDynError;
use sqlx::migrate::{Migration, MigrationSource, MigrationType, Migrator};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteRow, SqliteSynchronous,
};
use sqlx::{Connection, Row, Sqlite, SqliteConnection, SqlitePool, Transaction};
use std::borrow::Cow;
use std::collections::HashMap;
use std::fmt::Display;
use std::path::Path;
use std::str::FromStr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// The migrations, embedded at build time from `migrations/`.
const MIGRATIONS: &[(i64, &str, &str)] = &[
    (1, "init", include_str!("../../../migrations/0001_init.sql")),
    (
        2,
        "photos",
        include_str!("../../../migrations/0002_photos.sql"),
    ),
];

#[derive(Debug)]
struct Embedded;

impl<'s> MigrationSource<'s> for Embedded {
    fn resolve(self) -> BoxFuture<'s, Result<Vec<Migration>, BoxDynError>> {
        Box::pin(async {
            Ok(MIGRATIONS
                .iter()
                .map(|&(version, description, sql)| {
                    Migration::new(
                        version,
                        Cow::Borrowed(description),
                        MigrationType::Simple,
                        Cow::Borrowed(sql),
                        false,
                    )
                })
                .collect())
        })
    }
}

/// How long a connection waits for SQLite's write lock before `SQLITE_BUSY`.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Clone, Debug)]
pub struct Db {
    write: SqlitePool,
    read: SqlitePool,
    jobs: Arc<Mutex<JobCache>>,
}

/// Job rows as read since the last committed write. `generation` counts the
/// commits, so that a read which started before one is not cached after it.
#[derive(Debug, Default)]
pub struct JobCache {
    generation: u64,
    rows: HashMap<i64, jobs::JobRow>,
}

/// A write transaction (`BEGIN IMMEDIATE`); committing it empties the
/// [`JobCache`]. Queries run on the connection it derefs to.
pub struct Tx {
    inner: Transaction<'static, Sqlite>,
    jobs: Arc<Mutex<JobCache>>,
}

impl std::ops::Deref for Tx {
    type Target = SqliteConnection;
    fn deref(&self) -> &SqliteConnection {
        &self.inner
    }
}

impl std::ops::DerefMut for Tx {
    fn deref_mut(&mut self) -> &mut SqliteConnection {
        &mut self.inner
    }
}

impl Tx {
    pub async fn commit(self) -> Result<(), sqlx::Error> {
        self.inner.commit().await?;
        let mut cache = lock(&self.jobs);
        cache.generation += 1;
        cache.rows.clear();
        Ok(())
    }

    pub async fn rollback(self) -> Result<(), sqlx::Error> {
        self.inner.rollback().await
    }
}

/// The cache's lock; a panic elsewhere while holding it leaves plain data.
fn lock(cache: &Mutex<JobCache>) -> MutexGuard<'_, JobCache> {
    cache
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Db {
    /// Opens (creating if absent) the database file and applies the migrations.
    pub async fn open(path: &Path, readers: u32) -> Result<Db, sqlx::Error> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // WAL + NORMAL: a committed transaction survives a crash of the
            // process (not necessarily of the machine's power).
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(BUSY_TIMEOUT)
            .foreign_keys(true);
        let write = SqlitePoolOptions::new()
            .max_connections(1)
            .acquire_timeout(Duration::from_secs(30))
            // A COMMIT that failed (a full disk: SQLite may have rolled the
            // transaction back itself, so sqlx's ROLLBACK fails too) leaves
            // sqlx counting an open transaction on the connection, and every
            // later BEGIN fails. Such a connection is closed when released
            // (after the queued ROLLBACK: the ping runs behind it), and the
            // pool opens a fresh one.
            .after_release(|conn, _| {
                Box::pin(async move {
                    conn.ping().await?;
                    Ok(!conn.is_in_transaction())
                })
            })
            .connect_with(options.clone())
            .await?;
        Migrator::new(Embedded)
            .await
            .map_err(sqlx::Error::from)?
            .run(&write)
            .await?;
        let read = SqlitePoolOptions::new()
            .max_connections(readers.max(1))
            .acquire_timeout(Duration::from_secs(30))
            .connect_with(options.read_only(true))
            .await?;
        Ok(Db {
            write,
            read,
            jobs: Arc::default(),
        })
    }

    /// The cached row of job `id` and, on a miss, the generation to pass to
    /// [`Db::cache_job`] after reading it.
    pub fn cached_job(&self, id: i64) -> Result<jobs::JobRow, u64> {
        let cache = lock(&self.jobs);
        cache.rows.get(&id).cloned().ok_or(cache.generation)
    }

    /// Keeps `row`, read when the cache was at `generation`, unless a write
    /// has committed since.
    pub fn cache_job(&self, generation: u64, row: &jobs::JobRow) {
        let mut cache = lock(&self.jobs);
        if cache.generation == generation {
            cache.rows.insert(row.id, row.clone());
        }
    }

    /// The read pool (WAL readers never wait for the writer).
    pub fn reader(&self) -> &SqlitePool {
        &self.read
    }

    /// A write transaction, `BEGIN IMMEDIATE`.
    pub async fn write(&self) -> Result<Tx, sqlx::Error> {
        Ok(Tx {
            inner: self.write.begin_with("BEGIN IMMEDIATE").await?,
            jobs: self.jobs.clone(),
        })
    }

    /// `readyz`: the database answers and every embedded migration is applied.
    pub async fn ready(&self) -> Result<(), NotReady> {
        let applied: Vec<(i64, bool)> =
            sqlx::query_as("SELECT version, success FROM _sqlx_migrations")
                .fetch_all(&self.read)
                .await?;
        for &(version, _, _) in MIGRATIONS {
            if !applied.iter().any(|&(v, ok)| v == version && ok) {
                return Err(NotReady::Migration(version));
            }
        }
        Ok(())
    }

    pub async fn close(&self) {
        self.write.close().await;
        self.read.close().await;
    }
}

/// Why [`Db::ready`] is not.
#[derive(Debug, thiserror::Error)]
pub enum NotReady {
    #[error(transparent)]
    Database(#[from] sqlx::Error),
    #[error("migration {0} is not applied")]
    Migration(i64),
}

/// Why a delete did nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotDeleted {
    NotFound,
    /// This many queued or running jobs use the row.
    ActiveJobs(i64),
    /// This many priors were learned on the template.
    Priors(i64),
}

/// Unix time in milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// A decoding error of `column`.
fn undecodable(column: &str, error: impl Display) -> sqlx::Error {
    sqlx::Error::ColumnDecode {
        index: column.to_string(),
        source: error.to_string().into(),
    }
}

/// A text column holding a name, e.g. a mode or a status.
fn parsed<T>(row: &SqliteRow, column: &str) -> Result<T, sqlx::Error>
where
    T: FromStr,
    T::Err: Display,
{
    let text: String = row.try_get(column)?;
    text.parse().map_err(|e| undecodable(column, e))
}

/// A text column holding JSON.
fn json<T: serde::de::DeserializeOwned>(row: &SqliteRow, column: &str) -> Result<T, sqlx::Error> {
    let text: String = row.try_get(column)?;
    serde_json::from_str(&text).map_err(|e| undecodable(column, e))
}

/// A nullable text column holding JSON.
fn nullable_json<T: serde::de::DeserializeOwned>(
    row: &SqliteRow,
    column: &str,
) -> Result<Option<T>, sqlx::Error> {
    let text: Option<String> = row.try_get(column)?;
    text.map(|t| serde_json::from_str(&t).map_err(|e| undecodable(column, e)))
        .transpose()
}

/// A value as the JSON text of a column.
fn json_text<T: serde::Serialize>(value: &T) -> Result<String, sqlx::Error> {
    serde_json::to_string(value).map_err(|e| sqlx::Error::Encode(Box::new(e)))
}

#[cfg(test)]
mod tests {
    use super::jobs::{JobRow, JobStatus};
    use super::Db;
    use crate::fit::{FitParams, Mode};
    use crate::solve::SolverKind;

    fn row(id: i64, status: JobStatus) -> JobRow {
        JobRow {
            id,
            template_id: 1,
            annotation_set_id: 1,
            image_ids: None,
            mode: Mode::Unbounded,
            solver: SolverKind::Admm,
            params: FitParams::default(),
            prior_id: None,
            status,
            attempt: 0,
            max_attempts: 3,
            cancel_requested: false,
            lease_owner: None,
            lease_expires_at: None,
            error: None,
            summary: None,
            result_dir: None,
            created_at: 0,
            started_at: None,
            finished_at: None,
            updated_at: 0,
        }
    }

    #[tokio::test]
    async fn a_commit_empties_the_job_cache_and_a_read_from_before_it_is_not_kept() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&dir.path().join("fauna.db"), 1).await.unwrap();
        let generation = db.cached_job(7).expect_err("empty at first");
        db.cache_job(generation, &row(7, JobStatus::Queued));
        assert_eq!(db.cached_job(7).unwrap().status, JobStatus::Queued);
        // a read that began before this commit (e.g. of a job a worker has
        // just claimed) must not be cached after it
        db.write().await.unwrap().commit().await.unwrap();
        let after = db.cached_job(7).expect_err("emptied by the commit");
        assert!(after > generation);
        db.cache_job(generation, &row(7, JobStatus::Queued));
        assert!(db.cached_job(7).is_err(), "a stale read was cached");
        // a rolled-back transaction wrote nothing, so the cache stands
        db.cache_job(after, &row(7, JobStatus::Running));
        db.write().await.unwrap().rollback().await.unwrap();
        assert_eq!(db.cached_job(7).unwrap().status, JobStatus::Running);
    }
}
