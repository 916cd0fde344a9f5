//! One step of Algorithm 1 (docs/design.md §3.5): at one stage of the
//! schedule, outer iterations of cameras, rotations and one convex solve
//! until the step converges or runs out of iterations.
//!
//! Two things make the loop converge in fewer iterations than plain
//! block-coordinate descent: continuation ([`continued`]) and the cameras'
//! over-relaxation ([`CameraRelaxation`]).

use super::{
    image_term, relative_change, FitError, FitParams, ImageData, ImageState, Setup, SolveStats,
};
use crate::camera::WeakPerspective;
use crate::mesh::Vec3;
use crate::solve::{Bounds, ConvexProblem, ConvexSolver, Energy, ImageTerm, SolveStatus};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// Why a step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// U or the energy changed by less than the tolerance, after a solve
    /// at the final accuracy.
    Converged,
    /// `max_iter` outer iterations ran.
    MaxIter,
}

/// The accuracy asked of each convex solve of a step (inexact solves).
///
/// A step starts loose (ten times the tolerance) and asks each solve for a
/// tenth of the change the last outer iteration made, never looser than the
/// solve before (a tight solve after a loose one mostly undoes the loose
/// one's error, which looks like progress), down to the final accuracy
/// ([`FitParams::final_accuracy`]); the step's last outer iteration always
/// solves at that floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Accuracy {
    floor: f64,
    current: f64,
}

impl Accuracy {
    pub(super) fn start(params: &FitParams) -> Accuracy {
        Accuracy {
            floor: params.final_accuracy(),
            current: 10.0 * params.tolerance,
        }
    }

    /// The accuracy of the next solve; `last` for the step's last outer
    /// iteration.
    pub(super) fn next(&mut self, last: bool) -> f64 {
        if last {
            self.current = self.floor;
        }
        self.current
    }

    /// After an outer iteration that changed U and the energy by these
    /// relative amounts.
    pub(super) fn follow(&mut self, change: f64, energy_change: f64) {
        self.current = (0.1 * change.min(energy_change)).clamp(self.floor, self.current);
    }

    /// The step may end only after a solve at the floor.
    pub(super) fn at_floor(&self) -> bool {
        self.current <= self.floor
    }
}

/// Continuation: the parameters of one step of a schedule of several. The
/// steps before the last only carry the state toward the final bounds, so
/// they stop at ten times the tolerance; the last one runs to the
/// tolerance, with up to three times `max_iter` outer iterations.
pub(super) fn continued(params: &FitParams, last: bool) -> FitParams {
    if last {
        FitParams {
            max_iter: params.max_iter.saturating_mul(LAST_STEP_ITERATIONS),
            ..*params
        }
    } else {
        FitParams {
            tolerance: params.tolerance * EARLY_STEP_TOLERANCE,
            ..*params
        }
    }
}

/// The last step's outer iterations, in units of `max_iter`.
const LAST_STEP_ITERATIONS: usize = 3;
/// The tolerance of the steps before the last, in units of `tolerance`.
const EARLY_STEP_TOLERANCE: f64 = 10.0;

/// Over-relaxation of the cameras. Alternating the cameras and the shape
/// crawls along a shallow valley, where a small turn of a camera trades
/// against a bend of the animal and each alternation goes only a fraction
/// of the way. So each refitted camera is taken ω times as far from the
/// camera of the last solve as the fit moved it (along the rotation's
/// geodesic, the scales' logarithm and the translation; at most
/// [`MAX_TURN`] and a factor [`MAX_SCALING`] per iteration). A step starts
/// at ω = [`OVER_RELAXATION`]; from its first outer iteration that raises
/// the energy to its end, ω = 1, plain block-coordinate descent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct CameraRelaxation {
    omega: f64,
}

/// ω at the start of a step.
const OVER_RELAXATION: f64 = 3.0;
/// The largest turn of an over-relaxed camera per iteration, radians.
const MAX_TURN: f64 = 0.2;
/// The largest factor on an over-relaxed camera's scales per iteration.
const MAX_SCALING: f64 = 1.25;

impl CameraRelaxation {
    pub(super) fn start() -> CameraRelaxation {
        CameraRelaxation {
            omega: OVER_RELAXATION,
        }
    }

    /// The camera of the next solve, from the one of the last solve and
    /// the one fitted since.
    pub(super) fn apply(
        &self,
        last: &WeakPerspective,
        fitted: &WeakPerspective,
    ) -> WeakPerspective {
        if self.omega == 1.0 {
            return *fitted;
        }
        // through the quaternion: the rotation's own angle is NaN for a
        // product a rounding error away from the identity
        let step =
            UnitQuaternion::from_rotation_matrix(&(fitted.rotation * last.rotation.inverse()));
        let turn = step.scaled_axis() * self.omega;
        let turn = turn * (MAX_TURN / turn.norm().max(MAX_TURN));
        WeakPerspective {
            scale: [0, 1].map(|i| {
                let factor = (fitted.scale[i] / last.scale[i]).powf(self.omega);
                last.scale[i] * factor.clamp(1.0 / MAX_SCALING, MAX_SCALING)
            }),
            rotation: UnitQuaternion::new(turn).to_rotation_matrix() * last.rotation,
            translation: [0, 1].map(|i| {
                last.translation[i] + self.omega * (fitted.translation[i] - last.translation[i])
            }),
        }
    }

    /// After an outer iteration that did or did not raise the energy.
    pub(super) fn follow(&mut self, energy_rose: bool) {
        if energy_rose {
            self.omega = 1.0;
        }
    }
}

/// The stop rule of a step: the relative change of U or of the energy is
/// below the tolerance, and the solve was at the final accuracy.
pub(super) fn converged(
    change: f64,
    energy_change: f64,
    tolerance: f64,
    accuracy: &Accuracy,
) -> bool {
    (change < tolerance || energy_change < tolerance) && accuracy.at_floor()
}

/// |E − E_before| / |E_before|, infinite for the first iteration.
pub(super) fn energy_change(before: Option<f64>, now: f64) -> f64 {
    before.map_or(f64::INFINITY, |e| (now - e).abs() / e.abs().max(1e-12))
}

/// The camera of image `k` and its clicks' weights for the tet vertices given.
pub(super) type CameraRule<'c> =
    dyn Fn(&ImageData, usize, &[Vec3]) -> Result<(WeakPerspective, Vec<f64>), FitError> + 'c;

/// What a pass carries from step to step.
pub(super) struct PassState {
    pub states: Vec<ImageState>,
    /// c_j of the last solve.
    pub bounds: Vec<f64>,
    pub energy: Energy,
    /// Every convex solve, in order.
    pub solves: Vec<SolveStats>,
}

/// How a step ended.
pub(super) struct StepEnd {
    pub iterations: usize,
    pub stop_reason: StopReason,
    /// The solver statuses of the step's solves, deduplicated, in order.
    pub statuses: Vec<SolveStatus>,
}

/// Runs one step of the schedule at `stage` on `pass`.
pub(super) fn run_step(
    setup: &Setup,
    stage: &Bounds,
    params: &FitParams,
    camera: &CameraRule,
    solver: &mut dyn ConvexSolver,
    cancel: &AtomicBool,
    pass: &mut PassState,
) -> Result<StepEnd, FitError> {
    let mut previous_energy: Option<f64> = None;
    let mut end = StepEnd {
        iterations: 0,
        stop_reason: StopReason::MaxIter,
        statuses: Vec::new(),
    };
    let mut accuracy = Accuracy::start(params);
    let mut relaxation = CameraRelaxation::start();
    let outer = params.max_iter.max(1);
    for _ in 0..outer {
        if cancel.load(Ordering::Relaxed) {
            return Err(FitError::Cancelled);
        }
        end.iterations += 1;
        for (k, (state, image)) in pass.states.iter_mut().zip(&setup.images).enumerate() {
            let fitted;
            (fitted, state.weights) = camera(image, k, &state.vertices)?;
            state.camera = relaxation.apply(&state.camera, &fitted);
        }
        let terms: Vec<ImageTerm> = pass
            .states
            .iter()
            .zip(&setup.images)
            .map(|(state, image)| image_term(state, image, &setup.gradient, setup.pin))
            .collect();
        let problem = ConvexProblem {
            gradient: &setup.gradient,
            images: terms,
            lambda: params.lambda,
            bounds: stage.clone(),
        };
        let current: Vec<Vec<Vec3>> = pass.states.iter().map(|s| s.vertices.clone()).collect();
        solver.relax_to(accuracy.next(end.iterations == outer));
        let solution = solver.solve(&problem, &current)?;
        pass.solves.push(SolveStats {
            status: solution.status,
            iterations: solution.iterations,
            seconds: solution.seconds,
        });
        if !end.statuses.contains(&solution.status) {
            end.statuses.push(solution.status);
        }
        if let Some(c) = &solution.bounds {
            pass.bounds.clone_from(c);
        } else if let Bounds::Fixed(c) = stage {
            pass.bounds.clone_from(c);
        }
        let change = relative_change(&current, &solution.vertices);
        pass.energy = problem.energy(&solution.vertices, Some(&pass.bounds));
        for (state, u) in pass.states.iter_mut().zip(solution.vertices) {
            state.vertices = u;
        }
        relaxation.follow(previous_energy.is_some_and(|e| pass.energy.total > e));
        let energy_change = energy_change(previous_energy, pass.energy.total);
        previous_energy = Some(pass.energy.total);
        if converged(change, energy_change, params.tolerance, &accuracy) {
            end.stop_reason = StopReason::Converged;
            break;
        }
        accuracy.follow(change, energy_change);
    }
    Ok(end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn params() -> FitParams {
        FitParams {
            tolerance: 1e-3,
            ..FitParams::default()
        }
    }

    #[test]
    fn a_step_starts_loose_and_tightens_with_the_change() {
        let mut a = Accuracy::start(&params());
        assert_eq!(a.next(false), 1e-2);
        a.follow(0.05, 0.02); // a tenth of the smaller change: 2e-3
        assert!((a.next(false) - 2e-3).abs() < 1e-15);
        a.follow(0.5, 0.5); // a bigger change never loosens it
        assert!((a.next(false) - 2e-3).abs() < 1e-15);
        a.follow(1e-6, 1e-6); // never below the floor
        assert!((a.next(false) - 1e-4).abs() < 1e-15);
        assert!(a.at_floor());
    }

    #[test]
    fn the_last_iteration_solves_at_the_floor() {
        let mut a = Accuracy::start(&params());
        assert!(!a.at_floor());
        assert!((a.next(true) - params().final_accuracy()).abs() < 1e-18);
        assert!(a.at_floor());
    }

    #[test]
    fn a_step_converges_only_on_a_small_change_at_the_floor() {
        let p = params();
        let loose = Accuracy::start(&p);
        let mut tight = Accuracy::start(&p);
        tight.next(true);
        // small change of U, or of the energy, at the floor: converged
        assert!(converged(1e-4, 1.0, p.tolerance, &tight));
        assert!(converged(1.0, 1e-4, p.tolerance, &tight));
        // both large: not
        assert!(!converged(1e-2, 1e-2, p.tolerance, &tight));
        // small, but the solve was loose: not yet
        assert!(!converged(1e-4, 1e-4, p.tolerance, &loose));
        // the tolerance is strict
        assert!(!converged(p.tolerance, p.tolerance, p.tolerance, &tight));
    }

    #[test]
    fn continuation_loosens_the_early_steps_and_lengthens_the_last() {
        let p = params();
        let early = continued(&p, false);
        assert_eq!((early.tolerance, early.max_iter), (1e-2, p.max_iter));
        let last = continued(&p, true);
        assert_eq!(
            (last.tolerance, last.max_iter),
            (p.tolerance, 3 * p.max_iter)
        );
    }

    fn camera(angle: f64, scale: f64, tx: f64) -> WeakPerspective {
        WeakPerspective {
            scale: [scale, 2.0 * scale],
            rotation: Rotation3::from_axis_angle(&Vec3::y_axis(), angle),
            translation: [tx, -tx],
        }
    }

    #[test]
    fn an_over_relaxed_camera_goes_three_times_as_far_within_its_limits() {
        let relaxation = CameraRelaxation::start();
        let last = camera(0.1, 1.0, 0.0);
        let next = relaxation.apply(&last, &camera(0.11, 1.01, 0.5));
        assert!((next.rotation.angle_to(&camera(0.13, 1.0, 0.0).rotation)).abs() < 1e-12);
        assert!((next.scale[0] - 1.01f64.powi(3)).abs() < 1e-12);
        assert!((next.scale[1] - 2.0 * 1.01f64.powi(3)).abs() < 1e-12);
        assert_eq!(next.translation, [1.5, -1.5]);
        // a large move is cut to the limits
        let far = relaxation.apply(&last, &camera(0.5, 2.0, 0.0));
        assert!((far.rotation.angle_to(&last.rotation) - MAX_TURN).abs() < 1e-12);
        assert!((far.scale[0] - MAX_SCALING).abs() < 1e-12);
        let near = relaxation.apply(&last, &camera(0.1, 0.5, 0.0));
        assert!((near.scale[0] - 1.0 / MAX_SCALING).abs() < 1e-12);
    }

    #[test]
    fn the_relaxation_ends_with_the_first_rise_of_the_energy() {
        let mut relaxation = CameraRelaxation::start();
        let (last, fitted) = (camera(0.1, 1.0, 0.0), camera(0.12, 1.1, 0.3));
        relaxation.follow(false);
        assert_ne!(relaxation.apply(&last, &fitted), fitted);
        relaxation.follow(true);
        assert_eq!(relaxation.apply(&last, &fitted), fitted);
        relaxation.follow(false); // for the rest of the step
        assert_eq!(relaxation.apply(&last, &fitted), fitted);
    }

    #[test]
    fn the_first_iteration_has_no_energy_change() {
        assert_eq!(energy_change(None, 3.0), f64::INFINITY);
        assert!((energy_change(Some(2.0), 1.5) - 0.25).abs() < 1e-15);
        assert!(energy_change(Some(0.0), 0.0).abs() < 1e-15);
    }

    #[test]
    fn stop_reasons_serialise_as_before() {
        assert_eq!(
            serde_json::to_string(&StopReason::MaxIter).unwrap(),
            "\"max_iter\""
        );
        assert_eq!(
            serde_json::to_string(&StopReason::Converged).unwrap(),
            "\"converged\""
        );
    }
}
