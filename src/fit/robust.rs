//! Fits that survive wrong clicks (issue 17; `clicks.json`).
//!
//! The positional term f_POS (eqn:func_pos) squares every click's residual,
//! so one click on the wrong leg pulls its whole image: measured on real
//! cats, two mis-clicks of 35 made a fit worse than no fit. With `robust`
//! on, a fit runs in two passes over the schedule.
//!
//! 1. **Detection**, a short pass (the schedule in [`DETECTION_STEPS`] steps
//!    of at most [`DETECTION_ITERATIONS`] outer iterations, solved to
//!    [`DETECTION_TOLERANCE`]) in which every outer iteration is a step of
//!    iteratively reweighted least squares with Tukey's biweight
//!    ([`crate::robust`]): each image's camera is found by consensus and
//!    refined by reweighted Levenberg–Marquardt ([`fit_robust`]), and each
//!    click counts with its weight ω as λω in the convex problem
//!    (`solve::ClickTerm`), which both solvers solve as before. The weights
//!    are taken at the residuals' own scale σ̂ (from their median), but
//!    never below a floor that shrinks along the pass from
//!    [`SCALE_START`] to [`SCALE_END`] of the clicks' spread (graduated
//!    non-convexity): at first, while the template is far from every pose,
//!    all clicks pull; at the end a click that no deformation within the
//!    bounds explains has weight 0.
//! 2. **The fit**, Algorithm 1 as without `robust`, with the clicks the
//!    detection found wrong left out (weight 0) and the others at weight 1,
//!    and each camera fitted by least squares to the clicks that count.
//!    Between its steps, a click left out comes back when, under the fit so
//!    far, no click that counts contradicts it and it is not displaced
//!    (below) by one left out ([`readmit`]). When the
//!    detection finds nothing, this is the plain fit, to the bit.
//!
//! A click is found wrong, at the end of the detection, in three ways.
//! - Its residual exceeds [`TUKEY`] σ̂ (σ̂ at least [`DROP_FLOOR`] of the
//!   spread) **and** a click near it on the template ([`NEIGHBOURHOOD`])
//!   that the detection fits contradicts it: its pixel lies farther from
//!   where the fit puts that neighbour than their distance on the template
//!   allows ([`STRETCH`], [`ALLOWANCE`]). A far click without such a
//!   witness is a part that the short pass has not moved into place yet (a
//!   curled tail, a raised paw), not evidence of a wrong click, and the fit
//!   keeps it. On the Sumner cat, the residual alone left good clicks of
//!   curled poses out of clean fits (mean distance up to 12% worse;
//!   EXPERIMENTS.md).
//! - It is *lonely* (no click that the detection fits within
//!   [`NEIGHBOURHOOD`]) and every such click within [`LONELY_NEIGHBOURHOOD`]
//!   contradicts it, whatever its residual: with nothing near it to hold
//!   it, the detection bends the part under a lonely wrong click onto it, so
//!   its residual is small (the Sumner cat, seed 2: a mis-click 0.25 of the
//!   diagonal from the nearest click, left with a residual of 1.6% of the
//!   spread). Every one, not one: limbs stretch between farther clicks (on
//!   the synthetic animal a good lonely click was 1.84 times its distance on
//!   the template from one of its five witnesses, within it from the others).
//!   Once left out, it comes back only when none contradicts it.
//! - It is *displaced*: its pixel lies where the fit puts another click,
//!   one found wrong and far from it on the template ([`DISPLACED`]). Two
//!   swapped clicks are two wrong clicks, but often only one is contradicted;
//!   the other holds the pixel of the first.
//!
//! A robust fit ends with a check that at least half of every image's
//! clicks agree on a camera of the fitted animal ([`check_agreement`]): an
//! image where more do not is an error naming it, not a silent bad fit.
//! (Before the fit the template is not in the photo's pose: on the Sumner
//! sets fewer than half of the good clicks of some images agree on any
//! rigid camera even within 30% of their spread.)
//!
//! Every fit, robust or not, ends with a verdict on each click
//! ([`ClickVerdict`]): its fitted pixel, residual, weight, and whether it is
//! suspect (a residual beyond [`TUKEY`] σ̂, σ̂ at least [`VERDICT_FLOOR`] of
//! the spread), for the user to fix.

use super::{FitError, FitParams, ImageData, ImageState, PixelView, Setup};
use crate::camera::{consensus_camera, fit_robust, WeakPerspective, MIN_POINTS};
use crate::mesh::Vec3;
use crate::robust::{residual_scale, TUKEY};
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// The detection's schedule: this many steps, …
const DETECTION_STEPS: usize = 3;
/// … of at most this many outer iterations, …
const DETECTION_ITERATIONS: usize = 3;
/// … stopping at this relative change (so its last solves ask for a tenth
/// of it; the fit's default is 1e-3). 3 × 3 steps at 1e-2 cost about a
/// tenth of a fit and found the same clicks as the whole schedule.
const DETECTION_TOLERANCE: f64 = 1e-2;
/// The floor of the residuals' scale along the detection, from this
/// fraction of the clicks' spread …
const SCALE_START: f64 = 0.5;
/// … down to this one, geometrically.
const SCALE_END: f64 = 0.05;
/// At the end of the detection, a residual is large beyond `TUKEY` times
/// this fraction of the spread at least.
const DROP_FLOOR: f64 = 0.1;
/// Clicks within this distance on the template (a fraction of its
/// bounding-box diagonal) witness each other.
const NEIGHBOURHOOD: f64 = 0.15;
/// A click with no other click within [`NEIGHBOURHOOD`] is witnessed by the
/// clicks within this distance.
const LONELY_NEIGHBOURHOOD: f64 = 0.3;
/// A click is displaced when its pixel lies within this fraction of its
/// own residual of where the fit puts a click found wrong, at least
/// [`ALLOWANCE`] and at most 3 × [`ALLOWANCE`] of the spread.
const DISPLACED: f64 = 0.2;
/// A witness contradicts a click whose pixel is farther from where the fit
/// puts the witness than (1 + STRETCH) times their distance on the
/// template, …
const STRETCH: f64 = 0.3;
/// … plus this fraction of the spread (the clicks' noise).
const ALLOWANCE: f64 = 0.05;
/// In the verdict, σ̂ is at least this fraction of the spread: a click
/// within 33% of the spread (7% × 4.685) of its fitted pixel is never
/// suspect.
const VERDICT_FLOOR: f64 = 0.07;
/// Clicks are not told apart below this residual scale, pixels: a click is
/// not more precise than about a pixel.
const MIN_SCALE_PX: f64 = 1.0;
/// After the fit, clicks agree with a camera within this fraction of their
/// spread.
const AGREEMENT: f64 = 0.1;
/// The clicks' mean distance to their centroid in the normalised image.
const SPREAD: f64 = std::f64::consts::SQRT_2;

/// The fit's verdict on one click (`clicks.json`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClickVerdict {
    /// The click's index among its image's clicks, as submitted.
    pub index: usize,
    pub x: f64,
    pub y: f64,
    /// The pixel of the clicked surface point under the final camera and
    /// deformation.
    pub fitted_x: f64,
    pub fitted_y: f64,
    /// ‖(x, y) − (fitted_x, fitted_y)‖, pixels.
    pub residual_px: f64,
    /// ω ∈ [0, 1], the click's share of λ in the fit: 0 when it was left
    /// out as wrong, else 1.
    pub weight: f64,
    pub suspect: bool,
}

/// The parameters of the detection pass.
pub(super) fn detection_params(params: &FitParams) -> FitParams {
    FitParams {
        steps: params.steps.min(DETECTION_STEPS),
        max_iter: params.max_iter.min(DETECTION_ITERATIONS),
        tolerance: params.tolerance.max(DETECTION_TOLERANCE),
        ..*params
    }
}

/// The robust camera of `image` for the normalised tet vertices `vertices`,
/// and the clicks' weights under it, `along` ∈ [0, 1] of the detection.
pub(super) fn robust_camera(
    image: &ImageData,
    vertices: &[Vec3],
    params: &FitParams,
    along: f64,
) -> Result<(WeakPerspective, Vec<f64>), FitError> {
    let annealed = SPREAD * SCALE_START * (SCALE_END / SCALE_START).powf(along);
    let floor = (MIN_SCALE_PX * image.frame.scale).max(annealed);
    let fit = fit_robust(
        &image.points(vertices),
        &image.normalised_pixels(),
        &params.camera_options(),
        floor,
    )
    .map_err(|e| image.camera_error(e))?;
    Ok((fit.camera, fit.weights))
}

/// The weights of the fit after the detection ended in `states` (module
/// docs): 0 for the clicks found wrong, 1 for the others. An image left with
/// fewer than half of its clicks, or fewer than a camera needs, is an error.
pub(super) fn kept_clicks(setup: &Setup, states: &[ImageState]) -> Result<Vec<Vec<f64>>, FitError> {
    states
        .iter()
        .zip(&setup.images)
        .map(|(state, image)| {
            let view = PixelView::of(state, image, setup.template);
            let verdicts = verdicts_with(
                image,
                &view.camera,
                &view.points,
                &state.weights,
                DROP_FLOOR,
            );
            let witnesses: Vec<bool> = verdicts.iter().map(|v| !v.suspect).collect();
            let judged = Judged::of(setup, image, state);
            let wrong: Vec<bool> = judged
                .contradicted(&witnesses)
                .iter()
                .zip(&verdicts)
                .map(|(c, v)| match c {
                    Contradicted::Near => v.suspect,
                    Contradicted::Lonely { all } => *all,
                    Contradicted::No => false,
                })
                .collect();
            let displaced = judged.displaced(&wrong);
            let weights: Vec<f64> = wrong
                .iter()
                .zip(&displaced)
                .map(|(&w, &d)| if w || d { 0.0 } else { 1.0 })
                .collect();
            let kept = weights.iter().filter(|&&w| w > 0.0).count();
            if 2 * kept < weights.len() || kept < MIN_POINTS {
                return Err(FitError::NoConsensus {
                    image: image.id.clone(),
                    agreeing: kept,
                    clicks: weights.len(),
                });
            }
            Ok(weights)
        })
        .collect()
}

/// Puts back, between the fit's steps, the clicks left out (weight 0) that
/// no click the fit counts contradicts (a lonely click: not one of its
/// witnesses, where leaving it out took all) and that hold no left-out
/// click's pixel, under the fit's `states`: the detection's cameras are
/// rough, and one that is a little too small makes a good click of a
/// stretched pose look contradicted (on the Sumner cat, a camera 15% small left a good
/// click out of a clean fit). A wrong click stays contradicted, or
/// displaced, and stays out.
pub(super) fn readmit(setup: &Setup, states: &[ImageState], weights: &mut [Vec<f64>]) {
    for ((state, image), weights) in states.iter().zip(&setup.images).zip(weights.iter_mut()) {
        if weights.iter().all(|&w| w > 0.0) {
            continue;
        }
        let judged = Judged::of(setup, image, state);
        let left_out: Vec<bool> = weights.iter().map(|&w| w == 0.0).collect();
        let counted: Vec<bool> = left_out.iter().map(|&l| !l).collect();
        let contradicted = judged.contradicted(&counted);
        let displaced = judged.displaced(&left_out);
        for ((w, c), d) in weights.iter_mut().zip(contradicted).zip(displaced) {
            if *w == 0.0 && c == Contradicted::No && !d {
                *w = 1.0;
            }
        }
    }
}

/// How a click's witnesses judge it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Contradicted {
    No,
    /// by a witness within [`NEIGHBOURHOOD`]
    Near,
    /// by witnesses within [`LONELY_NEIGHBOURHOOD`], none being nearer
    /// than [`NEIGHBOURHOOD`]: by some of them, or by all
    Lonely {
        all: bool,
    },
}

/// The clicks of one image under one state of the fit, for the tests of
/// the module docs.
struct Judged<'a> {
    /// the clicks' pixels, normalised image units
    targets: &'a [Vector2<f64>],
    /// the clicked points on the rest template
    at_rest: Vec<Vec3>,
    /// where the state puts each click, normalised image units
    fitted: Vec<Vector2<f64>>,
    /// the camera's mean scale
    scale: f64,
}

impl<'a> Judged<'a> {
    fn of(setup: &Setup, image: &'a ImageData, state: &ImageState) -> Self {
        Judged {
            targets: &image.targets,
            at_rest: image.points(&setup.rest),
            fitted: image
                .points(&state.vertices)
                .iter()
                .map(|x| state.camera.project(x).into())
                .collect(),
            scale: 0.5 * (state.camera.scale[0] + state.camera.scale[1]),
        }
    }

    /// For every click, whether one of the `witnesses` near it on the
    /// template contradicts it: the click's pixel lies farther from where
    /// the state puts the witness than their distance on the template
    /// allows ([`STRETCH`], [`ALLOWANCE`]).
    fn contradicted(&self, witnesses: &[bool]) -> Vec<Contradicted> {
        let n = self.at_rest.len();
        (0..n)
            .map(|k| {
                // the witnesses within the wider neighbourhood: their
                // distance on the template, and whether they contradict k
                let judging: Vec<(f64, bool)> = (0..n)
                    .filter(|&j| j != k && witnesses[j])
                    .map(|j| ((self.at_rest[j] - self.at_rest[k]).norm(), j))
                    .filter(|&(d, _)| d <= LONELY_NEIGHBOURHOOD)
                    .map(|(d, j)| {
                        let allowed = self.scale * d * (1.0 + STRETCH) + ALLOWANCE * SPREAD;
                        (d, (self.targets[k] - self.fitted[j]).norm() > allowed)
                    })
                    .collect();
                let (near, far): (Vec<_>, Vec<_>) =
                    judging.iter().partition(|&&(d, _)| d <= NEIGHBOURHOOD);
                let contradicting = |v: &[&(f64, bool)]| v.iter().filter(|(_, c)| *c).count();
                if !near.is_empty() {
                    if contradicting(&near) > 0 {
                        Contradicted::Near
                    } else {
                        Contradicted::No
                    }
                } else {
                    match contradicting(&far) {
                        0 => Contradicted::No,
                        c => Contradicted::Lonely {
                            all: c == far.len(),
                        },
                    }
                }
            })
            .collect()
    }

    /// For every click, whether it is displaced: its pixel lies within
    /// [`DISPLACED`] of its residual (clamped to 1–3 × [`ALLOWANCE`] of the
    /// spread) of where the state puts a `wrong` click farther than
    /// [`NEIGHBOURHOOD`] from it on the template.
    fn displaced(&self, wrong: &[bool]) -> Vec<bool> {
        let allowance = ALLOWANCE * SPREAD;
        let n = self.at_rest.len();
        (0..n)
            .map(|k| {
                let target = self.targets[k];
                let within = (DISPLACED * (target - self.fitted[k]).norm())
                    .clamp(allowance, 3.0 * allowance);
                (0..n).any(|j| {
                    wrong[j]
                        && (self.at_rest[j] - self.at_rest[k]).norm() > NEIGHBOURHOOD
                        && (target - self.fitted[j]).norm() <= within
                })
            })
            .collect()
    }
}

/// An error naming `image` when fewer than half of its clicks agree (within
/// [`AGREEMENT`] of their spread) on any camera of the fitted tet vertices
/// of `state`.
pub(super) fn check_agreement(
    image: &ImageData,
    state: &ImageState,
    params: &FitParams,
) -> Result<(), FitError> {
    let points = image.points(&state.vertices);
    let consensus = consensus_camera(
        &points,
        &image.normalised_pixels(),
        AGREEMENT,
        &params.camera_options(),
    )
    .map_err(|e| image.camera_error(e))?;
    let agreeing = consensus.agreeing();
    if 2 * agreeing < points.len() {
        return Err(FitError::NoConsensus {
            image: image.id.clone(),
            agreeing,
            clicks: points.len(),
        });
    }
    Ok(())
}

/// The verdict on every click of `image` (module docs) under the pixel
/// camera `camera`, `points` the clicked surface points (template units)
/// and `weights` the clicks' weights in the fit.
pub(super) fn verdicts(
    image: &ImageData,
    camera: &WeakPerspective,
    points: &[Vec3],
    weights: &[f64],
) -> Vec<ClickVerdict> {
    verdicts_with(image, camera, points, weights, VERDICT_FLOOR)
}

/// Each click's pixel, fitted pixel and residual, its weight, and whether
/// the residual exceeds [`TUKEY`] σ̂, σ̂ the residuals' scale but at least
/// `floor` of the spread.
fn verdicts_with(
    image: &ImageData,
    camera: &WeakPerspective,
    points: &[Vec3],
    weights: &[f64],
    floor: f64,
) -> Vec<ClickVerdict> {
    let r = camera.residual_norms(points, &image.pixels);
    let spread_px = SPREAD / image.frame.scale;
    let scale = residual_scale(&r, MIN_SCALE_PX).max(floor * spread_px);
    points
        .iter()
        .zip(&image.pixels)
        .zip(&r)
        .zip(weights)
        .enumerate()
        .map(|(index, (((x, p), &r), &weight))| {
            let [fitted_x, fitted_y] = camera.project(x);
            ClickVerdict {
                index,
                x: p[0],
                y: p[1],
                fitted_x,
                fitted_y,
                residual_px: r,
                weight,
                suspect: r > TUKEY * scale,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Clicks at `x` on the rest template (x axis), clicked at `targets`
    /// and fitted at `fitted` (on the image's x axis) by a camera of scale 10.
    fn judged<'a>(x: &[f64], fitted: &[f64], targets: &'a [Vector2<f64>]) -> Judged<'a> {
        Judged {
            targets,
            at_rest: x.iter().map(|&x| Vec3::new(x, 0.0, 0.0)).collect(),
            fitted: fitted.iter().map(|&u| Vector2::new(u, 0.0)).collect(),
            scale: 10.0,
        }
    }

    fn at(u: &[f64]) -> Vec<Vector2<f64>> {
        u.iter().map(|&u| Vector2::new(u, 0.0)).collect()
    }

    #[test]
    fn a_lonely_click_is_judged_by_the_clicks_within_the_wider_neighbourhood() {
        use Contradicted::{Lonely, No};
        // click 0 is 0.25 from clicks 1 and 2, which are 0.02 apart
        let (x, fitted) = ([0.0, 0.25, 0.27], [0.0, 2.5, 2.7]);
        let all = [true; 3];
        // in place: nothing contradicts it
        let fine = at(&fitted);
        assert_eq!(judged(&x, &fitted, &fine).contradicted(&all), [No, No, No]);
        // 7.5 from click 1's fitted pixel, which is 2.5 away on the template
        // (times the scale): beyond 1.3 × 2.5 + the allowance
        let wrong = at(&[-5.0, 2.5, 2.7]);
        let j = judged(&x, &fitted, &wrong);
        assert_eq!(j.contradicted(&all), [Lonely { all: true }, No, No]);
        // clicks that are not witnesses do not judge
        assert_eq!(j.contradicted(&[true, false, false]), [No, No, No]);
        // leaving it out takes every witness within the wider neighbourhood
        // (coming back, none): here click 3, 0.2 on the other side, agrees
        let (x4, fitted4) = ([0.0, 0.25, 0.27, -0.2], [0.0, 2.5, 2.7, -2.0]);
        let targets = at(&[-2.0, 2.5, 2.7, -2.0]);
        let j = judged(&x4, &fitted4, &targets);
        assert_eq!(j.contradicted(&[true; 4])[0], Lonely { all: false });
        assert_eq!(j.contradicted(&[true; 4])[1..], [No; 3]);
        assert_eq!(
            j.contradicted(&[true, true, true, false])[0],
            Lonely { all: true }
        );
        // beyond the wider neighbourhood nothing judges it
        let wrong = at(&[-5.0, 3.5, 3.7]);
        let j = judged(&[0.0, 0.35, 0.37], &[0.0, 3.5, 3.7], &wrong);
        assert_eq!(j.contradicted(&all), [No, No, No]);
    }

    #[test]
    fn a_click_with_a_near_witness_is_judged_by_it_alone() {
        use Contradicted::{Lonely, Near, No};
        // click 0 has click 1 within the neighbourhood (0.1), click 2 beyond
        // it (0.25, on the other side)
        let (x, fitted) = ([0.0, 0.1, -0.25], [0.0, 1.0, -2.5]);
        let all = [true; 3];
        // 0.2 from click 1's fitted pixel (allowed 1.3 × 1.0 + the
        // allowance), 3.7 from click 2's (allowed 1.3 × 2.5 + the allowance)
        let targets = at(&[1.2, 1.0, -2.5]);
        let j = judged(&x, &fitted, &targets);
        assert_eq!(j.contradicted(&all), [No, No, No]);
        // without click 1 as a witness, click 0 is lonely and click 2 judges it
        assert_eq!(
            j.contradicted(&[true, false, true])[0],
            Lonely { all: true }
        );
        // 1.5 from click 1's fitted pixel
        let targets = at(&[-0.5, 1.0, -2.5]);
        let j = judged(&x, &fitted, &targets);
        assert_eq!(j.contradicted(&all), [Near, No, No]);
    }

    #[test]
    fn a_click_holding_the_pixel_of_a_far_wrong_click_is_displaced() {
        let a = ALLOWANCE * SPREAD;
        // click 0 is wrong, fitted at 0; click 1 is 0.5 from it on the
        // template, click 2 within 0.1
        let x = [0.0, 0.5, 0.1];
        let wrong = [true, false, false];
        let displaced =
            |targets: &[f64], fitted: &[f64]| judged(&x, fitted, &at(targets)).displaced(&wrong);
        // clicked where the fit puts click 0, within the allowance; click 2
        // is near click 0 on the template, so it may share its pixel
        assert_eq!(
            displaced(&[3.0, 0.5 * a, 0.5 * a], &[0.0, 5.0, 1.0]),
            [false, true, false]
        );
        // beyond the allowance, the residual too small to widen it
        assert_eq!(
            displaced(&[3.0, 1.5 * a, 1.0], &[0.0, 2.5 * a, 1.0]),
            [false; 3]
        );
        // a large residual widens it up to 3 × the allowance, no further
        assert_eq!(
            displaced(&[3.0, 2.5 * a, 1.0], &[0.0, 5.0, 1.0]),
            [false, true, false]
        );
        assert_eq!(
            displaced(&[3.0, 3.5 * a, 1.0], &[0.0, 5.0, 1.0]),
            [false; 3]
        );
        // nothing is displaced by a click that is not wrong
        let targets = at(&[3.0, 0.5 * a, 1.0]);
        let j = judged(&x, &[0.0, 5.0, 1.0], &targets);
        assert_eq!(j.displaced(&[false; 3]), [false; 3]);
    }
}
