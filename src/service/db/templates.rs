//! Templates: an uploaded mesh and the parameters it was prepared with.

use super::{jobs, now_ms, Db, NotDeleted, Tx};
use sqlx::Row;

#[derive(Debug, Clone)]
pub struct TemplateRow {
    pub id: i64,
    pub name: String,
    pub species: Option<String>,
    pub format: String,
    pub target_tets: i64,
    /// The mesher's seed (a u64), its 64 bits kept in SQLite's signed integer.
    pub seed: i64,
    pub surface_vertices: i64,
    pub surface_faces: i64,
    pub tet_vertices: i64,
    pub tets: i64,
    pub report: String,
    pub dir: String,
    pub mesh_file: String,
    pub mesh_sha256: String,
    pub created_at: i64,
}

from_row!(TemplateRow, |r| {
    Ok(TemplateRow {
        id: r.try_get("id")?,
        name: r.try_get("name")?,
        species: r.try_get("species")?,
        format: r.try_get("format")?,
        target_tets: r.try_get("target_tets")?,
        seed: r.try_get("seed")?,
        surface_vertices: r.try_get("surface_vertices")?,
        surface_faces: r.try_get("surface_faces")?,
        tet_vertices: r.try_get("tet_vertices")?,
        tets: r.try_get("tets")?,
        report: r.try_get("report")?,
        dir: r.try_get("dir")?,
        mesh_file: r.try_get("mesh_file")?,
        mesh_sha256: r.try_get("mesh_sha256")?,
        created_at: r.try_get("created_at")?,
    })
});

/// Inserts a template (`id` and `created_at` ignored) and returns its id.
pub async fn insert(tx: &mut Tx, t: &TemplateRow) -> Result<i64, sqlx::Error> {
    run!(tx.conn(), |c| sqlx::query_scalar(
        "INSERT INTO templates (name, species, format, target_tets, seed, surface_vertices,
            surface_faces, tet_vertices, tets, report, dir, mesh_file, mesh_sha256, created_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14) RETURNING id",
    )
    .bind(&t.name)
    .bind(&t.species)
    .bind(&t.format)
    .bind(t.target_tets)
    .bind(t.seed)
    .bind(t.surface_vertices)
    .bind(t.surface_faces)
    .bind(t.tet_vertices)
    .bind(t.tets)
    .bind(&t.report)
    .bind(&t.dir)
    .bind(&t.mesh_file)
    .bind(&t.mesh_sha256)
    .bind(now_ms())
    .fetch_one(c)
    .await)
}

/// Sets the directory of template `id` (relative to the data directory).
pub async fn set_dir(tx: &mut Tx, id: i64, dir: &str) -> Result<(), sqlx::Error> {
    run!(tx.conn(), |c| sqlx::query(
        "UPDATE templates SET dir = $1 WHERE id = $2"
    )
    .bind(dir)
    .bind(id)
    .execute(c)
    .await
    .map(drop))?;
    Ok(())
}

pub async fn get(db: &Db, id: i64) -> Result<Option<TemplateRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM templates WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)
}

pub async fn list(
    db: &Db,
    species: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<TemplateRow>, sqlx::Error> {
    run!(db.reader(), |c| {
        sqlx::query_as(
        "SELECT * FROM templates WHERE ($1 IS NULL OR species = $1) AND id > $2 ORDER BY id LIMIT $3",
    )
    .bind(species)
    .bind(after)
    .bind(limit)
    .fetch_all(c)
    .await
    })
}

/// Deletes a template with its annotation sets (and their photos) and
/// finished jobs (their progress, events and result rows); refused while a
/// queued or running job uses it or a prior was learned on it. Returns the
/// ids of the jobs deleted.
pub async fn delete(tx: &mut Tx, id: i64) -> Result<Result<Vec<i64>, NotDeleted>, sqlx::Error> {
    let exists: Option<i64> = run!(tx.conn(), |c| sqlx::query_scalar(
        "SELECT id FROM templates WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)?;
    if exists.is_none() {
        return Ok(Err(NotDeleted::NotFound));
    }
    let active = jobs::active_using(tx, "template_id", id).await?;
    if active > 0 {
        return Ok(Err(NotDeleted::ActiveJobs(active)));
    }
    let priors: i64 = run!(tx.conn(), |c| sqlx::query_scalar(
        "SELECT COUNT(*) FROM priors WHERE template_id = $1"
    )
    .bind(id)
    .fetch_one(c)
    .await)?;
    if priors > 0 {
        return Ok(Err(NotDeleted::Priors(priors)));
    }
    let jobs: Vec<i64> = run!(tx.conn(), |c| sqlx::query_scalar(
        "SELECT id FROM jobs WHERE template_id = $1"
    )
    .bind(id)
    .fetch_all(c)
    .await)?;
    for table in ["progress", "events", "results"] {
        run!(tx.conn(), |c| sqlx::query(&format!(
            "DELETE FROM {table} WHERE job_id IN (SELECT id FROM jobs WHERE template_id = $1)"
        ))
        .bind(id)
        .execute(c)
        .await
        .map(drop))?;
    }
    for statement in [
        "DELETE FROM jobs WHERE template_id = $1",
        "DELETE FROM photos WHERE annotation_set_id IN \
         (SELECT id FROM annotation_sets WHERE template_id = $1)",
        "DELETE FROM annotation_sets WHERE template_id = $1",
        "DELETE FROM templates WHERE id = $1",
    ] {
        run!(tx.conn(), |c| sqlx::query(statement)
            .bind(id)
            .execute(c)
            .await
            .map(drop))?;
    }
    Ok(Ok(jobs))
}
