//! `POST /v1/templates/{id}/preview`: one image's quick fit while the user
//! clicks ([`crate::preview`]). It runs on the previews' own threads, never
//! behind the queued jobs, and stops when its client goes away. Its answer
//! carries a token: the same clicks sent back with it refine that fit
//! ([`crate::preview::refine`]), on the process that holds it
//! ([`crate::service::preview_tokens`]); any other process answers it from
//! rest.

use super::templates::find;
use super::{AppStateRef, CancelOnDrop, Json, Path};
use crate::annotations::{AnnotatedImage, Annotations, VERSION};
use crate::camera::WeakPerspective;
use crate::fit::robust::ClickVerdict;
use crate::fit::{FitError, FitParams};
use crate::preview;
use crate::service::db::priors::{self, PriorRow};
use crate::service::db::templates::TemplateRow;
use crate::service::error::{ApiError, ApiResult};
use crate::service::preview_tokens::KeptPreview;
use crate::service::state::AppState;
use axum::http::StatusCode;
use base64::Engine;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreviewRequest {
    /// One image of `annotations.json`.
    image: AnnotatedImage,
    /// Default: the template's newest prior, else the fixed bound.
    #[serde(default, deserialize_with = "crate::whole::option")]
    prior_id: Option<i64>,
    /// A previous answer's token: with the same image and prior, that fit
    /// is refined instead of fitted again.
    #[serde(default)]
    token: Option<String>,
}

/// The deformed surface: `positions` is base64 of `vertices` × (x, y, z)
/// little-endian f32, template units and vertex order.
#[derive(Debug, Serialize)]
struct Surface {
    vertices: usize,
    positions: String,
}

/// openapi.yaml's `Preview`.
#[derive(Debug, Serialize)]
pub struct Preview {
    prior_id: Option<i64>,
    /// The fixed bound of every tet, when no prior bounds the fit.
    bound: Option<f64>,
    tets: usize,
    /// Template units → pixels.
    camera: WeakPerspective,
    surface: Surface,
    clicks: Vec<ClickVerdict>,
    reprojection_rmse_px: f64,
    seconds: f64,
    /// Send the same image with it to refine this fit.
    token: String,
    /// Refinements of this fit so far (0: fitted from rest).
    refinements: usize,
    /// Whether the last refinement converged ([`preview::PreviewFit::converged`]).
    converged: bool,
}

pub async fn preview(
    state: AppStateRef,
    Path(id): Path<i64>,
    Json(body): Json<PreviewRequest>,
) -> ApiResult<axum::Json<Preview>> {
    let template = find(&state, id).await?;
    if body.image.clicks.len() > preview::MAX_CLICKS {
        return Err(ApiError::invalid(
            "invalid_annotations",
            format!(
                "a preview takes at most {} clicks, not {}",
                preview::MAX_CLICKS,
                body.image.clicks.len()
            ),
        )
        .details(json!({ "field": "image.clicks" })));
    }
    let prior = match body.prior_id {
        Some(prior_id) => {
            let prior = priors::get(&state.db, prior_id)
                .await?
                .ok_or_else(|| ApiError::not_found("prior", prior_id))?;
            if prior.template_id != id {
                return Err(ApiError::invalid(
                    "prior_mismatch",
                    format!(
                        "prior {prior_id} was learned on template {}, not on template {id}",
                        prior.template_id
                    ),
                )
                .details(json!({ "prior_template_id": prior.template_id })));
            }
            Some(prior)
        }
        None => priors::newest_of_template(&state.db, id).await?,
    };
    let prior_id = prior.as_ref().map(|p| p.id);
    let kept = body
        .token
        .as_ref()
        .and_then(|t| Some((t.clone(), state.preview_tokens.take(t)?)))
        .filter(|(_, k)| k.template_id == id && k.prior_id == prior_id && k.image == body.image);
    // waits for a preview thread; a client that leaves meanwhile leaves the queue
    let permit = state
        .previews
        .clone()
        .acquire_owned()
        .await
        .map_err(ApiError::internal)?;
    let cancel = Arc::new(AtomicBool::new(false));
    let _stop = CancelOnDrop(cancel.clone());
    let (sender, answer) = tokio::sync::oneshot::channel();
    let st = state.0.clone();
    state.preview_pool.spawn(move || {
        let _permit = permit;
        let request = Request {
            template: &template,
            prior: prior.as_ref(),
            image: body.image,
        };
        let running = st.metrics.preview_running();
        // a panic in a rayon task would abort the process
        let answer =
            std::panic::catch_unwind(AssertUnwindSafe(|| run(&st, request, kept, &cancel)))
                .unwrap_or_else(|_| Err(ApiError::internal("the preview panicked")));
        // counted before it stops running, so a scrape sees both or neither
        st.metrics.preview(match &answer {
            Ok(_) => "answered",
            Err(e) if e.code == "cancelled" => "cancelled",
            Err(_) => "refused",
        });
        drop(running);
        let _ = sender.send(answer);
    });
    let preview = answer
        .await
        .map_err(|_| ApiError::internal("the preview thread stopped"))??;
    Ok(axum::Json(preview))
}

/// A checked preview request.
struct Request<'a> {
    template: &'a TemplateRow,
    prior: Option<&'a PriorRow>,
    image: AnnotatedImage,
}

/// The preview itself (blocking, on a preview thread): `kept` (its token
/// and the preview) refined, or a fit from rest; kept for the next request.
fn run(
    state: &AppState,
    request: Request,
    kept: Option<(String, KeptPreview)>,
    cancel: &AtomicBool,
) -> ApiResult<Preview> {
    let started = Instant::now();
    let Request {
        template,
        prior,
        image,
    } = request;
    let coarse = state
        .store
        .preview_template(template)
        .map_err(ApiError::internal)?;
    if let Err(issues) = (Annotations {
        version: VERSION,
        images: vec![image.clone()],
    })
    .validate(&coarse.surface)
    {
        return Err(ApiError::invalid(
            "invalid_annotations",
            format!(
                "{} problems with the clicks: {}",
                issues.len(),
                issues
                    .iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        )
        .details(json!({ "issues": issues })));
    }
    let tets = coarse.tets.tets.len();
    let (bounds, bound) = match prior {
        Some(p) => (
            state
                .store
                .preview_bounds(template.id, p, &coarse)
                .map_err(ApiError::internal)?,
            None,
        ),
        None => {
            let c = FitParams::default().uniform_max;
            (Arc::new(vec![c; tets]), Some(c))
        }
    };
    let (token, kept) = match kept {
        Some((token, mut kept)) => {
            if !kept.fit.converged() {
                if let Err(e) = preview::refine(&coarse, &image, &bounds, &mut kept.fit, cancel) {
                    // kept as it was, for the client to refine again
                    state.preview_tokens.keep(Some(token), kept);
                    return Err(refused(e));
                }
            }
            (Some(token), kept)
        }
        None => {
            let fit = preview::preview(&coarse, &image, &bounds, cancel).map_err(refused)?;
            let kept = KeptPreview {
                template_id: template.id,
                prior_id: prior.map(|p| p.id),
                image,
                fit,
            };
            (None, kept)
        }
    };
    let (refinements, converged) = (kept.fit.refinements, kept.fit.converged());
    let fitted = kept.fit.result.images.first().expect("one image fitted");
    let positions: Vec<u8> = fitted
        .surface
        .iter()
        .flat_map(|v| {
            v.iter()
                .flat_map(|c| (*c as f32).to_le_bytes())
                .collect::<Vec<_>>()
        })
        .collect();
    let (camera, clicks, reprojection_rmse_px, vertices) = (
        fitted.camera,
        fitted.clicks.clone(),
        fitted.reprojection_rmse_px,
        fitted.surface.len(),
    );
    Ok(Preview {
        prior_id: prior.map(|p| p.id),
        bound,
        tets,
        camera,
        surface: Surface {
            vertices,
            positions: base64::engine::general_purpose::STANDARD.encode(positions),
        },
        clicks,
        reprojection_rmse_px,
        token: state.preview_tokens.keep(token, kept),
        refinements,
        converged,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A preview that did not fit, as an API error: the clicks' fault (no
/// camera, or a convex problem they make unsolvable) or the server's.
fn refused(e: FitError) -> ApiError {
    match e {
        FitError::Camera { .. } | FitError::NoConsensus { .. } | FitError::Solve(_) => {
            ApiError::invalid("preview_failed", e.to_string())
        }
        FitError::Annotations(m) => ApiError::invalid("invalid_annotations", m),
        FitError::Cancelled => {
            ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "cancelled", e.to_string())
        }
        e => ApiError::internal(e.to_string()),
    }
}
