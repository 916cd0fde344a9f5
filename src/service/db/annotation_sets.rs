//! Annotation sets: an `annotations.json` document of a template, as uploaded.

use super::{now_ms, Db, Tx};
use sqlx::Row;

#[derive(Debug, Clone)]
pub struct AnnotationSetRow {
    pub id: i64,
    pub template_id: i64,
    pub name: Option<String>,
    pub images: i64,
    pub clicks: i64,
    /// The `annotations.json` text.
    pub annotations: String,
    pub created_at: i64,
}

from_row!(AnnotationSetRow, |r| {
    Ok(AnnotationSetRow {
        id: r.try_get("id")?,
        template_id: r.try_get("template_id")?,
        name: r.try_get("name")?,
        images: r.try_get("images")?,
        clicks: r.try_get("clicks")?,
        annotations: r.try_get("annotations")?,
        created_at: r.try_get("created_at")?,
    })
});

/// Inserts an annotation set and returns its id.
pub async fn insert(
    tx: &mut Tx,
    template_id: i64,
    name: Option<&str>,
    images: i64,
    clicks: i64,
    annotations: &str,
) -> Result<i64, sqlx::Error> {
    run!(tx.conn(), |c| sqlx::query_scalar(
        "INSERT INTO annotation_sets (template_id, name, images, clicks, annotations, created_at)
         VALUES ($1, $2, $3, $4, $5, $6) RETURNING id",
    )
    .bind(template_id)
    .bind(name)
    .bind(images)
    .bind(clicks)
    .bind(annotations)
    .bind(now_ms())
    .fetch_one(c)
    .await)
}

pub async fn get(db: &Db, id: i64) -> Result<Option<AnnotationSetRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM annotation_sets WHERE id = $1"
    )
    .bind(id)
    .fetch_optional(c)
    .await)
}

/// The sets of template `template_id`, by id.
pub async fn list(
    db: &Db,
    template_id: i64,
    after: i64,
    limit: i64,
) -> Result<Vec<AnnotationSetRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM annotation_sets WHERE template_id = $1 AND id > $2 ORDER BY id LIMIT $3",
    )
    .bind(template_id)
    .bind(after)
    .bind(limit)
    .fetch_all(c)
    .await)
}
