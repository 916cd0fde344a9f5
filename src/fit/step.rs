//! One step of Algorithm 1 (docs/design.md §3.5): at one stage of the
//! schedule, outer iterations of cameras, rotations and one convex solve
//! until the step converges or runs out of iterations.

use super::{
    image_term, relative_change, FitError, FitParams, ImageData, ImageState, Setup, SolveStats,
};
use crate::camera::WeakPerspective;
use crate::mesh::Vec3;
use crate::solve::{Bounds, ConvexProblem, ConvexSolver, Energy, ImageTerm, SolveStatus};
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

    /// At the floor from the first solve: for a step that goes on from a
    /// converging one ([`super::resume`]), where a loose first solve would
    /// undo part of what the last ones did.
    pub(super) fn at_floor_from_start(params: &FitParams) -> Accuracy {
        Accuracy {
            floor: params.final_accuracy(),
            current: params.final_accuracy(),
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
#[derive(Debug, Clone)]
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

/// Runs one step of the schedule at `stage` on `pass`, its solves' accuracy
/// starting at `accuracy`.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_step(
    setup: &Setup,
    stage: &Bounds,
    params: &FitParams,
    camera: &CameraRule,
    solver: &mut dyn ConvexSolver,
    cancel: &AtomicBool,
    pass: &mut PassState,
    mut accuracy: Accuracy,
) -> Result<StepEnd, FitError> {
    let mut previous_energy: Option<f64> = None;
    let mut end = StepEnd {
        iterations: 0,
        stop_reason: StopReason::MaxIter,
        statuses: Vec::new(),
    };
    let outer = params.max_iter.max(1);
    for _ in 0..outer {
        if cancel.load(Ordering::Relaxed) {
            return Err(FitError::Cancelled);
        }
        end.iterations += 1;
        for (k, (state, image)) in pass.states.iter_mut().zip(&setup.images).enumerate() {
            (state.camera, state.weights) = camera(image, k, &state.vertices)?;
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
