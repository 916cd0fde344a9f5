//! The `fauna` binary: exit codes, error messages and the files it writes.

mod common;

use common::fauna;
use std::path::Path;
use std::process::{Command, Output};

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn usage_errors_exit_2_and_help_exits_0() {
    assert_eq!(fauna(&["--help"]).status.code(), Some(0));
    assert_eq!(fauna(&["prepare", "--help"]).status.code(), Some(0));
    assert_eq!(fauna(&["no-such-verb"]).status.code(), Some(2));
    let missing = fauna(&["prepare", "--out", "x"]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(stderr(&missing).contains("--template"));
    assert_eq!(
        fauna(&["synth", "--out", "x", "--images", "many"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn bad_inputs_exit_1_with_a_message_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let absent = dir.path().join("absent.obj");
    let o = fauna(&[
        "prepare",
        "--template",
        absent.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("absent.obj"), "{}", stderr(&o));

    let nan = dir.path().join("nan.obj");
    std::fs::write(
        &nan,
        "v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n",
    )
    .unwrap();
    let o = fauna(&[
        "prepare",
        "--template",
        nan.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("nan.obj") && stderr(&o).contains("vertex"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "nothing is written for a bad template");
}

#[test]
fn fit_refuses_a_missing_prior_and_a_solver_not_in_the_build() {
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("s");
    assert!(
        fauna(&["synth", "--out", synth.to_str().unwrap(), "--images", "2"])
            .status
            .success()
    );
    let template = synth.join("template.obj");
    let annotations = synth.join("annotations.json");
    let base = [
        "fit",
        "--template",
        template.to_str().unwrap(),
        "--annotations",
        annotations.to_str().unwrap(),
    ];
    let out = dir.path().join("f");
    let o = fauna(
        &[
            &base[..],
            &["--mode", "prior", "--out", out.to_str().unwrap()],
        ]
        .concat(),
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--prior"), "{}", stderr(&o));
    let o = fauna(&[&base[..], &["--mode", "sideways"]].concat());
    assert_eq!(o.status.code(), Some(2));
    let o = fauna(&[&base[..], &["--mode", "proposed", "--solver", "simplex"]].concat());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("admm or sdp"), "{}", stderr(&o));
    if !cfg!(feature = "sdp") {
        let o = fauna(
            &[
                &base[..],
                &[
                    "--mode",
                    "proposed",
                    "--solver",
                    "sdp",
                    "--out",
                    out.to_str().unwrap(),
                ],
            ]
            .concat(),
        );
        assert_eq!(o.status.code(), Some(1));
        assert!(stderr(&o).contains("--features sdp"), "{}", stderr(&o));
    }
}

#[test]
fn demo_writes_the_dataset_and_the_prepared_template_then_prepare_accepts_its_tets() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = fauna(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--images",
        "4",
        "--target-tets",
        "400",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("tetmesh.json"),
        "demo says where it wrote what: {stdout}"
    );

    let synth = out.join("synth");
    for f in [
        "template.obj",
        "template.glb",
        "joints.json",
        "annotations.json",
        "gt_map.json",
        "cameras_gt.json",
    ] {
        assert!(synth.join(f).is_file(), "{f} missing");
    }
    let annotations = json(&synth.join("annotations.json"));
    assert_eq!(annotations["images"].as_array().unwrap().len(), 4);
    let gt_map = json(&synth.join("gt_map.json"));
    for pose in gt_map.as_object().unwrap().values() {
        assert!(synth
            .join("gt")
            .join(format!("{}.obj", pose.as_str().unwrap()))
            .is_file());
    }

    let prepared = out.join("fit/prepared");
    let report = json(&prepared.join("report.json"));
    for key in [
        "surface_vertices",
        "surface_faces",
        "tet_vertices",
        "tets",
        "tet_components",
        "min_tet_volume",
        "max_rest_condition",
        "embedding_affine_error",
        "seconds",
    ] {
        assert!(report.get(key).is_some(), "report.json lacks {key}");
    }
    assert_eq!(report["tet_components"], 1);
    let tetmesh = json(&prepared.join("tetmesh.json"));
    assert_eq!(
        tetmesh["tets"].as_array().unwrap().len() as u64,
        report["tets"].as_u64().unwrap()
    );
    let embedding = json(&prepared.join("embedding.json"));
    assert_eq!(
        embedding["rows"].as_array().unwrap().len() as u64,
        report["surface_vertices"].as_u64().unwrap()
    );

    // The fit's artefacts (docs/design.md §2).
    let fit = out.join("fit");
    for image in annotations["images"].as_array().unwrap() {
        let id = image["id"].as_str().unwrap();
        for ext in ["glb", "obj", "tets.json"] {
            assert!(
                fit.join(format!("{id}.{ext}")).is_file(),
                "{id}.{ext} missing"
            );
        }
        common::khronos_validate(&fit.join(format!("{id}.glb")));
    }
    common::khronos_validate(&fit.join("stiffness.glb"));
    let stiffness = json(&fit.join("stiffness.json"));
    for key in [
        "eps",
        "tets",
        "rest_vertices",
        "s",
        "bound",
        "vertex_stiffness",
    ] {
        assert!(stiffness.get(key).is_some(), "stiffness.json lacks {key}");
    }
    assert_eq!(json(&fit.join("cameras.json")).as_array().unwrap().len(), 4);
    let progress = std::fs::read_to_string(fit.join("progress.jsonl")).unwrap();
    let record: serde_json::Value = serde_json::from_str(progress.lines().last().unwrap()).unwrap();
    for key in [
        "step",
        "of",
        "iterations",
        "stop_reason",
        "energy",
        "reprojection_rmse_px",
        "max_distortion",
        "flipped_tets",
        "stiffness",
        "solver_status",
        "seconds",
    ] {
        assert!(record.get(key).is_some(), "progress record lacks {key}");
    }
    let fit_report = json(&fit.join("report.json"));
    for key in [
        "mode",
        "solver",
        "params",
        "images",
        "surface_vertices",
        "tets",
        "seconds",
        "energy",
        "max_distortion",
        "max_distortion_over_bound",
        "flipped_tets",
        "solver_statuses",
    ] {
        assert!(fit_report.get(key).is_some(), "fit report.json lacks {key}");
    }

    // The written tet mesh can be given back with --tets.
    let again = dir.path().join("again");
    let o = fauna(&[
        "prepare",
        "--template",
        synth.join("template.obj").to_str().unwrap(),
        "--tets",
        prepared.join("tetmesh.json").to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(json(&again.join("report.json"))["tets"], report["tets"]);
}

#[test]
fn eval_reports_every_image_and_names_a_missing_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (pred, gt) = (dir.path().join("pred"), dir.path().join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    let tetrahedron = |scale: f64| {
        format!(
            "v 0 0 0\nv {scale} 0 0\nv 0 {scale} 0\nv 0 0 {scale}\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
        )
    };
    std::fs::write(gt.join("pose-a.obj"), tetrahedron(1.0)).unwrap();
    std::fs::write(pred.join("img-0.obj"), tetrahedron(2.5)).unwrap();
    std::fs::write(pred.join("img-1.obj"), tetrahedron(1.0)).unwrap();
    let map = dir.path().join("gt_map.json");
    std::fs::write(&map, r#"{"img-0": "pose-a", "img-1": "pose-a"}"#).unwrap();
    let args = |map: &Path| {
        [
            "eval",
            "--pred",
            pred.to_str().unwrap(),
            "--gt",
            gt.to_str().unwrap(),
            "--map",
            map.to_str().unwrap(),
            "--json",
        ]
        .map(String::from)
    };
    let o = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(args(&map))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["images"].as_array().unwrap().len(), 2);
    let stretch = report["mean"]["stretch"].as_f64().unwrap();
    assert!((stretch - 1.0).abs() < 1e-9, "{report}");

    std::fs::write(&map, r#"{"img-0": "pose-a"}"#).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(args(&map))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("img-1"), "{}", stderr(&o));
}

#[test]
fn experiment_table1_on_a_small_synthetic_set_has_every_row_finite() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("table1");
    let o = fauna(&[
        "experiment",
        "table1",
        "--set",
        "synth",
        "--poses",
        "2",
        "--views",
        "1",
        "--clicks",
        "20",
        "--target-tets",
        "200",
        "--steps",
        "2",
        "--max-iter",
        "3",
        "--noise-px",
        "1",
        "--outliers",
        "1",
        "--swaps",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let table = json(&out.join("table1.json"));
    let rows = table["rows"].as_array().unwrap();
    let methods: Vec<&str> = rows.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["template", "unbounded", "uniform", "proposed"]);
    assert_eq!(table["protocol"]["outliers"], 1);
    for row in rows {
        assert_eq!(row["images"].as_array().unwrap().len(), 2, "{row}");
        // 2 images, each with 1 mis-click and a swapped pair planted
        if row["method"] == "template" {
            assert!(row["flags"].is_null(), "{row}");
        } else {
            let flags = &row["flags"];
            assert_eq!(flags["planted"], 6, "{row}");
            assert_eq!(flags["good"], 34, "{row}");
            assert!(flags["planted_flagged"].as_u64().unwrap() <= 6);
        }
        for metric in ["mean_distance", "stretch", "edge", "area", "angle"] {
            let value = row["mean"][metric].as_f64().unwrap();
            assert!(
                value.is_finite() && value >= 0.0,
                "{metric} = {value} in {row}"
            );
        }
    }
    let printed = String::from_utf8_lossy(&o.stdout);
    for method in methods {
        assert!(printed.contains(method), "{printed}");
    }
    // What it wrote is what `fauna eval` reads.
    let o = fauna(&[
        "eval",
        "--pred",
        out.join("proposed").to_str().unwrap(),
        "--gt",
        out.join("gt").to_str().unwrap(),
        "--map",
        out.join("gt_map.json").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // ... and what `fauna bench fit --set` fits: its 2 poses × 1 view
    let o = fauna(&[
        "bench",
        "fit",
        "--set",
        out.to_str().unwrap(),
        "--views",
        "1",
        "--mode",
        "proposed",
        "--target-tets",
        "200",
        "--steps",
        "2",
        "--max-iter",
        "2",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(printed.starts_with("fit 2 × "), "{printed}");
    let energy: f64 = printed
        .split("final energy ")
        .nth(1)
        .and_then(|rest| rest.split(',').next())
        .and_then(|e| e.parse().ok())
        .unwrap_or(f64::NAN);
    assert!(energy.is_finite() && energy > 0.0, "{printed}");

    let o = fauna(&["experiment", "table1", "--set", "synth", "--clicks", "10"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("number of parts"), "{}", stderr(&o));
    let o = fauna(&["experiment", "table1", "--set", "synth", "--noise-px=-1"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("pixel noise"), "{}", stderr(&o));
    let o = fauna(&[
        "experiment",
        "table1",
        "--set",
        "synth",
        "--clicks",
        "20",
        "--swaps",
        "6",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("at most half"), "{}", stderr(&o));
    let o = fauna(&[
        "experiment",
        "table1",
        "--set",
        "synth",
        "--robust",
        "maybe",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("`on` or `off`"), "{}", stderr(&o));
}

/// `bench compare` on one convex subproblem at 1e-6 residuals: the printed
/// gap between ADMM's and Clarabel's objectives is within 1e-4.
#[cfg(feature = "sdp")]
#[test]
fn bench_compare_of_one_subproblem_prints_parity_within_1e_4() {
    let o = fauna(&[
        "bench",
        "compare",
        "--images",
        "2",
        "--target-tets",
        "200",
        "--steps",
        "1",
        "--max-iter",
        "1",
        "--tolerance",
        "1e-5",
        "--admm-max-iterations",
        "20000",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    let gap: f64 = printed
        .split("admm − sdp energy: ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|g| g.parse().ok())
        .unwrap_or_else(|| panic!("no energy gap in {printed}"));
    assert!(gap.abs() <= 1e-4, "admm − sdp = {gap:e}\n{printed}");
}

#[test]
fn a_lone_tetrahedron_and_an_octahedron_prepare() {
    // both aborted TetGen, and `fauna prepare` with it (issue 19)
    let dir = tempfile::tempdir().unwrap();
    let solids = [
        ("tetrahedron", common::tetrahedron(), "300"),
        ("octahedron", common::octahedron(), "100"),
    ];
    for (name, solid, tets) in solids {
        let mesh = dir.path().join(format!("{name}.obj"));
        std::fs::write(&mesh, fauna::mesh::io::obj_string(&solid)).unwrap();
        let out = dir.path().join(name);
        let o = fauna(&[
            "prepare",
            "--template",
            mesh.to_str().unwrap(),
            "--target-tets",
            tets,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(0), "{name}: {}", stderr(&o));
        assert!(json(&out.join("report.json"))["tets"].as_u64().unwrap() > 0);
    }
}
