//! The photos of annotated images, one per (annotation set, image id).

use super::{now_ms, Db, Tx};
use sqlx::Row;

/// The stored photo of one image of an annotation set.
#[derive(Debug, Clone)]
pub struct PhotoRow {
    pub annotation_set_id: i64,
    pub image_id: String,
    pub content_type: String,
    /// The file, relative to the data directory.
    pub file: String,
    pub bytes: i64,
    pub sha256: String,
}

from_row!(PhotoRow, |r| {
    Ok(PhotoRow {
        annotation_set_id: r.try_get("annotation_set_id")?,
        image_id: r.try_get("image_id")?,
        content_type: r.try_get("content_type")?,
        file: r.try_get("file")?,
        bytes: r.try_get("bytes")?,
        sha256: r.try_get("sha256")?,
    })
});

/// Stores (or replaces) a photo; returns the file of the photo it replaced.
pub async fn put(tx: &mut Tx, p: &PhotoRow) -> Result<Option<String>, sqlx::Error> {
    let replaced: Option<String> = run!(tx.conn(), |c| sqlx::query_scalar(
        "SELECT file FROM photos WHERE annotation_set_id = $1 AND image_id = $2"
    )
    .bind(p.annotation_set_id)
    .bind(&p.image_id)
    .fetch_optional(c)
    .await)?;
    run!(tx.conn(), |c| sqlx::query(
        "INSERT INTO photos
         (annotation_set_id, image_id, content_type, file, bytes, sha256, created_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7)
         ON CONFLICT (annotation_set_id, image_id) DO UPDATE SET content_type =
            excluded.content_type, file = excluded.file, bytes = excluded.bytes,
            sha256 = excluded.sha256, created_at = excluded.created_at",
    )
    .bind(p.annotation_set_id)
    .bind(&p.image_id)
    .bind(&p.content_type)
    .bind(&p.file)
    .bind(p.bytes)
    .bind(&p.sha256)
    .bind(now_ms())
    .execute(c)
    .await
    .map(drop))?;
    Ok(replaced.filter(|f| *f != p.file))
}

pub async fn get(db: &Db, set_id: i64, image_id: &str) -> Result<Option<PhotoRow>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_as(
        "SELECT * FROM photos WHERE annotation_set_id = $1 AND image_id = $2"
    )
    .bind(set_id)
    .bind(image_id)
    .fetch_optional(c)
    .await)
}

/// The image ids of a set that have a stored photo.
pub async fn image_ids(db: &Db, set_id: i64) -> Result<Vec<String>, sqlx::Error> {
    run!(db.reader(), |c| sqlx::query_scalar(
        "SELECT image_id FROM photos WHERE annotation_set_id = $1 ORDER BY image_id"
    )
    .bind(set_id)
    .fetch_all(c)
    .await)
}
