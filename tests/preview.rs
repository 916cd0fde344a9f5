//! The live preview's fit (`fauna::preview`): a rigid truth is found within
//! its bounds, and clicks too few to outvote a wrong one still get an
//! answer, where the wrong one fits worst.

mod common;

use common::annotate;
use fauna::annotations::{AnnotatedImage, ClickTarget};
use fauna::mesh::SurfaceMesh;
use fauna::prepare::{prepare, Mesher, PreparedTemplate};
use fauna::preview;
use fauna::synth::Template;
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
    let fitted = &answer.images[0];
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
    let clicks = &answer.images[0].clicks;
    assert_eq!(clicks.len(), 6);
    let worst = clicks
        .iter()
        .max_by(|a, b| a.residual_px.total_cmp(&b.residual_px))
        .unwrap();
    assert_eq!(worst.index, 5, "{clicks:?}");
    assert!(answer.images[0].surface.len() == mesh.positions.len());
}

#[test]
fn a_cancelled_preview_stops() {
    let (_, template) = coarse();
    let bounds = vec![1.05; template.tets.tets.len()];
    let e = preview::preview(template, &rigid_view(), &bounds, &AtomicBool::new(true)).unwrap_err();
    assert!(matches!(e, fauna::fit::FitError::Cancelled), "{e}");
}
