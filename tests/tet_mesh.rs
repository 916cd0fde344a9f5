#![cfg(feature = "tetgen")]
//! The tet mesh and embedding of `prepare` on the synthetic animal and on the
//! Sumner reference meshes (skipped when ../shared/data is absent).

mod common;

use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, ChildLimits, Mesher, PrepareError, PrepareParams, PreparedTemplate};
use fauna::synth::{generate, SynthParams};
use fauna::tet::build::MAX_CONDITION;
use fauna::tet::deform::DeformationGradient;
use std::sync::atomic::AtomicBool;

const TARGET: usize = 1500;

/// The checks every prepared template must pass; returns it for more.
fn check_prepared(name: &str, surface: &SurfaceMesh) -> PreparedTemplate {
    let prepared = prepare(
        surface,
        None,
        &PrepareParams::default(),
        Mesher::InProcess,
        Vec::new(),
    )
    .expect("prepare succeeds");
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

/// A stand-in for the mesher's child: a script that says `said` and ends
/// with `ending` (a shell command).
fn fake_mesher(dir: &std::path::Path, said: &str, ending: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join("mesher.sh");
    let said_file = dir.join("said.txt");
    std::fs::write(&said_file, said).unwrap();
    let script = format!("#!/bin/sh\ncat '{}' >&2\n{ending}\n", said_file.display());
    std::fs::write(&path, script).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

fn prepare_with(
    exe: std::path::PathBuf,
    wall: Option<std::time::Duration>,
    cancel: &AtomicBool,
) -> Result<PreparedTemplate, PrepareError> {
    let limits = ChildLimits {
        exe,
        wall,
        memory_bytes: Some(1 << 30),
        scratch: None,
    };
    let mesher = Mesher::Child {
        limits: &limits,
        cancel,
    };
    let params = PrepareParams {
        target_tets: 100,
        ..PrepareParams::default()
    };
    prepare(&common::octahedron(), None, &params, mesher, Vec::new())
}

#[test]
fn the_child_mesher_builds_what_the_process_builds() {
    let cancel = AtomicBool::new(false);
    let child = prepare_with(env!("CARGO_BIN_EXE_fauna").into(), None, &cancel).unwrap();
    let params = PrepareParams {
        target_tets: 100,
        ..PrepareParams::default()
    };
    let here = prepare(
        &common::octahedron(),
        None,
        &params,
        Mesher::InProcess,
        Vec::new(),
    )
    .unwrap();
    assert_eq!(child.tets, here.tets);
    assert!(here.report.max_rest_condition <= MAX_CONDITION);
}

#[test]
fn an_aborting_mesher_is_an_error_naming_its_assertion() {
    let dir = tempfile::tempdir().unwrap();
    let said = "tetgen.cxx:4904: insphere_s: Assertion `oriB != 0.0' failed.";
    let exe = fake_mesher(dir.path(), said, "kill -ABRT $$");
    let cancel = AtomicBool::new(false);
    match prepare_with(exe, None, &cancel) {
        Err(e @ PrepareError::Aborted { .. }) => {
            let message = e.to_string();
            assert!(
                message.contains("signal 6") && message.contains("insphere_s"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
    let exe = fake_mesher(
        dir.path(),
        "memory allocation of 34603024 bytes failed",
        "kill -ABRT $$",
    );
    assert!(matches!(
        prepare_with(exe, None, &cancel),
        Err(PrepareError::MemoryLimit(_))
    ));
}

#[test]
fn a_mesher_over_its_time_or_cancelled_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let exe = fake_mesher(dir.path(), "thinking", "exec sleep 60");
    let started = std::time::Instant::now();
    let cancel = AtomicBool::new(false);
    let wall = Some(std::time::Duration::from_millis(200));
    assert!(matches!(
        prepare_with(exe.clone(), wall, &cancel),
        Err(PrepareError::TimeLimit(_))
    ));
    let cancel = std::sync::Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(200));
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    assert!(matches!(
        prepare_with(exe, None, &cancel),
        Err(PrepareError::Cancelled)
    ));
    // killed, not waited for
    assert!(started.elapsed() < std::time::Duration::from_secs(10));
}
