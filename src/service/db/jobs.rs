//! The job queue. States: queued → running → succeeded | failed | cancelled.
//!
//! - [`claim`] takes the oldest queued job in one `UPDATE … WHERE id =
//!   (SELECT … ORDER BY created_at LIMIT 1) RETURNING …`, increments its
//!   attempt and takes a lease until `lease_expires_at`;
//! - [`heartbeat`] extends the lease while the fit runs;
//! - every progress write and the final state carry the attempt number and
//!   are refused when the job is no longer running that attempt (a stale
//!   worker cannot overwrite a newer attempt);
//! - [`reap`] requeues jobs whose lease expired, or fails them after
//!   `max_attempts`.
//!
//! Every state change and progress record is also appended to `events`, the
//! job's numbered log that the SSE stream serves.

use super::{now_ms, Db, Tx};
use serde_json::Value;
use sqlx::sqlite::SqliteRow;
use sqlx::Row;

pub const STATES: [&str; 5] = ["queued", "running", "succeeded", "failed", "cancelled"];

#[derive(Debug, Clone)]
pub struct JobRow {
    pub id: i64,
    pub template_id: i64,
    pub annotation_set_id: i64,
    pub image_ids: Option<String>,
    pub mode: String,
    pub solver: String,
    pub params: String,
    pub prior_id: Option<i64>,
    pub status: String,
    pub attempt: i64,
    pub max_attempts: i64,
    pub cancel_requested: bool,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    pub error: Option<String>,
    pub summary: Option<String>,
    pub result_dir: Option<String>,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub updated_at: i64,
}

impl JobRow {
    fn from_row(r: &SqliteRow) -> JobRow {
        JobRow {
            id: r.get("id"),
            template_id: r.get("template_id"),
            annotation_set_id: r.get("annotation_set_id"),
            image_ids: r.get("image_ids"),
            mode: r.get("mode"),
            solver: r.get("solver"),
            params: r.get("params"),
            prior_id: r.get("prior_id"),
            status: r.get("status"),
            attempt: r.get("attempt"),
            max_attempts: r.get("max_attempts"),
            cancel_requested: r.get::<i64, _>("cancel_requested") != 0,
            lease_owner: r.get("lease_owner"),
            lease_expires_at: r.get("lease_expires_at"),
            error: r.get("error"),
            summary: r.get("summary"),
            result_dir: r.get("result_dir"),
            created_at: r.get("created_at"),
            started_at: r.get("started_at"),
            finished_at: r.get("finished_at"),
            updated_at: r.get("updated_at"),
        }
    }

    pub fn is_finished(&self) -> bool {
        matches!(self.status.as_str(), "succeeded" | "failed" | "cancelled")
    }
}

/// What a new job is.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub template_id: i64,
    pub annotation_set_id: i64,
    pub image_ids: Option<String>,
    pub mode: String,
    pub solver: String,
    pub params: String,
    pub prior_id: Option<i64>,
    pub max_attempts: i64,
}

/// Appends an event to the job's log; returns its sequence number.
pub async fn append_event(
    tx: &mut Tx,
    job_id: i64,
    event: &str,
    data: &Value,
) -> Result<i64, sqlx::Error> {
    sqlx::query_scalar(
        "INSERT INTO events (job_id, seq, event, data, created_at)
         VALUES (?1, (SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE job_id = ?1), ?2, ?3, ?4)
         RETURNING seq",
    )
    .bind(job_id)
    .bind(event)
    .bind(data.to_string())
    .bind(now_ms())
    .fetch_one(&mut **tx)
    .await
}

fn state_event(status: &str, attempt: i64, error: Option<&str>) -> Value {
    serde_json::json!({ "status": status, "attempt": attempt, "error": error })
}

pub async fn insert(tx: &mut Tx, job: &NewJob) -> Result<JobRow, sqlx::Error> {
    let now = now_ms();
    let row = sqlx::query(
        "INSERT INTO jobs (template_id, annotation_set_id, image_ids, mode, solver, params,
            prior_id, status, max_attempts, created_at, updated_at)
         VALUES (?, ?, ?, ?, ?, ?, ?, 'queued', ?, ?, ?) RETURNING *",
    )
    .bind(job.template_id)
    .bind(job.annotation_set_id)
    .bind(&job.image_ids)
    .bind(&job.mode)
    .bind(&job.solver)
    .bind(&job.params)
    .bind(job.prior_id)
    .bind(job.max_attempts)
    .bind(now)
    .bind(now)
    .fetch_one(&mut **tx)
    .await?;
    let job = JobRow::from_row(&row);
    append_event(tx, job.id, "state", &state_event("queued", 0, None)).await?;
    Ok(job)
}

/// Job `id`, from the [`Db`]'s cache when no write has committed since it
/// was last read.
pub async fn get(db: &Db, id: i64) -> Result<Option<JobRow>, sqlx::Error> {
    let generation = match db.cached_job(id) {
        Ok(row) => return Ok(Some(row)),
        Err(generation) => generation,
    };
    let row = sqlx::query("SELECT * FROM jobs WHERE id = ?")
        .bind(id)
        .fetch_optional(db.reader())
        .await?
        .as_ref()
        .map(JobRow::from_row);
    if let Some(row) = &row {
        db.cache_job(generation, row);
    }
    Ok(row)
}

pub async fn list(
    db: &Db,
    status: Option<&str>,
    template_id: Option<i64>,
    after: i64,
    limit: i64,
) -> Result<Vec<JobRow>, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT * FROM jobs WHERE (?1 IS NULL OR status = ?1) AND (?2 IS NULL OR template_id = ?2)
         AND id > ?3 ORDER BY id LIMIT ?4",
    )
    .bind(status)
    .bind(template_id)
    .bind(after)
    .bind(limit)
    .fetch_all(db.reader())
    .await?
    .iter()
    .map(JobRow::from_row)
    .collect())
}

/// Jobs per state, for `/metrics`.
pub async fn counts(db: &Db) -> Result<Vec<(String, i64)>, sqlx::Error> {
    sqlx::query_as("SELECT status, COUNT(*) FROM jobs GROUP BY status")
        .fetch_all(db.reader())
        .await
}

/// A claimed job: its id and the attempt the worker runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Claim {
    pub job_id: i64,
    pub attempt: i64,
}

/// Claims the oldest queued job for `owner` with a lease of `lease_ms`.
pub async fn claim(db: &Db, owner: &str, lease_ms: i64) -> Result<Option<Claim>, sqlx::Error> {
    let mut tx = db.write().await?;
    let now = now_ms();
    let claimed: Option<(i64, i64)> = sqlx::query_as(
        "UPDATE jobs SET status = 'running', attempt = attempt + 1, lease_owner = ?1,
            lease_expires_at = ?2, started_at = COALESCE(started_at, ?3), updated_at = ?3,
            summary = NULL, error = NULL
         WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY created_at, id LIMIT 1)
         RETURNING id, attempt",
    )
    .bind(owner)
    .bind(now + lease_ms)
    .bind(now)
    .fetch_optional(&mut *tx)
    .await?;
    let Some((job_id, attempt)) = claimed else {
        return Ok(None);
    };
    append_event(
        &mut tx,
        job_id,
        "state",
        &state_event("running", attempt, None),
    )
    .await?;
    tx.commit().await?;
    Ok(Some(Claim { job_id, attempt }))
}

/// What a heartbeat learns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beat {
    /// The lease is extended; `cancel` when a cancellation was requested.
    Held { cancel: bool },
    /// The attempt is no longer the job's running attempt.
    Lost,
}

pub async fn heartbeat(db: &Db, claim: Claim, lease_ms: i64) -> Result<Beat, sqlx::Error> {
    let mut tx = db.write().await?;
    let cancel: Option<i64> = sqlx::query_scalar(
        "UPDATE jobs SET lease_expires_at = ? WHERE id = ? AND attempt = ? AND status = 'running'
         RETURNING cancel_requested",
    )
    .bind(now_ms() + lease_ms)
    .bind(claim.job_id)
    .bind(claim.attempt)
    .fetch_optional(&mut *tx)
    .await?;
    tx.commit().await?;
    Ok(match cancel {
        Some(c) => Beat::Held { cancel: c != 0 },
        None => Beat::Lost,
    })
}

async fn holds(tx: &mut Tx, claim: Claim) -> Result<bool, sqlx::Error> {
    let found: Option<i64> = sqlx::query_scalar(
        "SELECT id FROM jobs WHERE id = ? AND attempt = ? AND status = 'running'",
    )
    .bind(claim.job_id)
    .bind(claim.attempt)
    .fetch_optional(&mut **tx)
    .await?;
    Ok(found.is_some())
}

/// Stores one progress record of `claim`'s attempt; `false` (nothing
/// written) when the attempt is stale.
pub async fn record_progress(
    db: &Db,
    claim: Claim,
    step: i64,
    record: &Value,
) -> Result<bool, sqlx::Error> {
    let mut tx = db.write().await?;
    if !holds(&mut tx, claim).await? {
        return Ok(false);
    }
    let text = record.to_string();
    sqlx::query(
        "INSERT OR REPLACE INTO progress (job_id, attempt, step, record) VALUES (?, ?, ?, ?)",
    )
    .bind(claim.job_id)
    .bind(claim.attempt)
    .bind(step)
    .bind(&text)
    .execute(&mut *tx)
    .await?;
    sqlx::query("UPDATE jobs SET summary = ?, updated_at = ? WHERE id = ?")
        .bind(&text)
        .bind(now_ms())
        .bind(claim.job_id)
        .execute(&mut *tx)
        .await?;
    let mut data = record.clone();
    if let Value::Object(map) = &mut data {
        map.insert("attempt".into(), claim.attempt.into());
    }
    append_event(&mut tx, claim.job_id, "progress", &data).await?;
    tx.commit().await?;
    Ok(true)
}

/// The progress records of the job's current attempt, in step order.
pub async fn progress(db: &Db, job: &JobRow) -> Result<Vec<Value>, sqlx::Error> {
    let texts: Vec<String> = sqlx::query_scalar(
        "SELECT record FROM progress WHERE job_id = ? AND attempt = ? ORDER BY step",
    )
    .bind(job.id)
    .bind(job.attempt)
    .fetch_all(db.reader())
    .await?;
    Ok(texts
        .iter()
        .filter_map(|t| serde_json::from_str(t).ok())
        .collect())
}

/// How an attempt ended.
#[derive(Debug, Clone)]
pub enum Outcome {
    /// The fit's files are in `dir` (relative to the data directory).
    Succeeded {
        dir: String,
        files: Vec<super::rows::ResultFile>,
    },
    Failed(String),
    Cancelled,
    /// Back to the queue (graceful shutdown): another attempt will run it.
    Released,
}

/// Ends `claim`'s attempt; `false` (nothing written) when it is stale.
pub async fn finish(db: &Db, claim: Claim, outcome: &Outcome) -> Result<bool, sqlx::Error> {
    let mut tx = db.write().await?;
    if !holds(&mut tx, claim).await? {
        return Ok(false);
    }
    let now = now_ms();
    let (status, error, dir) = match outcome {
        Outcome::Succeeded { dir, .. } => ("succeeded", None, Some(dir.as_str())),
        Outcome::Failed(e) => ("failed", Some(e.as_str()), None),
        Outcome::Cancelled => ("cancelled", None, None),
        Outcome::Released => ("queued", None, None),
    };
    let finished = (status != "queued").then_some(now);
    sqlx::query(
        "UPDATE jobs SET status = ?, error = ?, result_dir = ?, finished_at = ?, updated_at = ?,
            lease_owner = NULL, lease_expires_at = NULL
         WHERE id = ?",
    )
    .bind(status)
    .bind(error)
    .bind(dir)
    .bind(finished)
    .bind(now)
    .bind(claim.job_id)
    .execute(&mut *tx)
    .await?;
    if let Outcome::Succeeded { files, .. } = outcome {
        sqlx::query("DELETE FROM results WHERE job_id = ?")
            .bind(claim.job_id)
            .execute(&mut *tx)
            .await?;
        for f in files {
            sqlx::query("INSERT INTO results (job_id, name, bytes, sha256) VALUES (?, ?, ?, ?)")
                .bind(claim.job_id)
                .bind(&f.name)
                .bind(f.bytes)
                .bind(&f.sha256)
                .execute(&mut *tx)
                .await?;
        }
    }
    append_event(
        &mut tx,
        claim.job_id,
        "state",
        &state_event(status, claim.attempt, error),
    )
    .await?;
    tx.commit().await?;
    Ok(true)
}

/// What a cancellation request found.
#[derive(Debug)]
pub enum CancelOutcome {
    /// A queued job, now cancelled.
    Cancelled(JobRow),
    /// A running job, asked to stop at its next iteration.
    Requested(JobRow),
    /// Already finished: nothing to cancel.
    Finished(JobRow),
    NotFound,
}

pub async fn cancel(db: &Db, id: i64) -> Result<CancelOutcome, sqlx::Error> {
    let mut tx = db.write().await?;
    let now = now_ms();
    let cancelled = sqlx::query(
        "UPDATE jobs SET status = 'cancelled', cancel_requested = 1, finished_at = ?1, updated_at = ?1
         WHERE id = ?2 AND status = 'queued' RETURNING *",
    )
    .bind(now)
    .bind(id)
    .fetch_optional(&mut *tx)
    .await?;
    if let Some(row) = cancelled {
        let job = JobRow::from_row(&row);
        append_event(
            &mut tx,
            id,
            "state",
            &state_event("cancelled", job.attempt, None),
        )
        .await?;
        tx.commit().await?;
        return Ok(CancelOutcome::Cancelled(job));
    }
    let requested = sqlx::query(
        "UPDATE jobs SET cancel_requested = 1, updated_at = ? WHERE id = ? AND status = 'running'
         RETURNING *",
    )
    .bind(now)
    .bind(id)
    .fetch_optional(&mut *tx)
    .await?;
    if let Some(row) = requested {
        tx.commit().await?;
        return Ok(CancelOutcome::Requested(JobRow::from_row(&row)));
    }
    let found = sqlx::query("SELECT * FROM jobs WHERE id = ?")
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
    tx.rollback().await?;
    Ok(match found {
        Some(row) => CancelOutcome::Finished(JobRow::from_row(&row)),
        None => CancelOutcome::NotFound,
    })
}

/// Requeues running jobs whose lease expired before `now_ms()` (or every
/// running job when `all`, for the start-up recovery of a single server),
/// failing those that used all their attempts. Returns the jobs touched.
pub async fn reap(db: &Db, all: bool) -> Result<Vec<(i64, String)>, sqlx::Error> {
    let mut tx = db.write().await?;
    let now = now_ms();
    let expired: Vec<(i64, i64, i64, i64)> = sqlx::query_as(
        "SELECT id, attempt, max_attempts, cancel_requested FROM jobs
         WHERE status = 'running' AND (?1 OR lease_expires_at IS NULL OR lease_expires_at < ?2)",
    )
    .bind(all)
    .bind(now)
    .fetch_all(&mut *tx)
    .await?;
    let mut touched = Vec::new();
    for (id, attempt, max_attempts, cancel) in expired {
        let (status, error) = if cancel != 0 {
            ("cancelled", None)
        } else if attempt >= max_attempts {
            (
                "failed",
                Some(format!(
                    "the worker was lost (its lease expired) on attempt {attempt} of {max_attempts}"
                )),
            )
        } else {
            ("queued", None)
        };
        let finished = (status != "queued").then_some(now);
        sqlx::query(
            "UPDATE jobs SET status = ?, error = ?, finished_at = ?, updated_at = ?,
                lease_owner = NULL, lease_expires_at = NULL WHERE id = ?",
        )
        .bind(status)
        .bind(&error)
        .bind(finished)
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await?;
        append_event(
            &mut tx,
            id,
            "state",
            &state_event(status, attempt, error.as_deref()),
        )
        .await?;
        touched.push((id, status.to_string()));
    }
    tx.commit().await?;
    Ok(touched)
}

/// One event of a job's log.
#[derive(Debug, Clone)]
pub struct Event {
    pub seq: i64,
    pub event: String,
    pub data: String,
}

pub async fn events_after(db: &Db, job_id: i64, after: i64) -> Result<Vec<Event>, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT seq, event, data FROM events WHERE job_id = ? AND seq > ? ORDER BY seq LIMIT 1000",
    )
    .bind(job_id)
    .bind(after)
    .fetch_all(db.reader())
    .await?
    .iter()
    .map(|r| Event {
        seq: r.get("seq"),
        event: r.get("event"),
        data: r.get("data"),
    })
    .collect())
}
