//! Workers: claim a job, run the fit on a blocking thread with a heartbeat
//! extending the lease, store each progress record under the attempt
//! number, and end the attempt; and the reaper that requeues jobs whose
//! worker died.

use super::db::jobs::{self, Beat, Claim, JobRow, JobStatus, Outcome};
use super::db::{annotation_sets, priors, templates};
use super::state::{AppState, RunningFit};
use super::store::{PriorFileError, TemplateError};
use crate::annotations::{Annotations, AnnotationsError};
use crate::fit::output::StiffnessFile;
use crate::fit::{fit_into, FitError, FitRequest, JobError, Mode, ProgressRecord};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Claims and runs jobs until the server shuts down.
pub async fn run(state: Arc<AppState>, index: usize) {
    let owner = format!("{}-worker-{index}", super::process_name());
    let lease_ms = state.config.lease.as_millis() as i64;
    let mut shutdown = state.shutdown.clone();
    loop {
        if *shutdown.borrow() {
            return;
        }
        let notified = state.queue.notified();
        match jobs::claim(&state.db, &owner, lease_ms).await {
            Ok(Some(claim)) => {
                state.job_changed(claim.job_id);
                run_job(&state, claim).await;
                continue;
            }
            Ok(None) => {}
            Err(e) => tracing::error!("claiming a job: {e}"),
        }
        tokio::select! {
            _ = notified => {}
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Relays the database's job notifications ([`super::db::Db::listen`]) from
/// every process sharing it, until the server shuts down: the job's event
/// streams wake, and so does an idle worker, which claims the job if it was
/// queued. A lost connection is reopened by the listener; what was missed
/// meanwhile is found by the workers' and streams' one-second polls.
pub async fn relay(state: Arc<AppState>, mut changes: sqlx::postgres::PgListener) {
    let mut shutdown = state.shutdown.clone();
    loop {
        let note = tokio::select! {
            note = changes.try_recv() => note,
            _ = shutdown.wait_for(|stop| *stop) => return,
        };
        match note {
            Ok(Some(note)) => {
                if let Ok(id) = note.payload().parse() {
                    state.job_changed(id);
                    state.queue.notify_one();
                }
            }
            Ok(None) => tracing::warn!("the database's notifications were interrupted"),
            Err(sqlx::Error::PoolClosed) => return,
            Err(e) => {
                tracing::error!("listening for the database's notifications: {e}");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    }
}

/// Requeues (or fails) jobs whose lease expired, every `reap_interval`.
pub async fn reaper(state: Arc<AppState>) {
    loop {
        tokio::time::sleep(state.config.reap_interval).await;
        match jobs::reap(&state.db, false).await {
            Ok(touched) => {
                for (id, status) in touched {
                    tracing::warn!(job = id, status = status.name(), "lease expired");
                    state.job_changed(id);
                    if status == JobStatus::Queued {
                        state.queue.notify_one();
                    }
                }
            }
            Err(e) => tracing::error!("reaping: {e}"),
        }
    }
}

/// The data of a job's fit, loaded from the database and the store.
struct Inputs {
    template: Arc<crate::prepare::PreparedTemplate>,
    annotations: Annotations,
    prior: Option<StiffnessFile>,
}

/// Why a job's data could not be loaded (the job fails with this message).
#[derive(Debug, thiserror::Error)]
enum InputError {
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    #[error("the {0} was deleted")]
    Deleted(&'static str),
    #[error(transparent)]
    Annotations(#[from] AnnotationsError),
    #[error(transparent)]
    Template(#[from] TemplateError),
    #[error(transparent)]
    Prior(#[from] PriorFileError),
    #[error("loading the job's inputs: {0}")]
    Thread(#[from] tokio::task::JoinError),
}

async fn inputs(state: &Arc<AppState>, job: &JobRow) -> Result<Inputs, InputError> {
    let template = templates::get(&state.db, job.template_id)
        .await?
        .ok_or(InputError::Deleted("template"))?;
    let set = annotation_sets::get(&state.db, job.annotation_set_id)
        .await?
        .ok_or(InputError::Deleted("annotation set"))?;
    let mut annotations = Annotations::from_json(&set.annotations)?;
    if let Some(ids) = &job.image_ids {
        annotations.images.retain(|i| ids.contains(&i.id));
    }
    let prior_row = match job.prior_id {
        Some(id) => Some(
            priors::get(&state.db, id)
                .await?
                .ok_or(InputError::Deleted("prior"))?,
        ),
        None => None,
    };
    let st = state.clone();
    tokio::task::spawn_blocking(move || {
        let template = st.store.prepared(&template)?;
        let prior = prior_row.map(|p| st.store.prior_file(&p)).transpose()?;
        Ok(Inputs {
            template,
            annotations,
            prior,
        })
    })
    .await?
}

/// What the blocking fit sends back.
enum FitEnd {
    /// Its files are written in the attempt's directory.
    Done,
    Failed(String),
    Cancelled,
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// Runs one claimed attempt to its end.
async fn run_job(state: &Arc<AppState>, claim: Claim) {
    let started = Instant::now();
    let job = match jobs::get(&state.db, claim.job_id).await {
        Ok(Some(job)) => job,
        Ok(None) => return,
        Err(e) => {
            // a row that does not decode fails now rather than at its lease
            tracing::error!(job = claim.job_id, "reading the job: {e}");
            let failed = Outcome::Failed(format!("the job's row cannot be read: {e}"));
            if let Err(e) = jobs::finish(&state.db, claim, &failed).await {
                tracing::error!(job = claim.job_id, "storing the outcome: {e}");
            }
            state.job_changed(claim.job_id);
            return;
        }
    };
    tracing::info!(
        job = job.id,
        attempt = claim.attempt,
        mode = job.mode.name(),
        "fit started"
    );
    let cancel = Arc::new(AtomicBool::new(job.cancel_requested));
    if let Ok(mut running) = state.running.lock() {
        running.insert(
            job.id,
            RunningFit {
                attempt: claim.attempt,
                cancel: cancel.clone(),
            },
        );
    }
    let outcome = attempt(state, claim, &job, cancel).await;
    if let Ok(mut running) = state.running.lock() {
        running.remove(&job.id);
    }
    if let Some(outcome) = outcome {
        match jobs::finish(&state.db, claim, &outcome).await {
            Ok(true) => {
                if !matches!(outcome, Outcome::Released) {
                    state.metrics.fit_seconds(started.elapsed().as_secs_f64());
                } else {
                    state.queue.notify_one();
                }
                tracing::info!(job = job.id, attempt = claim.attempt, outcome = ?outcome_name(&outcome), "fit ended");
            }
            Ok(false) => {
                tracing::warn!(
                    job = job.id,
                    attempt = claim.attempt,
                    "stale attempt: its result was refused"
                );
                state
                    .store
                    .remove_attempts(job.id, 0, Some(claim.attempt))
                    .await;
            }
            Err(e) => tracing::error!(job = job.id, "storing the outcome: {e}"),
        }
    }
    state.job_changed(job.id);
}

fn outcome_name(o: &Outcome) -> &'static str {
    match o {
        Outcome::Succeeded { .. } => "succeeded",
        Outcome::Failed(_) => "failed",
        Outcome::Cancelled => "cancelled",
        Outcome::Released => "released",
    }
}

/// Runs the job's fit ([`fit_into`], the CLI's way too) on a blocking
/// thread of the fit pool, sending each progress record to `tx`.
fn spawn_fit(
    state: Arc<AppState>,
    job: &JobRow,
    inputs: Inputs,
    dir: std::path::PathBuf,
    tx: mpsc::UnboundedSender<ProgressRecord>,
    cancel: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<FitEnd> {
    // the job's solver applies to the bounded modes (an unbounded job
    // stores the default it does not use)
    let solver = (job.mode != Mode::Unbounded).then_some(job.solver);
    let (mode, params) = (job.mode, job.params);
    tokio::task::spawn_blocking(move || {
        let run = || -> FitEnd {
            let request = FitRequest {
                template: &inputs.template,
                annotations: &inputs.annotations,
                mode,
                solver,
                params: &params,
                prior: inputs.prior.as_ref(),
            };
            let mut progress = |r: &ProgressRecord| {
                let _ = tx.send(r.clone());
            };
            match fit_into(&request, &dir, &mut progress, &cancel) {
                Ok(_) => FitEnd::Done,
                Err(JobError::Fit(FitError::Cancelled)) => FitEnd::Cancelled,
                Err(e) => FitEnd::Failed(e.to_string()),
            }
        };
        catch_unwind(AssertUnwindSafe(|| state.fit_pool.install(run)))
            .unwrap_or_else(|p| FitEnd::Failed(format!("the fit panicked: {}", panic_message(&*p))))
    })
}

/// The attempt's outcome, or `None` when it lost its lease (nothing to write).
async fn attempt(
    state: &Arc<AppState>,
    claim: Claim,
    job: &JobRow,
    cancel: Arc<AtomicBool>,
) -> Option<Outcome> {
    let inputs = match inputs(state, job).await {
        Ok(inputs) => inputs,
        Err(e) => return Some(Outcome::Failed(e.to_string())),
    };
    let dir = match state.store.attempt_dir(job.id, claim.attempt) {
        Ok(d) => d,
        Err(e) => return Some(Outcome::Failed(format!("storage: {e}"))),
    };
    let (tx, mut rx) = mpsc::unbounded_channel::<ProgressRecord>();
    let mut fit_task = spawn_fit(state.clone(), job, inputs, dir.clone(), tx, cancel.clone());
    let lease_ms = state.config.lease.as_millis() as i64;
    let mut beat = tokio::time::interval(state.config.lease / 3);
    beat.tick().await;
    let mut shutdown = state.shutdown.clone();
    let mut shutting_down = *shutdown.borrow();
    let mut lost = false;
    if shutting_down {
        cancel.store(true, Ordering::Relaxed);
    }
    let end = loop {
        tokio::select! {
            end = &mut fit_task => break end,
            Some(record) = rx.recv() => {
                if !lost && !store_record(state, claim, &record).await {
                    lost = true;
                    cancel.store(true, Ordering::Relaxed);
                }
            }
            _ = beat.tick() => {
                match jobs::heartbeat(&state.db, claim, lease_ms).await {
                    Ok(Beat::Held { cancel: true }) => cancel.store(true, Ordering::Relaxed),
                    Ok(Beat::Held { cancel: false }) => {}
                    Ok(Beat::Lost) => {
                        lost = true;
                        cancel.store(true, Ordering::Relaxed);
                    }
                    Err(e) => tracing::error!(job = job.id, "heartbeat: {e}"),
                }
            }
            _ = shutdown.changed(), if !shutting_down => {
                shutting_down = true;
                cancel.store(true, Ordering::Relaxed);
            }
        }
    };
    // The records sent before the fit returned.
    while let Ok(record) = rx.try_recv() {
        if !lost && !store_record(state, claim, &record).await {
            lost = true;
        }
    }
    let outcome = if lost {
        // a newer attempt owns the job: this one stores nothing
        None
    } else {
        let end = end.unwrap_or_else(|e| FitEnd::Failed(format!("the fit's thread failed: {e}")));
        Some(match end {
            FitEnd::Done => match state.store.put_results(job.id, claim.attempt, &dir).await {
                Ok((dir, files)) => Outcome::Succeeded { dir, files },
                Err(e) => Outcome::Failed(format!("storing the results: {e}")),
            },
            FitEnd::Failed(e) => Outcome::Failed(e),
            FitEnd::Cancelled => {
                let requested = matches!(
                    jobs::get(&state.db, job.id).await,
                    Ok(Some(JobRow {
                        cancel_requested: true,
                        ..
                    }))
                );
                if shutting_down && !requested {
                    Outcome::Released
                } else {
                    Outcome::Cancelled
                }
            }
        })
    };
    if let Err(e) = tokio::fs::remove_dir_all(&dir).await {
        tracing::warn!(job = job.id, error = %e, "cannot remove the fit's directory");
    }
    if let Some(outcome) = &outcome {
        let own = (!matches!(outcome, Outcome::Succeeded { .. })).then_some(claim.attempt);
        state
            .store
            .remove_attempts(job.id, claim.attempt, own)
            .await;
    }
    outcome
}

async fn store_record(state: &Arc<AppState>, claim: Claim, record: &ProgressRecord) -> bool {
    let value = match serde_json::to_value(record) {
        Ok(v) => v,
        Err(_) => return true,
    };
    match jobs::record_progress(&state.db, claim, record.step as i64, &value).await {
        Ok(held) => {
            state.job_changed(claim.job_id);
            held
        }
        Err(e) => {
            tracing::error!(job = claim.job_id, "storing progress: {e}");
            true
        }
    }
}
