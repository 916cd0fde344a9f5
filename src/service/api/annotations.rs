//! `/v1/templates/{id}/annotations`: annotated images (the annotations.json
//! format), validated against the template.

use super::templates::find;
use super::{blocking, page, AppStateRef, Json, Page, Path, Query};
use crate::annotations::{Annotations, VERSION};
use crate::service::db::rfc3339;
use crate::service::db::rows::{self, AnnotationSetRow};
use crate::service::error::{ApiError, ApiResult};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{json, Value};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateQuery {
    name: Option<String>,
}

pub fn set_json(s: &AnnotationSetRow, full: bool) -> Value {
    let mut v = json!({
        "id": s.id,
        "template_id": s.template_id,
        "name": s.name,
        "images": s.images,
        "clicks": s.clicks,
        "created_at": rfc3339(s.created_at),
    });
    if full {
        v["annotations"] = serde_json::from_str(&s.annotations).unwrap_or(Value::Null);
    } else if let Ok(a) = serde_json::from_str::<Annotations>(&s.annotations) {
        v["image_ids"] = a.images.iter().map(|i| i.id.clone()).collect();
    }
    v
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
    let issues = blocking(move || -> Result<Option<Vec<_>>, String> {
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
    let id = rows::insert_annotation_set(
        &mut tx,
        template_id,
        q.name.as_deref(),
        annotations.images.len() as i64,
        clicks as i64,
        &text,
    )
    .await?;
    tx.commit().await?;
    let row = rows::annotation_set(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::internal("the new annotation set vanished"))?;
    Ok((
        StatusCode::CREATED,
        [(
            header::LOCATION,
            format!("/v1/templates/{template_id}/annotations/{id}"),
        )],
        axum::Json(set_json(&row, false)),
    )
        .into_response())
}

pub async fn list(
    state: AppStateRef,
    Path(template_id): Path<i64>,
    Query(p): Query<Page>,
) -> ApiResult<axum::Json<Value>> {
    find(&state, template_id).await?;
    let limit = p.limit()?;
    let items = rows::annotation_sets(&state.db, template_id, p.after.unwrap_or(0), limit).await?;
    let ids = items.iter().map(|s| s.id).collect();
    Ok(axum::Json(page(
        items.iter().map(|s| set_json(s, false)).collect(),
        ids,
        limit,
    )))
}

pub async fn show(
    state: AppStateRef,
    Path((template_id, id)): Path<(i64, i64)>,
) -> ApiResult<axum::Json<Value>> {
    match rows::annotation_set(&state.db, id).await? {
        Some(s) if s.template_id == template_id => Ok(axum::Json(set_json(&s, true))),
        _ => Err(ApiError::not_found("annotation set", id)),
    }
}
