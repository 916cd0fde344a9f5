//! The store, on SQLite or PostgreSQL ([`Location`]), with the same
//! statements on both (written with `$1`-style parameters, which both
//! accept) except where a dialect differs ([`Tx::lock`]).
//!
//! - SQLite: one write connection (every write transaction opened with
//!   `BEGIN IMMEDIATE`, so writers queue in the pool instead of failing on a
//!   lock upgrade) and a pool of read connections, WAL mode, a busy
//!   timeout, foreign keys;
//! - PostgreSQL: one pool; write transactions run at once (read committed),
//!   so a statement that must see and keep a row locks it (`FOR UPDATE`).
//!
//! The migrations of `migrations/sqlite` or `migrations/postgres` are
//! applied at open. One module per table holds its row type and statements
//! (run on either backend by [`run!`]); the job queue's (claim, heartbeat,
//! attempt-checked writes, reaper) are [`jobs`]. Rows are decoded with
//! `try_get`, so a column that does not parse is a decoding error, not a
//! panic.
//!
//! On SQLite, job rows are also kept in memory as last read ([`JobCache`]),
//! for the `GET /v1/jobs/{id}` that front-ends poll: every committed write
//! transaction empties it, and a read that raced a commit does not fill it.

/// Runs `$body` with `$c` bound to whichever backend's connection or pool
/// `$on` ([`Tx::conn`], [`Db::reader`]) holds: one statement, typed for each.
macro_rules! run {
    ($on:expr, |$c:ident| $body:expr) => {
        match $on {
            $crate::service::db::Conn::Sqlite($c) => $body,
            $crate::service::db::Conn::Postgres($c) => $body,
        }
    };
}

/// Implements `FromRow` for both backends' rows with one body.
macro_rules! from_row {
    ($ty:ty, |$r:ident| $body:expr) => {
        impl sqlx::FromRow<'_, sqlx::sqlite::SqliteRow> for $ty {
            fn from_row($r: &sqlx::sqlite::SqliteRow) -> Result<$ty, sqlx::Error> {
                $body
            }
        }
        impl sqlx::FromRow<'_, sqlx::postgres::PgRow> for $ty {
            fn from_row($r: &sqlx::postgres::PgRow) -> Result<$ty, sqlx::Error> {
                $body
            }
        }
    };
}

pub mod annotation_sets;
pub mod jobs;
pub mod photos;
pub mod priors;
pub mod results;
pub mod templates;

use futures_util::future::BoxFuture;
use sqlx::error::BoxDynError;
use sqlx::migrate::{Migration, MigrationSource, MigrationType, Migrator};
use sqlx::postgres::{PgConnectOptions, PgListener, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{
    ColumnIndex, Connection, Decode, PgConnection, PgPool, Postgres, Row, Sqlite, SqliteConnection,
    SqlitePool, Transaction, Type,
};
use std::borrow::Cow;
use std::collections::HashMap;
use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// A backend's migrations: (version, description, SQL).
type Migrations = &'static [(i64, &'static str, &'static str)];

/// The migrations, embedded at build time from `migrations/sqlite`.
const SQLITE_MIGRATIONS: Migrations = &[
    (
        1,
        "init",
        include_str!("../../../migrations/sqlite/0001_init.sql"),
    ),
    (
        2,
        "photos",
        include_str!("../../../migrations/sqlite/0002_photos.sql"),
    ),
];

/// The same, for PostgreSQL, from `migrations/postgres`.
const POSTGRES_MIGRATIONS: Migrations = &[
    (
        1,
        "init",
        include_str!("../../../migrations/postgres/0001_init.sql"),
    ),
    (
        2,
        "photos",
        include_str!("../../../migrations/postgres/0002_photos.sql"),
    ),
];

#[derive(Debug)]
struct Embedded(Migrations);

impl<'s> MigrationSource<'s> for Embedded {
    fn resolve(self) -> BoxFuture<'s, Result<Vec<Migration>, BoxDynError>> {
        Box::pin(async move {
            Ok(self
                .0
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

/// The PostgreSQL notification channel of job events; the payload is the job's id.
pub const JOB_EVENTS: &str = "fauna_job_events";

/// Creates the database `name` on the PostgreSQL server of the URL `server`
/// (for tests and benchmarks); returns the URL with `name` in place of the
/// server's own database.
pub async fn create_postgres_database(server: &str, name: &str) -> Result<String, sqlx::Error> {
    use sqlx::Connection;
    let (url, query) = server.split_once('?').unwrap_or((server, ""));
    let Some((scheme, rest)) = url.split_once("://") else {
        return Err(sqlx::Error::Configuration(
            format!("{} is not a postgres:// URL", Location::parse(server)).into(),
        ));
    };
    let mut admin = sqlx::PgConnection::connect(server).await?;
    sqlx::query(&format!("CREATE DATABASE {name}"))
        .execute(&mut admin)
        .await?;
    admin.close().await?;
    let host = rest.split_once('/').map_or(rest, |(host, _)| host);
    let query = if query.is_empty() {
        String::new()
    } else {
        format!("?{query}")
    };
    Ok(format!("{scheme}://{host}/{name}{query}"))
}

/// How long a connection waits for SQLite's write lock before `SQLITE_BUSY`.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// Where the database is: `--db postgres://…` (or `postgresql://…`) is a
/// PostgreSQL server, anything else a SQLite file (created if absent).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    Sqlite(PathBuf),
    Postgres(String),
}

impl Location {
    pub fn parse(text: &str) -> Location {
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            Location::Postgres(text.to_string())
        } else {
            Location::Sqlite(text.into())
        }
    }

    /// Whether one process owns the database (a SQLite file): then what it
    /// finds running at start-up was left by a process that died.
    pub fn has_one_owner(&self) -> bool {
        matches!(self, Location::Sqlite(_))
    }

    /// The directory of a SQLite file (`.` for a bare file name); `None`
    /// for a server, whose disk is not this machine's.
    pub fn local_dir(&self) -> Option<&Path> {
        match self {
            Location::Sqlite(file) => Some(
                file.parent()
                    .filter(|d| !d.as_os_str().is_empty())
                    .unwrap_or(Path::new(".")),
            ),
            Location::Postgres(_) => None,
        }
    }
}

impl From<PathBuf> for Location {
    fn from(path: PathBuf) -> Location {
        Location::Sqlite(path)
    }
}

/// The file, or the URL without its password (for messages).
impl Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Sqlite(path) => write!(f, "{}", path.display()),
            Location::Postgres(url) => {
                let (scheme, rest) = url.split_once("://").unwrap_or(("", url));
                match rest.split_once('@') {
                    Some((user, host)) if user.contains(':') => {
                        let user = user.split(':').next().unwrap_or_default();
                        write!(f, "{scheme}://{user}:***@{host}")
                    }
                    _ => f.write_str(url),
                }
            }
        }
    }
}

/// One of each backend's: a pool, a connection, a transaction.
#[derive(Debug, Clone)]
pub enum Conn<S, P> {
    Sqlite(S),
    Postgres(P),
}

#[derive(Clone, Debug)]
pub struct Db {
    /// SQLite's (write, read) pools, or PostgreSQL's one pool.
    pools: Conn<(SqlitePool, SqlitePool), PgPool>,
    jobs: Arc<Mutex<JobCache>>,
}

/// Job rows as read since the last committed write. `generation` counts the
/// commits, so that a read which started before one is not cached after it.
#[derive(Debug, Default)]
pub struct JobCache {
    generation: u64,
    rows: HashMap<i64, jobs::JobRow>,
}

/// A write transaction (`BEGIN IMMEDIATE` on SQLite); committing it empties
/// the [`JobCache`]. Queries run on [`Tx::conn`].
pub struct Tx {
    inner: Conn<Transaction<'static, Sqlite>, Transaction<'static, Postgres>>,
    jobs: Arc<Mutex<JobCache>>,
}

impl Tx {
    /// The transaction's connection, for [`run!`].
    pub fn conn(&mut self) -> Conn<&mut SqliteConnection, &mut PgConnection> {
        match &mut self.inner {
            Conn::Sqlite(tx) => Conn::Sqlite(&mut **tx),
            Conn::Postgres(tx) => Conn::Postgres(&mut **tx),
        }
    }

    /// `clause` (e.g. `FOR UPDATE`) on PostgreSQL, where write transactions
    /// run side by side and one must lock the rows it reads to update;
    /// nothing on SQLite, whose one writer already excludes the others.
    pub fn lock(&self, clause: &'static str) -> &'static str {
        match self.inner {
            Conn::Sqlite(_) => "",
            Conn::Postgres(_) => clause,
        }
    }

    pub async fn commit(self) -> Result<(), sqlx::Error> {
        run!(self.inner, |tx| tx.commit().await)?;
        let mut cache = lock(&self.jobs);
        cache.generation += 1;
        cache.rows.clear();
        Ok(())
    }

    pub async fn rollback(self) -> Result<(), sqlx::Error> {
        run!(self.inner, |tx| tx.rollback().await)
    }
}

/// The cache's lock; a panic elsewhere while holding it leaves plain data.
fn lock(cache: &Mutex<JobCache>) -> MutexGuard<'_, JobCache> {
    cache
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Db {
    /// Opens the database (creating a SQLite file if absent) and applies
    /// the migrations; `readers` connections serve reads.
    pub async fn open(location: &Location, readers: u32) -> Result<Db, sqlx::Error> {
        let pools = match location {
            Location::Sqlite(path) => {
                let (write, read) = open_sqlite(path, readers).await?;
                Conn::Sqlite((write, read))
            }
            Location::Postgres(url) => {
                let options = PgConnectOptions::from_str(url)?;
                // one connection first: its error (e.g. refused) at once,
                // not the pool's timeout after retrying
                PgConnection::connect_with(&options).await?.close().await?;
                let pool = PgPoolOptions::new()
                    // the readers and a writer
                    .max_connections(readers.max(1) + 1)
                    .acquire_timeout(Duration::from_secs(30))
                    .connect_with(options)
                    .await?;
                migrator(POSTGRES_MIGRATIONS).await?.run(&pool).await?;
                Conn::Postgres(pool)
            }
        };
        Ok(Db {
            pools,
            jobs: Arc::default(),
        })
    }

    /// The cached row of job `id` and, on a miss, the generation to pass to
    /// [`Db::cache_job`] after reading it.
    pub fn cached_job(&self, id: i64) -> Result<jobs::JobRow, u64> {
        let cache = lock(&self.jobs);
        match self.pools {
            Conn::Sqlite(_) => cache.rows.get(&id).cloned().ok_or(cache.generation),
            Conn::Postgres(_) => Err(cache.generation),
        }
    }

    /// Keeps `row`, read when the cache was at `generation`, unless a write
    /// has committed since; never on PostgreSQL, where other processes
    /// (API servers, `fauna worker`s) write too.
    pub fn cache_job(&self, generation: u64, row: &jobs::JobRow) {
        let mut cache = lock(&self.jobs);
        if cache.generation == generation && matches!(self.pools, Conn::Sqlite(_)) {
            cache.rows.insert(row.id, row.clone());
        }
    }

    /// The pool of reads, for [`run!`] (SQLite's WAL readers never wait
    /// for the writer).
    pub fn reader(&self) -> Conn<&SqlitePool, &PgPool> {
        match &self.pools {
            Conn::Sqlite((_, read)) => Conn::Sqlite(read),
            Conn::Postgres(pool) => Conn::Postgres(pool),
        }
    }

    /// A write transaction, `BEGIN IMMEDIATE` on SQLite.
    pub async fn write(&self) -> Result<Tx, sqlx::Error> {
        let inner = match &self.pools {
            Conn::Sqlite((write, _)) => Conn::Sqlite(write.begin_with("BEGIN IMMEDIATE").await?),
            Conn::Postgres(pool) => Conn::Postgres(pool.begin().await?),
        };
        Ok(Tx {
            inner,
            jobs: self.jobs.clone(),
        })
    }

    /// The ids of the jobs whose event log grows, in any process sharing
    /// the database: PostgreSQL's `NOTIFY` on [`JOB_EVENTS`], delivered at
    /// each commit that appended an event ([`jobs::append_event`]). `None`
    /// on SQLite, which only this process writes.
    pub async fn listen(&self) -> Result<Option<PgListener>, sqlx::Error> {
        match &self.pools {
            Conn::Sqlite(_) => Ok(None),
            Conn::Postgres(pool) => {
                let mut listener = PgListener::connect_with(pool).await?;
                listener.listen(JOB_EVENTS).await?;
                Ok(Some(listener))
            }
        }
    }

    /// `readyz`: the database answers and every embedded migration is applied.
    pub async fn ready(&self) -> Result<(), NotReady> {
        let sql = "SELECT version, success FROM _sqlx_migrations";
        let applied: Vec<(i64, bool)> =
            run!(self.reader(), |c| sqlx::query_as(sql).fetch_all(c).await)?;
        let migrations = match self.pools {
            Conn::Sqlite(_) => SQLITE_MIGRATIONS,
            Conn::Postgres(_) => POSTGRES_MIGRATIONS,
        };
        for &(version, _, _) in migrations {
            if !applied.iter().any(|&(v, ok)| v == version && ok) {
                return Err(NotReady::Migration(version));
            }
        }
        Ok(())
    }

    pub async fn close(&self) {
        match &self.pools {
            Conn::Sqlite((write, read)) => {
                write.close().await;
                read.close().await;
            }
            Conn::Postgres(pool) => pool.close().await,
        }
    }
}

async fn migrator(migrations: Migrations) -> Result<Migrator, sqlx::Error> {
    Migrator::new(Embedded(migrations))
        .await
        .map_err(sqlx::Error::from)
}

/// SQLite's write and read pools on the file `path`, migrated.
async fn open_sqlite(path: &Path, readers: u32) -> Result<(SqlitePool, SqlitePool), sqlx::Error> {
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
    migrator(SQLITE_MIGRATIONS).await?.run(&write).await?;
    let read = SqlitePoolOptions::new()
        .max_connections(readers.max(1))
        .acquire_timeout(Duration::from_secs(30))
        .connect_with(options.read_only(true))
        .await?;
    Ok((write, read))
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
fn parsed<R, T>(row: &R, column: &str) -> Result<T, sqlx::Error>
where
    R: Row,
    for<'c> &'c str: ColumnIndex<R>,
    for<'r> String: Decode<'r, R::Database> + Type<R::Database>,
    T: FromStr,
    T::Err: Display,
{
    let text: String = row.try_get(column)?;
    text.parse().map_err(|e| undecodable(column, e))
}

/// A text column holding JSON.
fn json<R, T>(row: &R, column: &str) -> Result<T, sqlx::Error>
where
    R: Row,
    for<'c> &'c str: ColumnIndex<R>,
    for<'r> String: Decode<'r, R::Database> + Type<R::Database>,
    T: serde::de::DeserializeOwned,
{
    let text: String = row.try_get(column)?;
    serde_json::from_str(&text).map_err(|e| undecodable(column, e))
}

/// A nullable text column holding JSON.
fn nullable_json<R, T>(row: &R, column: &str) -> Result<Option<T>, sqlx::Error>
where
    R: Row,
    for<'c> &'c str: ColumnIndex<R>,
    for<'r> String: Decode<'r, R::Database> + Type<R::Database>,
    T: serde::de::DeserializeOwned,
{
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
        let db = Db::open(&dir.path().join("fauna.db").into(), 1)
            .await
            .unwrap();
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
