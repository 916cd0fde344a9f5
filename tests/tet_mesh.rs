#![cfg(feature = "tetgen")]
//! The tet mesh and embedding of `prepare` on the synthetic animal and on the
//! Sumner reference meshes (skipped when ../shared/data is absent).

mod common;

use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, Mesher, PrepareParams, PreparedTemplate};
use fauna::synth::{generate, SynthParams};
use fauna::tet::build::MAX_CONDITION;
use fauna::tet::deform::DeformationGradient;

const TARGET: usize = 1500;

/// The checks every prepared template must pass; returns it for more.
fn check_prepared(name: &str, surface: &SurfaceMesh) -> PreparedTemplate {
    let prepared =
        prepare(surface, None, &PrepareParams::default(), Mesher::InProcess, Vec::new()).expect("prepare succeeds");
    let (tets, r) = (&prepared.tets, &prepared.report);
    let m = tets.tets.len();
    assert!(
        (TARGET as f64 * 0.7..=TARGET as f64 * 1.3).contains(&(m as f64)),
        "{name}: {m} tets for a target of {TARGET}"
    );
    assert!(
        (0..m).all(|j| tets.volume(j) > 0.0),
        "{name}: a tet is not positively oriented"
    );
    assert_eq!(
        tets.face_components().1,
        1,
        "{name}: tet mesh is not one face-connected piece"
    );
    assert_eq!(r.tet_components, 1);
    let worst = (0..m).map(|j| tets.condition(j)).fold(0.0, f64::max);
    assert!(
        worst <= MAX_CONDITION,
        "{name}: worst rest condition {worst}"
    );
    // the report measures in unit-diagonal units, the mesh is in template units
    assert!((worst / r.max_rest_condition - 1.0).abs() < 1e-9);
    // Every part of the surface has tets nearby (a missing leg or tail shows here).
    assert!(
        r.max_surface_to_tet_distance < 0.05,
        "{name}: {}",
        r.max_surface_to_tet_distance
    );
    assert!(
        r.embedding_affine_error < 1e-9,
        "{name}: {}",
        r.embedding_affine_error
    );
    for row in &prepared.embedding.rows {
        let sum: f64 = row.iter().map(|&(_, a)| a).sum();
        assert!((sum - 1.0).abs() < 1e-12, "{name}: MLS row sums to {sum}");
    }
    // The rest pose is reproduced, and a rigid motion has zero ARAP energy.
    let rest = prepared.embedding.apply(&tets.vertices);
    let d = r.surface_vertices as f64;
    let err: f64 = rest
        .iter()
        .zip(&surface.positions)
        .map(|(a, b)| (a - b).norm())
        .sum::<f64>()
        / d;
    assert!(
        err < 1e-9 * surface.bounding_box().unwrap().diagonal(),
        "{name}: rest error {err}"
    );
    let op = DeformationGradient::new(tets).unwrap();
    let rotation = *nalgebra::Rotation3::from_euler_angles(0.4, 1.0, -0.3).matrix();
    let moved: Vec<Vec3> = tets
        .vertices
        .iter()
        .map(|v| rotation * v + Vec3::new(1.0, 2.0, 3.0))
        .collect();
    assert!(op.arap_energy(&moved, &vec![rotation; m]) < 1e-20);
    prepared
}

#[test]
fn synthetic_animal_tet_mesh_holds_every_joint() {
    let data = generate(&SynthParams::default()).unwrap();
    let prepared = check_prepared("synthetic", &data.template.mesh);
    for joint in &data.template.skeleton.joints {
        assert!(
            prepared.tets.contains(&joint.position),
            "joint {} is outside the tet mesh",
            joint.name
        );
    }
    // The coverage check would catch a lost part: cut the tail off.
    let tail = data.template.skeleton.joint("tail2").position;
    let mut cut = prepared.tets.clone();
    let keep: Vec<bool> = (0..cut.tets.len())
        .map(|j| {
            let c: Vec3 = cut.tets[j]
                .iter()
                .map(|&v| cut.vertices[v as usize])
                .sum::<Vec3>()
                / 4.0;
            (c - tail).norm() > 0.15 * data.template.mesh.bounding_box().unwrap().diagonal()
        })
        .collect();
    cut.retain_tets(|j| keep[j]);
    let diagonal = data.template.mesh.bounding_box().unwrap().diagonal();
    assert!(cut.max_distance_outside(&data.template.mesh.positions) / diagonal > 0.05);
}

#[test]
fn sumner_reference_meshes_get_a_sound_tet_mesh() {
    for name in common::SUMNER {
        if let Some(mesh) = common::reference_mesh(name) {
            check_prepared(name, &mesh);
        }
    }
}
