//! The result files of succeeded jobs (written by [`super::jobs::finish`]).

use super::Db;
use sqlx::Row;

/// A result file of a job.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ResultFile {
    pub name: String,
    pub bytes: i64,
    pub sha256: String,
}

from_row!(ResultFile, |r| {
    Ok(ResultFile {
        name: r.try_get("name")?,
        bytes: r.try_get("bytes")?,
        sha256: r.try_get("sha256")?,
    })
});

/// The result files of job `job_id`, by name.
pub async fn list(db: &Db, job_id: i64) -> Result<Vec<ResultFile>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT name, bytes, sha256 FROM results WHERE job_id = $1 ORDER BY name"
    )
    .bind(job_id)
    .fetch_all(c)
    .await)
}
