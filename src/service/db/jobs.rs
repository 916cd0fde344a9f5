//! The job queue. States ([`JobStatus`]): queued → running → succeeded |
//! failed | cancelled, and back to queued when its worker is lost or gives
//! the attempt back.
//!
//! - [`claim`] takes the oldest queued job in one `UPDATE … WHERE id =
//!   (SELECT … ORDER BY created_at LIMIT 1) RETURNING …` (the `SELECT`
//!   `FOR UPDATE SKIP LOCKED` on PostgreSQL, so concurrent claims take
//!   different jobs), increments its attempt and takes a lease until
//!   `lease_expires_at`;
//! - [`heartbeat`] extends the lease while the fit runs;
//! - every progress write and the final state carry the attempt number and
//!   are refused when the job is no longer running that attempt (a stale
//!   worker cannot overwrite a newer attempt; on PostgreSQL the check locks
//!   the row until the write commits);
//! - [`reap`] requeues jobs whose lease expired, or fails them after
//!   `max_attempts`.
//!
//! Every state change and progress record is also appended to `events`, the
//! job's numbered log that the SSE stream serves.

use super::results::ResultFile;
use super::{
    json, json_text, now_ms, nullable_json, parsed, undecodable, Conn, Db, Tx, JOB_EVENTS,
};
use crate::fit::{FitParams, Mode};
use crate::solve::SolverKind;
use serde::Serialize;
use serde_json::Value;
use sqlx::Row;

/// A job's state, by its name in the database and the API.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    pub fn name(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Succeeded, failed or cancelled: the job will not run again.
    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

/// A name that is not a [`JobStatus`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown job status {0:?}")]
pub struct UnknownStatus(pub String);

impl std::str::FromStr for JobStatus {
    type Err = UnknownStatus;

    fn from_str(text: &str) -> Result<JobStatus, UnknownStatus> {
        JobStatus::ALL
            .into_iter()
            .find(|s| s.name() == text)
            .ok_or_else(|| UnknownStatus(text.to_string()))
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone)]
pub struct JobRow {
    pub id: i64,
    pub template_id: i64,
    pub annotation_set_id: i64,
    /// The images of the annotation set to fit; `None`: all of them.
    pub image_ids: Option<Vec<String>>,
    pub mode: Mode,
    pub solver: SolverKind,
    pub params: FitParams,
    pub prior_id: Option<i64>,
    pub status: JobStatus,
    pub attempt: i64,
    pub max_attempts: i64,
    pub cancel_requested: bool,
    pub lease_owner: Option<String>,
    pub lease_expires_at: Option<i64>,
    pub error: Option<String>,
    /// The last progress record of the current attempt.
    pub summary: Option<Value>,
    pub result_dir: Option<String>,
    pub created_at: i64,
    pub started_at: Option<i64>,
    pub finished_at: Option<i64>,
    pub updated_at: i64,
}

from_row!(JobRow, |r| {
    Ok(JobRow {
        id: r.try_get("id")?,
        template_id: r.try_get("template_id")?,
        annotation_set_id: r.try_get("annotation_set_id")?,
        image_ids: nullable_json(r, "image_ids")?,
        mode: parsed(r, "mode")?,
        solver: parsed(r, "solver")?,
        params: json(r, "params")?,
        prior_id: r.try_get("prior_id")?,
        status: parsed(r, "status")?,
        attempt: r.try_get("attempt")?,
        max_attempts: r.try_get("max_attempts")?,
        cancel_requested: r.try_get("cancel_requested")?,
        lease_owner: r.try_get("lease_owner")?,
        lease_expires_at: r.try_get("lease_expires_at")?,
        error: r.try_get("error")?,
        summary: nullable_json(r, "summary")?,
        result_dir: r.try_get("result_dir")?,
        created_at: r.try_get("created_at")?,
        started_at: r.try_get("started_at")?,
        finished_at: r.try_get("finished_at")?,
        updated_at: r.try_get("updated_at")?,
    })
});

impl JobRow {
    /// The directory of the results (relative to the data directory), once
    /// the job has succeeded.
    pub fn succeeded_dir(&self) -> Option<&str> {
        match (self.status, &self.result_dir) {
            (JobStatus::Succeeded, Some(dir)) => Some(dir),
            _ => None,
        }
    }
}

/// What a new job is.
#[derive(Debug, Clone)]
pub struct NewJob {
    pub template_id: i64,
    pub annotation_set_id: i64,
    pub image_ids: Option<Vec<String>>,
    pub mode: Mode,
    pub solver: SolverKind,
    pub params: FitParams,
    pub prior_id: Option<i64>,
    pub max_attempts: i64,
}

/// Appends an event to the job's log; returns its sequence number. Every
/// caller has locked the job's row in `tx` first (an `UPDATE` of it, or
/// [`holds`]), so appends to one job are serialised on PostgreSQL too;
/// there the commit also notifies [`JOB_EVENTS`] listeners ([`Db::listen`]).
pub async fn append_event(
    tx: &mut Tx,
    job_id: i64,
    event: &str,
    data: &impl Serialize,
) -> Result<i64, sqlx::Error> {
    let seq = run!(tx.conn(), |c| sqlx::query_scalar(
        "INSERT INTO events (job_id, seq, event, data, created_at)
         VALUES ($1, (SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE job_id = $1), $2, $3, $4)
         RETURNING seq",
    )
    .bind(job_id)
    .bind(event)
    .bind(json_text(data)?)
    .bind(now_ms())
    .fetch_one(c)
    .await)?;
    if let Conn::Postgres(c) = tx.conn() {
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind(JOB_EVENTS)
            .bind(job_id.to_string())
            .execute(c)
            .await?;
    }
    Ok(seq)
}

/// The data of a `state` event: the job entered `status` on `attempt`.
#[derive(Debug, Serialize)]
struct StateEvent<'a> {
    status: JobStatus,
    attempt: i64,
    error: Option<&'a str>,
}

fn state_event(status: JobStatus, attempt: i64, error: Option<&str>) -> StateEvent<'_> {
    StateEvent {
        status,
        attempt,
        error,
    }
}

pub async fn insert(tx: &mut Tx, job: &NewJob) -> Result<JobRow, sqlx::Error> {
    let now = now_ms();
    let image_ids = job.image_ids.as_ref().map(json_text).transpose()?;
    let row: JobRow = run!(tx.conn(), |c| sqlx::query_as(
        "INSERT INTO jobs (template_id, annotation_set_id, image_ids, mode, solver, params,
            prior_id, status, max_attempts, created_at, updated_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7, 'queued', $8, $9, $10) RETURNING *",
    )
    .bind(job.template_id)
    .bind(job.annotation_set_id)
    .bind(image_ids)
    .bind(job.mode.name())
    .bind(job.solver.name())
    .bind(json_text(&job.params)?)
    .bind(job.prior_id)
    .bind(job.max_attempts)
    .bind(now)
    .bind(now)
    .fetch_one(c)
    .await)?;
    append_event(
        tx,
        row.id,
        "state",
        &state_event(JobStatus::Queued, 0, None),
    )
    .await?;
    Ok(row)
}

/// Job `id`, from the [`Db`]'s cache when no write has committed since it
/// was last read.
pub async fn get(db: &Db, id: i64) -> Result<Option<JobRow>, sqlx::Error> {
    let generation = match db.cached_job(id) {
        Ok(row) => return Ok(Some(row)),
        Err(generation) => generation,
    };
    let row: Option<JobRow> = run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM jobs WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)?;
    if let Some(row) = &row {
        db.cache_job(generation, row);
    }
    Ok(row)
}

pub async fn list(
    db: &Db,
    status: Option<JobStatus>,
    template_id: Option<i64>,
    after: i64,
    limit: i64,
) -> Result<Vec<JobRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM jobs WHERE ($1 IS NULL OR status = $1) AND ($2 IS NULL OR template_id = $2)
         AND id > $3 ORDER BY id LIMIT $4",
    )
    .bind(status.map(JobStatus::name))
    .bind(template_id)
    .bind(after)
    .bind(limit)
    .fetch_all(c)
    .await)
}

/// Jobs per state, for `/metrics`.
pub async fn counts(db: &Db) -> Result<Vec<(JobStatus, i64)>, sqlx::Error> {
    let rows: Vec<(String, i64)> = run!(db.reader(), |c| sqlx::query_as(
        "SELECT status, COUNT(*) FROM jobs GROUP BY status"
    )
    .fetch_all(c)
    .await)?;
    rows.into_iter()
        .map(|(status, jobs)| Ok((status.parse().map_err(|e| undecodable("status", e))?, jobs)))
        .collect()
}

/// The queued or running jobs whose `column` (`template_id` or `prior_id`) is `id`.
pub(super) async fn active_using(
    tx: &mut Tx,
    column: &'static str,
    id: i64,
) -> Result<i64, sqlx::Error> {
    run!(tx.conn(), |c| sqlx::query_scalar(&format!(
        "SELECT COUNT(*) FROM jobs WHERE {column} = $1 AND status IN ('queued', 'running')"
    ))
    .bind(id)
    .fetch_one(c)
    .await)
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
    let claim = format!(
        "UPDATE jobs SET status = 'running', attempt = attempt + 1, lease_owner = $1,
            lease_expires_at = $2, started_at = COALESCE(started_at, $3), updated_at = $3,
            summary = NULL, error = NULL
         WHERE id = (SELECT id FROM jobs WHERE status = 'queued' ORDER BY created_at, id LIMIT 1
            {})
         RETURNING id, attempt",
        tx.lock("FOR UPDATE SKIP LOCKED")
    );
    let claimed: Option<(i64, i64)> = run!(tx.conn(), |c| sqlx::query_as(&claim)
        .bind(owner)
        .bind(now + lease_ms)
        .bind(now)
        .fetch_optional(c)
        .await)?;
    let Some((job_id, attempt)) = claimed else {
        return Ok(None);
    };
    append_event(
        &mut tx,
        job_id,
        "state",
        &state_event(JobStatus::Running, attempt, None),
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
    let cancel: Option<bool> = run!(tx.conn(), |c| {
        sqlx::query_scalar(
        "UPDATE jobs SET lease_expires_at = $1 WHERE id = $2 AND attempt = $3 AND status = 'running'
         RETURNING cancel_requested",
    )
    .bind(now_ms() + lease_ms)
    .bind(claim.job_id)
    .bind(claim.attempt)
    .fetch_optional(c)
    .await
    })?;
    tx.commit().await?;
    Ok(match cancel {
        Some(cancel) => Beat::Held { cancel },
        None => Beat::Lost,
    })
}

/// Whether `claim` is the job's running attempt; the row stays locked until
/// `tx` ends.
async fn holds(tx: &mut Tx, claim: Claim) -> Result<bool, sqlx::Error> {
    let sql = format!(
        "SELECT id FROM jobs WHERE id = $1 AND attempt = $2 AND status = 'running' {}",
        tx.lock("FOR UPDATE")
    );
    let found: Option<i64> = run!(tx.conn(), |c| sqlx::query_scalar(&sql)
        .bind(claim.job_id)
        .bind(claim.attempt)
        .fetch_optional(c)
        .await)?;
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
    run!(tx.conn(), |c| sqlx::query(
        "INSERT INTO progress (job_id, attempt, step, record) VALUES ($1, $2, $3, $4)
         ON CONFLICT (job_id, attempt, step) DO UPDATE SET record = excluded.record",
    )
    .bind(claim.job_id)
    .bind(claim.attempt)
    .bind(step)
    .bind(&text)
    .execute(c)
    .await
    .map(drop))?;
    run!(tx.conn(), |c| sqlx::query(
        "UPDATE jobs SET summary = $1, updated_at = $2 WHERE id = $3"
    )
    .bind(&text)
    .bind(now_ms())
    .bind(claim.job_id)
    .execute(c)
    .await
    .map(drop))?;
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
    let texts: Vec<String> = run!(db.reader(), |c| sqlx::query_scalar(
        "SELECT record FROM progress WHERE job_id = $1 AND attempt = $2 ORDER BY step",
    )
    .bind(job.id)
    .bind(job.attempt)
    .fetch_all(c)
    .await)?;
    texts
        .iter()
        .map(|t| serde_json::from_str(t).map_err(|e| undecodable("record", e)))
        .collect()
}

/// How an attempt ended.
#[derive(Debug, Clone)]
pub enum Outcome {
    /// The fit's files are in `dir` (relative to the data directory).
    Succeeded {
        dir: String,
        files: Vec<ResultFile>,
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
        Outcome::Succeeded { dir, .. } => (JobStatus::Succeeded, None, Some(dir.as_str())),
        Outcome::Failed(e) => (JobStatus::Failed, Some(e.as_str()), None),
        Outcome::Cancelled => (JobStatus::Cancelled, None, None),
        Outcome::Released => (JobStatus::Queued, None, None),
    };
    let finished = status.is_finished().then_some(now);
    run!(tx.conn(), |c| {
        sqlx::query(
        "UPDATE jobs SET status = $1, error = $2, result_dir = $3, finished_at = $4, updated_at = $5,
            lease_owner = NULL, lease_expires_at = NULL
         WHERE id = $6",
    )
    .bind(status.name())
    .bind(error)
    .bind(dir)
    .bind(finished)
    .bind(now)
    .bind(claim.job_id)
    .execute(c)
    .await
    .map(drop)
    })?;
    if let Outcome::Succeeded { files, .. } = outcome {
        run!(tx.conn(), |c| sqlx::query(
            "DELETE FROM results WHERE job_id = $1"
        )
        .bind(claim.job_id)
        .execute(c)
        .await
        .map(drop))?;
        for f in files {
            run!(tx.conn(), |c| sqlx::query(
                "INSERT INTO results (job_id, name, bytes, sha256) VALUES ($1, $2, $3, $4)"
            )
            .bind(claim.job_id)
            .bind(&f.name)
            .bind(f.bytes)
            .bind(&f.sha256)
            .execute(c)
            .await
            .map(drop))?;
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
    let cancelled: Option<JobRow> = run!(tx.conn(), |c| {
        sqlx::query_as(
        "UPDATE jobs SET status = 'cancelled', cancel_requested = TRUE, finished_at = $1, updated_at = $1
         WHERE id = $2 AND status = 'queued' RETURNING *",
    )
    .bind(now)
    .bind(id)
    .fetch_optional(c)
    .await
    })?;
    if let Some(job) = cancelled {
        append_event(
            &mut tx,
            id,
            "state",
            &state_event(JobStatus::Cancelled, job.attempt, None),
        )
        .await?;
        tx.commit().await?;
        return Ok(CancelOutcome::Cancelled(job));
    }
    let requested: Option<JobRow> = run!(tx.conn(), |c| {
        sqlx::query_as(
        "UPDATE jobs SET cancel_requested = TRUE, updated_at = $1 WHERE id = $2 AND status = 'running'
         RETURNING *",
    )
    .bind(now)
    .bind(id)
    .fetch_optional(c)
    .await
    })?;
    if let Some(job) = requested {
        tx.commit().await?;
        return Ok(CancelOutcome::Requested(job));
    }
    let found: Option<JobRow> = run!(tx.conn(), |c| sqlx::query_as(
        "SELECT * FROM jobs WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)?;
    tx.rollback().await?;
    Ok(found.map_or(CancelOutcome::NotFound, CancelOutcome::Finished))
}

/// Requeues running jobs whose lease expired before `now_ms()` (or every
/// running job when `all`, for the start-up recovery of a single server),
/// failing those that used all their attempts. Returns the jobs touched.
pub async fn reap(db: &Db, all: bool) -> Result<Vec<(i64, JobStatus)>, sqlx::Error> {
    let mut tx = db.write().await?;
    let now = now_ms();
    let sql = format!(
        "SELECT id, attempt, max_attempts, cancel_requested FROM jobs
         WHERE status = 'running' AND ($1 OR lease_expires_at IS NULL OR lease_expires_at < $2)
         {}",
        tx.lock("FOR UPDATE")
    );
    let expired: Vec<(i64, i64, i64, bool)> = run!(tx.conn(), |c| sqlx::query_as(&sql)
        .bind(all)
        .bind(now)
        .fetch_all(c)
        .await)?;
    let mut touched = Vec::new();
    for (id, attempt, max_attempts, cancel) in expired {
        let (status, error) = if cancel {
            (JobStatus::Cancelled, None)
        } else if attempt >= max_attempts {
            (
                JobStatus::Failed,
                Some(format!(
                    "the worker was lost (its lease expired) on attempt {attempt} of {max_attempts}"
                )),
            )
        } else {
            (JobStatus::Queued, None)
        };
        let finished = status.is_finished().then_some(now);
        run!(tx.conn(), |c| sqlx::query(
            "UPDATE jobs SET status = $1, error = $2, finished_at = $3, updated_at = $4,
                lease_owner = NULL, lease_expires_at = NULL WHERE id = $5",
        )
        .bind(status.name())
        .bind(&error)
        .bind(finished)
        .bind(now)
        .bind(id)
        .execute(c)
        .await
        .map(drop))?;
        append_event(
            &mut tx,
            id,
            "state",
            &state_event(status, attempt, error.as_deref()),
        )
        .await?;
        touched.push((id, status));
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

from_row!(Event, |r| {
    Ok(Event {
        seq: r.try_get("seq")?,
        event: r.try_get("event")?,
        data: r.try_get("data")?,
    })
});

pub async fn events_after(db: &Db, job_id: i64, after: i64) -> Result<Vec<Event>, sqlx::Error> {
    run!(db.reader(), |c| {
        sqlx::query_as(
        "SELECT seq, event, data FROM events WHERE job_id = $1 AND seq > $2 ORDER BY seq LIMIT 1000",
    )
    .bind(job_id)
    .bind(after)
    .fetch_all(c)
    .await
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_parse_from_and_serialise_as_their_names() {
        for status in JobStatus::ALL {
            assert_eq!(status.name().parse::<JobStatus>(), Ok(status));
            assert_eq!(
                serde_json::to_value(status).unwrap(),
                Value::from(status.name())
            );
        }
        assert_eq!(
            "done".parse::<JobStatus>(),
            Err(UnknownStatus("done".into()))
        );
    }

    #[tokio::test]
    async fn a_job_row_that_does_not_parse_is_a_decoding_error() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&dir.path().join("fauna.db").into(), 1)
            .await
            .unwrap();
        let mut tx = db.write().await.unwrap();
        for statement in [
            "INSERT INTO templates (id, name, format, target_tets, seed, surface_vertices,
                surface_faces, tet_vertices, tets, report, dir, mesh_file, mesh_sha256, created_at)
             VALUES (1, 't', 'obj', 300, 1, 3, 1, 4, 1, '{}', 'templates/1', 'mesh.obj', '', 0)",
            "INSERT INTO annotation_sets (id, template_id, images, clicks, annotations, created_at)
             VALUES (1, 1, 1, 6, '{}', 0)",
        ] {
            run!(tx.conn(), |c| sqlx::query(statement)
                .execute(c)
                .await
                .map(drop))
            .unwrap();
        }
        let job = NewJob {
            template_id: 1,
            annotation_set_id: 1,
            image_ids: None,
            mode: Mode::Proposed,
            solver: SolverKind::Admm,
            params: FitParams::default(),
            prior_id: None,
            max_attempts: 1,
        };
        let id = insert(&mut tx, &job).await.unwrap().id;
        run!(tx.conn(), |c| sqlx::query(
            "UPDATE jobs SET mode = 'bounded' WHERE id = $1"
        )
        .bind(id)
        .execute(c)
        .await
        .map(drop))
        .unwrap();
        tx.commit().await.unwrap();
        match get(&db, id).await {
            Err(sqlx::Error::ColumnDecode { index, source }) => {
                assert_eq!(index, "mode");
                assert!(source.to_string().contains("unknown mode"), "{source}");
            }
            other => panic!("expected a decoding error, got {other:?}"),
        }
        db.close().await;
    }
}
