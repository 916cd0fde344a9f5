//! Algorithm 1 end to end on the synthetic animal (small tet meshes).

#![cfg(feature = "tetgen")]

mod common;

use common::annotate;
use fauna::annotations::{Annotations, ClickTarget};
use fauna::fit::output::StiffnessFile;
use fauna::fit::{fit, FitError, FitJob, FitParams, FitResult, Mode, ProgressRecord};
use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, PrepareParams, PreparedTemplate};
use fauna::solve::unbounded::LeastSquaresSolver;
use fauna::solve::ConvexSolver;
use fauna::synth::SynthDataset;
use nalgebra::Rotation3;
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

fn dataset() -> &'static (SynthDataset, PreparedTemplate) {
    static DATA: OnceLock<(SynthDataset, PreparedTemplate)> = OnceLock::new();
    DATA.get_or_init(|| common::synthetic(300))
}

fn run(
    template: &PreparedTemplate,
    annotations: &Annotations,
    mode: Mode,
    prior: Option<&[f64]>,
    params: &FitParams,
    solver: &mut dyn ConvexSolver,
) -> Result<(FitResult, Vec<ProgressRecord>), FitError> {
    let mut records = Vec::new();
    let job = FitJob {
        template,
        annotations,
        mode,
        prior,
        params,
    };
    let result = fit(
        &job,
        solver,
        &mut |r| records.push(r.clone()),
        &AtomicBool::new(false),
    )?;
    Ok((result, records))
}

fn rigid_copies(template: &SurfaceMesh, count: usize) -> Vec<SurfaceMesh> {
    (0..count)
        .map(|i| {
            let r = Rotation3::from_euler_angles(0.1 * i as f64, 0.3, -0.2);
            template.map_positions(|p| r * p + Vec3::new(0.5, -0.2, 0.1 * i as f64))
        })
        .collect()
}

#[test]
fn unbounded_fit_of_a_rigid_truth_is_exact_and_undistorted() {
    let (data, template) = dataset();
    let annotations = annotate(&rigid_copies(&data.template.mesh, 2));
    let params = FitParams::default();
    let (result, records) = run(
        template,
        &annotations,
        Mode::Unbounded,
        None,
        &params,
        &mut LeastSquaresSolver,
    )
    .unwrap();
    assert_eq!(records.len(), 1);
    for image in &result.images {
        assert!(
            image.reprojection_rmse_px < 1e-3,
            "{}: {}",
            image.id,
            image.reprojection_rmse_px
        );
    }
    let last = &records[0];
    assert!(last.max_distortion <= 1.0 + 1e-4, "{}", last.max_distortion);
    assert_eq!(last.flipped_tets, 0);
    // the fitted cameras reproduce the clicks in pixels
    for (image, annotated) in result.images.iter().zip(&annotations.images) {
        for click in &annotated.clicks {
            let ClickTarget::Vertex(v) = click.target else {
                unreachable!()
            };
            let [x, y] = image.camera.project(&image.surface[v as usize]);
            assert!((x - click.x).abs() < 1e-2 && (y - click.y).abs() < 1e-2);
        }
    }
}

#[test]
fn unbounded_fit_follows_an_articulated_pose() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let annotations = annotate(&posed);
    let (result, records) = run(
        template,
        &annotations,
        Mode::Unbounded,
        None,
        &FitParams::default(),
        &mut LeastSquaresSolver,
    )
    .unwrap();
    let diagonal = data.template.mesh.bounding_box().unwrap().diagonal();
    for image in &result.images {
        assert!(
            image.reprojection_rmse_px < 3.0,
            "{}: {} px",
            image.id,
            image.reprojection_rmse_px
        );
    }
    assert!(records[0].energy.total.is_finite());
    // the surface moved towards the pose: clicked vertices reproject near their clicks
    assert!(result.images[0]
        .surface
        .iter()
        .all(|p| p.iter().all(|c| c.is_finite())));
    assert!(diagonal > 0.0);
}

#[test]
fn bad_annotations_are_errors_naming_the_image() {
    let (data, template) = dataset();
    let good = annotate(&rigid_copies(&data.template.mesh, 1));
    let params = FitParams::default();
    let mut few = good.clone();
    few.images[0].clicks.truncate(5);
    let mut out_of_range = good.clone();
    out_of_range.images[0].clicks[0].target = ClickTarget::Vertex(10_000_000);
    let mut bad_bary = good.clone();
    bad_bary.images[0].clicks[1].target = ClickTarget::Face {
        face: 0,
        bary: [0.5, 0.5, 0.5],
    };
    for (case, annotations) in [("few", few), ("range", out_of_range), ("bary", bad_bary)] {
        let err = run(
            template,
            &annotations,
            Mode::Unbounded,
            None,
            &params,
            &mut LeastSquaresSolver,
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, FitError::Annotations(_)), "{case}: {text}");
        assert!(text.contains("view-0"), "{case}: {text}");
    }
}

#[test]
fn a_prior_of_the_wrong_size_and_a_missing_prior_are_errors() {
    let (data, template) = dataset();
    let annotations = annotate(&rigid_copies(&data.template.mesh, 1));
    let params = FitParams::default();
    let wrong = vec![1.1; template.tets.tets.len() + 1];
    let err = run(
        template,
        &annotations,
        Mode::Prior,
        Some(&wrong),
        &params,
        &mut LeastSquaresSolver,
    )
    .unwrap_err();
    assert!(matches!(err, FitError::PriorMismatch { .. }), "{err}");
    let err = run(
        template,
        &annotations,
        Mode::Prior,
        None,
        &params,
        &mut LeastSquaresSolver,
    )
    .unwrap_err();
    assert!(matches!(err, FitError::MissingPrior), "{err}");
}

#[test]
fn a_stiffness_file_is_a_prior_only_for_its_own_tet_mesh() {
    let (data, template) = dataset();
    let annotations = annotate(&rigid_copies(&data.template.mesh, 1));
    let (result, _) = run(
        template,
        &annotations,
        Mode::Unbounded,
        None,
        &FitParams::default(),
        &mut LeastSquaresSolver,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    fauna::fit::output::write_fit(dir.path(), template, &result, "sparse-cholesky").unwrap();
    let text = std::fs::read_to_string(dir.path().join("stiffness.json")).unwrap();
    let file: StiffnessFile = serde_json::from_str(&text).unwrap();
    assert_eq!(file.prior_for(template).unwrap(), result.bounds);
    let other = prepare(
        &data.template.mesh,
        None,
        &PrepareParams {
            target_tets: 200,
            ..PrepareParams::default()
        },
        Vec::new(),
    )
    .unwrap();
    let err = file.prior_for(&other).unwrap_err();
    assert!(err.contains("another tet mesh"), "{err}");
}

mod bounded {
    use super::*;
    use fauna::solve::SolverKind;
    use fauna::tet::deform::DeformationGradient;

    /// Every bounded solver in this build, with the fits' settings.
    fn solvers() -> Vec<(SolverKind, Box<dyn ConvexSolver + Send>)> {
        SolverKind::ALL
            .into_iter()
            .filter_map(|k| k.bounded_solver().ok().map(|s| (k, s)))
            .collect()
    }

    /// max(σmax, 1/σmin) / c_j over all images and tets, and the flips.
    fn worst_distortion(template: &PreparedTemplate, result: &FitResult) -> (f64, usize) {
        let gradient = DeformationGradient::new(&template.tets).unwrap();
        let mut worst: f64 = 0.0;
        let mut flips = 0;
        for image in &result.images {
            for (j, a) in gradient.apply(&image.tet_vertices).iter().enumerate() {
                let s = a.singular_values();
                flips += (a.determinant() <= 0.0) as usize;
                worst = worst.max(s.max().max(1.0 / s.min()) / result.bounds[j]);
            }
        }
        (worst, flips)
    }

    fn quick() -> FitParams {
        FitParams {
            steps: 3,
            max_iter: 3,
            ..FitParams::default()
        }
    }

    #[test]
    fn rigid_truth_is_fitted_in_every_bounded_mode() {
        let (data, template) = dataset();
        let annotations = annotate(&rigid_copies(&data.template.mesh, 2));
        let prior = vec![1.2; template.tets.tets.len()];
        for (kind, mut solver) in solvers() {
            for mode in [Mode::Uniform, Mode::Proposed, Mode::Prior] {
                let (result, records) = run(
                    template,
                    &annotations,
                    mode,
                    Some(&prior),
                    &quick(),
                    solver.as_mut(),
                )
                .unwrap();
                for image in &result.images {
                    assert!(
                        image.reprojection_rmse_px < 1e-3,
                        "{kind} {mode} {}: {}",
                        image.id,
                        image.reprojection_rmse_px
                    );
                }
                let last = records.last().unwrap();
                assert!(
                    last.max_distortion <= 1.0 + 1e-4,
                    "{kind} {mode}: {}",
                    last.max_distortion
                );
            }
        }
    }

    #[test]
    fn bounds_hold_and_nothing_flips_on_articulated_poses() {
        let (data, template) = dataset();
        let posed: Vec<SurfaceMesh> = data.poses.iter().take(3).map(|p| p.mesh.clone()).collect();
        let annotations = annotate(&posed);
        for (kind, mut solver) in solvers() {
            for mode in [Mode::Uniform, Mode::Proposed] {
                let (result, _) = run(
                    template,
                    &annotations,
                    mode,
                    None,
                    &quick(),
                    solver.as_mut(),
                )
                .unwrap();
                let (worst, flips) = worst_distortion(template, &result);
                assert!(
                    worst <= 1.0 + 1e-4,
                    "{kind} {mode}: distortion over bound {worst}"
                );
                assert_eq!(flips, 0, "{kind} {mode}");
            }
        }
    }

    #[test]
    fn learned_stiffness_goes_to_the_joints() {
        let (data, template, result) = common::articulated_fit();
        let bends = |name: &str| common::ARTICULATED.contains(&name);
        // a tet is at a joint when its centroid's nearest template vertex is
        // within a bent joint's influence (joints.json)
        let joints = fauna::synth::joints_json(&data.template);
        let mut at_joint = vec![false; data.template.mesh.positions.len()];
        for joint in joints["joints"].as_array().unwrap() {
            if bends(joint["name"].as_str().unwrap()) {
                for v in joint["influence"].as_array().unwrap() {
                    at_joint[v.as_u64().unwrap() as usize] = true;
                }
            }
        }
        let grid = fauna::spatial::PointGrid::from_points(&data.template.mesh.positions, 0.05);
        let s = result.stiffness();
        let (mut joint, mut rest) = (Vec::new(), Vec::new());
        for (j, tet) in template.tets.tets.iter().enumerate() {
            let c = tet
                .iter()
                .map(|&v| template.tets.vertices[v as usize])
                .sum::<Vec3>()
                / 4.0;
            if at_joint[grid.nearest(&c).unwrap()] {
                joint.push(s[j])
            } else {
                rest.push(s[j])
            }
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len().max(1) as f64;
        eprintln!(
            "joints {} ({}) vs rest {} ({})",
            mean(&joint),
            joint.len(),
            mean(&rest),
            rest.len()
        );
        assert!(!joint.is_empty() && !rest.is_empty());
        assert!(
            mean(&joint) >= 3.0 * mean(&rest),
            "joints {} vs rest {}",
            mean(&joint),
            mean(&rest)
        );
    }

    #[test]
    fn a_prior_gives_the_prior_bounds() {
        let (data, template) = dataset();
        let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
        let new_image = annotate(&[data.poses[2].mesh.clone()]);
        for (kind, mut solver) in solvers() {
            let (learned, _) = run(
                template,
                &annotate(&posed),
                Mode::Proposed,
                None,
                &quick(),
                solver.as_mut(),
            )
            .unwrap();
            let (fitted, _) = run(
                template,
                &new_image,
                Mode::Prior,
                Some(&learned.bounds),
                &quick(),
                kind.bounded_solver().unwrap().as_mut(),
            )
            .unwrap();
            for (a, b) in fitted.bounds.iter().zip(&learned.bounds) {
                assert!((a - b.max(1.01)).abs() < 1e-9, "{kind}: {a} vs {b}");
            }
            let (worst, flips) = worst_distortion(template, &fitted);
            assert!(worst <= 1.0 + 1e-4 && flips == 0, "{kind}: {worst} {flips}");
        }
    }
}

/// An ADMM fit is the same to the bit on one thread and on two: no result
/// depends on how rayon splits the work (what makes the service's and the
/// CLI's result files byte-identical in the bounded modes).
#[test]
fn a_bounded_fit_does_not_depend_on_the_number_of_threads() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let annotations = annotate(&posed);
    let params = FitParams {
        steps: 3,
        max_iter: 3,
        ..FitParams::default()
    };
    let fitted = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut solver = fauna::solve::admm::AdmmSolver::default();
            run(
                template,
                &annotations,
                Mode::Proposed,
                None,
                &params,
                &mut solver,
            )
            .unwrap()
            .0
        })
    };
    let (one, two) = (fitted(1), fitted(2));
    assert_eq!(one.bounds, two.bounds);
    for (a, b) in one.images.iter().zip(&two.images) {
        assert_eq!(a.tet_vertices, b.tet_vertices, "{}", a.id);
        assert_eq!(a.camera, b.camera, "{}", a.id);
    }
}
