//! The live preview's fit (`fauna::preview`): a rigid truth is found within
//! its bounds, clicks too few to outvote a wrong one still get an answer,
//! where the wrong one fits worst, and refinements go on towards the full
//! `prior` fit.

mod common;

use common::{annotate, articulated_poses};
use fauna::annotations::{AnnotatedImage, Annotations, ClickTarget, VERSION};
use fauna::eval::evaluate;
use fauna::fit::{fit, solver_for, FitError, FitJob, FitParams, Mode};
use fauna::mesh::SurfaceMesh;
use fauna::prepare::{prepare, Mesher, PreparedTemplate};
use fauna::preview;
use fauna::synth::{generate, SynthParams, Template};
use fauna::tet::deform::{distortion, DeformationGradient};
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

/// The synthetic template and its preview tets.
fn coarse() -> &'static (SurfaceMesh, PreparedTemplate) {
    static DATA: OnceLock<(SurfaceMesh, PreparedTemplate)> = OnceLock::new();
    DATA.get_or_init(|| {
        let mesh = Template::quadruped().unwrap().mesh;
        let prepared = prepare(
            &mesh,
            None,
            &preview::prepare_params(1),
            Mesher::InProcess,
            Vec::new(),
        )
        .unwrap();
        (mesh, prepared)
    })
}

/// One view of the template at rest, clicked on every 40th vertex.
fn rigid_view() -> AnnotatedImage {
    annotate(std::slice::from_ref(&coarse().0)).images.remove(0)
}

/// The largest max(σ₁, 1/σ₃) of the tets deformed to `vertices`.
fn max_distortion(template: &PreparedTemplate, vertices: &[fauna::mesh::Vec3]) -> f64 {
    let gradient = DeformationGradient::new(&template.tets).unwrap();
    gradient
        .apply(vertices)
        .iter()
        .map(distortion)
        .fold(0.0, f64::max)
}

#[test]
fn a_rigid_view_is_fitted_exactly_within_its_bounds() {
    let (mesh, template) = coarse();
    assert!(
        (100..=600).contains(&template.tets.tets.len()),
        "{} preview tets",
        template.tets.tets.len()
    );
    let image = rigid_view();
    let bounds = vec![1.05; template.tets.tets.len()];
    let answer = preview::preview(template, &image, &bounds, &AtomicBool::new(false)).unwrap();
    let fitted = &answer.result.images[0];
    assert!(
        fitted.reprojection_rmse_px < 0.5,
        "{}",
        fitted.reprojection_rmse_px
    );
    assert!(fitted.clicks.iter().all(|c| !c.suspect));
    assert_eq!(fitted.surface.len(), mesh.positions.len());
    // the bound holds up to the preview's loose solves
    let worst = max_distortion(template, &fitted.tet_vertices);
    assert!(worst <= 1.05 * 1.01, "max distortion {worst}");
}

#[test]
fn six_clicks_with_one_wrong_get_an_answer_where_it_fits_worst() {
    let (mesh, template) = coarse();
    let mut image = rigid_view();
    image.clicks.truncate(6);
    // the last click on the far side of the image
    let ClickTarget::Vertex(_) = image.clicks[5].target else {
        unreachable!()
    };
    image.clicks[5].x = 640.0 - image.clicks[5].x;
    image.clicks[5].y = 480.0 - image.clicks[5].y;
    let bounds = vec![1.05; template.tets.tets.len()];
    let answer = preview::preview(template, &image, &bounds, &AtomicBool::new(false)).unwrap();
    let clicks = &answer.result.images[0].clicks;
    assert_eq!(clicks.len(), 6);
    let worst = clicks
        .iter()
        .max_by(|a, b| a.residual_px.total_cmp(&b.residual_px))
        .unwrap();
    assert_eq!(worst.index, 5, "{clicks:?}");
    assert!(answer.result.images[0].surface.len() == mesh.positions.len());
}

#[test]
fn a_cancelled_preview_stops() {
    let (_, template) = coarse();
    let bounds = vec![1.05; template.tets.tets.len()];
    let e = preview::preview(template, &rigid_view(), &bounds, &AtomicBool::new(true)).unwrap_err();
    assert!(matches!(e, FitError::Cancelled), "{e}");
}

/// A posed view of the synthetic animal on its preview tets, under the
/// uniform bound `bound`: the template, the image, the bounds and the full
/// `prior` fit's surface.
fn posed_view(bound: f64) -> (PreparedTemplate, AnnotatedImage, Vec<f64>, SurfaceMesh) {
    let data = generate(&SynthParams {
        images: 2,
        ..SynthParams::default()
    })
    .unwrap();
    let image = annotate(&articulated_poses(&data, 2)).images.remove(1);
    let template = prepare(
        &data.template.mesh,
        None,
        &preview::prepare_params(1),
        Mesher::InProcess,
        Vec::new(),
    )
    .unwrap();
    let bounds = vec![bound; template.tets.tets.len()];
    let annotations = Annotations {
        version: VERSION,
        images: vec![image.clone()],
    };
    let full = fit(
        &FitJob {
            template: &template,
            annotations: &annotations,
            mode: Mode::Prior,
            prior: Some(&bounds),
            params: &FitParams::default(),
        },
        solver_for(Mode::Prior, None).unwrap().as_mut(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let reference = SurfaceMesh::new(
        full.images[0].surface.clone(),
        data.template.mesh.faces.clone(),
    );
    (template, image, bounds, reference)
}

#[test]
fn refinements_go_on_towards_the_full_prior_fit() {
    // a tight bound: the preview stops 0.36% of the diagonal from the full
    // fit, on the way down its last step's valley; refined until the step
    // converges, 0.13%
    let (template, image, bounds, reference) = posed_view(1.1);
    let distance = |fit: &preview::PreviewFit| {
        evaluate(&fit.result.images[0].surface, &reference)
            .unwrap()
            .mean_distance
    };
    let go = AtomicBool::new(false);
    let mut previewed = preview::preview(&template, &image, &bounds, &go).unwrap();
    assert!(!previewed.converged() && previewed.refinements == 0);
    let mut distances = vec![distance(&previewed)];
    let mut energies = vec![previewed.result.energy.total];
    // a cancelled refinement leaves the fit as it was
    let before = previewed.result.clone();
    let e = preview::refine(
        &template,
        &image,
        &bounds,
        &mut previewed,
        &AtomicBool::new(true),
    );
    assert!(matches!(e, Err(FitError::Cancelled)), "{e:?}");
    assert_eq!((previewed.refinements, &previewed.result), (0, &before));
    while !previewed.converged() && previewed.refinements < 10 {
        preview::refine(&template, &image, &bounds, &mut previewed, &go).unwrap();
        distances.push(distance(&previewed));
        energies.push(previewed.result.energy.total);
    }
    let (first, last) = (distances[0], distances[distances.len() - 1]);
    assert!(
        previewed.converged() && last < 0.5 * first && last < 2e-3,
        "from the full fit, per refinement: {distances:?}"
    );
    // the refinements go down, each up to its first, loose solve's accuracy
    assert!(
        energies[energies.len() - 1] < energies[0]
            && energies.windows(2).all(|w| w[1] <= w[0] * (1.0 + 5e-3)),
        "energies {energies:?}"
    );
    // the bound holds up to the preview's loose solves
    let worst = max_distortion(&template, &previewed.result.images[0].tet_vertices);
    assert!(worst <= 1.1 * 1.01, "max distortion {worst}");
}

#[test]
fn a_refinement_that_changes_little_says_it_converged() {
    // a loose bound: the preview's last step has nearly converged
    let (template, image, bounds, _) = posed_view(2.0);
    let go = AtomicBool::new(false);
    let mut previewed = preview::preview(&template, &image, &bounds, &go).unwrap();
    let before = previewed.result.images[0].surface.clone();
    preview::refine(&template, &image, &bounds, &mut previewed, &go).unwrap();
    assert!(previewed.converged() && previewed.refinements == 1);
    let after = &previewed.result.images[0].surface;
    let moved = before
        .iter()
        .zip(after)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    assert!(moved < 0.01, "the surface moved by {moved}");
}
