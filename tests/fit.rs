//! Algorithm 1 end to end on the synthetic animal (small tet meshes).

#![cfg(feature = "tetgen")]

mod common;

use common::annotate;
use fauna::annotations::{Annotations, ClickTarget};
use fauna::fit::output::StiffnessFile;
use fauna::fit::{fit, FitError, FitJob, FitParams, FitResult, Mode, ProgressRecord};
use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, Mesher, PrepareParams, PreparedTemplate};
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
    // an id names the image's output files: it must not leave the output directory
    let mut escaping = good.clone();
    escaping.images[0].id = "../view-0".into();
    for (case, annotations) in [
        ("few", few),
        ("range", out_of_range),
        ("bary", bad_bary),
        ("path", escaping),
    ] {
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
        Mesher::InProcess,
        Vec::new(),
    )
    .unwrap();
    let err = file.prior_for(&other).unwrap_err().to_string();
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

/// The files of fixed fits, one per mode (two articulated views, 291 tets,
/// 3 steps × 3 iterations, `robust` off), hash as they did when this test
/// was written (before robust clicks): the fits' results do not change
/// under refactoring or new options that are off. The hashes are FNV-1a of
/// each file's bytes; progress.jsonl and report.json carry timings and are
/// left out, and clicks.json is newer than the hashes.
#[test]
fn fixed_fits_write_the_files_they_always_wrote() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let annotations = annotate(&posed);
    let params = FitParams {
        steps: 3,
        max_iter: 3,
        robust: false,
        ..FitParams::default()
    };
    let prior = vec![1.2; template.tets.tets.len()];
    let fnv = |bytes: &[u8]| {
        bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x100000001b3)
        })
    };
    let mut seen = Vec::new();
    for mode in Mode::ALL {
        let mut solver = fauna::fit::solver_for(mode, None).unwrap();
        let name = solver.name();
        let prior = (mode == Mode::Prior).then_some(&prior[..]);
        let (result, _) = run(
            template,
            &annotations,
            mode,
            prior,
            &params,
            solver.as_mut(),
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut files = fauna::fit::output::write_fit(dir.path(), template, &result, name).unwrap();
        files.sort();
        for path in files {
            let file = path.file_name().unwrap().to_string_lossy().into_owned();
            // timings; and clicks.json, which these fits did not write
            if file == "progress.jsonl" || file == "report.json" || file == "clicks.json" {
                continue;
            }
            let hash = fnv(&std::fs::read(&path).unwrap());
            seen.push(format!("{mode}/{file} {hash:016x}"));
        }
    }
    let expected: &[&str] = &[
        "unbounded/cameras.json 0165c9fb50fda002",
        "unbounded/stiffness.glb cd4c17b5cf3dedec",
        "unbounded/stiffness.json 03db311a4d94381e",
        "unbounded/view-0.glb abc03a8f1a417aec",
        "unbounded/view-0.obj e539afd2723d6cb0",
        "unbounded/view-0.tets.json 54df02627098deb0",
        "unbounded/view-1.glb 06df27c8f96ed52b",
        "unbounded/view-1.obj ddfeb082321ba2d5",
        "unbounded/view-1.tets.json 28ac439c2897812c",
        "uniform/cameras.json 119fb480c06c6dc7",
        "uniform/stiffness.glb cd4c17b5cf3dedec",
        "uniform/stiffness.json 8d1097783c0a196a",
        "uniform/view-0.glb 1c01fc4045b26b54",
        "uniform/view-0.obj c01e82ea06133498",
        "uniform/view-0.tets.json 76238c9cf73a28f9",
        "uniform/view-1.glb 4afea8e9ee8640e0",
        "uniform/view-1.obj c83f576c291dd19b",
        "uniform/view-1.tets.json 0475db5e64f3eca6",
        "proposed/cameras.json da4f4c94a3898ec9",
        "proposed/stiffness.glb 4233ce874405349c",
        "proposed/stiffness.json 53a1adff1e73b1a8",
        "proposed/view-0.glb 71d94ea9bbff199e",
        "proposed/view-0.obj 2ee91d7700d792e9",
        "proposed/view-0.tets.json 2145c9e27e65b4ac",
        "proposed/view-1.glb 6e305a841c0a524f",
        "proposed/view-1.obj a503ccb508fdaad3",
        "proposed/view-1.tets.json 2c44e4d7f451d07b",
        "prior/cameras.json 7aeef639c4ec5f68",
        "prior/stiffness.glb 8e25f7271a01b6c4",
        "prior/stiffness.json e67b2ab594e512da",
        "prior/view-0.glb bc9dda6c1c4f21ad",
        "prior/view-0.obj 17f5b7b1c6ef316e",
        "prior/view-0.tets.json 08519013f7fb652c",
        "prior/view-1.glb bd58d3455d019e05",
        "prior/view-1.obj 3c0e157d6f2a2694",
        "prior/view-1.tets.json c8846934cc3a0b71",
    ];
    assert_eq!(seen, expected, "the files of the fixed fits changed");
}

/// With `robust` on, exact clicks lose nothing: no click is left out, no
/// click is suspect, and the fit is the one with `robust` off, to the bit.
#[test]
fn robust_fits_of_exact_clicks_are_the_plain_fits() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let annotations = annotate(&posed);
    let fit = |mode, robust| {
        let params = FitParams {
            steps: 3,
            max_iter: 3,
            robust,
            ..FitParams::default()
        };
        let mut solver = fauna::fit::solver_for(mode, None).unwrap();
        run(template, &annotations, mode, None, &params, solver.as_mut())
            .unwrap()
            .0
    };
    for mode in [Mode::Unbounded, Mode::Proposed] {
        let (robust, plain) = (fit(mode, true), fit(mode, false));
        for (a, b) in robust.images.iter().zip(&plain.images) {
            assert!(
                a.clicks.iter().all(|c| c.weight == 1.0 && !c.suspect),
                "{mode} {}",
                a.id
            );
            assert_eq!(a.tet_vertices, b.tet_vertices, "{mode} {}", a.id);
            assert_eq!(a.camera, b.camera, "{mode} {}", a.id);
        }
        assert_eq!(robust.bounds, plain.bounds);
    }
}

/// In every mode, a click on the far side of the animal is left out and
/// flagged; the fit is then close to the fit without that click, while with
/// `robust` off it is pulled away.
#[test]
fn a_wrong_click_is_left_out_and_flagged() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let clean = annotate(&posed);
    let mut wrong = clean.clone();
    let clicks = &mut wrong.images[0].clicks;
    let n = clicks.len() as f64;
    let (cx, cy) = (
        clicks.iter().map(|c| c.x).sum::<f64>() / n,
        clicks.iter().map(|c| c.y).sum::<f64>() / n,
    );
    // the click farthest from the centroid, mirrored through it
    let k = (0..clicks.len())
        .max_by(|&a, &b| {
            let d = |c: &fauna::annotations::Click| (c.x - cx).hypot(c.y - cy);
            d(&clicks[a]).total_cmp(&d(&clicks[b]))
        })
        .unwrap();
    clicks[k].x = 2.0 * cx - clicks[k].x;
    clicks[k].y = 2.0 * cy - clicks[k].y;
    let mut without = clean.clone();
    without.images[0].clicks.remove(k);
    let diagonal = data.template.mesh.bounding_box().unwrap().diagonal();
    let prior = vec![1.5; template.tets.tets.len()];
    for mode in [Mode::Unbounded, Mode::Uniform, Mode::Proposed, Mode::Prior] {
        let fitted = |annotations: &Annotations, robust| {
            let params = FitParams {
                steps: 3,
                max_iter: 3,
                robust,
                ..FitParams::default()
            };
            let mut solver = fauna::fit::solver_for(mode, None).unwrap();
            let prior = (mode == Mode::Prior).then_some(prior.as_slice());
            run(template, annotations, mode, prior, &params, solver.as_mut())
                .unwrap()
                .0
        };
        let (robust, plain, reference) = (
            fitted(&wrong, true),
            fitted(&wrong, false),
            fitted(&without, false),
        );
        let verdict = &robust.images[0].clicks;
        let flagged: Vec<usize> = verdict
            .iter()
            .filter(|c| c.suspect)
            .map(|c| c.index)
            .collect();
        assert_eq!(flagged, [k], "{mode}: {verdict:?}");
        assert_eq!(verdict[k].weight, 0.0, "{mode}");
        assert!(
            robust.images[1]
                .clicks
                .iter()
                .all(|c| !c.suspect && c.weight == 1.0),
            "{mode}"
        );
        // the verdict's fitted pixel is the camera's projection of the fitted surface
        let ClickTarget::Vertex(v) = wrong.images[0].clicks[k].target else {
            unreachable!()
        };
        let [x, y] = robust.images[0]
            .camera
            .project(&robust.images[0].surface[v as usize]);
        assert!(
            (x - verdict[k].fitted_x).abs() < 1e-9 && (y - verdict[k].fitted_y).abs() < 1e-9,
            "{mode}"
        );
        let gap = |a: &FitResult, b: &FitResult| {
            let (s, t) = (&a.images[0].surface, &b.images[0].surface);
            s.iter().zip(t).map(|(p, q)| (p - q).norm()).sum::<f64>() / s.len() as f64 / diagonal
        };
        // the robust fit is the fit without the wrong click (up to the
        // stopping points of the solves: the image is normalised by all of
        // its clicks; 0.6–4e-4 of the diagonal apart), the plain one is far off
        let (near, far) = (gap(&robust, &reference), gap(&plain, &reference));
        eprintln!("{mode}: robust {near:.2e}, plain {far:.2e} from the fit without the click");
        assert!(near < 1e-3 && far > 10.0 * near, "{mode}: {near} {far}");
    }
}

/// An image whose pixels belong to other clicks (shuffled) is an error
/// naming it, not a fit.
#[test]
fn an_image_whose_clicks_disagree_is_an_error_naming_it() {
    let (data, template) = dataset();
    let posed: Vec<SurfaceMesh> = data.poses.iter().take(2).map(|p| p.mesh.clone()).collect();
    let mut annotations = annotate(&posed);
    let clicks = &mut annotations.images[1].clicks;
    let pixels: Vec<(f64, f64)> = clicks.iter().map(|c| (c.x, c.y)).collect();
    for (k, click) in clicks.iter_mut().enumerate() {
        (click.x, click.y) = pixels[(7 * k + 3) % pixels.len()];
    }
    let params = FitParams {
        steps: 2,
        max_iter: 2,
        ..FitParams::default()
    };
    let mut solver = fauna::solve::admm::AdmmSolver::default();
    let err = run(
        template,
        &annotations,
        Mode::Proposed,
        None,
        &params,
        &mut solver,
    )
    .unwrap_err();
    assert!(
        matches!(&err, FitError::NoConsensus { image, .. } if image == "view-1"),
        "{err}"
    );
    assert!(err.to_string().contains("view-1"), "{err}");
}
