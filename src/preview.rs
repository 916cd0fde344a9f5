//! The live preview (issue 21): one image's `prior` fit (Algorithm 1 with
//! fixed bounds) on a coarse tet mesh kept for previews and a short
//! schedule, fast enough to answer while a user is still clicking.
//!
//! The problem is the `prior` fit's, from the rest pose as that fit starts;
//! only its size and its stopping differ. A prior learned on the template's
//! own tet mesh is carried to the coarse one by [`coarse_bounds`].
//!
//! A preview of new clicks does not start from the previous one's
//! deformation. Measured (EXPERIMENTS.md), previews warm-started that way
//! drift: after a user's clicks from 6 to 35 they ended 0.3–1.5% of the
//! diagonal from the full `prior` fit of the same clicks, a preview from
//! rest 0.06–0.5%. What goes on warm is the same clicks' fit: [`refine`]
//! runs more iterations of its last step from where it stopped, with the
//! solver's state, towards where the full fit's last step ends.

use crate::annotations::{AnnotatedImage, Annotations, VERSION};
use crate::fit::output::{PriorError, StiffnessFile};
use crate::fit::{
    fit_resumable, resume, FitError, FitJob, FitParams, FitResult, Mode, ResumePoint,
};
use crate::mesh::Vec3;
use crate::prepare::{PrepareParams, PreparedTemplate};
use crate::solve::admm::{AdmmSettings, AdmmSolver};
use crate::spatial::PointGrid;
use crate::tet::TetMesh;
use std::sync::atomic::AtomicBool;

/// The coarse tet mesh's target size: a few hundred tets (measured against
/// 300: EXPERIMENTS.md).
pub const PREVIEW_TARGET_TETS: usize = 200;
/// The most clicks a preview takes: it answers at once, and the robust
/// fit's tests between clicks grow with their square.
pub const MAX_CLICKS: usize = 500;
/// Schedule steps (the bounds ramp from 1.01 to the prior's, as in a
/// `prior` fit).
const STEPS: usize = 3;
/// Outer iterations per step.
const MAX_ITER: usize = 4;
/// ADMM iterations per convex solve at most: under near-rigid bounds and
/// large residuals ADMM crawls, and a preview must answer.
const ADMM_ITERATIONS: usize = 300;
/// The outer loop's relative tolerance.
const TOLERANCE: f64 = 1e-2;
/// Outer iterations of one refinement ([`refine`]), at the full fit's
/// tolerance.
const REFINE_ITERATIONS: usize = 4;

/// How the coarse tet mesh of a template prepared with `seed` is prepared.
pub fn prepare_params(seed: u64) -> PrepareParams {
    PrepareParams {
        target_tets: PREVIEW_TARGET_TETS,
        seed,
    }
}

/// The preview's fit parameters: the fit's defaults with a short schedule.
pub fn params() -> FitParams {
    FitParams {
        steps: STEPS,
        max_iter: MAX_ITER,
        tolerance: TOLERANCE,
        ..FitParams::default()
    }
}

/// Bounds c_j for `coarse`'s tets from the bounds `bounds` of the tets of
/// `fine` (both in template units): each coarse tet takes the mean bound of
/// the fine tets nearest to its centroid and to the midpoints between the
/// centroid and its corners, so a coarse tet across a joint gets part of
/// the joint's slack.
pub fn coarse_bounds(fine: &TetMesh, bounds: &[f64], coarse: &TetMesh) -> Vec<f64> {
    assert_eq!(fine.tets.len(), bounds.len(), "one bound per fine tet");
    let centroid = |mesh: &TetMesh, t: &[u32; 4]| {
        t.iter().map(|&v| mesh.vertices[v as usize]).sum::<Vec3>() / 4.0
    };
    let centroids: Vec<Vec3> = fine.tets.iter().map(|t| centroid(fine, t)).collect();
    let volume: f64 = (0..fine.tets.len()).map(|j| fine.volume(j).abs()).sum();
    // about one fine tet per grid cell
    let cell = (volume / fine.tets.len().max(1) as f64)
        .cbrt()
        .max(f64::MIN_POSITIVE);
    let grid = PointGrid::from_points(&centroids, cell);
    coarse
        .tets
        .iter()
        .map(|t| {
            let c = centroid(coarse, t);
            let samples = std::iter::once(c)
                .chain(t.iter().map(|&v| (c + coarse.vertices[v as usize]) / 2.0));
            let (sum, count) = samples
                .filter_map(|p| grid.nearest(&p))
                .fold((0.0, 0usize), |(s, n), j| (s + bounds[j], n + 1));
            if count == 0 {
                1.0
            } else {
                sum / count as f64
            }
        })
        .collect()
}

/// The bounds of the prior `prior` (learned on any tet mesh of the
/// template) on the preview tets `coarse` ([`coarse_bounds`]).
pub fn prior_bounds(prior: &StiffnessFile, coarse: &TetMesh) -> Result<Vec<f64>, PriorError> {
    Ok(coarse_bounds(
        &prior.tet_mesh()?,
        prior.checked_bounds()?,
        coarse,
    ))
}

/// A preview's fit, and what [`refine`] goes on from.
#[derive(Debug, Clone)]
pub struct PreviewFit {
    pub result: FitResult,
    /// Refinements so far.
    pub refinements: usize,
    end: ResumePoint,
    solver: AdmmSolver,
    /// The fit's parameters (robust, or the plain fit it fell back to).
    params: FitParams,
}

impl PreviewFit {
    /// Whether the last refinement converged at the full fit's tolerance:
    /// refining again would change little. A preview from rest stops at a
    /// looser one, so it is never converged.
    pub fn converged(&self) -> bool {
        self.refinements > 0 && self.end.converged
    }
}

/// Fits `image` to `template` (the coarse one) under the fixed bounds
/// `bounds`. `cancel` stops it between iterations.
///
/// The fit is robust (wrong clicks are left out and flagged). When its
/// clicks do not agree on a camera (too few of them to outvote a wrong
/// one, say 6 with one wrong), a preview still answers: with the plain fit
/// of every click, where the wrong one shows the largest residual.
pub fn preview(
    template: &PreparedTemplate,
    image: &AnnotatedImage,
    bounds: &[f64],
    cancel: &AtomicBool,
) -> Result<PreviewFit, FitError> {
    let annotations = one_image(image);
    let robust = params();
    let run = |params: FitParams| {
        let job = prior_job(template, &annotations, bounds, &params);
        let mut solver = AdmmSolver::new(AdmmSettings {
            max_iterations: ADMM_ITERATIONS,
            ..AdmmSettings::default()
        });
        let (result, end) = fit_resumable(&job, &mut solver, &mut |_| {}, cancel)?;
        Ok(PreviewFit {
            result,
            refinements: 0,
            end,
            solver,
            params,
        })
    };
    match run(robust) {
        Err(FitError::NoConsensus { .. }) => run(FitParams {
            robust: false,
            ..robust
        }),
        answer => answer,
    }
}

/// [`REFINE_ITERATIONS`] more outer iterations of the last step of `fit`,
/// the preview of the same `template`, `image` and `bounds`, from where it
/// stopped and with its solver's warm state, stopping at the full fit's
/// tolerance. On an error `fit` is left as it was.
pub fn refine(
    template: &PreparedTemplate,
    image: &AnnotatedImage,
    bounds: &[f64],
    fit: &mut PreviewFit,
    cancel: &AtomicBool,
) -> Result<(), FitError> {
    let annotations = one_image(image);
    let params = FitParams {
        tolerance: FitParams::default().tolerance,
        ..fit.params
    };
    let job = prior_job(template, &annotations, bounds, &params);
    let (mut end, mut solver) = (fit.end.clone(), fit.solver.clone());
    fit.result = resume(&job, &mut end, REFINE_ITERATIONS, &mut solver, cancel)?;
    (fit.end, fit.solver) = (end, solver);
    fit.refinements += 1;
    Ok(())
}

fn one_image(image: &AnnotatedImage) -> Annotations {
    Annotations {
        version: VERSION,
        images: vec![image.clone()],
    }
}

/// The `prior` fit of `annotations` under `bounds`.
fn prior_job<'a>(
    template: &'a PreparedTemplate,
    annotations: &'a Annotations,
    bounds: &'a [f64],
    params: &'a FitParams,
) -> FitJob<'a> {
    FitJob {
        template,
        annotations,
        mode: Mode::Prior,
        prior: Some(bounds),
        params,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two unit cubes side by side, five tets each (vertex-disjoint, as a
    /// test needs only the tets' places).
    fn bar(offset: f64) -> TetMesh {
        let mut vertices = Vec::new();
        let mut tets = Vec::new();
        for k in 0..2 {
            let base = vertices.len() as u32;
            for i in 0..8 {
                vertices.push(Vec3::new(
                    (i & 1) as f64 + k as f64 + offset,
                    ((i >> 1) & 1) as f64,
                    ((i >> 2) & 1) as f64,
                ));
            }
            for t in [
                [0, 1, 2, 4],
                [1, 2, 3, 7],
                [1, 4, 5, 7],
                [2, 4, 6, 7],
                [1, 2, 4, 7],
            ] {
                tets.push(t.map(|v| v + base));
            }
        }
        TetMesh { vertices, tets }
    }

    #[test]
    fn a_constant_prior_stays_constant_on_the_coarse_mesh() {
        let (fine, coarse) = (bar(0.0), bar(0.01));
        let c = coarse_bounds(&fine, &vec![1.3; fine.tets.len()], &coarse);
        assert_eq!(c.len(), coarse.tets.len());
        assert!(c.iter().all(|&b| (b - 1.3).abs() < 1e-12));
    }

    #[test]
    fn each_coarse_tet_takes_the_bounds_of_the_fine_tets_where_it_is() {
        // the first cube stiff, the second soft
        let fine = bar(0.0);
        let bounds: Vec<f64> = (0..fine.tets.len())
            .map(|j| if j < 5 { 1.01 } else { 2.0 })
            .collect();
        let coarse = TetMesh {
            vertices: fine.vertices.clone(),
            tets: vec![fine.tets[4], fine.tets[9]],
        };
        assert_eq!(coarse_bounds(&fine, &bounds, &coarse), vec![1.01, 2.0]);
    }
}
