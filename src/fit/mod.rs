//! Algorithm 1 of the paper: block-coordinate descent over cameras, rotations
//! and the convex problem, along an annealed schedule (DESIGN.md §3.4–3.5).

pub mod output;
pub mod robust;

use crate::annotations::Annotations;
use crate::camera::fit::{fit_weak_perspective, CameraError, CameraFitOptions};
use crate::camera::WeakPerspective;
use crate::mesh::Vec3;
use crate::prepare::PreparedTemplate;
use crate::solve::unbounded::LeastSquaresSolver;
use crate::solve::{
    stiffness, Bounds, ClickTerm, ConvexProblem, ConvexSolver, Energy, ImageTerm, SolveError,
    SolverKind,
};
use crate::tet::deform::{closest_rotation, distortion as tet_distortion, DeformationGradient};
use crate::tet::embed::{apply_row, MlsRow};
use nalgebra::{Matrix2x3, Matrix3, Rotation3, Vector2};
use robust::ClickVerdict;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use thiserror::Error;

/// The four modes of §5–6 (DESIGN.md §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// ARAP and positions only.
    Unbounded,
    /// One bound c for all tets, from 1.01 to 2 in `steps` linear steps.
    Uniform,
    /// Learned stiffness s, η from `eta_max` to `eta_min` in log steps.
    Proposed,
    /// s fixed from a stored prior; bounds ramp from 1.01 to the prior's c.
    Prior,
}

impl Mode {
    pub const ALL: [Mode; 4] = [Mode::Unbounded, Mode::Uniform, Mode::Proposed, Mode::Prior];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Unbounded => "unbounded",
            Mode::Uniform => "uniform",
            Mode::Proposed => "proposed",
            Mode::Prior => "prior",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;

    fn from_str(text: &str) -> Result<Mode, String> {
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == text)
            .ok_or_else(|| {
                format!("unknown mode {text:?}: expected unbounded, uniform, proposed or prior")
            })
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The parameters of a fit (defaults: DESIGN.md §3.3–3.5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitParams {
    pub eps: f64,
    /// The weight of the clicks; 30 rather than DESIGN.md's 10: the
    /// calibration study (docs/calibration.md).
    pub lambda: f64,
    pub eta_max: f64,
    pub eta_min: f64,
    /// Steps of the schedule (η, or the bound for `uniform`/`prior`).
    pub steps: usize,
    /// Outer iterations per step.
    pub max_iter: usize,
    /// Stop a step when the relative change of U or of the energy is below this.
    pub tolerance: f64,
    /// The last bound of the `uniform` schedule.
    pub uniform_max: f64,
    /// Force αx = αy in the cameras.
    pub square_pixels: bool,
    /// Find the wrong clicks and leave them out of the fit ([`robust`]);
    /// off, every click counts fully.
    #[serde(default = "robust_by_default")]
    pub robust: bool,
}

fn robust_by_default() -> bool {
    FitParams::default().robust
}

impl FitParams {
    fn camera_options(&self) -> CameraFitOptions {
        CameraFitOptions {
            square_pixels: self.square_pixels,
        }
    }
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            eps: 0.01,
            lambda: 30.0,
            eta_max: 0.5,
            eta_min: 0.05,
            steps: 10,
            max_iter: 10,
            tolerance: 1e-3,
            uniform_max: 2.0,
            square_pixels: false,
            robust: true,
        }
    }
}

impl FitParams {
    /// The accuracy of a step's last solve: a tenth of the outer tolerance
    /// (a step starts at ten times the tolerance and tightens to this).
    pub fn final_accuracy(&self) -> f64 {
        0.1 * self.tolerance
    }
}

/// Summary statistics of s (DESIGN.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StiffnessSummary {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
    pub nonzero: usize,
}

/// One progress record per schedule step (DESIGN.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProgressRecord {
    pub step: usize,
    pub of: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta: Option<f64>,
    /// The uniform bound, or the largest prior bound, of this step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bound: Option<f64>,
    pub iterations: usize,
    /// `converged`, `max_iter` or `cancelled`.
    pub stop_reason: String,
    pub energy: Energy,
    /// Mean over images of the cameras' reprojection RMSE, pixels.
    pub reprojection_rmse_px: f64,
    /// max over images and tets of max(σmax(A), 1/σmin(A)).
    pub max_distortion: f64,
    /// max over images and tets of that distortion over the tet's bound.
    pub max_distortion_over_bound: f64,
    /// Tets with det A ≤ 0, over all images.
    pub flipped_tets: usize,
    /// Suspect clicks after this step, over all images ([`robust`]).
    pub suspect_clicks: usize,
    pub stiffness: StiffnessSummary,
    /// The solver statuses of this step's solves, deduplicated.
    pub solver_status: String,
    pub seconds: f64,
}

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
    pub solver_statuses: Vec<String>,
    /// Every convex solve, in order.
    pub solves: Vec<SolveStats>,
    pub seconds: f64,
}

/// One convex solve of a fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    pub status: String,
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
    #[error("image {image}: {message}")]
    Image { image: String, message: String },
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

/// Pixel ↔ normalised-image coordinates of one image (DESIGN.md §3.3):
/// y flipped to Cartesian, centred, mean distance to the centroid √2.
#[derive(Debug, Clone, Copy)]
struct ImageFrame {
    centre: Vector2<f64>,
    scale: f64,
}

impl ImageFrame {
    fn of(pixels: &[[f64; 2]]) -> ImageFrame {
        let n = pixels.len().max(1) as f64;
        let centre = pixels
            .iter()
            .fold(Vector2::zeros(), |acc, p| acc + Vector2::new(p[0], p[1]))
            / n;
        let mean = pixels
            .iter()
            .map(|p| (Vector2::new(p[0], p[1]) - centre).norm())
            .sum::<f64>()
            / n;
        ImageFrame {
            centre,
            scale: if mean > 0.0 { 2f64.sqrt() / mean } else { 1.0 },
        }
    }

    fn normalise(&self, p: &[f64; 2]) -> Vector2<f64> {
        Vector2::new(p[0] - self.centre.x, -(p[1] - self.centre.y)) * self.scale
    }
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
            e => FitError::Image {
                image: self.id.clone(),
                message: e.to_string(),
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

/// The convex solver of `mode` and its name for reports: the sparse
/// least-squares solver for `unbounded`, otherwise `kind`'s.
pub fn solver_for(
    mode: Mode,
    kind: SolverKind,
) -> Result<(Box<dyn ConvexSolver + Send>, &'static str), SolveError> {
    match mode {
        Mode::Unbounded => Ok((Box::new(LeastSquaresSolver), "sparse-cholesky")),
        _ => Ok((kind.bounded_solver()?, kind.name())),
    }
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
        robust::kept_clicks(&setup, &pass.states)?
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
        Weighting::Fixed(&weights),
        solver,
        progress,
        cancel,
    )?;
    if job.params.robust {
        for (state, image) in pass.states.iter().zip(&setup.images) {
            robust::check_agreement(image, state, job.params)?;
        }
    }
    let template = setup.template;
    let norm = template.normalization;
    let images = pass
        .states
        .iter()
        .zip(&setup.images)
        .map(|(state, image)| {
            let tet_vertices: Vec<Vec3> = state.vertices.iter().map(|v| norm.invert(v)).collect();
            let camera = pixel_camera(&state.camera, image, template);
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
        bounds: pass.bounds,
        energy: pass.energy,
        records: pass.records,
        solver_statuses: pass.statuses,
        solves: pass.solves,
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
#[derive(Debug, Clone, Copy)]
enum Weighting<'w> {
    /// Reweighted at every outer iteration ([`robust::robust_camera`]).
    Robust,
    /// Fixed per image and click (1 counts fully, 0 leaves a click out),
    /// with the least-squares camera of the clicks that count.
    Fixed(&'w [Vec<f64>]),
}

/// The end of one pass over a schedule.
struct Pass {
    states: Vec<ImageState>,
    bounds: Vec<f64>,
    energy: Energy,
    records: Vec<ProgressRecord>,
    statuses: Vec<String>,
    solves: Vec<SolveStats>,
}

/// Algorithm 1 over `schedule` from the rest pose: per step, up to
/// `params.max_iter` outer iterations of cameras, rotations and one convex
/// solve, until the relative change of U or of the energy is below
/// `params.tolerance`.
fn run_pass(
    setup: &Setup,
    schedule: &[Bounds],
    params: &FitParams,
    weighting: Weighting,
    solver: &mut dyn ConvexSolver,
    progress: &mut dyn FnMut(&ProgressRecord),
    cancel: &AtomicBool,
) -> Result<Pass, FitError> {
    let Setup {
        template,
        mode,
        rest,
        gradient,
        images,
        pin,
    } = setup;
    let (template, mode, pin) = (*template, *mode, *pin);
    let m = setup.tets();
    let camera = |image: &ImageData, k: usize, vertices: &[Vec3], progress: f64| match weighting {
        Weighting::Robust => robust::robust_camera(image, vertices, params, progress),
        Weighting::Fixed(weights) => fit_camera(image, vertices, &weights[k], params),
    };
    let mut states: Vec<ImageState> = images
        .iter()
        .enumerate()
        .map(|(k, image)| {
            let (camera, weights) = camera(image, k, rest, 0.0)?;
            Ok(ImageState {
                vertices: rest.clone(),
                camera,
                weights,
            })
        })
        .collect::<Result<_, FitError>>()?;
    let mut bounds = vec![1.0 + params.eps; m];
    let mut records = Vec::new();
    let mut statuses: Vec<String> = Vec::new();
    let mut solves = Vec::new();
    let mut energy = Energy {
        deform: 0.0,
        position: 0.0,
        stiffness: 0.0,
        total: 0.0,
    };
    for (step, stage) in schedule.iter().enumerate() {
        let step_start = Instant::now();
        // how far along the schedule: the robust weights' scale follows it
        let along = step as f64 / (schedule.len().max(2) - 1) as f64;
        let mut previous_energy: Option<f64> = None;
        let mut stop_reason = "max_iter";
        let mut iterations = 0;
        let mut step_statuses: Vec<String> = Vec::new();
        // Inexact solves: a step starts loose and asks each solve for a tenth
        // of the change the last outer iteration made, never looser than
        // the solve before (a tight solve after a loose one mostly undoes
        // the loose one's error, which looks like progress), down to
        // `final_accuracy`; it ends only after a solve at that floor
        // (converged, or its last outer iteration).
        let (floor, loosest) = (params.final_accuracy(), 10.0 * params.tolerance);
        let mut accuracy = loosest;
        let outer = params.max_iter.max(1);
        for _ in 0..outer {
            if cancel.load(Ordering::Relaxed) {
                return Err(FitError::Cancelled);
            }
            iterations += 1;
            for (k, (state, image)) in states.iter_mut().zip(images).enumerate() {
                (state.camera, state.weights) = camera(image, k, &state.vertices, along)?;
            }
            let terms: Vec<ImageTerm> = states
                .iter()
                .zip(images)
                .map(|(state, image)| image_term(state, image, gradient, pin))
                .collect();
            let problem = ConvexProblem {
                gradient,
                images: terms,
                lambda: params.lambda,
                bounds: stage.clone(),
            };
            let current: Vec<Vec<Vec3>> = states.iter().map(|s| s.vertices.clone()).collect();
            if iterations == outer {
                accuracy = floor;
            }
            solver.relax_to(accuracy);
            let solution = solver.solve(&problem, &current)?;
            solves.push(SolveStats {
                status: solution.status.clone(),
                iterations: solution.iterations,
                seconds: solution.seconds,
            });
            if !step_statuses.contains(&solution.status) {
                step_statuses.push(solution.status.clone());
            }
            if let Some(c) = &solution.bounds {
                bounds.clone_from(c);
            } else if let Bounds::Fixed(c) = stage {
                bounds.clone_from(c);
            }
            let change = relative_change(&current, &solution.vertices);
            energy = problem.energy(&solution.vertices, Some(&bounds));
            for (state, u) in states.iter_mut().zip(solution.vertices) {
                state.vertices = u;
            }
            let energy_change = previous_energy.map_or(f64::INFINITY, |e| {
                (energy.total - e).abs() / e.abs().max(1e-12)
            });
            previous_energy = Some(energy.total);
            if (change < params.tolerance || energy_change < params.tolerance) && accuracy <= floor
            {
                stop_reason = "converged";
                break;
            }
            accuracy = (0.1 * change.min(energy_change)).clamp(floor, accuracy);
        }
        for s in &step_statuses {
            if !statuses.contains(s) {
                statuses.push(s.clone());
            }
        }
        let distortion = distortion(gradient, &states, &bounds, mode, params.eps);
        let views: Vec<PixelView> = states
            .iter()
            .zip(images)
            .map(|(state, image)| PixelView::of(state, image, template))
            .collect();
        let suspect_clicks = states
            .iter()
            .zip(images)
            .zip(&views)
            .flat_map(|((state, image), view)| {
                robust::verdicts(image, &view.camera, &view.points, &state.weights)
            })
            .filter(|v| v.suspect)
            .count();
        let record = ProgressRecord {
            step: step + 1,
            of: schedule.len(),
            eta: match stage {
                Bounds::Learned { eta, .. } => Some(*eta),
                _ => None,
            },
            bound: match stage {
                Bounds::Fixed(c) => Some(c.iter().copied().fold(0.0, f64::max)),
                _ => None,
            },
            iterations,
            stop_reason: stop_reason.into(),
            energy,
            reprojection_rmse_px: views
                .iter()
                .zip(images)
                .map(|(view, image)| view.camera.reprojection_rmse(&view.points, &image.pixels))
                .sum::<f64>()
                / states.len().max(1) as f64,
            max_distortion: distortion.max,
            max_distortion_over_bound: distortion.max_over_bound,
            flipped_tets: distortion.flipped,
            suspect_clicks,
            stiffness: summary(mode, &bounds, params.eps),
            solver_status: step_statuses.join(","),
            seconds: step_start.elapsed().as_secs_f64(),
        };
        progress(&record);
        records.push(record);
    }
    Ok(Pass {
        states,
        bounds,
        energy,
        records,
        statuses,
        solves,
    })
}

/// The bounds of every schedule step (DESIGN.md §3.4).
fn schedule(
    mode: Mode,
    prior: Option<&[f64]>,
    params: &FitParams,
    tets: usize,
) -> Result<Vec<Bounds>, FitError> {
    let steps = params.steps.max(1);
    let t = |k: usize| {
        if steps == 1 {
            1.0
        } else {
            k as f64 / (steps - 1) as f64
        }
    };
    Ok(match mode {
        Mode::Unbounded => vec![Bounds::None],
        Mode::Uniform => (0..steps)
            .map(|k| Bounds::Fixed(vec![1.01 + (params.uniform_max - 1.01) * t(k); tets]))
            .collect(),
        Mode::Proposed => (0..steps)
            .map(|k| Bounds::Learned {
                eps: params.eps,
                eta: params.eta_max * (params.eta_min / params.eta_max).powf(t(k)),
            })
            .collect(),
        Mode::Prior => {
            let prior = prior.ok_or(FitError::MissingPrior)?;
            (0..steps)
                .map(|k| {
                    Bounds::Fixed(
                        prior
                            .iter()
                            .map(|&c| 1.01 + (c.max(1.01) - 1.01) * t(k))
                            .collect(),
                    )
                })
                .collect()
        }
    })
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

/// The least-squares camera (DESIGN.md §3.2) of the clicks of `image`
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

/// The camera mapping template units to pixels of the normalised camera
/// `normalised` of `image`.
fn pixel_camera(
    normalised: &WeakPerspective,
    image: &ImageData,
    template: &PreparedTemplate,
) -> WeakPerspective {
    // With X_n = s₃ (X − c₃) and p = c₂ + F q / S, F = diag(1, −1):
    // rows r₁ and −r₂ (completed by −r₃: a proper rotation), scales α s₃ / S.
    let norm = template.normalization;
    let (s3, s2) = (norm.scale, image.frame.scale);
    let m = normalised.rotation.matrix();
    let flip = Matrix3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0));
    let centre = [0, 1].map(|k| normalised.scale[k] * s3 * m.row(k).transpose().dot(&norm.center));
    WeakPerspective {
        scale: [0, 1].map(|k| normalised.scale[k] * s3 / s2),
        rotation: Rotation3::from_matrix_unchecked(flip * m),
        translation: [
            image.frame.centre.x + (normalised.translation[0] - centre[0]) / s2,
            image.frame.centre.y - (normalised.translation[1] - centre[1]) / s2,
        ],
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
            camera: pixel_camera(&state.camera, image, template),
            points: image.points(&template_units),
        }
    }
}

struct Distortion {
    max: f64,
    max_over_bound: f64,
    flipped: usize,
}

/// max(σmax, 1/σmin) of every A_ij against its bound, and the flips.
fn distortion(
    gradient: &DeformationGradient,
    states: &[ImageState],
    bounds: &[f64],
    mode: Mode,
    eps: f64,
) -> Distortion {
    let mut d = Distortion {
        max: 0.0,
        max_over_bound: 0.0,
        flipped: 0,
    };
    for state in states {
        for (j, a) in gradient.apply(&state.vertices).iter().enumerate() {
            if a.determinant() <= 0.0 {
                d.flipped += 1;
            }
            let value = tet_distortion(a);
            let bound = if mode == Mode::Unbounded {
                1.0 + eps
            } else {
                bounds[j]
            };
            d.max = d.max.max(value);
            d.max_over_bound = d.max_over_bound.max(value / bound);
        }
    }
    d
}

/// The stiffness a mode has: s from the bounds for `proposed` and `prior`,
/// none for `unbounded` and `uniform`.
fn learned_stiffness(mode: Mode, bounds: &[f64], eps: f64) -> Vec<f64> {
    match mode {
        Mode::Proposed | Mode::Prior => stiffness(bounds, eps),
        Mode::Unbounded | Mode::Uniform => vec![0.0; bounds.len()],
    }
}

fn summary(mode: Mode, bounds: &[f64], eps: f64) -> StiffnessSummary {
    let s = learned_stiffness(mode, bounds, eps);
    StiffnessSummary {
        min: s.iter().copied().reduce(f64::min).unwrap_or(0.0),
        mean: s.iter().sum::<f64>() / s.len().max(1) as f64,
        max: s.iter().copied().fold(0.0, f64::max),
        nonzero: s.iter().filter(|&&x| x > 1e-6).count(),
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
