//! `fauna segment` on a learned stiffness: its parts follow the synthetic
//! animal's bones better than parts by proximity alone (§6, issue 6).

#![cfg(feature = "tetgen")]

mod common;

use common::fauna;
use fauna::fit::output::write_fit;
use fauna::fit::{fit, FitJob, FitParams, FitResult, Mode};
use fauna::prepare::PreparedTemplate;
use fauna::solve::unbounded::LeastSquaresSolver;
use fauna::synth::SynthDataset;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// `result` written into `dir` as `fauna fit --out dir` writes it.
fn write_fit_dir(dir: &Path, template: &PreparedTemplate, result: &FitResult) {
    std::fs::create_dir_all(dir.join("prepared")).unwrap();
    template.write(&dir.join("prepared")).unwrap();
    write_fit(dir, template, result, "admm").unwrap();
}

/// Per template vertex, the rigid piece it moves with when only the
/// [`common::ARTICULATED`] joints bend: its dominant skinning joint, or that
/// joint's nearest ancestor among the bent ones (the root for the body, tail
/// and upper legs).
fn bone_labels(data: &SynthDataset) -> Vec<usize> {
    let template = &data.template;
    let joints = &template.skeleton.joints;
    (0..template.mesh.positions.len())
        .map(|v| {
            let &(mut j, _) = template
                .weights
                .of(v)
                .iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            while let Some(parent) = joints[j].parent {
                if common::ARTICULATED.contains(&joints[j].name.as_str()) {
                    break;
                }
                j = parent;
            }
            j
        })
        .collect()
}

/// Σ over parts of the vertices of the part's most common bone, over all vertices.
fn purity(parts: &[u32], bones: &[usize]) -> f64 {
    let mut counts = std::collections::HashMap::<(u32, usize), usize>::new();
    for (&p, &b) in parts.iter().zip(bones) {
        *counts.entry((p, b)).or_default() += 1;
    }
    let mut best = std::collections::HashMap::<u32, usize>::new();
    for (&(p, _), &c) in &counts {
        let b = best.entry(p).or_default();
        *b = (*b).max(c);
    }
    best.values().sum::<usize>() as f64 / parts.len() as f64
}

fn labels(json: &serde_json::Value, which: &str, key: &str) -> Vec<u32> {
    json[which][key]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_u64().unwrap() as u32)
        .collect()
}

#[test]
fn stiffness_parts_follow_the_bones_better_than_proximity_parts() {
    // FAUNA_KEEP_FIT=DIR keeps the fit and its segments in DIR (EXPERIMENTS.md)
    let temp = tempfile::tempdir().unwrap();
    let dir = std::env::var_os("FAUNA_KEEP_FIT").map_or(temp.path().to_owned(), PathBuf::from);
    let (data, template, result) = common::articulated_fit();
    write_fit_dir(&dir, &template, &result);
    let o = fauna(&["segment", "--fit", dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(dir.join("segments.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let bones = bone_labels(&data);
    let n = data.template.mesh.positions.len();
    let faces = data.template.mesh.faces.len();
    let mut purities = Vec::new();
    for which in ["stiffness", "proximity"] {
        let parts = json[which]["parts"].as_u64().unwrap();
        let vertices = labels(&json, which, "vertex_labels");
        assert_eq!(vertices.len(), n);
        assert_eq!(labels(&json, which, "face_labels").len(), faces);
        assert!(vertices.iter().all(|&l| (l as u64) < parts));
        let p = purity(&vertices, &bones);
        eprintln!("{which}: {parts} parts, purity {p:.3}");
        purities.push(p);
    }
    assert_eq!(json["params"]["parts"], 7);
    // measured 0.866 against 0.822 (EXPERIMENTS.md, "Segments"); other
    // poses and 1,500 tets gave margins of 0.045 and 0.027
    let (stiffness, proximity) = (purities[0], purities[1]);
    assert!(
        stiffness >= proximity + 0.03,
        "stiffness purity {stiffness:.3} vs proximity {proximity:.3}"
    );
    for glb in ["segments.glb", "segments-proximity.glb"] {
        common::khronos_validate(&dir.join(glb));
    }
}

fn segment_error(dir: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let mut args = vec!["segment", "--fit", dir.to_str().unwrap()];
    args.extend(extra);
    let o = fauna(&args);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (o.status.code(), stderr)
}

#[test]
fn a_constant_stiffness_warns_and_bad_inputs_are_clear_errors() {
    // an unbounded fit (s = 0) is quick and has every file
    let (data, template) = common::synthetic(300);
    let job = FitJob {
        template: &template,
        annotations: &common::annotate(&[data.poses[0].mesh.clone()]),
        mode: Mode::Unbounded,
        prior: None,
        params: &FitParams::default(),
    };
    let result = fit(
        &job,
        &mut LeastSquaresSolver,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    let temp = tempfile::tempdir().unwrap();
    let dir = temp.path();
    write_fit_dir(dir, &template, &result);
    let (code, err) = segment_error(dir, &[]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("the stiffness is constant"), "{err}");
    let text = std::fs::read_to_string(dir.join("segments.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        json["stiffness"]["face_labels"],
        json["proximity"]["face_labels"]
    );

    let nodes = {
        let text = std::fs::read_to_string(dir.join("prepared/tetmesh.json")).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        json["vertices"].as_array().unwrap().len()
    };
    let (code, err) = segment_error(&PathBuf::from("/no/such/fit"), &[]);
    assert_eq!(code, Some(1));
    assert!(err.contains("not a directory"), "{err}");
    let (code, err) = segment_error(dir, &["--parts", "1"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("--parts"), "{err}");
    let too_many = (nodes + 1).to_string();
    let (code, err) = segment_error(dir, &["--parts", &too_many]);
    assert_eq!(code, Some(1));
    assert!(err.contains(&format!("{nodes} vertices")), "{err}");

    let stiffness = dir.join("stiffness.json");
    let text = std::fs::read_to_string(&stiffness).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["tets"].as_array_mut().unwrap().pop();
    std::fs::write(&stiffness, json.to_string()).unwrap();
    let (code, err) = segment_error(dir, &[]);
    assert_eq!(code, Some(1));
    assert!(err.contains("another tet mesh"), "{err}");
    std::fs::write(&stiffness, "{\"eps\": 0.01}").unwrap();
    let (code, err) = segment_error(dir, &[]);
    assert_eq!(code, Some(1));
    assert!(err.contains("not a stiffness.json"), "{err}");
    std::fs::write(&stiffness, &text).unwrap();

    let other = dir.join("other.obj");
    std::fs::write(
        &other,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n",
    )
    .unwrap();
    let (code, err) = segment_error(dir, &["--template", other.to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(err.contains("does not fit"), "{err}");

    std::fs::remove_file(dir.join("prepared/embedding.json")).unwrap();
    let (code, err) = segment_error(dir, &[]);
    assert_eq!(code, Some(1));
    assert!(err.contains("embedding.json"), "{err}");
}
