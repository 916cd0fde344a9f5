//! Fitting the weak-perspective camera of eqn:camera to clicks (docs/design.md
//! §3.2): an affine least-squares fit on Hartley-normalised points, projected
//! to the nearest scaled rotation rows, then refined by Levenberg–Marquardt
//! on the reprojection error.
//!
//! **Coplanar 3D points** are accepted. Their affine fit fixes only the 2x2
//! in-plane block of `diag(αx, αy) [r₁; r₂]`; the out-of-plane column is
//! completed in closed form so that the rows are orthogonal with equal norms.
//! That gives the two square-pixel cameras agreeing with the in-plane block,
//! mirror images through the plane (the Necker ambiguity); both are refined
//! and the better kept. With `square_pixels` this determines the camera up to
//! that mirror ambiguity. With free αx, αy one degree of freedom remains (7
//! parameters against the 6 of a planar affine map): the fit reprojects as
//! well as any camera can, but its rotation and scales are one member of a
//! family. Flat point sets (smallest principal spread below 10% of the
//! largest) get these planar starts as well as the full affine one,
//! whose out-of-plane column is then mostly noise.
//!
//! **Collapsed axes.** Clicks that no camera explains well (a template far
//! from the photo's pose, a few clicks) can drive free scales apart until
//! one axis collapses ([`MIN_ASPECT`]). The fit is then done again with
//! square pixels, which cannot collapse an axis; only when that fails too
//! is it an error.

use super::{WeakPerspective, MIN_POINTS};
use crate::mesh::Vec3;
use nalgebra::{
    DMatrix, DVector, Dyn, Matrix2, Matrix2x3, Matrix2xX, Matrix3, Matrix3xX, Rotation3, SVector,
    Vector2, Vector3, SVD, U3,
};

/// Points whose mean distance to their centroid is at most this fraction of
/// their largest coordinate coincide.
const COINCIDENT_TOLERANCE: f64 = 1e-12;
/// Points whose second principal spread (singular value of the centred
/// points) is at most this fraction of the first are collinear.
const COLLINEAR_TOLERANCE: f64 = 1e-6;
/// 3D points whose third principal spread is at most this fraction of the
/// first are coplanar: the full affine fit is not attempted.
const COPLANAR_TOLERANCE: f64 = 1e-9;
/// 3D points whose third principal spread is below this fraction of the
/// first also get the planar starts.
const FLAT_RATIO: f64 = 0.1;
/// A camera whose two scales differ by more than this factor has collapsed
/// an axis (pixels ten times taller than wide): least squares on clicks
/// that no camera explains runs there (one scale towards 0, where the
/// viewing direction is no longer determined).
const MIN_ASPECT: f64 = 0.1;
const SVD_MAX_ITERATIONS: usize = 1000;
const MAX_ITERATIONS: usize = 100;
/// Stop when the largest gradient entry of the normalised cost is below this.
const GRADIENT_TOLERANCE: f64 = 1e-12;
/// Stop when the step is below this, relative to the parameters.
const STEP_TOLERANCE: f64 = 1e-12;
/// Initial damping relative to the largest diagonal entry of `JᵀJ`.
const INITIAL_DAMPING: f64 = 1e-3;

/// Options of [`fit_weak_perspective`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraFitOptions {
    /// Force αx = αy.
    pub square_pixels: bool,
}

/// A fitted camera and how well it explains the clicks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFit {
    pub camera: WeakPerspective,
    /// [`WeakPerspective::reprojection_rmse`] of `camera` on the clicks, in
    /// pixels per coordinate.
    pub rmse: f64,
    /// Levenberg–Marquardt iterations (accepted or rejected steps) of the
    /// kept start.
    pub iterations: usize,
}

/// Why clicks do not determine a camera. Clicks are numbered from 0 in the
/// order given; the caller names the image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CameraError {
    #[error("{points} 3D points but {pixels} pixels: every click needs one of each")]
    LengthMismatch { points: usize, pixels: usize },
    #[error(
        "{0} click{s}: a weak-perspective camera needs at least {MIN_POINTS}",
        s = if *.0 == 1 { "" } else { "s" }
    )]
    TooFewClicks(usize),
    #[error("click {0} has a non-finite 3D point")]
    NonFinitePoint(usize),
    #[error("click {0} has a non-finite pixel coordinate")]
    NonFinitePixel(usize),
    #[error("the clicked 3D points all coincide")]
    CoincidentPoints,
    #[error("the clicked 3D points are collinear")]
    CollinearPoints,
    #[error("the clicked pixels all coincide")]
    CoincidentPixels,
    #[error("the clicked pixels are collinear")]
    CollinearPixels,
    #[error("the camera fit degenerated numerically (coordinates too large or too small?)")]
    Degenerate,
    #[error("{weights} weights for {clicks} clicks")]
    WeightCount { weights: usize, clicks: usize },
    #[error("click {0} has a weight that is not a finite number ≥ 0")]
    BadWeight(usize),
    #[error(
        "only {agreeing} of the {clicks} clicks agree on a camera: more than half of them \
         disagree (wrong points clicked, or the clicks of another photo?)"
    )]
    NoConsensus { agreeing: usize, clicks: usize },
}

/// Fits `p = diag(αx, αy) [r₁; r₂] X + t` (eqn:camera) to the clicks
/// `points[k] ↦ pixels[k]` by least squares on the pixel reprojection error
/// (docs/design.md §3.2). Errors for fewer than [`MIN_POINTS`] clicks, non-finite
/// coordinates, coincident or collinear 3D points or pixels; coplanar 3D
/// points are handled as the module documentation says.
pub fn fit_weak_perspective(
    points: &[Vec3],
    pixels: &[[f64; 2]],
    options: &CameraFitOptions,
) -> Result<CameraFit, CameraError> {
    validate(points, pixels)?;
    let Frames {
        world,
        image,
        x,
        x_svd,
        p,
    } = Frames::of(points, pixels)?;
    let unweighted = vec![1.0; points.len()];
    let best = with_square_fallback(options, |square| {
        initial_cameras(&x_svd, &p, square)
            .into_iter()
            .map(|start| refine(start, &x, &p, &unweighted, square))
            .filter(|fit| is_usable(&fit.camera))
            .min_by(|a, b| a.cost.total_cmp(&b.cost))
    })?;
    finish(&best, &world, &image, points, pixels)
}

/// `fit(square_pixels)` as `options` ask, and with square pixels when that
/// finds no usable camera (module docs: collapsed axes).
fn with_square_fallback(
    options: &CameraFitOptions,
    fit: impl Fn(bool) -> Option<Refined>,
) -> Result<Refined, CameraError> {
    fit(options.square_pixels)
        .or_else(|| (!options.square_pixels).then(|| fit(true)).flatten())
        .ok_or(CameraError::Degenerate)
}

/// Refines `start` by Levenberg–Marquardt on the weighted reprojection error
/// Σₖ ωₖ ‖project(points[k]) − pixels[k]‖² (the robust fit's camera step:
/// iteratively reweighted least squares, weights ωₖ ≥ 0). The checks are
/// [`fit_weak_perspective`]'s; `rmse` is over every click, unweighted.
pub fn refine_weak_perspective(
    start: &WeakPerspective,
    points: &[Vec3],
    pixels: &[[f64; 2]],
    weights: &[f64],
    options: &CameraFitOptions,
) -> Result<CameraFit, CameraError> {
    validate(points, pixels)?;
    if weights.len() != points.len() {
        return Err(CameraError::WeightCount {
            weights: weights.len(),
            clicks: points.len(),
        });
    }
    if let Some(k) = weights.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
        return Err(CameraError::BadWeight(k));
    }
    let frames = Frames::of(points, pixels)?;
    let root: Vec<f64> = weights.iter().map(|w| w.sqrt()).collect();
    let start = normalise(start, &frames.world, &frames.image);
    let refined = with_square_fallback(options, |square| {
        let mut start = start;
        if square {
            start.scale = [0.5 * (start.scale[0] + start.scale[1]); 2];
        }
        Some(refine(start, &frames.x, &frames.p, &root, square)).filter(|r| is_usable(&r.camera))
    })?;
    finish(&refined, &frames.world, &frames.image, points, pixels)
}

/// The clicks in Hartley-normalised frames (docs/design.md §3.2), checked for
/// coincident and collinear points and pixels.
pub(super) struct Frames {
    pub world: Normalisation<3>,
    pub image: Normalisation<2>,
    /// The normalised points and pixels, one column per click.
    pub x: Matrix3xX<f64>,
    pub p: Matrix2xX<f64>,
    /// The SVD of `x`, with both singular bases.
    pub x_svd: SVD<f64, U3, Dyn>,
}

impl Frames {
    pub(super) fn of(points: &[Vec3], pixels: &[[f64; 2]]) -> Result<Frames, CameraError> {
        let world = Normalisation::of(points).ok_or(CameraError::CoincidentPoints)?;
        let x = Matrix3xX::from_columns(&points.iter().map(|p| world.apply(p)).collect::<Vec<_>>());
        let x_svd = x
            .clone()
            .try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
            .ok_or(CameraError::Degenerate)?;
        if is_collinear(x_svd.singular_values.as_slice()) {
            return Err(CameraError::CollinearPoints);
        }
        let pixel_vectors: Vec<Vector2<f64>> = pixels.iter().map(|&q| q.into()).collect();
        let image = Normalisation::of(&pixel_vectors).ok_or(CameraError::CoincidentPixels)?;
        let p = Matrix2xX::from_columns(
            &pixel_vectors
                .iter()
                .map(|q| image.apply(q))
                .collect::<Vec<_>>(),
        );
        let spread = p
            .clone()
            .try_svd(false, false, f64::EPSILON, SVD_MAX_ITERATIONS)
            .ok_or(CameraError::Degenerate)?
            .singular_values;
        if is_collinear(spread.as_slice()) {
            return Err(CameraError::CollinearPixels);
        }
        Ok(Frames {
            world,
            image,
            x,
            p,
            x_svd,
        })
    }
}

/// The pixel camera of a refined normalised one, checked, with its RMSE on
/// every click.
fn finish(
    refined: &Refined,
    world: &Normalisation<3>,
    image: &Normalisation<2>,
    points: &[Vec3],
    pixels: &[[f64; 2]],
) -> Result<CameraFit, CameraError> {
    let camera = denormalise(&refined.camera, world, image);
    let rmse = camera.reprojection_rmse(points, pixels);
    if !is_usable(&camera) || !rmse.is_finite() {
        return Err(CameraError::Degenerate);
    }
    Ok(CameraFit {
        camera,
        rmse,
        iterations: refined.iterations,
    })
}

pub(super) fn validate(points: &[Vec3], pixels: &[[f64; 2]]) -> Result<(), CameraError> {
    if points.len() != pixels.len() {
        return Err(CameraError::LengthMismatch {
            points: points.len(),
            pixels: pixels.len(),
        });
    }
    if points.len() < MIN_POINTS {
        return Err(CameraError::TooFewClicks(points.len()));
    }
    for (k, (x, p)) in points.iter().zip(pixels).enumerate() {
        if !x.iter().all(|c| c.is_finite()) {
            return Err(CameraError::NonFinitePoint(k));
        }
        if !p.iter().all(|c| c.is_finite()) {
            return Err(CameraError::NonFinitePixel(k));
        }
    }
    Ok(())
}

/// Whether the second singular value (of centred points) is negligible
/// next to the first.
fn is_collinear(singular_values: &[f64]) -> bool {
    singular_values[1] <= COLLINEAR_TOLERANCE * singular_values[0]
}

/// Hartley normalisation (docs/design.md §3.2): `x̃ = (x / magnitude − centre) ·
/// spread` has centroid 0 and mean distance √D to it. Dividing by the largest
/// coordinate first keeps the sums from overflowing.
pub(super) struct Normalisation<const D: usize> {
    magnitude: f64,
    centre: SVector<f64, D>,
    spread: f64,
}

impl<const D: usize> Normalisation<D> {
    /// `None` if the points coincide.
    fn of(xs: &[SVector<f64, D>]) -> Option<Normalisation<D>> {
        let magnitude = xs.iter().map(|x| x.amax()).fold(0.0, f64::max);
        if magnitude == 0.0 {
            return None;
        }
        let n = xs.len() as f64;
        let centre = xs.iter().map(|x| x / magnitude).sum::<SVector<f64, D>>() / n;
        let mean_distance = xs
            .iter()
            .map(|x| (x / magnitude - centre).norm())
            .sum::<f64>()
            / n;
        (mean_distance > COINCIDENT_TOLERANCE).then(|| Normalisation {
            magnitude,
            centre,
            spread: (D as f64).sqrt() / mean_distance,
        })
    }

    pub(super) fn apply(&self, x: &SVector<f64, D>) -> SVector<f64, D> {
        (x / self.magnitude - self.centre) * self.spread
    }

    /// `x̃ = scale · (x − centroid)`.
    fn scale(&self) -> f64 {
        self.spread / self.magnitude
    }

    fn centroid(&self) -> SVector<f64, D> {
        self.centre * self.magnitude
    }
}

/// The camera mapping normalised points to normalised pixels, from the one
/// mapping world points to pixels: the inverse of [`denormalise`],
/// `α̃ = α k₂ / k₃` and `t̃ = k₂ (diag(α) [r₁; r₂] x̄ + t − p̄)`.
fn normalise(
    camera: &WeakPerspective,
    world: &Normalisation<3>,
    image: &Normalisation<2>,
) -> WeakPerspective {
    let ratio = world.scale() / image.scale();
    let origin = camera.project(&world.centroid());
    let centroid = image.centroid();
    WeakPerspective {
        scale: camera.scale.map(|a| a / ratio),
        rotation: camera.rotation,
        translation: std::array::from_fn(|k| image.scale() * (origin[k] - centroid[k])),
    }
}

/// The camera mapping world points to pixels, from the one mapping normalised
/// points to normalised pixels: with `x̃ = k₃(x − x̄)` and `p̃ = k₂(p − p̄)`,
/// `α = α̃ k₃ / k₂` and `t = t̃ / k₂ + p̄ − diag(α) [r₁; r₂] x̄`.
pub(super) fn denormalise(
    normalised: &WeakPerspective,
    world: &Normalisation<3>,
    image: &Normalisation<2>,
) -> WeakPerspective {
    let ratio = world.scale() / image.scale();
    let mut camera = WeakPerspective {
        scale: normalised.scale.map(|a| a * ratio),
        rotation: normalised.rotation,
        translation: [0.0; 2],
    };
    let origin = camera.project(&world.centroid());
    let centroid = image.centroid();
    camera.translation = std::array::from_fn(|k| {
        normalised.translation[k] / image.scale() + centroid[k] - origin[k]
    });
    camera
}

/// Starting cameras in the normalised frames (where both centroids are 0, so
/// `t = 0`): the affine least-squares block `M = P̃ X̃⁺` projected to scaled
/// rotation rows, and for flat point sets its two planar completions.
fn initial_cameras(
    x_svd: &SVD<f64, U3, Dyn>,
    p: &Matrix2xX<f64>,
    square: bool,
) -> Vec<WeakPerspective> {
    let (Some(u), Some(v_t)) = (&x_svd.u, &x_svd.v_t) else {
        return Vec::new();
    };
    // With X̃ = U S Vᵀ (U 3x3: there are at least MIN_POINTS points),
    // M = P̃ V S⁻¹ Uᵀ; `axes` is M in the principal axes u₁, u₂, u₃.
    let s = &x_svd.singular_values;
    let u: Matrix3<f64> = u.fixed_view::<3, 3>(0, 0).into_owned();
    let mut axes: Matrix2x3<f64> = (p * v_t.transpose()).fixed_view::<2, 3>(0, 0).into_owned();
    for j in 0..2 {
        axes.column_mut(j).unscale_mut(s[j]);
    }
    let mut starts = Vec::with_capacity(3);
    if s[2] > COPLANAR_TOLERANCE * s[0] {
        let mut full = axes;
        full.column_mut(2).unscale_mut(s[2]);
        starts.extend(nearest_camera(&(full * u.transpose()), square));
    }
    if s[2] < FLAT_RATIO * s[0] {
        let in_plane: Matrix2<f64> = axes.fixed_columns::<2>(0).into();
        for normal in planar_completions(&in_plane) {
            let mut completed = axes;
            completed.set_column(2, &normal);
            starts.extend(nearest_camera(&(completed * u.transpose()), square));
        }
    }
    starts
}

/// The out-of-plane column `n` making the rows of `[a | n]` orthogonal with
/// equal norms: `n₁ n₂ = −a₁·a₂` and `n₁² − n₂² = |a₂|² − |a₁|²`. These are
/// the two square-pixel cameras (`n` and `−n`, mirror images through the
/// plane) agreeing with the in-plane block `a`.
fn planar_completions(a: &Matrix2<f64>) -> [Vector2<f64>; 2] {
    let c = -a.row(0).dot(&a.row(1));
    let d = a.row(1).norm_squared() - a.row(0).norm_squared();
    let root = d.hypot(2.0 * c);
    // n₁² and n₂²; the larger is free of cancellation, the other follows from c.
    let (n1_squared, n2_squared) = (0.5 * (root + d), 0.5 * (root - d));
    let normal = if root == 0.0 {
        Vector2::zeros()
    } else if n1_squared >= n2_squared {
        let n1 = n1_squared.sqrt();
        Vector2::new(n1, c / n1)
    } else {
        let n2 = n2_squared.sqrt();
        Vector2::new(c / n2, n2)
    };
    [normal, -normal]
}

/// The nearest `diag(αx, αy) [r₁; r₂]` to the 2x3 block `m` (eqn:camera):
/// `Q = U Vᵀ` from `m = U Σ Vᵀ` is the nearest matrix with orthonormal rows,
/// `α_k = m_k · q_k` each row's least-squares scale (their mean with square
/// pixels). The scales are never negative, since `m Qᵀ = U Σ Uᵀ`, so no row
/// needs flipping, and `r₃ = r₁ × r₂` completes a proper rotation. Translation
/// 0. `None` if a scale vanishes.
pub(super) fn nearest_camera(m: &Matrix2x3<f64>, square: bool) -> Option<WeakPerspective> {
    let svd = m.try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let q = svd.u? * svd.v_t?;
    let mut scale = [0, 1].map(|k| m.row(k).dot(&q.row(k)));
    if square {
        scale = [0.5 * (scale[0] + scale[1]); 2];
    }
    let (r1, r2) = (q.row(0).into_owned(), q.row(1).into_owned());
    let r3 = r1.cross(&r2);
    let camera = WeakPerspective {
        scale,
        rotation: Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[r1, r2, r3])),
        translation: [0.0; 2],
    };
    is_usable(&camera).then_some(camera)
}

/// Finite parameters and positive scales, neither below [`MIN_ASPECT`] of
/// the other.
fn is_usable(camera: &WeakPerspective) -> bool {
    let [ax, ay] = camera.scale;
    camera.scale.iter().all(|&a| a.is_finite() && a > 0.0)
        && ax.min(ay) > MIN_ASPECT * ax.max(ay)
        && camera.translation.iter().all(|t| t.is_finite())
        && camera.rotation.matrix().iter().all(|r| r.is_finite())
}

pub(super) struct Refined {
    camera: WeakPerspective,
    /// Half the sum of squared normalised residuals.
    cost: f64,
    iterations: usize,
}

/// Levenberg–Marquardt with Nielsen's damping update on the reprojection
/// residuals in the normalised frames, each scaled by `root[k]` (√ωₖ of a
/// weighted fit, 1 otherwise), over `δ = (ω, t, α)`: a rotation
/// increment `R ← exp([ω]ₓ) R`, the translation and the scales (one shared α
/// with square pixels). Steps leaving a non-positive scale are rejected. Stops
/// when the gradient or the step is negligible, or after [`MAX_ITERATIONS`].
pub(super) fn refine(
    start: WeakPerspective,
    x: &Matrix3xX<f64>,
    p: &Matrix2xX<f64>,
    root: &[f64],
    square: bool,
) -> Refined {
    let mut camera = start;
    let mut r = residuals(&camera, x, p, root);
    let mut cost = 0.5 * r.norm_squared();
    let mut j = jacobian(&camera, x, root, square);
    let mut damping = INITIAL_DAMPING * j.tr_mul(&j).diagonal().max();
    let mut growth = 2.0;
    let mut iterations = 0;
    while iterations < MAX_ITERATIONS {
        let gradient = j.tr_mul(&r);
        if gradient.amax() <= GRADIENT_TOLERANCE {
            break;
        }
        iterations += 1;
        let mut h = j.tr_mul(&j);
        for k in 0..h.nrows() {
            h[(k, k)] += damping;
        }
        let Some(step) = h.cholesky().map(|c| -c.solve(&gradient)) else {
            damping *= growth;
            growth *= 2.0;
            continue;
        };
        let size = camera.scale.iter().chain(&camera.translation);
        let parameters = size.map(|v| v * v).sum::<f64>().sqrt();
        if step.norm() <= STEP_TOLERANCE * (parameters + STEP_TOLERANCE) {
            break;
        }
        let trial = stepped(&camera, &step, square);
        let trial_r = residuals(&trial, x, p, root);
        let trial_cost = 0.5 * trial_r.norm_squared();
        let predicted = 0.5 * step.dot(&(&step * damping - &gradient));
        let gain = (cost - trial_cost) / predicted;
        if is_usable(&trial) && gain > 0.0 {
            camera = trial;
            r = trial_r;
            cost = trial_cost;
            j = jacobian(&camera, x, root, square);
            damping *= (1.0 / 3.0f64).max(1.0 - (2.0 * gain - 1.0).powi(3));
            growth = 2.0;
        } else {
            damping *= growth;
            growth *= 2.0;
        }
    }
    camera.rotation.renormalize();
    Refined {
        camera,
        cost,
        iterations,
    }
}

/// `[root₀ (project(x₀) − p₀), …]` flattened as `(u₀, v₀, u₁, v₁, …)`.
fn residuals(
    camera: &WeakPerspective,
    x: &Matrix3xX<f64>,
    p: &Matrix2xX<f64>,
    root: &[f64],
) -> DVector<f64> {
    DVector::from_iterator(
        2 * x.ncols(),
        x.column_iter()
            .zip(p.column_iter())
            .zip(root)
            .flat_map(|((xi, pi), &w)| {
                let q = camera.project(&xi.into_owned());
                [(q[0] - pi[0]) * w, (q[1] - pi[1]) * w]
            }),
    )
}

/// The Jacobian of [`residuals`] in `δ = (ω, tx, ty, αx, αy)` (or `(ω, tx,
/// ty, α)` with square pixels) at `δ = 0`. With `y = R x`,
/// `∂y/∂ω = −[y]ₓ`, so `∂u/∂ω = αx (0, y₃, −y₂)` and `∂v/∂ω = αy (−y₃, 0, y₁)`;
/// click k's rows are scaled by `root[k]`.
fn jacobian(
    camera: &WeakPerspective,
    x: &Matrix3xX<f64>,
    root: &[f64],
    square: bool,
) -> DMatrix<f64> {
    let [ax, ay] = camera.scale;
    let mut j = DMatrix::zeros(2 * x.ncols(), if square { 6 } else { 7 });
    for (i, (xi, &w)) in x.column_iter().zip(root).enumerate() {
        let y: Vector3<f64> = camera.rotation * xi;
        let (u, v) = (2 * i, 2 * i + 1);
        j[(u, 1)] = ax * y.z * w;
        j[(u, 2)] = -ax * y.y * w;
        j[(v, 0)] = -ay * y.z * w;
        j[(v, 2)] = ay * y.x * w;
        j[(u, 3)] = w;
        j[(v, 4)] = w;
        j[(u, 5)] = y.x * w;
        j[(v, if square { 5 } else { 6 })] = y.y * w;
    }
    j
}

/// The camera after the step `δ` of [`jacobian`]'s parameters.
fn stepped(camera: &WeakPerspective, step: &DVector<f64>, square: bool) -> WeakPerspective {
    let [ax, ay] = camera.scale;
    let [tx, ty] = camera.translation;
    let scale = if square {
        [ax + step[5], ay + step[5]]
    } else {
        [ax + step[5], ay + step[6]]
    };
    WeakPerspective {
        scale,
        rotation: Rotation3::new(step.fixed_rows::<3>(0).into_owned()) * camera.rotation,
        translation: [tx + step[3], ty + step[4]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(scale: [f64; 2]) -> WeakPerspective {
        WeakPerspective {
            scale,
            rotation: Rotation3::from_euler_angles(2.5, -0.7, 1.9),
            translation: [0.3, -0.2],
        }
    }

    fn cloud() -> Matrix3xX<f64> {
        Matrix3xX::from_fn(8, |i, j| {
            ((3 * i + 7 * j) % 5) as f64 * 0.4 - 0.8 + 0.1 * j as f64
        })
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let x = cloud();
        let p = Matrix2xX::zeros(x.ncols());
        for square in [false, true] {
            let c = camera(if square { [1.3; 2] } else { [1.3, 0.8] });
            let root: Vec<f64> = (0..x.ncols()).map(|k| 0.5 + 0.1 * k as f64).collect();
            let j = jacobian(&c, &x, &root, square);
            for k in 0..j.ncols() {
                let h = 1e-6;
                let mut step = DVector::zeros(j.ncols());
                step[k] = h;
                let plus = residuals(&stepped(&c, &step, square), &x, &p, &root);
                let minus = residuals(&stepped(&c, &(-step), square), &x, &p, &root);
                let numeric = (plus - minus) / (2.0 * h);
                assert!((numeric - j.column(k)).amax() < 1e-8, "column {k}");
            }
        }
    }

    #[test]
    fn nearest_camera_recovers_an_exact_scaled_rotation() {
        for scale in [[1.3, 0.8], [0.8, 1.3], [1.1, 1.1]] {
            let truth = camera(scale);
            let rows = truth.rotation.matrix().fixed_rows::<2>(0).into_owned();
            let m = Matrix2::from_diagonal(&Vector2::from(scale)) * rows;
            let fitted = nearest_camera(&m, false).unwrap();
            assert!((fitted.scale[0] - scale[0]).abs() < 1e-14);
            assert!((fitted.scale[1] - scale[1]).abs() < 1e-14);
            assert!((fitted.rotation.matrix() - truth.rotation.matrix()).amax() < 1e-14);
            assert!((fitted.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
        }
        assert!(nearest_camera(&Matrix2x3::zeros(), false).is_none());
    }

    #[test]
    fn planar_completions_are_orthogonal_equal_norm_rows() {
        let blocks = [
            Matrix2::new(1.0, 0.3, -0.2, 0.5),
            Matrix2::new(0.2, 0.0, 0.0, 1.0),
            Matrix2::new(1.0, 0.0, 1.0, 0.0),
        ];
        for a in blocks {
            for n in planar_completions(&a) {
                let m = Matrix2x3::from_columns(&[a.column(0), a.column(1), n.column(0)]);
                assert!(m.row(0).dot(&m.row(1)).abs() < 1e-14);
                assert!((m.row(0).norm() - m.row(1).norm()).abs() < 1e-14);
            }
        }
        let similarity = Matrix2::new(0.6, -0.8, 0.8, 0.6) * 2.0;
        assert_eq!(planar_completions(&similarity)[0], Vector2::zeros());
    }
}
