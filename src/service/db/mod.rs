//! The SQLite store: one write connection (every write transaction opened
//! with `BEGIN IMMEDIATE`, so writers queue in the pool instead of failing
//! on a lock upgrade) and a pool of read connections, WAL mode, a busy
//! timeout, foreign keys, and the migrations of `migrations/` applied at
//! open. The job queue's statements (claim, heartbeat, attempt-checked
//! writes, reaper) live in [`jobs`].
//!
//! Job rows are also kept in memory as last read ([`JobCache`]), for the
//! `GET /v1/jobs/{id}` that front-ends poll: every committed write
//! transaction empties it, and a read that raced a commit does not fill it.

pub mod jobs;
pub mod rows;

use futures_util::future::BoxFuture;
use sqlx::error::BoxDynError;
use sqlx::migrate::{Migration, MigrationSource, MigrationType, Migrator};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Sqlite, SqliteConnection, SqlitePool, Transaction};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;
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
    pub async fn ready(&self) -> Result<(), String> {
        let applied: Vec<(i64, bool)> =
            sqlx::query_as("SELECT version, success FROM _sqlx_migrations")
                .fetch_all(&self.read)
                .await
                .map_err(|e| e.to_string())?;
        for &(version, _, _) in MIGRATIONS {
            if !applied.iter().any(|&(v, ok)| v == version && ok) {
                return Err(format!("migration {version} is not applied"));
            }
        }
        Ok(())
    }

    pub async fn close(&self) {
        self.write.close().await;
        self.read.close().await;
    }
}

/// Unix time in milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// RFC 3339 UTC text of Unix milliseconds, e.g. `2026-01-02T03:04:05.678Z`.
pub fn rfc3339(ms: i64) -> String {
    let (secs, milli) = (ms.div_euclid(1000), ms.rem_euclid(1000));
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Howard Hinnant's civil-from-days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{milli:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::jobs::JobRow;
    use super::Db;

    fn row(id: i64, status: &str) -> JobRow {
        JobRow {
            id,
            template_id: 1,
            annotation_set_id: 1,
            image_ids: None,
            mode: "unbounded".into(),
            solver: "admm".into(),
            params: "{}".into(),
            prior_id: None,
            status: status.into(),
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
        db.cache_job(generation, &row(7, "queued"));
        assert_eq!(db.cached_job(7).unwrap().status, "queued");
        // a read that began before this commit (e.g. of a job a worker has
        // just claimed) must not be cached after it
        db.write().await.unwrap().commit().await.unwrap();
        let after = db.cached_job(7).expect_err("emptied by the commit");
        assert!(after > generation);
        db.cache_job(generation, &row(7, "queued"));
        assert!(db.cached_job(7).is_err(), "a stale read was cached");
        // a rolled-back transaction wrote nothing, so the cache stands
        db.cache_job(after, &row(7, "running"));
        db.write().await.unwrap().rollback().await.unwrap();
        assert_eq!(db.cached_job(7).unwrap().status, "running");
    }

    #[test]
    fn rfc3339_of_known_instants() {
        assert_eq!(super::rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(super::rfc3339(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(
            super::rfc3339(1_767_225_599_999),
            "2025-12-31T23:59:59.999Z"
        );
    }
}
