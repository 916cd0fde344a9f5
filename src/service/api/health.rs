//! Liveness, readiness, metrics and the OpenAPI document.

use super::AppStateRef;
use crate::service::db::jobs;
use crate::service::error::{ApiError, ApiResult};
use crate::service::store::free_bytes;
use axum::http::{header, StatusCode};
use axum::response::IntoResponse;
use serde::Serialize;
use serde_json::json;

/// The API description, `openapi.yaml` at the repository root.
pub const OPENAPI: &str = include_str!("../../../openapi.yaml");

/// A probe's answer (openapi.yaml's `Status`).
#[derive(Debug, Serialize)]
pub struct Status {
    status: &'static str,
}

pub async fn healthz() -> axum::Json<Status> {
    axum::Json(Status { status: "ok" })
}

/// Below this many free bytes on the disk of the data directory or of a
/// SQLite database the server is not ready: its writes would fail.
pub const MIN_FREE_BYTES: u64 = 16 << 20;

pub async fn readyz(state: AppStateRef) -> ApiResult<axum::Json<Status>> {
    let not_ready =
        |message: String| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "not_ready", message);
    state
        .db
        .ready()
        .await
        .map_err(|e| not_ready(e.to_string()))?;
    state.store.ready().await.map_err(|e| {
        not_ready(format!("the file store does not answer: {e}"))
            .details(json!({ "reason": "store_unreachable" }))
    })?;
    let disks = [
        Some(("data directory", state.config.data_dir.as_path())),
        state.config.db.local_dir().map(|dir| ("database", dir)),
    ];
    for (what, dir) in disks.into_iter().flatten() {
        let free = free_bytes(dir)?;
        if free < MIN_FREE_BYTES {
            return Err(not_ready(format!(
                "the {what}'s disk ({}) has {free} bytes free, under the {MIN_FREE_BYTES} that writes need",
                dir.display()
            ))
            .details(json!({ "reason": "disk_full", "path": dir, "free_bytes": free })));
        }
    }
    Ok(axum::Json(Status { status: "ready" }))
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
