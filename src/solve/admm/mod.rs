//! fauna's own solver of the convex problem (DESIGN.md §3.6 `admm`):
//! the alternating direction method of multipliers on the splitting
//! P_ij = A_ij(U_i), Q_ij = A_ij(U_i), with P_ij in the spectral ball
//! {σmax ≤ c_j} and Q_ij in the cone {sym(R_ijᵀQ) ⪰ I/c_j} of
//! [`projection`]: the same feasible set as the SDP (eqn:opt_convex), so
//! both solvers solve the same program.
//!
//! With the objective scaled by N (Σᵢ fᵢ + Nη‖s‖₁), scaled duals W, V and
//! the penalty ρ_j = ρ w_j (the tets' ARAP weights), one iteration is
//! 1. U-step, per image, one solve with the prefactored
//!    (1 + ρ) GᵀWG ⊗ I + λ (positions) + (pin) [`ImageSystem`] (three
//!    n × n systems, one per axis of the camera's frame), targets
//!    (R_ij + ρ B_ij) / (1 + ρ), B_ij = ((P − W) + (Q − V)) / 2;
//! 2. (P, Q, s)-step, per tet over all images, exact: c_j minimises
//!    Nη c + ρ_j/2 Σᵢ dist²(Â_ij + W_ij, ball(c)) + dist²(Ã_ij + V_ij, cone(1/c))
//!    ([`projection::optimal_bound`]; c_j fixed for `Bounds::Fixed`), then P, Q
//!    are the projections, where Â = αA + (1 − α)P and Ã = αA + (1 − α)Q
//!    over-relax A (α = 1: plain ADMM);
//! 3. W += Â − P, V += Ã − Q.
//!
//! The iteration is a fixed-point map of (P, Q, W, V), accelerated by
//! [`anderson`] with the safeguard of Zhang et al. 2019: an extrapolated
//! point whose combined residual is worse than the last plain step's is
//! dropped for that step.
//!
//! It stops when the primal residual ‖A − (P, Q)‖ and the dual residual
//! ρ‖Δ(P, Q)‖ (w-weighted) are below `tolerance` relative to ‖A‖ and ‖ρ(W, V)‖
//! and every tet meets its bound. Fixed bounds are aimed a margin of about
//! the tolerance lower, and one the iterate still overshoots is lowered
//! further, so the returned U meets the caller's c_j to `bound_tolerance`;
//! a learned c_j is finally raised to the distortion the tet has, so every
//! returned bound holds.
//!
//! ρ follows residual balancing in both directions (the sets are convex, so
//! lowering it is as safe as raising it; measured on the `prior` ramp, a ρ
//! that could only grow stayed at the ~5,000 the rigid first step needed
//! and the later steps then hit the iteration limit), refactoring when it
//! changes. The splits, duals and ρ are kept between calls of the same
//! shape: the outer iterations and η steps of a fit change the problem a
//! little, so each solve starts where the last one ended.

pub mod anderson;
pub mod projection;

use super::normal::{ArapLaplacian, ImageSystem};
use super::{Bounds, ConvexProblem, ConvexSolution, ConvexSolver, SolveError};
use crate::mesh::Vec3;
use crate::tet::deform::{distortion, within_bound};
use anderson::Anderson;
use nalgebra::Matrix3;
use projection::{optimal_bound, ConePart, SpectralPart};
use rayon::prelude::*;
use std::time::Instant;

/// The parameters of [`AdmmSolver`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmmSettings {
    /// The initial penalty ρ, relative to the ARAP weight.
    pub rho: f64,
    /// ρ stays within [min_rho, max_rho].
    pub min_rho: f64,
    pub max_rho: f64,
    /// Relative primal and dual residual tolerance.
    pub tolerance: f64,
    /// The largest accepted relative violation of a fixed bound c_j.
    pub bound_tolerance: f64,
    /// Fixed bounds are aimed `bound_margin` · tolerance · c_j lower (by at
    /// most half of c_j − 1): an iterate at residual τ overshoots its set by
    /// about τ, and without the margin most of a `prior` fit's iterations
    /// (70% on one image × 1,567 tets) went to lowering the aims of the few
    /// tets still over their bounds after the residuals were small.
    pub bound_margin: f64,
    pub max_iterations: usize,
    /// Anderson acceleration's memory (0: plain ADMM).
    pub memory: usize,
    /// Over-relaxation α ∈ (0, 2) (1: none).
    pub relaxation: f64,
}

impl Default for AdmmSettings {
    /// The fits' settings: residuals to 1e-4, plain ADMM (measured on
    /// 10 images × 1,567 tets, Anderson's extrapolation cost more time per
    /// iteration than it saved in iterations), over-relaxed by 1.8 (on one
    /// image × 1,567 tets in `prior` mode: 123 iterations per solve, against
    /// 153 at 1.5 and 178 without).
    fn default() -> Self {
        AdmmSettings {
            rho: 10.0,
            min_rho: 1e-2,
            max_rho: 1e6,
            tolerance: 1e-4,
            bound_tolerance: 1e-6,
            bound_margin: 1.0,
            max_iterations: 5000,
            memory: 0,
            relaxation: 1.8,
        }
    }
}

impl AdmmSettings {
    /// Residuals to 1e-6 with Anderson acceleration (memory 6), for
    /// comparisons with the SDP: its slow tail is where extrapolation pays.
    /// Not over-relaxed: with Anderson, α = 1.8 took 1.5–1.8× the
    /// iterations on the parity problems of `tests/convex.rs`.
    pub fn precise() -> AdmmSettings {
        AdmmSettings {
            tolerance: 1e-6,
            max_iterations: 20000,
            memory: 6,
            relaxation: 1.0,
            ..AdmmSettings::default()
        }
    }
}

/// The `admm` solver; keeps its splits between calls (a warm start).
#[derive(Debug, Default, Clone)]
pub struct AdmmSolver {
    pub settings: AdmmSettings,
    /// The caller's accuracy ([`ConvexSolver::relax_to`]), if looser than
    /// `settings.tolerance`.
    relaxed: Option<f64>,
    warm: Option<WarmStart>,
}

impl AdmmSolver {
    pub fn new(settings: AdmmSettings) -> AdmmSolver {
        AdmmSolver {
            settings,
            relaxed: None,
            warm: None,
        }
    }
}

/// One (image, tet)'s split copies P, Q and their scaled duals W, V, and
/// the bases in which their points to project were last decomposed (the
/// right singular vectors, the eigenvectors of sym(RᵀX)): the next
/// decompositions start from them.
#[derive(Debug, Clone, Copy)]
struct Split {
    p: Matrix3<f64>,
    q: Matrix3<f64>,
    dual_p: Matrix3<f64>,
    dual_q: Matrix3<f64>,
    basis_p: Matrix3<f64>,
    basis_q: Matrix3<f64>,
}

/// The ADMM state, tet-major: split (i, j) at j · N + i.
type State = Vec<Split>;

/// The iterate (P, Q, W, V) as one vector, for [`Anderson`].
fn flatten(state: &[Split]) -> Vec<f64> {
    state
        .iter()
        .flat_map(|s| [s.p, s.q, s.dual_p, s.dual_q])
        .flat_map(|m| m.as_slice().to_vec())
        .collect()
}

/// Sets (P, Q, W, V) of `state` from a [`flatten`]ed vector.
fn unflatten_into(values: &[f64], state: &mut [Split]) {
    for (v, split) in values.chunks_exact(36).zip(state) {
        split.p = Matrix3::from_column_slice(&v[0..9]);
        split.q = Matrix3::from_column_slice(&v[9..18]);
        split.dual_p = Matrix3::from_column_slice(&v[18..27]);
        split.dual_q = Matrix3::from_column_slice(&v[27..36]);
    }
}

#[derive(Debug, Clone)]
struct WarmStart {
    /// (tet vertices, tets, images) of the problem the state belongs to.
    shape: (usize, usize, usize),
    rho: f64,
    state: State,
    /// The images' factored systems, refactored for the next cameras.
    systems: Vec<ImageSystem>,
}

/// Sums over one (P, Q)-step for the stopping test.
#[derive(Debug, Clone, Copy, Default)]
struct Residuals {
    /// Σ w (‖A − P‖² + ‖A − Q‖²)
    primal: f64,
    /// Σ w (‖ΔP‖² + ‖ΔQ‖²)
    change: f64,
    /// Σ w ‖A‖²
    size: f64,
    /// Σ w (‖W‖² + ‖V‖²)
    duals: f64,
}

impl std::ops::Add for Residuals {
    type Output = Residuals;
    fn add(self, o: Residuals) -> Residuals {
        Residuals {
            primal: self.primal + o.primal,
            change: self.change + o.change,
            size: self.size + o.size,
            duals: self.duals + o.duals,
        }
    }
}

/// The bounds of a solve: fixed c_j, or learned with floor 1 + ε and
/// penalty Nη per unit of c.
#[derive(Debug, Clone, Copy)]
enum BoundRule<'a> {
    Fixed(&'a [f64]),
    Learned { floor: f64, penalty: f64 },
}

/// One ADMM iteration's output.
struct Step {
    vertices: Vec<Vec<Vec3>>,
    gradients: Vec<Vec<Matrix3<f64>>>,
    sums: Residuals,
}

/// What one iteration needs besides its state.
struct Iteration<'a, 'p> {
    problem: &'a ConvexProblem<'p>,
    systems: Vec<ImageSystem>,
    rho: f64,
    rule: BoundRule<'a>,
    /// The over-relaxation α of the (P, Q)-step.
    relaxation: f64,
}

impl Iteration<'_, '_> {
    /// One ADMM iteration, updating `state` in place; `bounds` are the c_j
    /// of the (P, Q)-step: updated for learned bounds, the aimed-at ones for
    /// fixed.
    fn run(&self, state: &mut [Split], bounds: &mut [f64]) -> Result<Step, SolveError> {
        let (problem, rho) = (self.problem, self.rho);
        let gradient = problem.gradient;
        let (m, images) = (gradient.tets(), problem.images.len());
        // 1. U-step
        let vertices = problem
            .images
            .par_iter()
            .zip(&self.systems)
            .enumerate()
            .map(|(i, (image, system))| {
                let targets: Vec<Matrix3<f64>> = (0..m)
                    .map(|j| {
                        let z = &state[j * images + i];
                        let b = (z.p - z.dual_p + z.q - z.dual_q) * 0.5;
                        (image.rotations[j] + b * rho) / (1.0 + rho)
                    })
                    .collect();
                system.solve(gradient, &targets)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let gradients: Vec<Vec<Matrix3<f64>>> =
            vertices.par_iter().map(|u| gradient.apply(u)).collect();
        // 2.–3. (P, Q, s)-step and dual update, per tet, on the
        // over-relaxed αA + (1 − α)Z (Boyd et al. 2011, §3.4.3); the
        // residual sums are added in tet order, so that ρ, which follows
        // them, and with it the fit do not depend on how rayon split the work
        let alpha = self.relaxation;
        let sums = state
            .par_chunks_mut(images)
            .zip(bounds.par_iter_mut())
            .enumerate()
            .map_init(TetScratch::default, |scratch, (j, (tet, c))| {
                let weight = gradient.weights[j];
                let rotation = |i: usize| &problem.images[i].rotations[j];
                // the smallest c this step may choose
                let floor = match self.rule {
                    BoundRule::Learned { floor, .. } => floor,
                    BoundRule::Fixed(_) => *c,
                };
                scratch.clear();
                for (i, split) in tet.iter().enumerate() {
                    let a = gradients[i][j] * alpha;
                    let xp = a + split.p * (1.0 - alpha) + split.dual_p;
                    let xq = a + split.q * (1.0 - alpha) + split.dual_q;
                    scratch
                        .spectral
                        .push(SpectralPart::of(&xp, floor, &split.basis_p));
                    scratch
                        .cone
                        .push(ConePart::of(&xq, rotation(i), 1.0 / floor, &split.basis_q));
                    scratch.xp.push(xp);
                    scratch.xq.push(xq);
                }
                if let BoundRule::Learned { floor, penalty } = self.rule {
                    *c = optimal_bound(
                        &scratch.spectral,
                        &scratch.cone,
                        rho * weight,
                        penalty,
                        floor,
                    );
                }
                let mut sums = Residuals::default();
                for (i, split) in tet.iter_mut().enumerate() {
                    let a = gradients[i][j];
                    let p = scratch.spectral[i].project(&scratch.xp[i], *c);
                    let q = scratch.cone[i].project(&scratch.xq[i], rotation(i), 1.0 / *c);
                    // W + Â − P, with Â + W the point just projected
                    split.dual_p = scratch.xp[i] - p;
                    split.dual_q = scratch.xq[i] - q;
                    sums = sums
                        + Residuals {
                            primal: weight * ((a - p).norm_squared() + (a - q).norm_squared()),
                            change: weight
                                * ((p - split.p).norm_squared() + (q - split.q).norm_squared()),
                            size: weight * a.norm_squared(),
                            duals: weight
                                * (split.dual_p.norm_squared() + split.dual_q.norm_squared()),
                        };
                    split.p = p;
                    split.q = q;
                    if let Some(basis) = scratch.spectral[i].basis() {
                        split.basis_p = *basis;
                    }
                    if let Some(basis) = scratch.cone[i].basis() {
                        split.basis_q = *basis;
                    }
                }
                sums
            })
            .collect::<Vec<Residuals>>()
            .into_iter()
            .fold(Residuals::default(), |a, b| a + b);
        Ok(Step {
            vertices,
            gradients,
            sums,
        })
    }
}

/// One tet's points to project and their decompositions, over the images;
/// kept per worker thread so the (P, Q)-step allocates nothing per tet.
#[derive(Default)]
struct TetScratch {
    xp: Vec<Matrix3<f64>>,
    xq: Vec<Matrix3<f64>>,
    spectral: Vec<SpectralPart>,
    cone: Vec<ConePart>,
}

impl TetScratch {
    fn clear(&mut self) {
        self.xp.clear();
        self.xq.clear();
        self.spectral.clear();
        self.cone.clear();
    }
}

/// A cold start: P = Q = R_ij, no duals.
fn cold_state(problem: &ConvexProblem) -> State {
    let images = problem.images.len();
    (0..problem.gradient.tets() * images)
        .map(|k| {
            let r = problem.images[k % images].rotations[k / images];
            Split {
                p: r,
                q: r,
                dual_p: Matrix3::zeros(),
                dual_q: Matrix3::zeros(),
                basis_p: Matrix3::identity(),
                basis_q: Matrix3::identity(),
            }
        })
        .collect()
}

impl ConvexSolver for AdmmSolver {
    fn solve(
        &mut self,
        problem: &ConvexProblem,
        start: &[Vec<Vec3>],
    ) -> Result<ConvexSolution, SolveError> {
        // On a worker of rayon's pool, each iteration's parallel loops fork
        // inside the pool instead of being injected into it from outside (a
        // hand-off and a wake-up per loop: 7.5 → 6.4 s on one image × 1,567
        // tets, `prior`).
        rayon::scope(|_| self.solve_in_pool(problem, start))
    }

    fn relax_to(&mut self, accuracy: f64) {
        self.relaxed = Some(accuracy);
    }

    fn reset(&mut self) {
        self.relaxed = None;
        self.warm = None;
    }
}

impl AdmmSolver {
    fn solve_in_pool(
        &mut self,
        problem: &ConvexProblem,
        _start: &[Vec<Vec3>],
    ) -> Result<ConvexSolution, SolveError> {
        let start = Instant::now();
        let gradient = problem.gradient;
        let (n, m, images) = (
            gradient.operator.ncols(),
            gradient.tets(),
            problem.images.len(),
        );
        problem.check_bounded()?;
        let rule = match &problem.bounds {
            Bounds::Fixed(c) => BoundRule::Fixed(c),
            Bounds::Learned { eps, eta } => BoundRule::Learned {
                floor: 1.0 + eps,
                penalty: images as f64 * eta,
            },
            Bounds::None => return Err(SolveError::Unsupported("unbounded problems")),
        };
        let settings = AdmmSettings {
            tolerance: self
                .relaxed
                .map_or(self.settings.tolerance, |t| t.max(self.settings.tolerance)),
            ..self.settings
        };
        let shape = (n, m, images);
        let (rho, mut state, systems) = match self.warm.take() {
            Some(mut warm) if warm.shape == shape => {
                warm.systems
                    .par_iter_mut()
                    .zip(&problem.images)
                    .try_for_each(|(system, image)| {
                        let laplacian = || ArapLaplacian::new(gradient);
                        system.update(laplacian, image, problem.lambda, 1.0 + warm.rho)
                    })?;
                (warm.rho, warm.state, warm.systems)
            }
            _ => {
                let laplacian = ArapLaplacian::new(gradient);
                let systems = problem
                    .images
                    .par_iter()
                    .map(|image| {
                        ImageSystem::new(&laplacian, n, image, problem.lambda, 1.0 + settings.rho)
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                (settings.rho, cold_state(problem), systems)
            }
        };
        let mut iteration = Iteration {
            problem,
            systems,
            rho,
            rule,
            relaxation: settings.relaxation,
        };
        let mut bounds: Vec<f64> = match rule {
            BoundRule::Fixed(c) => c
                .iter()
                .map(|&c| {
                    c - (settings.bound_margin * settings.tolerance * c)
                        .min(0.5 * (c - 1.0))
                        .max(0.0)
                })
                .collect(),
            BoundRule::Learned { floor, .. } => vec![floor; m],
        };
        let mut anderson = Anderson::new(settings.memory);
        // the plain step from the last accepted state, and its combined residual
        let mut fallback: Option<(State, f64)> = None;
        let mut accelerated = false;
        let mut status = "MaxIterations";
        let mut iterations = 0;
        let mut last: Option<Step> = None;
        while iterations < settings.max_iterations.max(1) {
            iterations += 1;
            // the state before this iteration, for the extrapolation
            let previous = (settings.memory > 0).then(|| flatten(&state));
            let step = iteration.run(&mut state, &mut bounds)?;
            let rho = iteration.rho;
            // ‖A − Z‖² + ‖ΔZ‖², non-increasing along plain ADMM (He & Yuan 2015)
            let combined = step.sums.primal + step.sums.change;
            if let (true, Some((plain, best))) = (accelerated, &fallback) {
                if combined > *best {
                    // the extrapolation did worse than plain ADMM: take the plain step
                    state = plain.clone();
                    anderson.reset();
                    accelerated = false;
                    continue;
                }
            }
            let primal = step.sums.primal.sqrt();
            let dual = rho * step.sums.change.sqrt();
            let primal_tol = settings.tolerance * step.sums.size.sqrt();
            let dual_tol =
                settings.tolerance * step.sums.size.sqrt().max(rho * step.sums.duals.sqrt());
            let mut restart = false;
            if primal <= primal_tol && dual <= dual_tol {
                match rule {
                    BoundRule::Learned { .. } => {
                        status = "Solved";
                        last = Some(step);
                        break;
                    }
                    BoundRule::Fixed(c) => {
                        // small residuals, but the iterate may still exceed a
                        // bound slightly: aim those tets a little lower
                        let mut met = true;
                        let slack = 1.0 + settings.bound_tolerance;
                        let over = distortion_over(&step.gradients, c, slack);
                        for ((d, c), aim) in over.iter().zip(c).zip(&mut bounds) {
                            let excess = d.map_or(0.0, |d| d / c - 1.0);
                            if excess > settings.bound_tolerance {
                                met = false;
                                *aim = (*aim / (1.0 + (2.0 * excess).min(0.1))).max(1.0);
                            }
                        }
                        if met {
                            status = "Solved";
                            last = Some(step);
                            break;
                        }
                        restart = true;
                    }
                }
            }
            // residual balancing (Boyd et al. 2011, §3.4.1), every 5 iterations
            let lag = (primal / primal_tol) / (dual / dual_tol).max(1e-300);
            let scale = if lag > 5.0 {
                lag.sqrt().min(10.0).min(settings.max_rho / rho)
            } else if lag < 0.2 {
                lag.sqrt().max(0.1).max(settings.min_rho / rho)
            } else {
                1.0
            };
            if iterations % 5 == 0 && scale != 1.0 {
                for split in &mut state {
                    split.dual_p /= scale;
                    split.dual_q /= scale;
                }
                iteration.rho = rho * scale;
                let kappa = 1.0 + iteration.rho;
                iteration
                    .systems
                    .par_iter_mut()
                    .try_for_each(|system| system.set_kappa(kappa))?;
                restart = true;
            }
            if restart || settings.memory == 0 {
                anderson.reset();
                fallback = None;
                accelerated = false;
            } else if let Some(previous) = previous {
                fallback = Some((state.clone(), combined));
                unflatten_into(&anderson.next(&previous, flatten(&state)), &mut state);
                accelerated = true;
            }
            last = Some(step);
        }
        let step = last.expect("at least one iteration");
        if status == "MaxIterations" {
            let (primal, dual) = (
                step.sums.primal.sqrt(),
                iteration.rho * step.sums.change.sqrt(),
            );
            let scale = 10.0 * settings.tolerance * step.sums.size.sqrt();
            if primal <= scale
                && dual
                    <= scale.max(10.0 * settings.tolerance * iteration.rho * step.sums.duals.sqrt())
            {
                status = "AlmostSolved";
            }
        }
        match rule {
            // every bound holds: c_j ≥ the distortion tet j has in every image
            BoundRule::Learned { .. } => {
                let over = distortion_over(&step.gradients, &bounds, 1.0);
                for (c, d) in bounds.iter_mut().zip(over) {
                    if let Some(d) = d.filter(|d| d.is_finite()) {
                        *c = c.max(d);
                    }
                }
            }
            BoundRule::Fixed(c) => bounds = c.to_vec(),
        }
        self.warm = Some(WarmStart {
            shape,
            rho: iteration.rho,
            state,
            systems: iteration.systems,
        });
        Ok(ConvexSolution {
            vertices: step.vertices,
            bounds: Some(bounds),
            status: status.into(),
            solved: status != "MaxIterations",
            iterations,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

/// Per tet j, nothing when every image's A_ij is within `slack` · c_j, else
/// the max over images of max(σmax, 1/σmin) (∞ for a flip). Only the tets
/// outside are decomposed: on a 1,567-tet `prior` fit, decomposing every
/// tet at every bound check took a quarter of the time.
fn distortion_over(
    gradients: &[Vec<Matrix3<f64>>],
    bounds: &[f64],
    slack: f64,
) -> Vec<Option<f64>> {
    bounds
        .par_iter()
        .enumerate()
        .map(|(j, &c)| {
            if gradients.iter().all(|a| within_bound(&a[j], c * slack)) {
                return None;
            }
            Some(
                gradients
                    .iter()
                    .map(|a| {
                        if a[j].determinant() <= 0.0 {
                            f64::INFINITY
                        } else {
                            distortion(&a[j])
                        }
                    })
                    .fold(0.0, f64::max),
            )
        })
        .collect()
}
