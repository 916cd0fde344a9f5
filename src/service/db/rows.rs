//! Templates, annotation sets, priors and result files.

use super::{now_ms, Db, Tx};
use sqlx::sqlite::SqliteRow;
use sqlx::Row;

#[derive(Debug, Clone)]
pub struct TemplateRow {
    pub id: i64,
    pub name: String,
    pub species: Option<String>,
    pub format: String,
    pub target_tets: i64,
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

impl TemplateRow {
    fn from_row(r: &SqliteRow) -> TemplateRow {
        TemplateRow {
            id: r.get("id"),
            name: r.get("name"),
            species: r.get("species"),
            format: r.get("format"),
            target_tets: r.get("target_tets"),
            seed: r.get("seed"),
            surface_vertices: r.get("surface_vertices"),
            surface_faces: r.get("surface_faces"),
            tet_vertices: r.get("tet_vertices"),
            tets: r.get("tets"),
            report: r.get("report"),
            dir: r.get("dir"),
            mesh_file: r.get("mesh_file"),
            mesh_sha256: r.get("mesh_sha256"),
            created_at: r.get("created_at"),
        }
    }
}

/// Inserts a template (`id` ignored) and returns its id.
pub async fn insert_template(tx: &mut Tx, t: &TemplateRow) -> Result<i64, sqlx::Error> {
    let row = sqlx::query(
        "INSERT INTO templates (name, species, format, target_tets, seed, surface_vertices,
            surface_faces, tet_vertices, tets, report, dir, mesh_file, mesh_sha256, created_at)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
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
    .fetch_one(&mut **tx)
    .await?;
    Ok(row.get(0))
}

pub async fn template(db: &Db, id: i64) -> Result<Option<TemplateRow>, sqlx::Error> {
    Ok(sqlx::query("SELECT * FROM templates WHERE id = ?")
        .bind(id)
        .fetch_optional(db.reader())
        .await?
        .as_ref()
        .map(TemplateRow::from_row))
}

pub async fn templates(
    db: &Db,
    species: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<TemplateRow>, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT * FROM templates WHERE (?1 IS NULL OR species = ?1) AND id > ?2 ORDER BY id LIMIT ?3",
    )
    .bind(species)
    .bind(after)
    .bind(limit)
    .fetch_all(db.reader())
    .await?
    .iter()
    .map(TemplateRow::from_row)
    .collect())
}

/// Why a template cannot be deleted.
pub enum DeleteBlocked {
    NotFound,
    ActiveJobs(i64),
    Priors(i64),
}

/// Deletes a template with its annotation sets and finished jobs (their
/// progress, events and result rows); refused while a queued or running job
/// uses it or a prior was learned on it. Returns the job ids deleted.
pub async fn delete_template(
    tx: &mut Tx,
    id: i64,
) -> Result<Result<Vec<i64>, DeleteBlocked>, sqlx::Error> {
    let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM templates WHERE id = ?")
        .bind(id)
        .fetch_optional(&mut **tx)
        .await?;
    if exists.is_none() {
        return Ok(Err(DeleteBlocked::NotFound));
    }
    let active: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE template_id = ? AND status IN ('queued', 'running')",
    )
    .bind(id)
    .fetch_one(&mut **tx)
    .await?;
    if active > 0 {
        return Ok(Err(DeleteBlocked::ActiveJobs(active)));
    }
    let priors: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM priors WHERE template_id = ?")
        .bind(id)
        .fetch_one(&mut **tx)
        .await?;
    if priors > 0 {
        return Ok(Err(DeleteBlocked::Priors(priors)));
    }
    let jobs: Vec<i64> = sqlx::query_scalar("SELECT id FROM jobs WHERE template_id = ?")
        .bind(id)
        .fetch_all(&mut **tx)
        .await?;
    for table in ["progress", "events", "results"] {
        sqlx::query(&format!(
            "DELETE FROM {table} WHERE job_id IN (SELECT id FROM jobs WHERE template_id = ?)"
        ))
        .bind(id)
        .execute(&mut **tx)
        .await?;
    }
    for statement in [
        "DELETE FROM jobs WHERE template_id = ?",
        "DELETE FROM photos WHERE annotation_set_id IN \
         (SELECT id FROM annotation_sets WHERE template_id = ?)",
        "DELETE FROM annotation_sets WHERE template_id = ?",
        "DELETE FROM templates WHERE id = ?",
    ] {
        sqlx::query(statement).bind(id).execute(&mut **tx).await?;
    }
    Ok(Ok(jobs))
}

#[derive(Debug, Clone)]
pub struct AnnotationSetRow {
    pub id: i64,
    pub template_id: i64,
    pub name: Option<String>,
    pub images: i64,
    pub clicks: i64,
    pub annotations: String,
    pub created_at: i64,
}

impl AnnotationSetRow {
    fn from_row(r: &SqliteRow) -> AnnotationSetRow {
        AnnotationSetRow {
            id: r.get("id"),
            template_id: r.get("template_id"),
            name: r.get("name"),
            images: r.get("images"),
            clicks: r.get("clicks"),
            annotations: r.get("annotations"),
            created_at: r.get("created_at"),
        }
    }
}

pub async fn insert_annotation_set(
    tx: &mut Tx,
    template_id: i64,
    name: Option<&str>,
    images: i64,
    clicks: i64,
    annotations: &str,
) -> Result<i64, sqlx::Error> {
    sqlx::query_scalar(
        "INSERT INTO annotation_sets (template_id, name, images, clicks, annotations, created_at)
         VALUES (?, ?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(template_id)
    .bind(name)
    .bind(images)
    .bind(clicks)
    .bind(annotations)
    .bind(now_ms())
    .fetch_one(&mut **tx)
    .await
}

pub async fn annotation_set(db: &Db, id: i64) -> Result<Option<AnnotationSetRow>, sqlx::Error> {
    Ok(sqlx::query("SELECT * FROM annotation_sets WHERE id = ?")
        .bind(id)
        .fetch_optional(db.reader())
        .await?
        .as_ref()
        .map(AnnotationSetRow::from_row))
}

pub async fn annotation_sets(
    db: &Db,
    template_id: i64,
    after: i64,
    limit: i64,
) -> Result<Vec<AnnotationSetRow>, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT * FROM annotation_sets WHERE template_id = ? AND id > ? ORDER BY id LIMIT ?",
    )
    .bind(template_id)
    .bind(after)
    .bind(limit)
    .fetch_all(db.reader())
    .await?
    .iter()
    .map(AnnotationSetRow::from_row)
    .collect())
}

/// The stored photo of one image of an annotation set.
#[derive(Debug, Clone)]
pub struct PhotoRow {
    pub annotation_set_id: i64,
    pub image_id: String,
    pub content_type: String,
    pub file: String,
    pub bytes: i64,
    pub sha256: String,
}

/// Stores (or replaces) a photo; returns the file of the photo it replaced.
pub async fn put_photo(tx: &mut Tx, p: &PhotoRow) -> Result<Option<String>, sqlx::Error> {
    let replaced: Option<String> =
        sqlx::query_scalar("SELECT file FROM photos WHERE annotation_set_id = ? AND image_id = ?")
            .bind(p.annotation_set_id)
            .bind(&p.image_id)
            .fetch_optional(&mut **tx)
            .await?;
    sqlx::query(
        "INSERT OR REPLACE INTO photos
         (annotation_set_id, image_id, content_type, file, bytes, sha256, created_at)
         VALUES (?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(p.annotation_set_id)
    .bind(&p.image_id)
    .bind(&p.content_type)
    .bind(&p.file)
    .bind(p.bytes)
    .bind(&p.sha256)
    .bind(now_ms())
    .execute(&mut **tx)
    .await?;
    Ok(replaced.filter(|f| *f != p.file))
}

pub async fn photo(db: &Db, set_id: i64, image_id: &str) -> Result<Option<PhotoRow>, sqlx::Error> {
    Ok(
        sqlx::query("SELECT * FROM photos WHERE annotation_set_id = ? AND image_id = ?")
            .bind(set_id)
            .bind(image_id)
            .fetch_optional(db.reader())
            .await?
            .map(|r| PhotoRow {
                annotation_set_id: r.get("annotation_set_id"),
                image_id: r.get("image_id"),
                content_type: r.get("content_type"),
                file: r.get("file"),
                bytes: r.get("bytes"),
                sha256: r.get("sha256"),
            }),
    )
}

/// The image ids of a set that have a stored photo.
pub async fn photo_ids(db: &Db, set_id: i64) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT image_id FROM photos WHERE annotation_set_id = ? ORDER BY image_id")
        .bind(set_id)
        .fetch_all(db.reader())
        .await
}

#[derive(Debug, Clone)]
pub struct PriorRow {
    pub id: i64,
    pub species: String,
    pub name: String,
    pub job_id: i64,
    pub template_id: i64,
    pub tets: i64,
    pub file: String,
    pub sha256: String,
    pub created_at: i64,
}

impl PriorRow {
    fn from_row(r: &SqliteRow) -> PriorRow {
        PriorRow {
            id: r.get("id"),
            species: r.get("species"),
            name: r.get("name"),
            job_id: r.get("job_id"),
            template_id: r.get("template_id"),
            tets: r.get("tets"),
            file: r.get("file"),
            sha256: r.get("sha256"),
            created_at: r.get("created_at"),
        }
    }
}

/// Inserts a prior; `None` when (species, name) is taken.
pub async fn insert_prior(tx: &mut Tx, p: &PriorRow) -> Result<Option<i64>, sqlx::Error> {
    let taken: Option<i64> =
        sqlx::query_scalar("SELECT id FROM priors WHERE species = ? AND name = ?")
            .bind(&p.species)
            .bind(&p.name)
            .fetch_optional(&mut **tx)
            .await?;
    if taken.is_some() {
        return Ok(None);
    }
    sqlx::query_scalar(
        "INSERT INTO priors (species, name, job_id, template_id, tets, file, sha256, created_at)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(&p.species)
    .bind(&p.name)
    .bind(p.job_id)
    .bind(p.template_id)
    .bind(p.tets)
    .bind(&p.file)
    .bind(&p.sha256)
    .bind(now_ms())
    .fetch_one(&mut **tx)
    .await
    .map(Some)
}

pub async fn prior(db: &Db, id: i64) -> Result<Option<PriorRow>, sqlx::Error> {
    Ok(sqlx::query("SELECT * FROM priors WHERE id = ?")
        .bind(id)
        .fetch_optional(db.reader())
        .await?
        .as_ref()
        .map(PriorRow::from_row))
}

pub async fn priors(
    db: &Db,
    species: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<PriorRow>, sqlx::Error> {
    Ok(sqlx::query(
        "SELECT * FROM priors WHERE (?1 IS NULL OR species = ?1) AND id > ?2 ORDER BY id LIMIT ?3",
    )
    .bind(species)
    .bind(after)
    .bind(limit)
    .fetch_all(db.reader())
    .await?
    .iter()
    .map(PriorRow::from_row)
    .collect())
}

/// Deletes a prior; `Err(n)` when `n` queued or running jobs use it.
pub async fn delete_prior(tx: &mut Tx, id: i64) -> Result<Option<Result<(), i64>>, sqlx::Error> {
    let exists: Option<i64> = sqlx::query_scalar("SELECT id FROM priors WHERE id = ?")
        .bind(id)
        .fetch_optional(&mut **tx)
        .await?;
    if exists.is_none() {
        return Ok(None);
    }
    let active: i64 = sqlx::query_scalar(
        "SELECT COUNT(*) FROM jobs WHERE prior_id = ? AND status IN ('queued', 'running')",
    )
    .bind(id)
    .fetch_one(&mut **tx)
    .await?;
    if active > 0 {
        return Ok(Some(Err(active)));
    }
    sqlx::query("UPDATE jobs SET prior_id = NULL WHERE prior_id = ?")
        .bind(id)
        .execute(&mut **tx)
        .await?;
    sqlx::query("DELETE FROM priors WHERE id = ?")
        .bind(id)
        .execute(&mut **tx)
        .await?;
    Ok(Some(Ok(())))
}

/// A result file of a job.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ResultFile {
    pub name: String,
    pub bytes: i64,
    pub sha256: String,
}

pub async fn results(db: &Db, job_id: i64) -> Result<Vec<ResultFile>, sqlx::Error> {
    Ok(
        sqlx::query("SELECT name, bytes, sha256 FROM results WHERE job_id = ? ORDER BY name")
            .bind(job_id)
            .fetch_all(db.reader())
            .await?
            .iter()
            .map(|r| ResultFile {
                name: r.get("name"),
                bytes: r.get("bytes"),
                sha256: r.get("sha256"),
            })
            .collect(),
    )
}
