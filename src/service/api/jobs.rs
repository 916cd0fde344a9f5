//! `/v1/jobs`: submit, list, show, cancel, progress, the event stream and results.

use super::{content_type_of, file_response, AppStateRef, Json, PageOf, Path, Query, Timestamp};
use crate::fit::job::DEFAULT_SOLVER;
use crate::fit::{check_request, FitParams, Mode, RequestError};
use crate::service::db::jobs::{self, CancelOutcome, JobRow, JobStatus, NewJob};
use crate::service::db::results::{self, ResultFile};
use crate::service::db::{annotation_sets, priors, templates};
use crate::service::error::{ApiError, ApiResult};
use crate::service::state::AppState;
use crate::solve::SolverKind;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::stream::Stream;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// The fit parameters a job may set; the rest keep `fauna fit`'s defaults.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsInput {
    eps: Option<f64>,
    lambda: Option<f64>,
    eta_max: Option<f64>,
    eta_min: Option<f64>,
    #[serde(default, deserialize_with = "crate::whole::option")]
    steps: Option<usize>,
    #[serde(default, deserialize_with = "crate::whole::option")]
    max_iter: Option<usize>,
    tolerance: Option<f64>,
    uniform_max: Option<f64>,
    square_pixels: Option<bool>,
    robust: Option<bool>,
}

impl ParamsInput {
    /// The parameters, defaults filled in (checked by [`check_request`]).
    fn params(&self) -> FitParams {
        let d = FitParams::default();
        FitParams {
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
        }
    }
}

/// A job the library would refuse to fit, as an API error.
fn refused(e: RequestError, mode: Mode) -> ApiError {
    let message = e.to_string();
    match e {
        RequestError::Param(p) => ApiError::invalid("invalid_params", message)
            .details(json!({ "field": format!("params.{}", p.field) })),
        RequestError::MissingPrior => ApiError::invalid("missing_prior", message),
        RequestError::UnusedPrior(_) => ApiError::invalid("unexpected_prior", message),
        RequestError::SolverNotUsed(kind) => ApiError::invalid("invalid_solver", message)
            .details(json!({ "solver": kind.name(), "mode": mode.name() })),
        RequestError::SolverUnavailable(_) => {
            ApiError::invalid("solver_unavailable", message).details(json!({ "mode": mode.name() }))
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    #[serde(deserialize_with = "crate::whole::number")]
    template_id: i64,
    #[serde(deserialize_with = "crate::whole::number")]
    annotation_set_id: i64,
    /// A subset of the set's images (default: all).
    image_ids: Option<Vec<String>>,
    mode: String,
    solver: Option<String>,
    params: Option<ParamsInput>,
    #[serde(default, deserialize_with = "crate::whole::option")]
    prior_id: Option<i64>,
    #[serde(default, deserialize_with = "crate::whole::option")]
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

/// A job as the API shows it (openapi.yaml's `Job`).
#[derive(Debug, Serialize)]
pub struct Job {
    id: i64,
    status: JobStatus,
    template_id: i64,
    annotation_set_id: i64,
    image_ids: Option<Vec<String>>,
    mode: Mode,
    solver: SolverKind,
    params: FitParams,
    prior_id: Option<i64>,
    attempt: i64,
    max_attempts: i64,
    cancel_requested: bool,
    error: Option<String>,
    progress: JobProgress,
    created_at: Timestamp,
    started_at: Option<Timestamp>,
    finished_at: Option<Timestamp>,
    updated_at: Timestamp,
}

/// How far a job's current attempt is.
#[derive(Debug, Serialize)]
struct JobProgress {
    steps_done: u64,
    steps_total: usize,
    /// The last progress record.
    last: Option<Value>,
}

impl From<JobRow> for Job {
    fn from(j: JobRow) -> Job {
        let steps_done = j.summary.as_ref().and_then(|r| r["step"].as_u64());
        let steps_total = match j.mode {
            Mode::Unbounded => 1,
            _ => j.params.steps.max(1),
        };
        Job {
            id: j.id,
            status: j.status,
            template_id: j.template_id,
            annotation_set_id: j.annotation_set_id,
            image_ids: j.image_ids,
            mode: j.mode,
            solver: j.solver,
            params: j.params,
            prior_id: j.prior_id,
            attempt: j.attempt,
            max_attempts: j.max_attempts,
            cancel_requested: j.cancel_requested,
            error: j.error,
            progress: JobProgress {
                steps_done: steps_done.unwrap_or(0),
                steps_total,
                last: j.summary,
            },
            created_at: Timestamp(j.created_at),
            started_at: j.started_at.map(Timestamp),
            finished_at: j.finished_at.map(Timestamp),
            updated_at: Timestamp(j.updated_at),
        }
    }
}

/// The progress records of a job's current attempt (openapi.yaml's `ProgressList`).
#[derive(Debug, Serialize)]
pub struct ProgressList {
    job_id: i64,
    attempt: i64,
    records: Vec<Value>,
}

/// The result files of a succeeded job (openapi.yaml's `ResultIndex`).
#[derive(Debug, Serialize)]
pub struct ResultIndex {
    job_id: i64,
    attempt: i64,
    files: Vec<ResultLink>,
}

/// A result file and where to download it.
#[derive(Debug, Serialize)]
struct ResultLink {
    #[serde(flatten)]
    file: ResultFile,
    url: String,
}

pub async fn create(state: AppStateRef, Json(body): Json<CreateJob>) -> ApiResult<Response> {
    let template = templates::get(&state.db, body.template_id)
        .await?
        .ok_or_else(|| ApiError::not_found("template", body.template_id))?;
    let set = annotation_sets::get(&state.db, body.annotation_set_id)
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
        let mut seen = std::collections::HashSet::new();
        if let Some(twice) = ids.iter().find(|id| !seen.insert(id.as_str())) {
            return Err(ApiError::invalid(
                "duplicate_image_ids",
                format!("image_ids names {twice:?} twice"),
            )
            .details(json!({ "duplicate": twice })));
        }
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
    let solver = body
        .solver
        .as_deref()
        .map(str::parse::<SolverKind>)
        .transpose()
        .map_err(|e| ApiError::invalid("invalid_solver", e))?;
    let params = body.params.unwrap_or_default().params();
    check_request(mode, solver, &params, body.prior_id.is_some()).map_err(|e| refused(e, mode))?;
    if let Some(id) = body.prior_id {
        let prior = priors::get(&state.db, id)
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
        image_ids: body.image_ids,
        mode,
        solver: solver.unwrap_or(DEFAULT_SOLVER),
        params,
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
        axum::Json(Job::from(job)),
    )
        .into_response())
}

pub async fn list(
    state: AppStateRef,
    Query(q): Query<ListQuery>,
) -> ApiResult<axum::Json<PageOf<Job>>> {
    let status = match &q.status {
        Some(s) => Some(s.parse::<JobStatus>().map_err(|_| {
            let names: Vec<&str> = JobStatus::ALL.iter().map(|s| s.name()).collect();
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "invalid_query",
                format!("status must be one of {}", names.join(", ")),
            )
        })?),
        None => None,
    };
    let p = super::Page {
        limit: q.limit,
        after: q.after,
    };
    let limit = p.limit()?;
    let rows = jobs::list(
        &state.db,
        status,
        q.template_id,
        p.after.unwrap_or(0),
        limit,
    )
    .await?;
    let last_id = rows.last().map(|j| j.id);
    Ok(axum::Json(PageOf::new(
        rows.into_iter().map(Job::from).collect(),
        last_id,
        limit,
    )))
}

async fn find(state: &AppStateRef, id: i64) -> ApiResult<JobRow> {
    jobs::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", id))
}

pub async fn show(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Job>> {
    Ok(axum::Json(Job::from(find(&state, id).await?)))
}

pub async fn cancel(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<Response> {
    match jobs::cancel(&state.db, id).await? {
        CancelOutcome::Cancelled(job) => {
            state.job_changed(id);
            Ok((StatusCode::OK, axum::Json(Job::from(job))).into_response())
        }
        CancelOutcome::Requested(job) => {
            if let Ok(running) = state.running.lock() {
                if let Some(fit) = running.get(&id) {
                    fit.cancel.store(true, Ordering::Relaxed);
                }
            }
            Ok((StatusCode::ACCEPTED, axum::Json(Job::from(job))).into_response())
        }
        CancelOutcome::Finished(job) => Err(ApiError::conflict(
            "job_finished",
            format!("job {id} has already {}", job.status),
        )
        .details(json!({ "status": job.status }))),
        CancelOutcome::NotFound => Err(ApiError::not_found("job", id)),
    }
}

pub async fn progress(
    state: AppStateRef,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<ProgressList>> {
    let job = find(&state, id).await?;
    let records = jobs::progress(&state.db, &job).await?;
    Ok(axum::Json(ProgressList {
        job_id: id,
        attempt: job.attempt,
        records,
    }))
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
        state: Arc<AppState>,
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
                Ok(Some(job)) => job.status.is_finished(),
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

/// The succeeded job `id` and the directory of its results.
async fn succeeded_job(state: &AppStateRef, id: i64) -> ApiResult<(JobRow, String)> {
    let job = find(state, id).await?;
    match job.succeeded_dir() {
        Some(dir) => {
            let dir = dir.to_string();
            Ok((job, dir))
        }
        None => Err(ApiError::conflict(
            "job_not_succeeded",
            format!(
                "job {id} is {}: results exist once it has succeeded",
                job.status
            ),
        )
        .details(json!({ "status": job.status }))),
    }
}

pub async fn results(
    state: AppStateRef,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<ResultIndex>> {
    let (job, _) = succeeded_job(&state, id).await?;
    let files = results::list(&state.db, id)
        .await?
        .into_iter()
        .map(|file| ResultLink {
            url: format!("/v1/jobs/{id}/results/{}", file.name),
            file,
        })
        .collect();
    Ok(axum::Json(ResultIndex {
        job_id: id,
        attempt: job.attempt,
        files,
    }))
}

pub async fn result_file(
    state: AppStateRef,
    Path((id, name)): Path<(i64, String)>,
) -> ApiResult<Response> {
    let (_, dir) = succeeded_job(&state, id).await?;
    let known = results::list(&state.db, id)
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
    let bytes = state.store.get(&format!("{dir}/{name}")).await?;
    Ok(file_response(bytes, content_type_of(&name)))
}
