//! `/v1/templates`: upload (raw body or multipart) → read → prepare → store.

use super::{
    blocking, file_response, AppStateRef, CancelOnDrop, Page, PageOf, Path, Query, Timestamp,
};
use crate::fsutil::write_atomic;
use crate::mesh::io::{glb_bytes, GlbExtras, MeshError, MeshErrorKind, MeshFormat, ReadOptions};
use crate::prepare::{
    prepare, prepare_template, MeshSource, Mesher, PrepareError, PrepareParams, PreparedTemplate,
};
use crate::preview;
use crate::service::db::templates::{self, TemplateRow};
use crate::service::db::NotDeleted;
use crate::service::error::{ApiError, ApiResult};
use crate::service::state::AppState;
use crate::service::store::sha256_hex;
use axum::body::Bytes;
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Retry-After of a 503 `busy` upload, seconds.
const PREPARE_RETRY_SECS: u32 = 5;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UploadQuery {
    name: Option<String>,
    species: Option<String>,
    target_tets: Option<u64>,
    seed: Option<u64>,
    format: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    species: Option<String>,
    limit: Option<i64>,
    after: Option<i64>,
}

/// A template as the API shows it (openapi.yaml's `Template`).
#[derive(Debug, Serialize)]
pub struct Template {
    id: i64,
    name: String,
    species: Option<String>,
    format: String,
    target_tets: i64,
    seed: u64,
    surface_vertices: i64,
    surface_faces: i64,
    tet_vertices: i64,
    tets: i64,
    mesh_sha256: String,
    /// The preparation's report.json (null if the stored text is not JSON).
    report: Value,
    created_at: Timestamp,
}

impl From<TemplateRow> for Template {
    fn from(t: TemplateRow) -> Template {
        Template {
            id: t.id,
            name: t.name,
            species: t.species,
            format: t.format,
            target_tets: t.target_tets,
            // stored as its 64 bits in SQLite's signed integer
            seed: t.seed as u64,
            surface_vertices: t.surface_vertices,
            surface_faces: t.surface_faces,
            tet_vertices: t.tet_vertices,
            tets: t.tets,
            mesh_sha256: t.mesh_sha256,
            report: serde_json::from_str(&t.report).unwrap_or(Value::Null),
            created_at: Timestamp(t.created_at),
        }
    }
}

/// The format named by a Content-Type, or `None` for "look at `format=` or the bytes".
fn format_of_content_type(content_type: &str) -> ApiResult<Option<MeshFormat>> {
    let essence = content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    Ok(match essence.as_str() {
        "model/obj" => Some(MeshFormat::Obj),
        "model/gltf-binary" => Some(MeshFormat::Glb),
        "model/gltf+json" => Some(MeshFormat::Gltf),
        "model/ply" => Some(MeshFormat::Ply),
        "model/off" => Some(MeshFormat::Off),
        "application/octet-stream" | "" => None,
        other => {
            return Err(ApiError::unsupported_media_type(format!(
                "Content-Type {other:?} is not a mesh: use model/obj, model/gltf-binary, \
                 model/gltf+json, model/ply, application/octet-stream with format=, or \
                 multipart/form-data with a `mesh` part"
            )))
        }
    })
}

fn parse_format(text: &str) -> ApiResult<MeshFormat> {
    text.parse().map_err(|e: MeshErrorKind| {
        ApiError::invalid("invalid_format", e.to_string()).details(json!({ "field": "format" }))
    })
}

/// An upload: the mesh bytes, their format and the query/form fields.
struct Upload {
    bytes: Bytes,
    format: Option<MeshFormat>,
    fields: UploadQuery,
}

async fn multipart(request: Request, mut fields: UploadQuery) -> ApiResult<Upload> {
    let mut form = Multipart::from_request(request, &())
        .await
        .map_err(|e| ApiError::malformed(e.body_text()))?;
    let mut mesh: Option<(Bytes, Option<MeshFormat>)> = None;
    let form_error = |e: axum::extract::multipart::MultipartError| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(e.status(), "payload_too_large", e.body_text())
        } else {
            ApiError::malformed(e.body_text())
        }
    };
    while let Some(field) = form.next_field().await.map_err(form_error)? {
        let name = field.name().unwrap_or("").to_string();
        if name == "mesh" {
            let by_name = field
                .file_name()
                .and_then(|f| f.rsplit_once('.'))
                .and_then(|(_, ext)| MeshFormat::from_extension(ext));
            let by_type = match field.content_type() {
                Some(t) => format_of_content_type(t).unwrap_or(None),
                None => None,
            };
            let bytes = field.bytes().await.map_err(form_error)?;
            mesh = Some((bytes, by_type.or(by_name)));
            continue;
        }
        let text = field.text().await.map_err(form_error)?;
        let number = |t: &str| {
            t.trim().parse::<u64>().map_err(|_| {
                ApiError::invalid("invalid_field", format!("{name} must be a whole number"))
                    .details(json!({ "field": name }))
            })
        };
        match name.as_str() {
            "name" => fields.name = Some(text),
            "species" => fields.species = Some(text),
            "format" => fields.format = Some(text),
            "target_tets" => fields.target_tets = Some(number(&text)?),
            "seed" => fields.seed = Some(number(&text)?),
            other => {
                return Err(ApiError::invalid(
                    "invalid_field",
                    format!("unknown form field {other:?}"),
                ))
            }
        }
    }
    let (bytes, format) =
        mesh.ok_or_else(|| ApiError::invalid("missing_mesh", "the form has no `mesh` file part"))?;
    Ok(Upload {
        bytes,
        format,
        fields,
    })
}

/// The mesh of an upload, its format and its fields, from a raw body or a
/// multipart form.
async fn upload(
    query: UploadQuery,
    headers: &HeaderMap,
    request: Request,
) -> ApiResult<(Bytes, MeshFormat, UploadQuery)> {
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let upload = if content_type
        .to_ascii_lowercase()
        .starts_with("multipart/form-data")
    {
        multipart(request, query).await?
    } else {
        let format = format_of_content_type(content_type)?;
        let bytes = Bytes::from_request(request, &()).await?;
        Upload {
            bytes,
            format,
            fields: query,
        }
    };
    let format = match (&upload.fields.format, upload.format) {
        (Some(f), _) => parse_format(f)?,
        (None, Some(f)) => f,
        (None, None) => MeshFormat::sniff(&upload.bytes).ok_or_else(|| {
            ApiError::invalid(
                "invalid_format",
                "cannot tell the mesh format: give a model/* Content-Type or format=obj|off|ply|gltf|glb",
            )
        })?,
    };
    Ok((upload.bytes, format, upload.fields))
}

/// A template that the library refused to prepare, as an API error;
/// `name` is the upload's.
fn refused(e: PrepareError, name: &str, format: MeshFormat, limit: usize) -> ApiError {
    match e {
        PrepareError::TargetTets(_) => ApiError::invalid("invalid_field", e.to_string())
            .details(json!({ "field": "target_tets" })),
        PrepareError::Mesh(MeshError {
            kind: MeshErrorKind::TooLarge { .. },
            ..
        }) => ApiError::too_large(limit),
        PrepareError::Mesh(MeshError { kind, .. }) => {
            ApiError::invalid("invalid_mesh", kind.to_string())
                .details(json!({ "format": format.extension() }))
        }
        PrepareError::NonManifold(count) => ApiError::invalid("invalid_mesh", e.to_string())
            .details(json!({ "non_manifold_edges": count })),
        PrepareError::Aborted { .. } => ApiError::invalid(
            "mesh_not_tetrahedralisable",
            format!("the mesh {name:?} cannot be tetrahedralised: {e}"),
        )
        .details(json!({ "name": name })),
        PrepareError::MemoryLimit(_) | PrepareError::TimeLimit(_) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "mesh_limit",
            format!("the mesh {name:?} was not tetrahedralised: {e}; ask for fewer target_tets"),
        )
        .details(json!({ "name": name })),
        PrepareError::Cancelled => {
            ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "cancelled", e.to_string())
        }
        // a full disk is a 507, anything else the server's fault
        PrepareError::Child(source) | PrepareError::Write { source, .. } => source.into(),
        e => ApiError::invalid("invalid_mesh", e.to_string()),
    }
}

/// A prepared upload in a staging directory (removed when dropped): the
/// mesh as sent, its GLB and the prepared files, until its row is committed.
struct Staged {
    dir: tempfile::TempDir,
    mesh_file: String,
    sha256: String,
    report: String,
    prepared: Arc<PreparedTemplate>,
    /// The coarse tet mesh of the live previews.
    preview: Arc<PreparedTemplate>,
}

/// What one upload asks to prepare.
struct Preparation {
    bytes: Bytes,
    format: MeshFormat,
    params: PrepareParams,
    name: String,
}

/// Prepares an upload ([`prepare_template`], the CLI's way too; TetGen in a
/// child process, stopped by `cancel`) and stages it.
fn stage(state: &AppState, job: &Preparation, cancel: &AtomicBool) -> ApiResult<Staged> {
    let limit = state.config.max_upload_bytes;
    let read = ReadOptions {
        max_bytes: limit as u64,
        keep_largest_component: false,
    };
    let mesher = Mesher::Child {
        limits: state.store.mesher(),
        cancel,
    };
    let source = MeshSource::Bytes {
        bytes: &job.bytes,
        format: job.format,
    };
    let prepared = prepare_template(source, &read, None, &job.params, mesher)
        .map_err(|e| refused(e, &job.name, job.format, limit))?;
    let preview = prepare(
        &prepared.surface,
        None,
        &preview::prepare_params(job.params.seed),
        mesher,
        Vec::new(),
    )
    .map_err(|e| refused(e, &job.name, job.format, limit))?;
    let dir = state.store.staging_dir()?;
    let mesh_file = format!("mesh.{}", job.format.extension());
    write_atomic(&dir.path().join(&mesh_file), &job.bytes)?;
    let glb = glb_bytes(&prepared.surface, &GlbExtras::default())
        .map_err(|e| ApiError::internal(e.to_string()))?;
    write_atomic(&dir.path().join("mesh.glb"), &glb)?;
    prepared
        .write(dir.path())
        .map_err(|e| refused(e, &job.name, job.format, limit))?;
    Ok(Staged {
        dir,
        mesh_file,
        sha256: sha256_hex(&job.bytes),
        report: serde_json::to_string(&prepared.report).map_err(ApiError::internal)?,
        prepared: Arc::new(prepared),
        preview: Arc::new(preview),
    })
}

pub async fn create(
    state: AppStateRef,
    Query(query): Query<UploadQuery>,
    headers: HeaderMap,
    request: Request,
) -> ApiResult<Response> {
    let (bytes, format, fields) = upload(query, &headers, request).await?;
    let limit = state.config.max_upload_bytes;
    let defaults = PrepareParams::default();
    let params = PrepareParams {
        target_tets: fields
            .target_tets
            .map_or(defaults.target_tets, |n| n as usize),
        seed: fields.seed.unwrap_or(defaults.seed),
    };
    let name = fields.name.unwrap_or_else(|| "template".into());
    params
        .validate()
        .map_err(|e| refused(e, &name, format, limit))?;
    if name.trim().is_empty() || name.chars().count() > 200 {
        return Err(
            ApiError::invalid("invalid_field", "name must be 1 to 200 characters")
                .details(json!({ "field": "name" })),
        );
    }
    // held by the work, not the request: a prepare left by its client
    // still counts until its child is gone
    let permit = state.prepares.clone().try_acquire_owned().map_err(|_| {
        ApiError::busy(
            format!(
                "{} uploads are being prepared, the most this server prepares at once",
                state.config.max_concurrent_prepares
            ),
            PREPARE_RETRY_SECS,
        )
    })?;
    let cancel = Arc::new(AtomicBool::new(false));
    let _stop = CancelOnDrop(cancel.clone());
    let st = state.0.clone();
    let job = Preparation {
        bytes,
        format,
        params,
        name,
    };
    let (staged, job) = blocking(move || {
        let _permit = permit;
        (stage(&st, &job, &cancel), job)
    })
    .await?;
    let Staged {
        dir,
        mesh_file,
        sha256: sha,
        report,
        prepared,
        preview,
    } = staged?;
    let Preparation { name, params, .. } = job;
    let target_tets = params.target_tets;
    let r = &prepared.report;
    let mut row = TemplateRow {
        id: 0,
        name,
        species: fields.species,
        format: format.extension().into(),
        target_tets: target_tets as i64,
        seed: params.seed as i64,
        surface_vertices: r.surface_vertices as i64,
        surface_faces: r.surface_faces as i64,
        tet_vertices: r.tet_vertices as i64,
        tets: r.tets as i64,
        report,
        dir: String::new(),
        mesh_file,
        mesh_sha256: sha,
        created_at: 0,
    };
    let mut tx = state.db.write().await?;
    let id = templates::insert(&mut tx, &row).await?;
    let relative = state.store.put_template(dir, id).await?;
    templates::set_dir(&mut tx, id, &relative).await?;
    tx.commit().await?;
    state.store.cache(id, prepared);
    state.store.cache(id, preview);
    row = templates::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::internal("the new template vanished"))?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, format!("/v1/templates/{id}"))],
        axum::Json(Template::from(row)),
    )
        .into_response())
}

pub async fn list(
    state: AppStateRef,
    Query(q): Query<ListQuery>,
) -> ApiResult<axum::Json<PageOf<Template>>> {
    let p = Page {
        limit: q.limit,
        after: q.after,
    };
    let limit = p.limit()?;
    let rows =
        templates::list(&state.db, q.species.as_deref(), p.after.unwrap_or(0), limit).await?;
    let last_id = rows.last().map(|t| t.id);
    Ok(axum::Json(PageOf::new(
        rows.into_iter().map(Template::from).collect(),
        last_id,
        limit,
    )))
}

pub async fn find(state: &AppStateRef, id: i64) -> ApiResult<TemplateRow> {
    templates::get(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("template", id))
}

pub async fn show(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Template>> {
    Ok(axum::Json(Template::from(find(&state, id).await?)))
}

async fn stored_file(state: &AppStateRef, id: i64, name: &'static str) -> ApiResult<Response> {
    let t = find(state, id).await?;
    let bytes = state.store.get(&format!("{}/{name}", t.dir)).await?;
    Ok(file_response(bytes, super::content_type_of(name)))
}

pub async fn mesh_glb(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<Response> {
    stored_file(&state, id, "mesh.glb").await
}

pub async fn tetmesh(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<Response> {
    stored_file(&state, id, "tetmesh.json").await
}

pub async fn delete(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<StatusCode> {
    let t = find(&state, id).await?;
    let mut tx = state.db.write().await?;
    match templates::delete(&mut tx, id).await? {
        Err(NotDeleted::NotFound) => Err(ApiError::not_found("template", id)),
        Err(NotDeleted::ActiveJobs(n)) => Err(ApiError::conflict(
            "template_in_use",
            format!("{n} queued or running jobs use template {id}"),
        )
        .details(json!({ "active_jobs": n }))),
        Err(NotDeleted::Priors(n)) => Err(ApiError::conflict(
            "template_in_use",
            format!("{n} priors were learned on template {id}: delete them first"),
        )
        .details(json!({ "priors": n }))),
        Ok(jobs) => {
            tx.commit().await?;
            state.store.forget(id);
            state.store.remove_under(&t.dir).await;
            for job in jobs {
                state.store.remove_under(&format!("jobs/{job}")).await;
            }
            Ok(StatusCode::NO_CONTENT)
        }
    }
}
