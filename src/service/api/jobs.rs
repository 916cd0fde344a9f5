//! `/v1/jobs`: submit, list, show, cancel, progress, the event stream and results.

use super::{content_type_of, file_response, page, AppStateRef, Json, Path, Query};
use crate::fit::{FitParams, Mode};
use crate::service::db::jobs::{self, CancelOutcome, JobRow, NewJob};
use crate::service::db::{rfc3339, rows};
use crate::service::error::{ApiError, ApiResult};
use crate::service::DEFAULT_SOLVER;
use crate::solve::SolverKind;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::stream::Stream;
use serde::Deserialize;
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// The fit parameters a job may set; the rest keep `fauna fit`'s defaults.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsInput {
    eps: Option<f64>,
    lambda: Option<f64>,
    eta_max: Option<f64>,
    eta_min: Option<f64>,
    steps: Option<usize>,
    max_iter: Option<usize>,
    tolerance: Option<f64>,
    uniform_max: Option<f64>,
    square_pixels: Option<bool>,
    robust: Option<bool>,
}

impl ParamsInput {
    fn params(&self) -> ApiResult<FitParams> {
        let d = FitParams::default();
        let p = FitParams {
            eps: self.eps.unwrap_or(d.eps),
            lambda: self.lambda.unwrap_or(d.lambda),
            eta_max: self.eta_max.unwrap_or(d.eta_max),
            eta_min: self.eta_min.unwrap_or(d.eta_min),
            steps: self.steps.unwrap_or(d.steps),
            max_iter: self.max_iter.unwrap_or(d.max_iter),
            tolerance: self.tolerance.unwrap_or(d.tolerance),
            uniform_max: self.uniform_max.unwrap_or(d.uniform_max),
            square_pixels: self.square_pixels.unwrap_or(d.square_pixels),
            robust: self.robust.unwrap_or(d.robust),
        };
        let bad = |field: &str, rule: &str| {
            Err(
                ApiError::invalid("invalid_params", format!("params.{field} must be {rule}"))
                    .details(json!({ "field": format!("params.{field}") })),
            )
        };
        for (field, value) in [
            ("eps", p.eps),
            ("lambda", p.lambda),
            ("eta_max", p.eta_max),
            ("eta_min", p.eta_min),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, "a positive number");
            }
        }
        if !(1..=1000).contains(&p.steps) {
            return bad("steps", "1 to 1000");
        }
        if !(1..=100_000).contains(&p.max_iter) {
            return bad("max_iter", "1 to 100000");
        }
        if !(p.tolerance.is_finite() && p.tolerance >= 0.0) {
            return bad("tolerance", "a number ≥ 0");
        }
        if !(p.uniform_max.is_finite() && p.uniform_max > 1.01) {
            return bad("uniform_max", "a number above 1.01");
        }
        Ok(p)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    template_id: i64,
    annotation_set_id: i64,
    /// A subset of the set's images (default: all).
    image_ids: Option<Vec<String>>,
    mode: String,
    solver: Option<String>,
    params: Option<ParamsInput>,
    prior_id: Option<i64>,
    max_attempts: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    status: Option<String>,
    template_id: Option<i64>,
    limit: Option<i64>,
    after: Option<i64>,
}

fn steps_total(mode: &str, params: &str) -> usize {
    match (mode, serde_json::from_str::<FitParams>(params)) {
        ("unbounded", _) => 1,
        (_, Ok(p)) => p.steps.max(1),
        _ => 0,
    }
}

pub fn job_json(j: &JobRow) -> Value {
    let last: Option<Value> = j
        .summary
        .as_deref()
        .and_then(|s| serde_json::from_str(s).ok());
    let done = last.as_ref().and_then(|r| r["step"].as_u64()).unwrap_or(0);
    json!({
        "id": j.id,
        "status": j.status,
        "template_id": j.template_id,
        "annotation_set_id": j.annotation_set_id,
        "image_ids": j.image_ids.as_deref().and_then(|s| serde_json::from_str::<Value>(s).ok()),
        "mode": j.mode,
        "solver": j.solver,
        "params": serde_json::from_str::<Value>(&j.params).unwrap_or(Value::Null),
        "prior_id": j.prior_id,
        "attempt": j.attempt,
        "max_attempts": j.max_attempts,
        "cancel_requested": j.cancel_requested,
        "error": j.error,
        "progress": {
            "steps_done": done,
            "steps_total": steps_total(&j.mode, &j.params),
            "last": last,
        },
        "created_at": rfc3339(j.created_at),
        "started_at": j.started_at.map(rfc3339),
        "finished_at": j.finished_at.map(rfc3339),
        "updated_at": rfc3339(j.updated_at),
    })
}

pub async fn create(state: AppStateRef, Json(body): Json<CreateJob>) -> ApiResult<Response> {
    let template = rows::template(&state.db, body.template_id)
        .await?
        .ok_or_else(|| ApiError::not_found("template", body.template_id))?;
    let set = rows::annotation_set(&state.db, body.annotation_set_id)
        .await?
        .ok_or_else(|| ApiError::not_found("annotation set", body.annotation_set_id))?;
    if set.template_id != template.id {
        return Err(ApiError::invalid(
            "annotation_set_mismatch",
            format!(
                "annotation set {} annotates template {}, not {}",
                set.id, set.template_id, template.id
            ),
        ));
    }
    if let Some(ids) = &body.image_ids {
        let annotations: crate::annotations::Annotations =
            serde_json::from_str(&set.annotations).map_err(ApiError::internal)?;
        let unknown: Vec<&String> = ids
            .iter()
            .filter(|id| !annotations.images.iter().any(|i| &&i.id == id))
            .collect();
        if ids.is_empty() || !unknown.is_empty() {
            return Err(ApiError::invalid(
                "invalid_image_ids",
                "image_ids must name images of the annotation set",
            )
            .details(json!({ "unknown": unknown })));
        }
    }
    let mode: Mode = body
        .mode
        .parse()
        .map_err(|e: String| ApiError::invalid("invalid_mode", e))?;
    let solver = match &body.solver {
        Some(s) => s
            .parse::<SolverKind>()
            .map_err(|e| ApiError::invalid("invalid_solver", e))?,
        None => DEFAULT_SOLVER,
    };
    if mode != Mode::Unbounded {
        if let Err(e) = solver.bounded_solver() {
            return Err(ApiError::invalid("solver_unavailable", e.to_string())
                .details(json!({ "solver": solver.name(), "mode": mode.name() })));
        }
    }
    let params = body.params.unwrap_or_default().params()?;
    match (mode, body.prior_id) {
        (Mode::Prior, None) => {
            return Err(ApiError::invalid(
                "missing_prior",
                "mode `prior` needs prior_id",
            ))
        }
        (Mode::Prior, Some(id)) => {
            let prior = rows::prior(&state.db, id)
                .await?
                .ok_or_else(|| ApiError::not_found("prior", id))?;
            if prior.template_id != template.id {
                return Err(ApiError::invalid(
                    "prior_mismatch",
                    format!(
                        "prior {id} was learned on template {}, not on template {}",
                        prior.template_id, template.id
                    ),
                )
                .details(json!({ "prior_template_id": prior.template_id })));
            }
        }
        (_, Some(_)) => {
            return Err(ApiError::invalid(
                "unexpected_prior",
                format!("prior_id is only used with mode `prior`, not `{mode}`"),
            ))
        }
        (_, None) => {}
    }
    let max_attempts = body.max_attempts.unwrap_or(state.config.max_attempts);
    if !(1..=100).contains(&max_attempts) {
        return Err(ApiError::invalid(
            "invalid_field",
            "max_attempts must be 1 to 100",
        ));
    }
    let new = NewJob {
        template_id: template.id,
        annotation_set_id: set.id,
        image_ids: body
            .image_ids
            .as_ref()
            .map(|ids| serde_json::to_string(ids).unwrap_or_default()),
        mode: mode.name().into(),
        solver: solver.name().into(),
        params: serde_json::to_string(&params).map_err(ApiError::internal)?,
        prior_id: body.prior_id,
        max_attempts,
    };
    let mut tx = state.db.write().await?;
    let job = jobs::insert(&mut tx, &new).await?;
    tx.commit().await?;
    state.queue.notify_one();
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/v1/jobs/{}", job.id))],
        axum::Json(job_json(&job)),
    )
        .into_response())
}

pub async fn list(state: AppStateRef, Query(q): Query<ListQuery>) -> ApiResult<axum::Json<Value>> {
    if let Some(s) = &q.status {
        if !jobs::STATES.contains(&s.as_str()) {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "invalid_query",
                format!("status must be one of {}", jobs::STATES.join(", ")),
            ));
        }
    }
    let p = super::Page {
        limit: q.limit,
        after: q.after,
    };
    let limit = p.limit()?;
    let items = jobs::list(
        &state.db,
        q.status.as_deref(),
        q.template_id,
        p.after.unwrap_or(0),
        limit,
    )
    .await?;
    let ids = items.iter().map(|j| j.id).collect();
    Ok(axum::Json(page(
        items.iter().map(job_json).collect(),
        ids,
        limit,
    )))
}

async fn find(state: &AppStateRef, id: i64) -> ApiResult<JobRow> {
    jobs::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", id))
}

pub async fn show(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Value>> {
    Ok(axum::Json(job_json(&find(&state, id).await?)))
}

pub async fn cancel(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<Response> {
    match jobs::cancel(&state.db, id).await? {
        CancelOutcome::Cancelled(job) => {
            state.job_changed(id);
            Ok((StatusCode::OK, axum::Json(job_json(&job))).into_response())
        }
        CancelOutcome::Requested(job) => {
            if let Ok(running) = state.running.lock() {
                if let Some(fit) = running.get(&id) {
                    fit.cancel.store(true, Ordering::Relaxed);
                }
            }
            Ok((StatusCode::ACCEPTED, axum::Json(job_json(&job))).into_response())
        }
        CancelOutcome::Finished(job) => Err(ApiError::conflict(
            "job_finished",
            format!("job {id} has already {}", job.status),
        )
        .details(json!({ "status": job.status }))),
        CancelOutcome::NotFound => Err(ApiError::not_found("job", id)),
    }
}

pub async fn progress(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Value>> {
    let job = find(&state, id).await?;
    let records = jobs::progress(&state.db, &job).await?;
    Ok(axum::Json(json!({
        "job_id": id,
        "attempt": job.attempt,
        "records": records,
    })))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventsQuery {
    /// Like `Last-Event-ID`, for clients that cannot set headers.
    after: Option<i64>,
}

/// Server-Sent Events: every event of the job's log after `Last-Event-ID`
/// (`id:` = its sequence number), then new ones as they come; ends after
/// the job's final state, or when the server shuts down.
pub async fn events(
    state: AppStateRef,
    Path(id): Path<i64>,
    Query(q): Query<EventsQuery>,
    headers: HeaderMap,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    find(&state, id).await?;
    let last = match headers.get("last-event-id") {
        Some(v) => v
            .to_str()
            .ok()
            .and_then(|s| s.trim().parse::<i64>().ok())
            .ok_or_else(|| {
                ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "invalid_header",
                    "Last-Event-ID must be an event sequence number",
                )
            })?,
        None => q.after.unwrap_or(0),
    };
    struct Cursor {
        state: std::sync::Arc<crate::service::AppState>,
        wake: tokio::sync::broadcast::Receiver<i64>,
        shutdown: tokio::sync::watch::Receiver<bool>,
        last: i64,
        pending: VecDeque<jobs::Event>,
        done: bool,
    }
    let cursor = Cursor {
        wake: state.events.subscribe(),
        shutdown: state.shutdown.clone(),
        state: state.0.clone(),
        last,
        pending: VecDeque::new(),
        done: false,
    };
    let stream = futures_util::stream::unfold(cursor, move |mut c| async move {
        loop {
            if let Some(e) = c.pending.pop_front() {
                c.last = e.seq;
                let event = Event::default()
                    .id(e.seq.to_string())
                    .event(e.event)
                    .data(e.data);
                return Some((Ok(event), c));
            }
            if c.done || *c.shutdown.borrow() {
                return None;
            }
            // Read the state first: a final state seen here has its event in the log.
            let finished = match jobs::get(&c.state.db, id).await {
                Ok(Some(job)) => job.is_finished(),
                _ => true,
            };
            match jobs::events_after(&c.state.db, id, c.last).await {
                Ok(events) if !events.is_empty() => {
                    c.pending.extend(events);
                    continue;
                }
                Ok(_) if finished => c.done = true,
                Ok(_) => {}
                Err(_) => c.done = true,
            }
            if c.done {
                continue;
            }
            tokio::select! {
                _ = wait_for(&mut c.wake, id) => {}
                _ = c.shutdown.changed() => {}
                // Events written by another process sharing the database.
                _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            }
        }
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))))
}

async fn wait_for(wake: &mut tokio::sync::broadcast::Receiver<i64>, id: i64) {
    loop {
        match wake.recv().await {
            Ok(changed) if changed == id => return,
            Ok(_) => {}
            Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => return,
            Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                std::future::pending::<()>().await
            }
        }
    }
}

async fn finished_job(state: &AppStateRef, id: i64) -> ApiResult<(JobRow, String)> {
    let job = find(state, id).await?;
    match (&job.status[..], &job.result_dir) {
        ("succeeded", Some(dir)) => {
            let dir = dir.clone();
            Ok((job, dir))
        }
        _ => Err(ApiError::conflict(
            "job_not_succeeded",
            format!(
                "job {id} is {}: results exist once it has succeeded",
                job.status
            ),
        )
        .details(json!({ "status": job.status }))),
    }
}

pub async fn results(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Value>> {
    let (job, _) = finished_job(&state, id).await?;
    let files: Vec<Value> = rows::results(&state.db, id)
        .await?
        .into_iter()
        .map(|f| {
            json!({
                "name": f.name,
                "bytes": f.bytes,
                "sha256": f.sha256,
                "url": format!("/v1/jobs/{id}/results/{}", f.name),
            })
        })
        .collect();
    Ok(axum::Json(json!({
        "job_id": id,
        "attempt": job.attempt,
        "files": files,
    })))
}

pub async fn result_file(
    state: AppStateRef,
    Path((id, name)): Path<(i64, String)>,
) -> ApiResult<Response> {
    let (_, dir) = finished_job(&state, id).await?;
    let known = rows::results(&state.db, id)
        .await?
        .into_iter()
        .any(|f| f.name == name);
    if !known {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("job {id} has no result file {name:?}"),
        ));
    }
    let bytes = tokio::fs::read(state.store.path(&dir).join(&name)).await?;
    Ok(file_response(bytes, content_type_of(&name)))
}
