//! `/v1/templates/{id}/annotations`: annotated images (the annotations.json
//! format), validated against the template, and the photos of those images.

use super::templates::find;
use super::{blocking, file_response, AppStateRef, Json, Page, PageOf, Path, Query, Timestamp};
use crate::annotations::{Annotations, VERSION};
use crate::service::db::annotation_sets::{self, AnnotationSetRow};
use crate::service::db::photos::{self, PhotoRow};
use crate::service::error::{ApiError, ApiResult};
use crate::service::store::TemplateError;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateQuery {
    name: Option<String>,
}

/// What every answer about an annotation set says of it.
#[derive(Debug, Serialize)]
pub struct SetSummary {
    id: i64,
    template_id: i64,
    name: Option<String>,
    images: i64,
    clicks: i64,
    created_at: Timestamp,
}

impl From<&AnnotationSetRow> for SetSummary {
    fn from(s: &AnnotationSetRow) -> SetSummary {
        SetSummary {
            id: s.id,
            template_id: s.template_id,
            name: s.name.clone(),
            images: s.images,
            clicks: s.clicks,
            created_at: Timestamp(s.created_at),
        }
    }
}

/// An annotation set as listed (openapi.yaml's `AnnotationSet`).
#[derive(Debug, Serialize)]
pub struct AnnotationSet {
    #[serde(flatten)]
    set: SetSummary,
    image_ids: Vec<String>,
}

impl TryFrom<AnnotationSetRow> for AnnotationSet {
    type Error = ApiError;

    fn try_from(s: AnnotationSetRow) -> ApiResult<AnnotationSet> {
        let annotations: Annotations =
            serde_json::from_str(&s.annotations).map_err(ApiError::internal)?;
        Ok(AnnotationSet {
            set: SetSummary::from(&s),
            image_ids: annotations.images.into_iter().map(|i| i.id).collect(),
        })
    }
}

/// An annotation set with its clicks and the ids of its images with a
/// stored photo (openapi.yaml's `AnnotationSetFull`).
#[derive(Debug, Serialize)]
pub struct AnnotationSetFull {
    #[serde(flatten)]
    set: SetSummary,
    annotations: Value,
    photos: Vec<String>,
}

/// A stored photo (openapi.yaml's `Photo`).
#[derive(Debug, Serialize)]
pub struct Photo {
    image_id: String,
    content_type: String,
    bytes: i64,
    sha256: String,
}

pub async fn create(
    state: AppStateRef,
    Path(template_id): Path<i64>,
    Query(q): Query<CreateQuery>,
    Json(annotations): Json<Annotations>,
) -> ApiResult<Response> {
    let template = find(&state, template_id).await?;
    if annotations.version != VERSION {
        return Err(ApiError::invalid(
            "invalid_annotations",
            format!(
                "unsupported annotations version {} (expected {VERSION})",
                annotations.version
            ),
        ));
    }
    if annotations.images.is_empty() {
        return Err(ApiError::invalid("invalid_annotations", "no images"));
    }
    let st = state.0.clone();
    let checked = annotations.clone();
    let issues = blocking(move || -> Result<Option<Vec<_>>, TemplateError> {
        let surface = st.store.surface(&template)?;
        Ok(checked.validate(&surface).err())
    })
    .await?
    .map_err(ApiError::internal)?;
    if let Some(issues) = issues {
        return Err(ApiError::invalid(
            "invalid_annotations",
            format!("{} problems with the clicks", issues.len()),
        )
        .details(json!({ "issues": issues })));
    }
    let clicks: usize = annotations.images.iter().map(|i| i.clicks.len()).sum();
    let text = serde_json::to_string(&annotations).map_err(ApiError::internal)?;
    let mut tx = state.db.write().await?;
    let id = annotation_sets::insert(
        &mut tx,
        template_id,
        q.name.as_deref(),
        annotations.images.len() as i64,
        clicks as i64,
        &text,
    )
    .await?;
    tx.commit().await?;
    let row = annotation_sets::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::internal("the new annotation set vanished"))?;
    Ok((
        StatusCode::CREATED,
        [(
            header::LOCATION,
            format!("/v1/templates/{template_id}/annotations/{id}"),
        )],
        axum::Json(AnnotationSet::try_from(row)?),
    )
        .into_response())
}

pub async fn list(
    state: AppStateRef,
    Path(template_id): Path<i64>,
    Query(p): Query<Page>,
) -> ApiResult<axum::Json<PageOf<AnnotationSet>>> {
    find(&state, template_id).await?;
    let limit = p.limit()?;
    let rows = annotation_sets::list(&state.db, template_id, p.after.unwrap_or(0), limit).await?;
    let last_id = rows.last().map(|s| s.id);
    let items = rows
        .into_iter()
        .map(AnnotationSet::try_from)
        .collect::<ApiResult<_>>()?;
    Ok(axum::Json(PageOf::new(items, last_id, limit)))
}

async fn find_set(state: &AppStateRef, template_id: i64, id: i64) -> ApiResult<AnnotationSetRow> {
    match annotation_sets::get(&state.db, id).await? {
        Some(s) if s.template_id == template_id => Ok(s),
        _ => Err(ApiError::not_found("annotation set", id)),
    }
}

pub async fn show(
    state: AppStateRef,
    Path((template_id, id)): Path<(i64, i64)>,
) -> ApiResult<axum::Json<AnnotationSetFull>> {
    let set = find_set(&state, template_id, id).await?;
    Ok(axum::Json(AnnotationSetFull {
        set: SetSummary::from(&set),
        annotations: serde_json::from_str(&set.annotations).map_err(ApiError::internal)?,
        photos: photos::image_ids(&state.db, id).await?,
    }))
}

/// The photo formats browsers show: (Content-Type, file extension, magic bytes).
const PHOTO_FORMATS: [(&str, &str, &[u8]); 3] = [
    ("image/png", "png", b"\x89PNG\r\n\x1a\n"),
    ("image/jpeg", "jpg", b"\xff\xd8\xff"),
    ("image/webp", "webp", b"RIFF"),
];

pub async fn put_photo(
    state: AppStateRef,
    Path((template_id, id, image_id)): Path<(i64, i64, String)>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult<Response> {
    // the body's rejection (over the limit) as the JSON error, not axum's text
    let body = body?;
    let template = find(&state, template_id).await?;
    let set = find_set(&state, template_id, id).await?;
    let annotations: Annotations =
        serde_json::from_str(&set.annotations).map_err(ApiError::internal)?;
    if !annotations.images.iter().any(|i| i.id == image_id) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("annotation set {id} has no image {image_id:?}"),
        ));
    }
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let essence = content_type.split(';').next().unwrap_or("").trim();
    let (content_type, extension, magic) = PHOTO_FORMATS
        .into_iter()
        .find(|(t, _, _)| t.eq_ignore_ascii_case(essence))
        .ok_or_else(|| {
            ApiError::unsupported_media_type(format!(
                "Content-Type {essence:?} is not a photo: use image/png, image/jpeg or image/webp"
            ))
        })?;
    if !body.starts_with(magic) {
        return Err(ApiError::invalid(
            "invalid_photo",
            format!("the body is not a {content_type} file"),
        ));
    }
    let (file, sha256) = state
        .store
        .put_photo(&template, id, &body, extension)
        .await?;
    let row = PhotoRow {
        annotation_set_id: id,
        image_id,
        content_type: content_type.into(),
        file,
        bytes: body.len() as i64,
        sha256,
    };
    let mut tx = state.db.write().await?;
    let replaced = photos::put(&mut tx, &row).await?;
    tx.commit().await?;
    if let Some(old) = replaced {
        state.store.remove_file(&old).await;
    }
    Ok((
        StatusCode::CREATED,
        axum::Json(Photo {
            image_id: row.image_id,
            content_type: row.content_type,
            bytes: row.bytes,
            sha256: row.sha256,
        }),
    )
        .into_response())
}

pub async fn photo(
    state: AppStateRef,
    Path((template_id, id, image_id)): Path<(i64, i64, String)>,
) -> ApiResult<Response> {
    find_set(&state, template_id, id).await?;
    let row = photos::get(&state.db, id, &image_id)
        .await?
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "not_found",
                format!("no photo of image {image_id:?} in annotation set {id}"),
            )
        })?;
    let bytes = state.store.read_checked(&row.file, &row.sha256).await?;
    let content_type = PHOTO_FORMATS
        .into_iter()
        .map(|(t, _, _)| t)
        .find(|t| *t == row.content_type)
        .unwrap_or("application/octet-stream");
    Ok(file_response(bytes, content_type))
}
