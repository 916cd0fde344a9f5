//! Priors: the stiffness a `proposed` job learned, named within a species.

use super::{jobs, now_ms, Db, NotDeleted, Tx};
use sqlx::Row;

#[derive(Debug, Clone)]
pub struct PriorRow {
    pub id: i64,
    pub species: String,
    pub name: String,
    pub job_id: i64,
    pub template_id: i64,
    pub tets: i64,
    /// The `stiffness.json`, relative to the data directory.
    pub file: String,
    pub sha256: String,
    pub created_at: i64,
}

from_row!(PriorRow, |r| {
    Ok(PriorRow {
        id: r.try_get("id")?,
        species: r.try_get("species")?,
        name: r.try_get("name")?,
        job_id: r.try_get("job_id")?,
        template_id: r.try_get("template_id")?,
        tets: r.try_get("tets")?,
        file: r.try_get("file")?,
        sha256: r.try_get("sha256")?,
        created_at: r.try_get("created_at")?,
    })
});

/// Inserts a prior (`id` and `created_at` ignored); `None` when (species,
/// name) is taken.
pub async fn insert(tx: &mut Tx, p: &PriorRow) -> Result<Option<i64>, sqlx::Error> {
    // ON CONFLICT rather than a look first: of two concurrent stores on
    // PostgreSQL the second waits for the first and then inserts nothing.
    run!(tx.conn(), |c| sqlx::query_scalar(
        "INSERT INTO priors (species, name, job_id, template_id, tets, file, sha256, created_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8)
         ON CONFLICT (species, name) DO NOTHING RETURNING id",
    )
    .bind(&p.species)
    .bind(&p.name)
    .bind(p.job_id)
    .bind(p.template_id)
    .bind(p.tets)
    .bind(&p.file)
    .bind(&p.sha256)
    .bind(now_ms())
    .fetch_optional(c)
    .await)
}

pub async fn get(db: &Db, id: i64) -> Result<Option<PriorRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM priors WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)
}

/// The newest prior learned on template `template_id`.
pub async fn newest_of_template(
    db: &Db,
    template_id: i64,
) -> Result<Option<PriorRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM priors WHERE template_id = $1 ORDER BY id DESC LIMIT 1"
    )
    .bind(template_id)
    .fetch_optional(c)
    .await)
}

pub async fn list(
    db: &Db,
    species: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<PriorRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM priors WHERE ($1 IS NULL OR species = $1) AND id > $2 ORDER BY id LIMIT $3",
    )
    .bind(species)
    .bind(after)
    .bind(limit)
    .fetch_all(c)
    .await)
}

/// Deletes a prior, unlinking it from the finished jobs that used it;
/// refused while a queued or running job uses it.
pub async fn delete(tx: &mut Tx, id: i64) -> Result<Result<(), NotDeleted>, sqlx::Error> {
    let exists: Option<i64> = run!(tx.conn(), |c| sqlx::query_scalar(
        "SELECT id FROM priors WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)?;
    if exists.is_none() {
        return Ok(Err(NotDeleted::NotFound));
    }
    let active = jobs::active_using(tx, "prior_id", id).await?;
    if active > 0 {
        return Ok(Err(NotDeleted::ActiveJobs(active)));
    }
    run!(tx.conn(), |c| sqlx::query(
        "UPDATE jobs SET prior_id = NULL WHERE prior_id = $1"
    )
    .bind(id)
    .execute(c)
    .await
    .map(drop))?;
    run!(tx.conn(), |c| sqlx::query(
        "DELETE FROM priors WHERE id = $1"
    )
    .bind(id)
    .execute(c)
    .await
    .map(drop))?;
    Ok(Ok(()))
}
