//! `/v1/templates`: upload (raw body or multipart) → read → prepare → store.

use super::{blocking, file_response, page, AppStateRef, Page, Path, Query};
use crate::fsutil::write_atomic;
use crate::mesh::io::{
    glb_bytes, read_mesh_bytes, GlbExtras, MeshErrorKind, MeshFormat, ReadOptions,
};
use crate::mesh::validate::MeshWarning;
use crate::prepare::{prepare, PrepareParams};
use crate::service::db::rfc3339;
use crate::service::db::rows::{self, DeleteBlocked, TemplateRow};
use crate::service::error::{ApiError, ApiResult};
use crate::service::store::sha256_hex;
use axum::body::Bytes;
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{json, Value};
use std::sync::Arc;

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

pub fn template_json(t: &TemplateRow) -> Value {
    json!({
        "id": t.id,
        "name": t.name,
        "species": t.species,
        "format": t.format,
        "target_tets": t.target_tets,
        "seed": t.seed,
        "surface_vertices": t.surface_vertices,
        "surface_faces": t.surface_faces,
        "tet_vertices": t.tet_vertices,
        "tets": t.tets,
        "mesh_sha256": t.mesh_sha256,
        "report": serde_json::from_str::<Value>(&t.report).unwrap_or(Value::Null),
        "created_at": rfc3339(t.created_at),
    })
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

pub async fn create(
    state: AppStateRef,
    Query(query): Query<UploadQuery>,
    headers: HeaderMap,
    request: Request,
) -> ApiResult<Response> {
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let upload = if content_type
        .to_ascii_lowercase()
        .starts_with("multipart/form-data")
    {
        multipart(request, query).await?
    } else {
        let format = format_of_content_type(&content_type)?;
        let bytes = Bytes::from_request(request, &()).await?;
        Upload {
            bytes,
            format,
            fields: query,
        }
    };
    let fields = upload.fields;
    let format = match (&fields.format, upload.format) {
        (Some(f), _) => parse_format(f)?,
        (None, Some(f)) => f,
        (None, None) => MeshFormat::sniff(&upload.bytes).ok_or_else(|| {
            ApiError::invalid(
                "invalid_format",
                "cannot tell the mesh format: give a model/* Content-Type or format=obj|off|ply|gltf|glb",
            )
        })?,
    };
    let target_tets = fields.target_tets.unwrap_or(1500);
    if !(50..=200_000).contains(&target_tets) {
        return Err(ApiError::invalid(
            "invalid_field",
            format!("target_tets must be 50 to 200000, not {target_tets}"),
        )
        .details(json!({ "field": "target_tets" })));
    }
    let params = PrepareParams {
        target_tets: target_tets as usize,
        seed: fields.seed.unwrap_or(1),
    };
    let name = fields.name.unwrap_or_else(|| "template".into());
    if name.trim().is_empty() || name.len() > 200 {
        return Err(
            ApiError::invalid("invalid_field", "name must be 1 to 200 characters")
                .details(json!({ "field": "name" })),
        );
    }
    let limit = state.config.max_upload_bytes;
    let bytes = upload.bytes;
    let st = state.0.clone();
    let staged = blocking(move || -> ApiResult<_> {
        let options = ReadOptions {
            max_bytes: limit as u64,
            keep_largest_component: false,
        };
        let loaded = read_mesh_bytes(&bytes, format, &options).map_err(|e| match e.kind {
            MeshErrorKind::TooLarge { .. } => ApiError::too_large(limit),
            kind => ApiError::invalid("invalid_mesh", kind.to_string())
                .details(json!({ "format": format.extension() })),
        })?;
        if let Some(MeshWarning::NonManifoldEdges { count }) = loaded
            .warnings
            .iter()
            .find(|w| matches!(w, MeshWarning::NonManifoldEdges { .. }))
        {
            return Err(ApiError::invalid(
                "invalid_mesh",
                format!("the mesh has {count} non-manifold edges (used by three or more faces)"),
            )
            .details(json!({ "non_manifold_edges": count })));
        }
        let warnings: Vec<String> = loaded.warnings.iter().map(|w| w.to_string()).collect();
        let prepared = prepare(&loaded.mesh, None, &params, warnings)
            .map_err(|e| ApiError::invalid("invalid_mesh", e.to_string()))?;
        let dir = st.store.staging_dir()?;
        let mesh_file = format!("mesh.{}", format.extension());
        write_atomic(&dir.join(&mesh_file), &bytes)?;
        let glb = glb_bytes(&prepared.surface, &GlbExtras::default())
            .map_err(|e| ApiError::internal(e.to_string()))?;
        write_atomic(&dir.join("mesh.glb"), &glb)?;
        prepared
            .write(&dir)
            .map_err(|e| ApiError::internal(e.to_string()))?;
        let report = serde_json::to_string(&prepared.report)
            .map_err(|e| ApiError::internal(e.to_string()))?;
        Ok((
            dir,
            mesh_file,
            sha256_hex(&bytes),
            report,
            Arc::new(prepared),
        ))
    })
    .await??;
    let (dir, mesh_file, sha, report, prepared) = staged;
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
    let id = rows::insert_template(&mut tx, &row).await?;
    let relative = match state.store.commit_template(&dir, id) {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&dir);
            return Err(e.into());
        }
    };
    sqlx::query("UPDATE templates SET dir = ? WHERE id = ?")
        .bind(&relative)
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    state.store.cache(id, prepared);
    row = rows::template(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::internal("the new template vanished"))?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, format!("/v1/templates/{id}"))],
        axum::Json(template_json(&row)),
    )
        .into_response())
}

pub async fn list(state: AppStateRef, Query(q): Query<ListQuery>) -> ApiResult<axum::Json<Value>> {
    let p = Page {
        limit: q.limit,
        after: q.after,
    };
    let limit = p.limit()?;
    let items =
        rows::templates(&state.db, q.species.as_deref(), p.after.unwrap_or(0), limit).await?;
    let ids = items.iter().map(|t| t.id).collect();
    Ok(axum::Json(page(
        items.iter().map(template_json).collect(),
        ids,
        limit,
    )))
}

pub async fn find(state: &AppStateRef, id: i64) -> ApiResult<TemplateRow> {
    rows::template(&state.db, id)
        .await?
        .ok_or_else(|| ApiError::not_found("template", id))
}

pub async fn show(state: AppStateRef, Path(id): Path<i64>) -> ApiResult<axum::Json<Value>> {
    Ok(axum::Json(template_json(&find(&state, id).await?)))
}

async fn stored_file(state: &AppStateRef, id: i64, name: &'static str) -> ApiResult<Response> {
    let t = find(state, id).await?;
    let bytes = tokio::fs::read(state.store.path(&t.dir).join(name)).await?;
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
    match rows::delete_template(&mut tx, id).await? {
        Err(DeleteBlocked::NotFound) => Err(ApiError::not_found("template", id)),
        Err(DeleteBlocked::ActiveJobs(n)) => Err(ApiError::conflict(
            "template_in_use",
            format!("{n} queued or running jobs use template {id}"),
        )
        .details(json!({ "active_jobs": n }))),
        Err(DeleteBlocked::Priors(n)) => Err(ApiError::conflict(
            "template_in_use",
            format!("{n} priors were learned on template {id}: delete them first"),
        )
        .details(json!({ "priors": n }))),
        Ok(jobs) => {
            tx.commit().await?;
            state.store.forget(id);
            state.store.remove(&t.dir);
            for job in jobs {
                state.store.remove(&format!("jobs/{job}"));
            }
            Ok(StatusCode::NO_CONTENT)
        }
    }
}
