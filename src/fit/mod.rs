//! Algorithm 1 of the paper: block-coordinate descent over cameras, rotations
//! and the convex problem, along an annealed schedule (docs/design.md §3.4–3.5).

pub mod job;
pub mod output;
mod params;
mod progress;
pub mod robust;
mod schedule;
mod step;

pub use job::{check_request, fit_into, solver_for, FitOutput, FitRequest, JobError, RequestError};
pub use params::{FitParams, Mode, ParamError, MAX_ITERATIONS, MAX_STEPS};
pub use progress::{ProgressRecord, StiffnessSummary};
use schedule::schedule;
use step::PassState;
pub use step::StopReason;

use crate::annotations::Annotations;
use crate::camera::fit::{fit_weak_perspective, CameraError};
use crate::camera::frame::{pixel_camera, ImageFrame};
use crate::camera::WeakPerspective;
use crate::mesh::Vec3;
use crate::prepare::PreparedTemplate;
use crate::solve::{
    stiffness, Bounds, ClickTerm, ConvexSolver, Energy, ImageTerm, SolveError, SolveStatus,
};
use crate::tet::deform::{closest_rotation, DeformationGradient};
use crate::tet::embed::{apply_row, MlsRow};
use nalgebra::{Matrix2x3, Vector2};
use robust::ClickVerdict;
use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use thiserror::Error;

/// The fitted state of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageFit {
    pub id: String,
    /// Deformed tet vertices, template units.
    pub tet_vertices: Vec<Vec3>,
    /// The deformed template surface, template vertex order and units.
    pub surface: Vec<Vec3>,
    /// Template units → pixels.
    pub camera: WeakPerspective,
    pub reprojection_rmse_px: f64,
    /// The verdict on each click, in the order submitted.
    pub clicks: Vec<ClickVerdict>,
}

/// The result of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitResult {
    pub mode: Mode,
    pub params: FitParams,
    pub images: Vec<ImageFit>,
    /// c_j = 1 + ε + s_j per tet (for `unbounded`: 1 + ε, the reference of the distortion ratio).
    pub bounds: Vec<f64>,
    pub energy: Energy,
    pub records: Vec<ProgressRecord>,
    /// Every solver status seen, in order, deduplicated.
    pub solver_statuses: Vec<SolveStatus>,
    /// Every convex solve, in order.
    pub solves: Vec<SolveStats>,
    pub seconds: f64,
}

/// One convex solve of a fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    pub status: SolveStatus,
    pub iterations: usize,
    pub seconds: f64,
}

impl FitResult {
    /// s_j = c_j − 1 − ε (0 for `unbounded` and `uniform`).
    pub fn stiffness(&self) -> Vec<f64> {
        learned_stiffness(self.mode, &self.bounds, self.params.eps)
    }
}

#[derive(Debug, Error)]
pub enum FitError {
    #[error("image {image}: {source}")]
    Camera { image: String, source: CameraError },
    #[error(
        "image {image}: only {agreeing} of its {clicks} clicks agree on a camera of the fitted \
         animal; more than half disagree (wrong points clicked, or the clicks of another photo?)"
    )]
    NoConsensus {
        image: String,
        agreeing: usize,
        clicks: usize,
    },
    #[error("the annotations are invalid: {0}")]
    Annotations(String),
    #[error("mode `prior` needs a prior (--prior stiffness.json)")]
    MissingPrior,
    #[error("the prior has {prior} tets but the template's tet mesh has {tets}")]
    PriorMismatch { prior: usize, tets: usize },
    #[error("the tet mesh is unusable: {0}")]
    Deform(#[from] crate::tet::deform::DeformError),
    #[error("solving the convex problem: {0}")]
    Solve(#[from] SolveError),
    #[error("cancelled")]
    Cancelled,
}

/// One image's clicks, ready for fitting.
struct ImageData {
    id: String,
    /// MLS rows of the clicked surface points.
    rows: Vec<MlsRow>,
    pixels: Vec<[f64; 2]>,
    frame: ImageFrame,
    targets: Vec<Vector2<f64>>,
}

impl ImageData {
    /// The clicked surface points for the tet vertices `vertices`.
    fn points(&self, vertices: &[Vec3]) -> Vec<Vec3> {
        self.rows.iter().map(|r| apply_row(r, vertices)).collect()
    }

    /// The clicks' pixels in the normalised image frame.
    fn normalised_pixels(&self) -> Vec<[f64; 2]> {
        self.targets.iter().map(|t| [t.x, t.y]).collect()
    }

    /// A camera fit's error, naming this image.
    fn camera_error(&self, error: CameraError) -> FitError {
        match error {
            CameraError::NoConsensus { agreeing, clicks } => FitError::NoConsensus {
                image: self.id.clone(),
                agreeing,
                clicks,
            },
            source => FitError::Camera {
                image: self.id.clone(),
                source,
            },
        }
    }
}

/// The current state of one image in normalised units.
#[derive(Debug, Clone)]
struct ImageState {
    vertices: Vec<Vec3>,
    /// Normalised camera: unit-diagonal template → normalised image.
    camera: WeakPerspective,
    /// The clicks' weights ω (λω in the convex problem): Tukey weights in
    /// the detection pass, 0 or 1 in the fit, all 1 without `robust`.
    weights: Vec<f64>,
}

/// What to fit: a prepared template, its annotated images, the mode and its
/// parameters; `prior` (c_j per tet) is required for `Mode::Prior`.
#[derive(Debug, Clone, Copy)]
pub struct FitJob<'a> {
    pub template: &'a PreparedTemplate,
    pub annotations: &'a Annotations,
    pub mode: Mode,
    pub prior: Option<&'a [f64]>,
    pub params: &'a FitParams,
}

/// Fits every image of the job (Algorithm 1). `progress` receives one record
/// per schedule step; `cancel` is checked between iterations. With
/// `params.robust`, a short detection pass first finds the wrong clicks,
/// which the fit then leaves out ([`robust`]).
pub fn fit(
    job: &FitJob,
    solver: &mut dyn ConvexSolver,
    progress: &mut dyn FnMut(&ProgressRecord),
    cancel: &AtomicBool,
) -> Result<FitResult, FitError> {
    fit_resumable(job, solver, progress, cancel).map(|(result, _)| result)
}

/// Where a fit ended: its last pass's state and last schedule stage, from
/// which [`resume`] goes on (the live preview's refinement, issue 21).
#[derive(Debug, Clone)]
pub struct ResumePoint {
    state: PassState,
    stage: Bounds,
    /// Whether the last step converged rather than ending at `max_iter`.
    pub converged: bool,
}

/// [`fit`], and where it ended.
pub fn fit_resumable(
    job: &FitJob,
    solver: &mut dyn ConvexSolver,
    progress: &mut dyn FnMut(&ProgressRecord),
    cancel: &AtomicBool,
) -> Result<(FitResult, ResumePoint), FitError> {
    let start = Instant::now();
    let setup = Setup::new(job)?;
    let weights = if job.params.robust {
        let detection = robust::detection_params(job.params);
        let schedule = schedule(job.mode, job.prior, &detection, setup.tets())?;
        let pass = run_pass(
            &setup,
            &schedule,
            &detection,
            Weighting::Robust,
            solver,
            &mut |_| {},
            cancel,
        )?;
        solver.reset();
        robust::kept_clicks(&setup, &pass.state.states)?
    } else {
        setup
            .images
            .iter()
            .map(|i| vec![1.0; i.rows.len()])
            .collect()
    };
    let schedule = schedule(job.mode, job.prior, job.params, setup.tets())?;
    let pass = run_pass(
        &setup,
        &schedule,
        job.params,
        if job.params.robust {
            Weighting::Kept(weights)
        } else {
            Weighting::Fixed(weights)
        },
        solver,
        progress,
        cancel,
    )?;
    let end = ResumePoint {
        converged: pass
            .records
            .last()
            .is_some_and(|r| r.stop_reason == StopReason::Converged),
        stage: schedule.last().cloned().unwrap_or(Bounds::None),
        state: pass.state,
    };
    let result = finish(&setup, job, &end.state, pass.records, pass.statuses, start)?;
    Ok((result, end))
}

/// `iterations` more outer iterations of the last step of the fit of `job`
/// that ended at `end`, from where it ended (at its last bounds, with the
/// clicks it kept), as a step of their own: a step that ended at
/// `max_iter` goes on down its valley. `solver` should be the one that ran
/// the fit, so that its solves start warm. `end` moves to the new end.
pub fn resume(
    job: &FitJob,
    end: &mut ResumePoint,
    iterations: usize,
    solver: &mut dyn ConvexSolver,
    cancel: &AtomicBool,
) -> Result<FitResult, FitError> {
    let start = Instant::now();
    let setup = Setup::new(job)?;
    let params = FitParams {
        max_iter: iterations,
        ..*job.params
    };
    let weights: Vec<Vec<f64>> = end.state.states.iter().map(|s| s.weights.clone()).collect();
    let step_end = step::run_step(
        &setup,
        &end.stage,
        &params,
        &|image: &ImageData, k: usize, vertices: &[Vec3]| {
            fit_camera(image, vertices, &weights[k], &params)
        },
        solver,
        cancel,
        &mut end.state,
        step::Accuracy::at_floor_from_start(&params),
    )?;
    end.converged = step_end.stop_reason == StopReason::Converged;
    let record = ProgressRecord::of_step(
        &setup,
        &params,
        (0, 1),
        &end.stage,
        &step_end,
        &end.state,
        start.elapsed().as_secs_f64(),
    );
    finish(
        &setup,
        job,
        &end.state,
        vec![record],
        step_end.statuses,
        start,
    )
}

/// The result of a pass that ended at `state`: a robust fit's agreement
/// check, then each image's surface, camera and click verdicts.
fn finish(
    setup: &Setup,
    job: &FitJob,
    state: &PassState,
    records: Vec<ProgressRecord>,
    statuses: Vec<SolveStatus>,
    start: Instant,
) -> Result<FitResult, FitError> {
    if job.params.robust {
        for (image_state, image) in state.states.iter().zip(&setup.images) {
            robust::check_agreement(image, image_state, job.params)?;
        }
    }
    let template = setup.template;
    let norm = template.normalization;
    let images = state
        .states
        .iter()
        .zip(&setup.images)
        .map(|(state, image)| {
            let tet_vertices: Vec<Vec3> = state.vertices.iter().map(|v| norm.invert(v)).collect();
            let camera = pixel_camera(&state.camera, &image.frame, &norm);
            let points = image.points(&tet_vertices);
            ImageFit {
                id: image.id.clone(),
                surface: template.embedding.apply(&tet_vertices),
                reprojection_rmse_px: camera.reprojection_rmse(&points, &image.pixels),
                clicks: robust::verdicts(image, &camera, &points, &state.weights),
                tet_vertices,
                camera,
            }
        })
        .collect();
    Ok(FitResult {
        mode: job.mode,
        params: *job.params,
        images,
        bounds: state.bounds.clone(),
        energy: state.energy,
        records,
        solver_statuses: statuses,
        solves: state.solves.clone(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// What every pass of a fit shares: the checked job, the tet mesh in
/// normalised units and its deformation gradient, the images' clicks and
/// the pinned tet vertex.
struct Setup<'a> {
    template: &'a PreparedTemplate,
    mode: Mode,
    rest: Vec<Vec3>,
    gradient: DeformationGradient,
    images: Vec<ImageData>,
    pin: u32,
}

impl Setup<'_> {
    fn new<'a>(job: &FitJob<'a>) -> Result<Setup<'a>, FitError> {
        let FitJob {
            template,
            annotations,
            mode,
            prior,
            ..
        } = *job;
        annotations.validate(&template.surface).map_err(|issues| {
            FitError::Annotations(
                issues
                    .iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join("; "),
            )
        })?;
        let m = template.tets.tets.len();
        if let Some(p) = prior {
            if p.len() != m {
                return Err(FitError::PriorMismatch {
                    prior: p.len(),
                    tets: m,
                });
            }
        }
        let norm = template.normalization;
        let rest: Vec<Vec3> = template
            .tets
            .vertices
            .iter()
            .map(|v| norm.apply(v))
            .collect();
        let unit_tets = crate::tet::TetMesh {
            vertices: rest.clone(),
            tets: template.tets.tets.clone(),
        };
        let gradient = DeformationGradient::new(&unit_tets)?;
        let images = image_data(template, annotations);
        let centroid = rest.iter().sum::<Vec3>() / rest.len().max(1) as f64;
        let pin = (0..rest.len())
            .min_by(|&a, &b| {
                (rest[a] - centroid)
                    .norm()
                    .total_cmp(&(rest[b] - centroid).norm())
            })
            .unwrap_or(0) as u32;
        Ok(Setup {
            template,
            mode,
            rest,
            gradient,
            images,
            pin,
        })
    }

    fn tets(&self) -> usize {
        self.gradient.tets()
    }
}

/// How a pass weighs the clicks.
#[derive(Debug, Clone)]
enum Weighting {
    /// Reweighted at every outer iteration ([`robust::robust_camera`]).
    Robust,
    /// Fixed per image and click (1 counts fully, 0 leaves a click out),
    /// with the least-squares camera of the clicks that count.
    Fixed(Vec<Vec<f64>>),
    /// As `Fixed`, from the clicks the detection kept; between steps, a
    /// click left out comes back when nothing contradicts it any more
    /// ([`robust::readmit`]).
    Kept(Vec<Vec<f64>>),
}

/// The end of one pass over a schedule.
struct Pass {
    state: PassState,
    records: Vec<ProgressRecord>,
    /// Every solver status seen, in order, deduplicated.
    statuses: Vec<SolveStatus>,
}

/// Algorithm 1 over `schedule` from the rest pose: each step
/// ([`step::run_step`]) runs up to `params.max_iter` outer iterations of
/// cameras, rotations and one convex solve, and ends with a progress record.
fn run_pass(
    setup: &Setup,
    schedule: &[Bounds],
    params: &FitParams,
    mut weighting: Weighting,
    solver: &mut dyn ConvexSolver,
    progress: &mut dyn FnMut(&ProgressRecord),
    cancel: &AtomicBool,
) -> Result<Pass, FitError> {
    let camera =
        |weighting: &Weighting, image: &ImageData, k: usize, vertices: &[Vec3], along: f64| {
            match weighting {
                Weighting::Robust => robust::robust_camera(image, vertices, params, along),
                Weighting::Fixed(weights) | Weighting::Kept(weights) => {
                    fit_camera(image, vertices, &weights[k], params)
                }
            }
        };
    let states = setup
        .images
        .iter()
        .enumerate()
        .map(|(k, image)| {
            let (camera, weights) = camera(&weighting, image, k, &setup.rest, 0.0)?;
            Ok(ImageState {
                vertices: setup.rest.clone(),
                camera,
                weights,
            })
        })
        .collect::<Result<_, FitError>>()?;
    let mut pass = Pass {
        state: PassState {
            states,
            bounds: vec![1.0 + params.eps; setup.tets()],
            energy: Energy {
                deform: 0.0,
                position: 0.0,
                stiffness: 0.0,
                total: 0.0,
            },
            solves: Vec::new(),
        },
        records: Vec::new(),
        statuses: Vec::new(),
    };
    for (step, stage) in schedule.iter().enumerate() {
        let started = Instant::now();
        // how far along the schedule: the robust weights' scale follows it
        let along = step as f64 / (schedule.len().max(2) - 1) as f64;
        let end = step::run_step(
            setup,
            stage,
            params,
            &|image: &ImageData, k: usize, vertices: &[Vec3]| {
                camera(&weighting, image, k, vertices, along)
            },
            solver,
            cancel,
            &mut pass.state,
            step::Accuracy::start(params),
        )?;
        if let Weighting::Kept(weights) = &mut weighting {
            if step + 1 < schedule.len() {
                robust::readmit(setup, &pass.state.states, weights);
            }
        }
        for s in &end.statuses {
            if !pass.statuses.contains(s) {
                pass.statuses.push(*s);
            }
        }
        let record = ProgressRecord::of_step(
            setup,
            params,
            (step, schedule.len()),
            stage,
            &end,
            &pass.state,
            started.elapsed().as_secs_f64(),
        );
        progress(&record);
        pass.records.push(record);
    }
    Ok(pass)
}

fn image_data(template: &PreparedTemplate, annotations: &Annotations) -> Vec<ImageData> {
    annotations
        .images
        .iter()
        .map(|image| {
            let rows = image
                .clicks
                .iter()
                .map(|c| match c.target {
                    crate::annotations::ClickTarget::Vertex(v) => {
                        template.embedding.rows[v as usize].clone()
                    }
                    crate::annotations::ClickTarget::Face { face, bary } => template
                        .embedding
                        .surface_point(template.surface.faces[face as usize], bary),
                })
                .collect();
            let pixels: Vec<[f64; 2]> = image.clicks.iter().map(|c| [c.x, c.y]).collect();
            let frame = ImageFrame::of(&pixels);
            ImageData {
                id: image.id.clone(),
                rows,
                targets: pixels.iter().map(|p| frame.normalise(p)).collect(),
                pixels,
                frame,
            }
        })
        .collect()
}

/// The least-squares camera (docs/design.md §3.2) of the clicks of `image`
/// whose weight is not 0, for the normalised tet vertices `vertices`, and
/// `weights` again for the clicks.
fn fit_camera(
    image: &ImageData,
    vertices: &[Vec3],
    weights: &[f64],
    params: &FitParams,
) -> Result<(WeakPerspective, Vec<f64>), FitError> {
    let (points, targets): (Vec<Vec3>, Vec<[f64; 2]>) = image
        .points(vertices)
        .into_iter()
        .zip(image.normalised_pixels())
        .zip(weights)
        .filter(|(_, &w)| w > 0.0)
        .map(|(click, _)| click)
        .unzip();
    fit_weak_perspective(&points, &targets, &params.camera_options())
        .map(|fit| (fit.camera, weights.to_vec()))
        .map_err(|e| image.camera_error(e))
}

fn image_term(
    state: &ImageState,
    image: &ImageData,
    gradient: &DeformationGradient,
    pin: u32,
) -> ImageTerm {
    let r = state.camera.rotation.matrix();
    let projection = Matrix2x3::from_rows(&[
        r.row(0) * state.camera.scale[0],
        r.row(1) * state.camera.scale[1],
    ]);
    let view = r.row(2).transpose();
    ImageTerm {
        projection,
        translation: Vector2::new(state.camera.translation[0], state.camera.translation[1]),
        view,
        pin: (pin, view.dot(&state.vertices[pin as usize])),
        clicks: image
            .rows
            .iter()
            .zip(&image.targets)
            .zip(&state.weights)
            .map(|((row, target), &weight)| ClickTerm {
                row: row.clone(),
                target: *target,
                weight,
            })
            .collect(),
        rotations: gradient
            .apply(&state.vertices)
            .iter()
            .map(closest_rotation)
            .collect(),
    }
}

/// An image of a fit in pixels: its pixel camera and the clicked surface
/// points in template units.
struct PixelView {
    camera: WeakPerspective,
    points: Vec<Vec3>,
}

impl PixelView {
    fn of(state: &ImageState, image: &ImageData, template: &PreparedTemplate) -> PixelView {
        let norm = template.normalization;
        let template_units: Vec<Vec3> = state.vertices.iter().map(|v| norm.invert(v)).collect();
        PixelView {
            camera: pixel_camera(&state.camera, &image.frame, &template.normalization),
            points: image.points(&template_units),
        }
    }
}

/// The stiffness a mode has: s from the bounds for `proposed` and `prior`,
/// none for `unbounded` and `uniform`.
fn learned_stiffness(mode: Mode, bounds: &[f64], eps: f64) -> Vec<f64> {
    match mode {
        Mode::Proposed | Mode::Prior => stiffness(bounds, eps),
        Mode::Unbounded | Mode::Uniform => vec![0.0; bounds.len()],
    }
}

/// max over images of ‖U_new − U‖ / ‖U‖ (Frobenius).
fn relative_change(old: &[Vec<Vec3>], new: &[Vec<Vec3>]) -> f64 {
    old.iter()
        .zip(new)
        .map(|(a, b)| {
            let diff: f64 = a.iter().zip(b).map(|(x, y)| (x - y).norm_squared()).sum();
            let size: f64 = a.iter().map(|x| x.norm_squared()).sum();
            (diff / size.max(1e-300)).sqrt()
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_relative_change_is_the_worst_image_s() {
        let a = vec![
            vec![Vec3::new(3.0, 4.0, 0.0)],
            vec![Vec3::new(1.0, 0.0, 0.0)],
        ];
        let mut b = a.clone();
        b[0][0].x += 0.5; // 0.5 / 5
        b[1][0].y += 0.2; // 0.2 / 1
        assert!((relative_change(&a, &b) - 0.2).abs() < 1e-15);
        assert_eq!(relative_change(&a, &a), 0.0);
    }

    #[test]
    fn only_the_learning_modes_have_stiffness() {
        let bounds = [1.01, 1.31, 0.9];
        for mode in [Mode::Proposed, Mode::Prior] {
            let s = learned_stiffness(mode, &bounds, 0.01);
            assert!((s[1] - 0.3).abs() < 1e-12 && s[0].abs() < 1e-12);
            assert_eq!(s[2], 0.0, "a bound below 1 + ε is no stiffness");
        }
        for mode in [Mode::Unbounded, Mode::Uniform] {
            assert_eq!(learned_stiffness(mode, &bounds, 0.01), vec![0.0; 3]);
        }
    }
}
