//! Liveness, readiness, metrics and the OpenAPI document.

use super::AppStateRef;
use crate::service::db::jobs;
use crate::service::error::{ApiError, ApiResult};
use axum::http::{header, StatusCode};
use axum::response::IntoResponse;
use serde_json::{json, Value};

/// The API description, `openapi.yaml` at the repository root.
pub const OPENAPI: &str = include_str!("../../../openapi.yaml");

pub async fn healthz() -> axum::Json<Value> {
    axum::Json(json!({ "status": "ok" }))
}

pub async fn readyz(state: AppStateRef) -> ApiResult<axum::Json<Value>> {
    state
        .db
        .ready()
        .await
        .map_err(|e| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "not_ready", e))?;
    Ok(axum::Json(json!({ "status": "ready" })))
}

pub async fn metrics(state: AppStateRef) -> ApiResult<impl IntoResponse> {
    let counts = jobs::counts(&state.db).await?;
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(&counts),
    ))
}

pub async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI)
}
