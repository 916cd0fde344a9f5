//! Fitting the weak-perspective camera (eqn:camera, docs/design.md §3.2) to
//! synthetic clicks of known cameras.

use fauna::camera::{fit_weak_perspective, CameraError, CameraFitOptions, WeakPerspective};
use fauna::mesh::Vec3;
use nalgebra::{Rotation3, UnitQuaternion, Vector3, Vector4};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::f64::consts::{FRAC_PI_2, PI};

const FREE: CameraFitOptions = CameraFitOptions {
    square_pixels: false,
};
const SQUARE: CameraFitOptions = CameraFitOptions {
    square_pixels: true,
};

fn uniform_rotation(rng: &mut ChaCha8Rng) -> Rotation3<f64> {
    let normal = Normal::new(0.0, 1.0).unwrap();
    let q = Vector4::from_fn(|_, _| normal.sample(rng));
    UnitQuaternion::from_quaternion(q.into()).to_rotation_matrix()
}

/// A random camera looking at the box with y down in the image: a uniform
/// rotation followed by a half turn about the camera's x axis.
fn random_camera(rng: &mut ChaCha8Rng, square: bool) -> WeakPerspective {
    let y_down = Rotation3::from_axis_angle(&Vector3::x_axis(), PI);
    let ax = rng.random_range(150.0..250.0);
    let ay = if square {
        ax
    } else {
        ax * rng.random_range(1.05..1.3)
    };
    WeakPerspective {
        scale: [ax, ay],
        rotation: y_down * uniform_rotation(rng),
        translation: [
            rng.random_range(200.0..400.0),
            rng.random_range(150.0..300.0),
        ],
    }
}

/// `n` points uniform in a box of a template's proportions.
fn box_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.3..0.3),
            )
        })
        .collect()
}

fn clicks(camera: &WeakPerspective, points: &[Vec3]) -> Vec<[f64; 2]> {
    points.iter().map(|x| camera.project(x)).collect()
}

fn noisy(pixels: &[[f64; 2]], sigma: f64, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let noise = Normal::new(0.0, sigma).unwrap();
    pixels
        .iter()
        .map(|p| [p[0] + noise.sample(rng), p[1] + noise.sample(rng)])
        .collect()
}

/// The angle between two rotations, from `‖R₁ − R₂‖_F = √8 sin(θ/2)`, which
/// unlike `acos((tr − 1)/2)` stays accurate for small angles.
fn angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    let chord = (a.matrix() - b.matrix()).norm() / 8f64.sqrt();
    2.0 * chord.min(1.0).asin()
}

/// Rotation angle, largest relative scale error and largest translation
/// error (pixels) of `fitted` against `truth`.
fn errors(fitted: &WeakPerspective, truth: &WeakPerspective) -> (f64, f64, f64) {
    let angle = angle_between(&fitted.rotation, &truth.rotation);
    let scale = (0..2)
        .map(|k| (fitted.scale[k] / truth.scale[k] - 1.0).abs())
        .fold(0.0, f64::max);
    let translation = (0..2)
        .map(|k| (fitted.translation[k] - truth.translation[k]).abs())
        .fold(0.0, f64::max);
    (angle, scale, translation)
}

fn assert_recovered(fitted: &WeakPerspective, truth: &WeakPerspective) {
    let (angle, scale, translation) = errors(fitted, truth);
    assert!(angle < 1e-8, "rotation off by {angle} rad");
    assert!(scale < 1e-8, "scale off by {scale} (relative)");
    assert!(
        translation < 1e-8 * 400.0,
        "translation off by {translation} px"
    );
    assert!((fitted.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
}

#[test]
fn noise_free_clicks_recover_the_camera() {
    for seed in 0..20 {
        for (square, options) in [(false, FREE), (true, SQUARE)] {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let truth = random_camera(&mut rng, square);
            let points = box_points(&mut rng, 30);
            let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &options).unwrap();
            assert_recovered(&fit.camera, &truth);
            assert!(fit.rmse < 1e-9, "seed {seed}: rmse {}", fit.rmse);
            assert!(fit.iterations <= 100);
            if square {
                assert_eq!(fit.camera.scale[0], fit.camera.scale[1]);
            }
        }
    }
}

#[test]
fn free_scales_fit_a_square_pixel_camera_as_square() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let truth = random_camera(&mut rng, true);
    let points = box_points(&mut rng, 30);
    let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &FREE).unwrap();
    assert_recovered(&fit.camera, &truth);
}

#[test]
fn exactly_six_clicks_suffice() {
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let truth = random_camera(&mut rng, false);
        let points = box_points(&mut rng, 6);
        let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &FREE).unwrap();
        assert_recovered(&fit.camera, &truth);
        assert!(fit.rmse < 1e-9);
    }
}

/// Views from below, from behind and upside down: far from the identity, so
/// a local method started at R = I would fail; the affine start does not.
#[test]
fn views_far_from_the_identity_are_recovered() {
    let rx = |a: f64| Rotation3::from_axis_angle(&Vector3::x_axis(), a);
    let ry = |a: f64| Rotation3::from_axis_angle(&Vector3::y_axis(), a);
    let rz = |a: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), a);
    let rotations = [
        rx(FRAC_PI_2),                   // from below
        rx(-FRAC_PI_2),                  // from above
        ry(PI),                          // from behind
        rx(PI) * ry(PI),                 // from behind, y down
        rx(PI) * ry(PI - 0.2) * rx(1.3), // behind and below, y down
        rz(PI) * rx(2.8),                // upside down, nearly reversed
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let points = box_points(&mut rng, 30);
    for rotation in rotations {
        for (square, options) in [(false, FREE), (true, SQUARE)] {
            let truth = WeakPerspective {
                scale: if square { [200.0; 2] } else { [180.0, 230.0] },
                rotation,
                translation: [320.0, 240.0],
            };
            let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &options).unwrap();
            assert_recovered(&fit.camera, &truth);
            let noisy_clicks = noisy(&clicks(&truth, &points), 1.0, &mut rng);
            let fit = fit_weak_perspective(&points, &noisy_clicks, &options).unwrap();
            let (angle, _, _) = errors(&fit.camera, &truth);
            assert!(angle < 0.02, "noisy fit off by {angle} rad");
        }
    }
}

/// With Gaussian noise σ per coordinate, the least-squares RMSE is about
/// σ √((2n − k) / 2n) for k parameters, and never above the true camera's.
#[test]
fn noisy_clicks_fit_to_the_noise_level() {
    let (n, sigma, seeds) = (30, 1.0, 20);
    for (square, options, parameters) in [(false, FREE, 7.0), (true, SQUARE, 6.0)] {
        let mut squared = 0.0;
        for seed in 0..seeds {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
            let truth = random_camera(&mut rng, square);
            let points = box_points(&mut rng, n);
            let pixels = noisy(&clicks(&truth, &points), sigma, &mut rng);
            let fit = fit_weak_perspective(&points, &pixels, &options).unwrap();
            let truth_rmse = truth.reprojection_rmse(&points, &pixels);
            assert!(fit.rmse <= truth_rmse * (1.0 + 1e-12), "seed {seed}");
            assert!((fit.rmse - fit.camera.reprojection_rmse(&points, &pixels)).abs() < 1e-12);
            assert!((0.6..1.3).contains(&(fit.rmse / sigma)), "seed {seed}");
            let (angle, scale, _) = errors(&fit.camera, &truth);
            assert!(
                angle < 0.02 && scale < 0.02,
                "seed {seed}: {angle} rad, {scale}"
            );
            squared += fit.rmse * fit.rmse;
        }
        let ratio = (squared / seeds as f64).sqrt() / sigma;
        let expected = ((2.0 * n as f64 - parameters) / (2.0 * n as f64)).sqrt();
        println!("square pixels {square}: pooled RMSE / σ = {ratio:.4} (expected {expected:.4})");
        assert!((ratio - 1.0).abs() < 0.2);
        assert!((ratio - expected).abs() < 0.1);
    }
}

/// Points in a random plane through the box.
fn plane_points(rng: &mut ChaCha8Rng, n: usize) -> (Vec<Vec3>, Vector3<f64>) {
    let frame = uniform_rotation(rng);
    let points = (0..n)
        .map(|_| {
            let local = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.6..0.6),
                0.0,
            );
            frame * local + Vec3::new(0.1, -0.2, 0.3)
        })
        .collect();
    (points, frame * Vector3::z())
}

/// Coplanar points determine a square-pixel camera up to the mirror image
/// through the plane; both fit the clicks exactly.
#[test]
fn coplanar_points_fit_a_square_pixel_camera_up_to_the_mirror_image() {
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(200 + seed);
        let truth = random_camera(&mut rng, true);
        let (points, normal) = plane_points(&mut rng, 20);
        let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &SQUARE).unwrap();
        assert!(fit.rmse < 1e-9, "seed {seed}: rmse {}", fit.rmse);
        assert!((fit.camera.scale[0] / truth.scale[0] - 1.0).abs() < 1e-8);
        // The mirror camera's rows are the true rows reflected through the plane.
        let mirror = nalgebra::Matrix3::identity() - 2.0 * normal * normal.transpose();
        let rows = |c: &WeakPerspective| c.rotation.matrix().fixed_rows::<2>(0).into_owned();
        let direct = (rows(&fit.camera) - rows(&truth)).amax();
        let mirrored = (rows(&fit.camera) - rows(&truth) * mirror).amax();
        assert!(
            direct.min(mirrored) < 1e-8,
            "seed {seed}: {direct} / {mirrored}"
        );
    }
}

/// With free scales coplanar points leave one degree of freedom: the fit is
/// still exact, though not unique.
#[test]
fn coplanar_points_with_free_scales_fit_exactly() {
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(300 + seed);
        let truth = random_camera(&mut rng, false);
        let (points, _) = plane_points(&mut rng, 20);
        let fit = fit_weak_perspective(&points, &clicks(&truth, &points), &FREE).unwrap();
        assert!(fit.rmse < 1e-9, "seed {seed}: rmse {}", fit.rmse);
    }
}

/// Nearly flat point sets with noise: the fit is at least as good as the
/// true camera, whichever start won.
#[test]
fn flat_and_coplanar_noisy_points_fit_at_least_as_well_as_the_truth() {
    for seed in 0..10 {
        for thickness in [0.0, 0.01, 0.05] {
            for (square, options) in [(false, FREE), (true, SQUARE)] {
                let mut rng = ChaCha8Rng::seed_from_u64(400 + seed);
                let truth = random_camera(&mut rng, square);
                let (mut points, normal) = plane_points(&mut rng, 30);
                for x in &mut points {
                    *x += normal * thickness * rng.random_range(-1.0..1.0);
                }
                let pixels = noisy(&clicks(&truth, &points), 1.0, &mut rng);
                let fit = fit_weak_perspective(&points, &pixels, &options).unwrap();
                let truth_rmse = truth.reprojection_rmse(&points, &pixels);
                assert!(
                    fit.rmse <= truth_rmse * (1.0 + 1e-9),
                    "seed {seed}, thickness {thickness}, square {square}: {} > {truth_rmse}",
                    fit.rmse
                );
            }
        }
    }
}

/// The fit does not depend on the units: scaling the template by 10^±200
/// scales α inversely and leaves the rest.
#[test]
fn extreme_units_are_handled() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let truth = random_camera(&mut rng, false);
    let points = box_points(&mut rng, 30);
    let pixels = clicks(&truth, &points);
    for unit in [1e200, 1e-200] {
        let scaled: Vec<Vec3> = points.iter().map(|x| x * unit).collect();
        let fit = fit_weak_perspective(&scaled, &pixels, &FREE).unwrap();
        let expected = WeakPerspective {
            scale: truth.scale.map(|a| a / unit),
            ..truth
        };
        assert_recovered(&fit.camera, &expected);
        assert!(fit.rmse < 1e-9);
    }
}

/// Clicks whose vertical spread is a fiftieth of what the points' layout
/// implies (as when a template far from the photo's pose is clicked): the
/// affine fit collapses the y axis (αy ≈ αx / 50), so free scales find no
/// usable camera and the fit falls back to square pixels.
#[test]
fn clicks_that_collapse_an_axis_get_a_square_pixel_camera() {
    for seed in 0..10 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth = random_camera(&mut rng, true);
        let points = box_points(&mut rng, 12);
        let pixels: Vec<[f64; 2]> = clicks(&truth, &points)
            .iter()
            .map(|p| [p[0], 240.0 + (p[1] - 240.0) / 50.0])
            .collect();
        let pixels = noisy(&pixels, 0.5, &mut rng);
        let fit = fit_weak_perspective(&points, &pixels, &FREE)
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert_eq!(fit.camera.scale[0], fit.camera.scale[1], "seed {seed}");
        // better than the camera that puts every click at their centroid
        let n = pixels.len() as f64;
        let centroid = [0, 1].map(|k| pixels.iter().map(|p| p[k]).sum::<f64>() / n);
        let spread = (pixels
            .iter()
            .map(|p| (p[0] - centroid[0]).powi(2) + (p[1] - centroid[1]).powi(2))
            .sum::<f64>()
            / (2.0 * n))
            .sqrt();
        assert!(
            fit.rmse < spread,
            "seed {seed}: rmse {} px, spread {spread} px",
            fit.rmse
        );
    }
}

fn error_of(points: &[Vec3], pixels: &[[f64; 2]]) -> CameraError {
    fit_weak_perspective(points, pixels, &FREE).unwrap_err()
}

#[test]
fn degenerate_clicks_are_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = random_camera(&mut rng, false);
    let points = box_points(&mut rng, 12);
    let pixels = clicks(&truth, &points);

    let five = error_of(&points[..5], &pixels[..5]);
    assert_eq!(five, CameraError::TooFewClicks(5));
    assert_eq!(
        five.to_string(),
        "5 clicks: a weak-perspective camera needs at least 6"
    );
    assert_eq!(
        error_of(&points[..1], &pixels[..1]).to_string(),
        "1 click: a weak-perspective camera needs at least 6"
    );
    assert_eq!(error_of(&[], &[]), CameraError::TooFewClicks(0));
    assert_eq!(
        error_of(&points, &pixels[..11]),
        CameraError::LengthMismatch {
            points: 12,
            pixels: 11
        }
    );

    let line: Vec<Vec3> = (0..12)
        .map(|k| Vec3::new(1.0, 2.0, 3.0) + Vec3::new(0.3, -0.1, 0.7) * k as f64)
        .collect();
    let collinear = error_of(&line, &pixels);
    assert_eq!(collinear, CameraError::CollinearPoints);
    assert_eq!(collinear.to_string(), "the clicked 3D points are collinear");
    let same = vec![Vec3::new(0.5, 0.5, 0.5); 12];
    assert_eq!(error_of(&same, &pixels), CameraError::CoincidentPoints);
    assert_eq!(
        error_of(&vec![Vec3::zeros(); 12], &pixels),
        CameraError::CoincidentPoints
    );

    assert_eq!(
        error_of(&points, &[[100.0, 50.0]; 12]),
        CameraError::CoincidentPixels
    );
    let pixel_line: Vec<[f64; 2]> = (0..12)
        .map(|k| [10.0 + 3.0 * k as f64, 20.0 - 2.0 * k as f64])
        .collect();
    assert_eq!(error_of(&points, &pixel_line), CameraError::CollinearPixels);
}

#[test]
fn non_finite_coordinates_are_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let truth = random_camera(&mut rng, false);
    let points = box_points(&mut rng, 8);
    let pixels = clicks(&truth, &points);
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut p = pixels.clone();
        p[3][1] = bad;
        let err = error_of(&points, &p);
        assert_eq!(err, CameraError::NonFinitePixel(3));
        assert_eq!(err.to_string(), "click 3 has a non-finite pixel coordinate");
        let mut x = points.clone();
        x[5].z = bad;
        let err = error_of(&x, &pixels);
        assert_eq!(err, CameraError::NonFinitePoint(5));
        assert_eq!(err.to_string(), "click 5 has a non-finite 3D point");
    }
}

/// `count` of the clicks (chosen at random) moved to where another point of
/// the box projects, at least 15% of the box's projected extent away: a
/// point clicked for another. Returns the moved clicks' indices.
fn misclick(
    rng: &mut ChaCha8Rng,
    camera: &WeakPerspective,
    pixels: &mut [[f64; 2]],
    count: usize,
) -> Vec<usize> {
    let corners: Vec<[f64; 2]> = [-1.0, 1.0]
        .iter()
        .flat_map(|&x| [-0.5, 0.5].map(move |y| (x, y)))
        .flat_map(|(x, y)| [-0.3, 0.3].map(move |z| camera.project(&Vec3::new(x, y, z))))
        .collect();
    let extent = (0..2)
        .map(|k| {
            let (lo, hi) = corners.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            });
            hi - lo
        })
        .fold(0.0, f64::max);
    let mut moved = rand::seq::index::sample(rng, pixels.len(), count).into_vec();
    moved.sort_unstable();
    for &k in &moved {
        loop {
            let other = camera.project(&box_points(rng, 1)[0]);
            if (other[0] - pixels[k][0]).hypot(other[1] - pixels[k][1]) >= 0.15 * extent {
                pixels[k] = other;
                break;
            }
        }
    }
    moved
}

/// With 10 of 35 clicks (29%) clicked for other points, the robust camera
/// is the true one (exact good clicks), or the least-squares camera of the
/// good clicks alone (noisy ones: the best any fit can do), and weighs out
/// exactly the wrong clicks.
#[test]
fn the_robust_camera_ignores_thirty_percent_of_wrong_clicks() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut least_squares_worst: f64 = 0.0;
    for trial in 0..40 {
        let square = trial % 2 == 1;
        let options = if square { SQUARE } else { FREE };
        let truth = random_camera(&mut rng, square);
        let points = box_points(&mut rng, 35);
        let sigma = if trial % 4 < 2 { 0.0 } else { 1.0 };
        let mut pixels = noisy(&clicks(&truth, &points), sigma, &mut rng);
        let wrong = misclick(&mut rng, &truth, &mut pixels, 10);
        let fit = fauna::camera::fit_robust(&points, &pixels, &options, 1.0).unwrap();
        let (good_points, good_pixels): (Vec<Vec3>, Vec<[f64; 2]>) = (0..35)
            .filter(|k| !wrong.contains(k))
            .map(|k| (points[k], pixels[k]))
            .unzip();
        let oracle = fit_weak_perspective(&good_points, &good_pixels, &options).unwrap();
        let (angle, scale, _) = errors(&fit.camera, &truth);
        let (oracle_angle, oracle_scale, _) = errors(&fit.camera, &oracle.camera);
        let context = format!("trial {trial} (σ {sigma} px)");
        if sigma == 0.0 {
            assert!(
                angle.to_degrees() < 1.0,
                "{context}: rotation off by {:.3}°",
                angle.to_degrees()
            );
            assert!(
                scale < 0.01,
                "{context}: scale off by {:.2}%",
                100.0 * scale
            );
        }
        assert!(
            oracle_angle.to_degrees() < 1.0 && oracle_scale < 0.01,
            "{context}: {:.3}° and {:.3}% from the good clicks' camera",
            oracle_angle.to_degrees(),
            100.0 * oracle_scale
        );
        // every wrong click is weighed out, every good one kept
        for (k, w) in fit.weights.iter().enumerate() {
            if wrong.contains(&k) {
                assert_eq!(*w, 0.0, "{context}: wrong click {k} has weight {w}");
            } else {
                assert!(*w > 0.0, "{context}: good click {k} is weighed out");
            }
        }
        let plain = fit_weak_perspective(&points, &pixels, &options).unwrap();
        least_squares_worst = least_squares_worst.max(errors(&plain.camera, &truth).0);
    }
    // the test is not vacuous: least squares does not survive these clicks
    assert!(
        least_squares_worst.to_degrees() > 5.0,
        "{}",
        least_squares_worst.to_degrees()
    );
}

#[test]
fn the_consensus_of_good_clicks_is_all_of_them() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for _ in 0..10 {
        let truth = random_camera(&mut rng, false);
        let points = box_points(&mut rng, 20);
        let pixels = noisy(&clicks(&truth, &points), 0.5, &mut rng);
        let consensus = fauna::camera::consensus_camera(&points, &pixels, 0.1, &FREE).unwrap();
        assert_eq!(consensus.agreeing(), 20);
        let exact = fit_weak_perspective(&points, &pixels, &FREE).unwrap();
        let (angle, scale, _) = errors(&consensus.camera, &exact.camera);
        assert!(angle < 1e-3 && scale < 1e-3, "{angle} {scale}");
    }
}
