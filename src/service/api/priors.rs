//! `/v1/priors`: a finished `proposed` job's stiffness, kept as a named
//! prior of a species and usable by `prior` jobs on the same template.

use super::{file_response, AppStateRef, Json, PageOf, Path, Query, Timestamp};
use crate::fit::Mode;
use crate::service::db::priors::{self, PriorRow};
use crate::service::db::{jobs, results, NotDeleted};
use crate::service::error::{ApiError, ApiResult};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::json;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreatePrior {
    #[serde(deserialize_with = "crate::whole::number")]
    job_id: i64,
    species: String,
    name: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    species: Option<String>,
    limit: Option<i64>,
    after: Option<i64>,
}

/// A prior as the API shows it (openapi.yaml's `Prior`).
#[derive(Debug, Serialize)]
pub struct Prior {
    id: i64,
    species: String,
    name: String,
    job_id: i64,
    template_id: i64,
    tets: i64,
    sha256: String,
    created_at: Timestamp,
}

impl From<PriorRow> for Prior {
    fn from(p: PriorRow) -> Prior {
        Prior {
            id: p.id,
            species: p.species,
            name: p.name,
            job_id: p.job_id,
            template_id: p.template_id,
            tets: p.tets,
            sha256: p.sha256,
            created_at: Timestamp(p.created_at),
        }
    }
}

fn check_label(field: &str, value: &str) -> ApiResult<()> {
    if value.trim().is_empty() || value.chars().count() > 200 {
        return Err(ApiError::invalid(
            "invalid_field",
            format!("{field} must be 1 to 200 characters"),
        )
        .details(json!({ "field": field })));
    }
    Ok(())
}

pub async fn create(state: AppStateRef, Json(body): Json<CreatePrior>) -> ApiResult<Response> {
    check_label("species", &body.species)?;
    check_label("name", &body.name)?;
    let job = jobs::get(&state.db, body.job_id)
        .await?
        .ok_or_else(|| ApiError::not_found("job", body.job_id))?;
    let dir = match job.succeeded_dir() {
        Some(dir) => dir.to_string(),
        None => {
            return Err(ApiError::conflict(
                "job_not_succeeded",
                format!(
                    "job {} is {}: a prior needs a finished job",
                    job.id, job.status
                ),
            )
            .details(json!({ "status": job.status })))
        }
    };
    if job.mode != Mode::Proposed {
        return Err(ApiError::invalid(
            "not_a_proposed_job",
            format!(
                "job {} fitted in mode `{}`: only a `proposed` job learns a stiffness",
                job.id, job.mode
            ),
        ));
    }
    let file = results::list(&state.db, job.id)
        .await?
        .into_iter()
        .find(|f| f.name == "stiffness.json")
        .ok_or_else(|| ApiError::internal("the job has no stiffness.json"))?;
    let source = format!("{dir}/stiffness.json");
    let bytes = state.store.read_checked(&source, &file.sha256).await?;
    let tets = serde_json::from_slice::<crate::fit::output::StiffnessFile>(&bytes)
        .map_err(ApiError::internal)?
        .tets
        .len();
    let (path, sha256) = state.store.put_prior(&bytes).await?;
    let row = PriorRow {
        id: 0,
        species: body.species,
        name: body.name,
        job_id: job.id,
        template_id: job.template_id,
        tets: tets as i64,
        file: path,
        sha256,
        created_at: 0,
    };
    let mut tx = state.db.write().await?;
    let Some(id) = priors::insert(&mut tx, &row).await? else {
        return Err(ApiError::conflict(
            "prior_exists",
            format!(
                "species {:?} already has a prior named {:?}",
                row.species, row.name
            ),
        ));
    };
    tx.commit().await?;
    let row = priors::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::internal("the new prior vanished"))?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, format!("/v1/priors/{id}"))],
        axum::Json(Prior::from(row)),
    )
        .into_response())
}

pub async fn list(
    state: AppStateRef,
    Query(q): Query<ListQuery>,
) -> ApiResult<axum::Json<PageOf<Prior>>> {
    let p = super::Page {
        limit: q.limit,
        after: q.after,
    };
    let limit = p.limit()?;
    let rows = priors::list(&state.db, q.species.as_deref(), p.after.unwrap_or(0), limit).await?;
    let last_id = rows.last().map(|p| p.id);
    Ok(axum::Json(PageOf::new(
        rows.into_iter().map(Prior::from).collect(),
        last_id,
        limit,
    )))
}

async fn find(state: &AppStateRef, id: i64) -> ApiResult<PriorRow> {
    priors::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("prior", id))
}

pub async fn show(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Prior>> {
    Ok(axum::Json(Prior::from(find(&state, id).await?)))
}

pub async fn stiffness(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<Response> {
    let p = find(&state, id).await?;
    let bytes = state.store.read_checked(&p.file, &p.sha256).await?;
    Ok(file_response(bytes, "application/json"))
}

pub async fn delete(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<StatusCode> {
    let mut tx = state.db.write().await?;
    match priors::delete(&mut tx, id).await? {
        Err(NotDeleted::NotFound) => Err(ApiError::not_found("prior", id)),
        // `Priors` is a template's: nothing is learned on a prior.
        Err(NotDeleted::ActiveJobs(n) | NotDeleted::Priors(n)) => Err(ApiError::conflict(
            "prior_in_use",
            format!("{n} queued or running jobs use prior {id}"),
        )),
        Ok(()) => {
            tx.commit().await?;
            // The file is content-addressed and may be shared; it stays.
            Ok(StatusCode::NO_CONTENT)
        }
    }
}
