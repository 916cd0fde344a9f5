//! The synthetic quadruped dataset: template quality, skeleton and skinning,
//! poses, and the annotated views.

mod common;

use fauna::annotations::{Annotations, ClickTarget};
use fauna::camera::CameraRecord;
use fauna::mesh::topology::{edge_report, face_components};
use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::synth::views::REGIONS;
use fauna::synth::{
    generate, joints_json, BodyPart, SynthDataset, SynthError, SynthParams, Template,
};
use nalgebra::{Matrix3, SymmetricEigen};
use std::collections::HashSet;
use std::sync::OnceLock;

fn default_dataset() -> &'static SynthDataset {
    static DATA: OnceLock<SynthDataset> = OnceLock::new();
    DATA.get_or_init(|| generate(&SynthParams::default()).unwrap())
}

fn template() -> &'static Template {
    &default_dataset().template
}

fn diagonal(mesh: &SurfaceMesh) -> f64 {
    mesh.bounding_box().unwrap().diagonal()
}

fn joint(t: &Template, name: &str) -> usize {
    t.skeleton
        .index(name)
        .unwrap_or_else(|| panic!("no joint {name}"))
}

/// Vertices moved by `joint` alone.
fn rigid_on(t: &Template, joint: usize) -> Vec<usize> {
    (0..t.mesh.positions.len())
        .filter(|&v| t.weights.rigid_joint(v) == Some(joint))
        .collect()
}

fn segment_distance(p: &Vec3, a: &Vec3, b: &Vec3) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// Distances from the vertices rigid on `name` to that joint's bone.
fn radii_around_bone(t: &Template, name: &str) -> Vec<f64> {
    let j = joint(t, name);
    let bone = &t.skeleton.joints[j];
    let radii: Vec<f64> = rigid_on(t, j)
        .iter()
        .map(|&v| segment_distance(&t.mesh.positions[v], &bone.position, &bone.tip))
        .collect();
    assert!(
        radii.len() >= 20,
        "{name}: only {} rigid vertices",
        radii.len()
    );
    radii
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

#[test]
fn template_is_a_clean_closed_single_component_surface() {
    let mesh = &template().mesh;
    let report = edge_report(mesh);
    assert!(report.is_closed_manifold(), "{report:?}");
    assert_eq!(face_components(mesh).1, 1);
    let n = mesh.positions.len();
    assert!((3_000..=10_000).contains(&n), "{n} vertices");
    assert_eq!(mesh.faces.len(), 2 * n - 4, "a closed genus-0 surface");
    assert!(mesh.signed_volume() > 0.0, "faces point outward");
    let d = diagonal(mesh);
    let min_area = (0..mesh.faces.len())
        .map(|f| {
            let [a, b, c] = mesh.triangle(f);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .fold(f64::INFINITY, f64::min);
    println!(
        "template: {n} vertices, {} faces, min triangle area {:.3e} d²",
        mesh.faces.len(),
        min_area / (d * d)
    );
    assert!(min_area / (d * d) > 1e-10);
}

#[test]
fn template_is_shaped_like_a_standing_quadruped() {
    let t = template();
    let b = t.mesh.bounding_box().unwrap();
    let size = b.max - b.min;
    // +Z forward, +Y up, +X left.
    assert!(
        size.z > size.y && size.y > size.x,
        "length > height > width: {size:?}"
    );
    let joints = &t.skeleton.joints;
    let y = |name: &str| joints[joint(t, name)].position.y;
    let paws = ["front_paw_l", "front_paw_r", "hind_paw_l", "hind_paw_r"];
    let highest_paw = paws.iter().map(|p| y(p)).fold(f64::NEG_INFINITY, f64::max);
    for j in joints.iter().filter(|j| !paws.contains(&j.name.as_str())) {
        assert!(j.position.y > highest_paw, "{} is below the paws", j.name);
    }
    let z = |name: &str| joints[joint(t, name)].position.z;
    assert!(
        joints.iter().all(|j| j.position.z <= z("head")),
        "head in front"
    );
    assert!(
        joints.iter().all(|j| j.position.z >= z("tail4")),
        "tail behind"
    );

    let lowest = |part: BodyPart| {
        (0..t.parts.len())
            .filter(|&v| t.parts[v] == part)
            .map(|v| t.mesh.positions[v].y)
            .fold(f64::INFINITY, f64::min)
    };
    let belly = lowest(BodyPart::Torso);
    assert!(belly - b.min.y > 0.4 * size.y, "the torso stands on legs");
    for leg in [
        BodyPart::FrontLeftLeg,
        BodyPart::FrontRightLeg,
        BodyPart::HindLeftLeg,
        BodyPart::HindRightLeg,
    ] {
        assert!(
            lowest(leg) - b.min.y < 0.02 * size.y,
            "{leg:?} reaches the ground"
        );
    }
    let top = |part: BodyPart| {
        (0..t.parts.len())
            .filter(|&v| t.parts[v] == part)
            .map(|v| t.mesh.positions[v].y)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    assert!(
        top(BodyPart::LeftEar) > top(BodyPart::Head),
        "ears stick up"
    );
    assert!(
        top(BodyPart::RightEar) > top(BodyPart::Head),
        "ears stick up"
    );
}

#[test]
fn legs_tail_and_ears_are_thin_but_not_too_thin() {
    let t = template();
    let d = diagonal(&t.mesh);
    for bone in ["knee_l", "knee_r", "elbow_l", "elbow_r"] {
        let r = mean(&radii_around_bone(t, bone)) / d;
        println!(
            "{bone} (shin/forearm) radius {:.2}% of the diagonal",
            100.0 * r
        );
        assert!((0.025..=0.04).contains(&r), "{bone}: {r}");
    }
    for bone in ["tail1", "tail2", "tail3", "tail4"] {
        let r = radii_around_bone(t, bone)
            .into_iter()
            .fold(f64::INFINITY, f64::min)
            / d;
        println!("{bone} min radius {:.2}% of the diagonal", 100.0 * r);
        assert!(r >= 0.015, "{bone}: {r}");
    }
    for ear in [BodyPart::LeftEar, BodyPart::RightEar] {
        let points: Vec<Vec3> = (0..t.parts.len())
            .filter(|&v| t.parts[v] == ear)
            .map(|v| t.mesh.positions[v])
            .collect();
        assert!(points.len() >= 30, "{ear:?}: {} vertices", points.len());
        let c = points.iter().sum::<Vec3>() / points.len() as f64;
        let cov = points
            .iter()
            .map(|p| (p - c) * (p - c).transpose())
            .sum::<Matrix3<f64>>();
        let eig = SymmetricEigen::new(cov);
        let normal = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
        // The extent across the mid-plane over the upper half of the ear,
        // away from where its base blends into the skull.
        let mut heights: Vec<f64> = points.iter().map(|p| p.y).collect();
        heights.sort_by(f64::total_cmp);
        let median = heights[heights.len() / 2];
        let offsets = points
            .iter()
            .filter(|p| p.y > median)
            .map(|p| (p - c).dot(&normal));
        let (lo, hi) = offsets.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), o| {
            (lo.min(o), hi.max(o))
        });
        let thickness = (hi - lo) / d;
        println!(
            "{ear:?} thickness {:.2}% of the diagonal",
            100.0 * thickness
        );
        assert!(thickness >= 0.01, "{ear:?}: {thickness}");
    }
}

#[test]
fn skeleton_has_the_documented_joints() {
    let t = template();
    for name in [
        "pelvis", "spine", "chest", "neck", "head", "tail1", "tail2", "tail3", "tail4",
    ] {
        joint(t, name);
    }
    for side in ["l", "r"] {
        for name in [
            "shoulder",
            "elbow",
            "wrist",
            "front_paw",
            "hip",
            "knee",
            "ankle",
            "hind_paw",
        ] {
            joint(t, &format!("{name}_{side}"));
        }
    }
    assert_eq!(t.skeleton.joints.len(), 25);
}

#[test]
fn skin_weights_are_a_partition_of_unity_blending_only_near_joints() {
    let t = template();
    let mut blended = HashSet::new();
    for v in 0..t.weights.len() {
        let w = t.weights.of(v);
        assert!(!w.is_empty() && w.len() <= 3, "vertex {v}: {w:?}");
        assert!(w.iter().all(|&(_, x)| x > 0.0));
        assert!((w.iter().map(|&(_, x)| x).sum::<f64>() - 1.0).abs() < 1e-12);
        if w.len() > 1 {
            blended.insert(v as u32);
        }
    }
    let mut influenced = HashSet::new();
    for (j, joint) in t.skeleton.joints.iter().enumerate() {
        let infl = t.weights.influence(j);
        assert_eq!(infl.is_empty(), joint.parent.is_none(), "{}", joint.name);
        influenced.extend(infl.iter().copied());
    }
    assert_eq!(
        blended, influenced,
        "blending happens exactly in the joints' windows"
    );
    // Knee windows are around the knees.
    for knee in ["knee_l", "knee_r", "elbow_l", "elbow_r"] {
        let j = joint(t, knee);
        let at = t.skeleton.joints[j].position;
        for &v in t.weights.influence(j) {
            let dist = (t.mesh.positions[v as usize] - at).norm();
            assert!(dist < 0.15, "{knee} influences vertex {v} at {dist}");
        }
    }
    // The skull and the ears move with the head alone.
    let head = joint(t, "head");
    for v in 0..t.parts.len() {
        if matches!(t.parts[v], BodyPart::LeftEar | BodyPart::RightEar) {
            assert_eq!(t.weights.rigid_joint(v), Some(head), "ear vertex {v}");
        }
    }
}

#[test]
fn joints_json_lists_name_position_and_influence() {
    let t = template();
    let json = joints_json(t);
    assert_eq!(json["axes"]["up"], "+y");
    let joints = json["joints"].as_array().unwrap();
    assert_eq!(joints.len(), t.skeleton.joints.len());
    for (j, entry) in joints.iter().enumerate() {
        let mut keys: Vec<&str> = entry
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        keys.sort_unstable();
        assert_eq!(keys, ["influence", "name", "parent", "position"]);
        assert_eq!(entry["name"], t.skeleton.joints[j].name.as_str());
        assert_eq!(
            entry["position"][1].as_f64().unwrap(),
            t.skeleton.joints[j].position.y
        );
        assert_eq!(
            entry["influence"].as_array().unwrap().len(),
            t.weights.influence(j).len()
        );
    }
    assert!(joints[0]["parent"].is_null());
}

#[test]
fn poses_keep_connectivity_and_rigid_bones_stay_rigid() {
    let data = default_dataset();
    let t = &data.template;
    assert_eq!(data.poses.len(), 8);
    for name in ["head", "knee_l", "elbow_r", "hip_l", "tail3"] {
        let rigid = rigid_on(t, joint(t, name));
        assert!(rigid.len() >= 30, "{name}: {} rigid vertices", rigid.len());
        let inside: HashSet<usize> = rigid.iter().copied().collect();
        let mut pairs: Vec<(usize, usize)> = t
            .mesh
            .faces
            .iter()
            .flat_map(|f| (0..3).map(move |k| (f[k] as usize, f[(k + 1) % 3] as usize)))
            .filter(|(a, b)| inside.contains(a) && inside.contains(b))
            .collect();
        let step = (rigid.len() / 40).max(1);
        for a in rigid.iter().step_by(step) {
            for b in rigid.iter().step_by(step) {
                if a < b {
                    pairs.push((*a, *b));
                }
            }
        }
        for posed in &data.poses {
            assert_eq!(posed.mesh.faces, t.mesh.faces);
            assert_eq!(posed.mesh.positions.len(), t.mesh.positions.len());
            let len =
                |m: &SurfaceMesh, (a, b): (usize, usize)| (m.positions[a] - m.positions[b]).norm();
            for &pair in &pairs {
                let (rest, now) = (len(&t.mesh, pair), len(&posed.mesh, pair));
                assert!(
                    ((now - rest) / rest).abs() < 1e-9,
                    "{name} in {}: {pair:?} {rest} -> {now}",
                    posed.name
                );
            }
        }
    }
}

#[test]
fn poses_differ_from_rest_and_knees_bend() {
    let data = default_dataset();
    let t = &data.template;
    let d = diagonal(&t.mesh);
    let rest = t
        .skeleton
        .joints
        .iter()
        .map(|j| j.position)
        .collect::<Vec<_>>();
    let angle = |p: &[Vec3], a: &str, b: &str, c: &str| {
        let (a, b, c) = (p[joint(t, a)], p[joint(t, b)], p[joint(t, c)]);
        (b - a).angle(&(c - b)).to_degrees()
    };
    let mut names = HashSet::new();
    for posed in &data.poses {
        assert!(names.insert(posed.name.clone()));
        let moved = mean(
            &t.mesh
                .positions
                .iter()
                .zip(&posed.mesh.positions)
                .map(|(a, b)| (a - b).norm())
                .collect::<Vec<_>>(),
        );
        assert!(
            moved > 0.02 * d,
            "{}: mean displacement {moved}",
            posed.name
        );
        let now = posed.pose.joint_positions(&t.skeleton);
        for s in ["l", "r"] {
            for [a, b, c] in [["hip", "knee", "ankle"], ["shoulder", "elbow", "wrist"]] {
                let [a, b, c] = [a, b, c].map(|n| format!("{n}_{s}"));
                let bend = (angle(&now, &a, &b, &c) - angle(&rest, &a, &b, &c)).abs();
                assert!(bend > 15.0, "{} {b}: bent by {bend}°", posed.name);
            }
        }
    }
    for pair in data.poses.windows(2) {
        assert_ne!(pair[0].pose, pair[1].pose);
    }
}

#[test]
fn limbs_of_a_pose_stay_apart() {
    let data = generate(&SynthParams {
        images: 40,
        ..SynthParams::default()
    })
    .unwrap();
    let t = &data.template;
    let limbs = [
        ["elbow_l", "wrist_l", "front_paw_l"],
        ["elbow_r", "wrist_r", "front_paw_r"],
        ["knee_l", "ankle_l", "hind_paw_l"],
        ["knee_r", "ankle_r", "hind_paw_r"],
        ["tail2", "tail3", "tail4"],
    ];
    for posed in &data.poses {
        let moves = posed.pose.joint_transforms(&t.skeleton);
        let bone = |name: &str| {
            let j = joint(t, name);
            let b = &t.skeleton.joints[j];
            let end = |p: Vec3| moves[j].transform_point(&p.into()).coords;
            (end(b.position), end(b.tip))
        };
        for (i, a) in limbs.iter().enumerate() {
            for b in &limbs[i + 1..] {
                for x in a {
                    for y in b {
                        let ((a0, a1), (b0, b1)) = (bone(x), bone(y));
                        let gap = (0..=20)
                            .map(|k| k as f64 / 20.0)
                            .map(|s| {
                                segment_distance(&(a0 + (a1 - a0) * s), &b0, &b1)
                                    .min(segment_distance(&(b0 + (b1 - b0) * s), &a0, &a1))
                            })
                            .fold(f64::INFINITY, f64::min);
                        // Two limb radii are about 0.12.
                        assert!(gap > 0.13, "{}: {x} and {y} {gap} apart", posed.name);
                    }
                }
            }
        }
    }
}

fn region_of(part: BodyPart) -> usize {
    REGIONS.iter().position(|r| r.contains(&part)).unwrap()
}

#[test]
fn clicks_are_exact_projections_spread_over_the_body() {
    let data = default_dataset();
    let t = &data.template;
    let a = &data.annotations;
    assert_eq!(a.images.len(), 8);
    assert_eq!(data.cameras.len(), 8);
    assert_eq!(a.validate(&t.mesh), Ok(()));
    for ((image, record), &p) in a.images.iter().zip(&data.cameras).zip(&data.image_poses) {
        assert_eq!(image.id, record.id);
        assert_eq!((image.width, image.height), (Some(640), Some(480)));
        assert_eq!(image.clicks.len(), 30);
        let posed = &data.poses[p].mesh;
        let camera = &record.camera;
        let r = camera.rotation.matrix();
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!(r.row(1)[1] < 0.0, "image y points down the world");
        let mut regions = vec![0; REGIONS.len()];
        for click in &image.clicks {
            let ClickTarget::Vertex(v) = click.target else {
                panic!("synth emits vertex clicks")
            };
            let q = camera.project(&posed.positions[v as usize]);
            assert!((q[0] - click.x).abs() < 1e-9 && (q[1] - click.y).abs() < 1e-9);
            assert!((0.0..=640.0).contains(&click.x) && (0.0..=480.0).contains(&click.y));
            regions[region_of(t.parts[v as usize])] += 1;
        }
        assert!(regions.iter().all(|&n| n >= 4), "{}: {regions:?}", image.id);
        assert_eq!(record.reprojection_rmse_px, 0.0);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for x in &posed.positions {
            let q = camera.project(x);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        assert!(lo[0] >= 0.0 && lo[1] >= 0.0 && hi[0] <= 640.0 && hi[1] <= 480.0);
        let span = ((hi[0] - lo[0]) / 640.0).max((hi[1] - lo[1]) / 480.0);
        assert!((0.5..=0.9).contains(&span), "{}: spans {span}", image.id);
    }
}

#[test]
fn few_clicks_are_spread_as_evenly_as_possible() {
    for clicks in [6, 7, 10] {
        let data = generate(&SynthParams {
            clicks,
            images: 6,
            ..SynthParams::default()
        })
        .unwrap();
        let mut ever = vec![0; REGIONS.len()];
        for image in &data.annotations.images {
            assert_eq!(image.clicks.len(), clicks);
            let mut regions = vec![0; REGIONS.len()];
            for click in &image.clicks {
                let ClickTarget::Vertex(v) = click.target else {
                    unreachable!()
                };
                regions[region_of(data.template.parts[v as usize])] += 1;
            }
            let (min, max) = (regions.iter().min().unwrap(), regions.iter().max().unwrap());
            assert!(max - min <= 1, "{clicks} clicks: {regions:?}");
            for (e, r) in ever.iter_mut().zip(&regions) {
                *e += r;
            }
        }
        assert!(ever.iter().all(|&n| n > 0), "{clicks} clicks: {ever:?}");
    }
}

#[test]
fn pixel_noise_gives_the_requested_rmse() {
    let data = generate(&SynthParams {
        noise_px: 1.0,
        images: 16,
        ..SynthParams::default()
    })
    .unwrap();
    let mut sum = 0.0;
    for ((image, record), &p) in data
        .annotations
        .images
        .iter()
        .zip(&data.cameras)
        .zip(&data.image_poses)
    {
        let pose = &data.poses[p].mesh;
        let (points, pixels): (Vec<Vec3>, Vec<[f64; 2]>) = image
            .clicks
            .iter()
            .map(|c| (c.target.surface_point(pose), [c.x, c.y]))
            .unzip();
        let rmse = record.camera.reprojection_rmse(&points, &pixels);
        assert!((rmse - record.reprojection_rmse_px).abs() < 1e-12);
        sum += rmse * rmse;
    }
    let overall = (sum / data.cameras.len() as f64).sqrt();
    assert!((0.85..1.15).contains(&overall), "rmse {overall}");
}

#[test]
fn views_share_poses_when_asked() {
    let data = generate(&SynthParams {
        images: 7,
        views_per_pose: 3,
        ..SynthParams::default()
    })
    .unwrap();
    assert_eq!(data.poses.len(), 3);
    assert_eq!(data.image_poses, [0, 0, 0, 1, 1, 1, 2]);
    // The same pose from different cameras.
    assert_ne!(data.cameras[0].camera, data.cameras[1].camera);
    // Pose k does not depend on how many images there are.
    assert_eq!(data.poses[1].pose, default_dataset().poses[1].pose);
}

#[test]
fn generation_is_deterministic_per_seed() {
    let again = generate(&SynthParams::default()).unwrap();
    assert!(again == *default_dataset());
    let other = generate(&SynthParams {
        seed: 2,
        ..SynthParams::default()
    })
    .unwrap();
    assert_eq!(
        other.template, again.template,
        "the template is seed-independent"
    );
    assert!(other
        .poses
        .iter()
        .zip(&again.poses)
        .all(|(a, b)| a.mesh != b.mesh));
    assert_ne!(other.annotations, again.annotations);
    assert_ne!(other.cameras, again.cameras);
}

#[test]
fn bad_parameters_are_refused() {
    for params in [
        SynthParams {
            clicks: 5,
            ..SynthParams::default()
        },
        SynthParams {
            images: 0,
            ..SynthParams::default()
        },
        SynthParams {
            views_per_pose: 0,
            ..SynthParams::default()
        },
        SynthParams {
            noise_px: f64::NAN,
            ..SynthParams::default()
        },
        SynthParams {
            clicks: 1_000_000,
            ..SynthParams::default()
        },
    ] {
        assert!(
            matches!(generate(&params), Err(SynthError::InvalidParams(_))),
            "{params:?}"
        );
    }
}

#[test]
fn annotations_and_cameras_serialise_to_the_documented_shapes() {
    let data = default_dataset();
    let json = serde_json::to_value(&data.annotations).unwrap();
    assert_eq!(json["version"], 1);
    let image = &json["images"][0];
    let mut keys: Vec<&str> = image
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    keys.sort_unstable();
    assert_eq!(keys, ["clicks", "height", "id", "width"]);
    let mut click_keys: Vec<&str> = image["clicks"][0]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    click_keys.sort_unstable();
    assert_eq!(click_keys, ["vertex", "x", "y"]);
    let text = serde_json::to_string(&data.annotations).unwrap();
    assert_same_annotations(&Annotations::from_json(&text).unwrap(), &data.annotations);

    let cameras = serde_json::to_value(&data.cameras).unwrap();
    let first = &cameras.as_array().unwrap()[0];
    let mut keys: Vec<&str> = first
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "id",
            "reprojection_rmse_px",
            "rotation",
            "scale",
            "translation"
        ]
    );
    assert_eq!(first["rotation"].as_array().unwrap().len(), 3);
    assert_eq!(first["scale"].as_array().unwrap().len(), 2);
    let back: Vec<CameraRecord> = serde_json::from_value(cameras).unwrap();
    assert_same_cameras(&back, &data.cameras);
}

/// serde_json may parse a float 1 ulp off (no `float_roundtrip`), so read-back
/// numbers are compared to 1e-12 relative.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

fn assert_same_annotations(a: &Annotations, b: &Annotations) {
    assert_eq!(a.version, b.version);
    assert_eq!(a.images.len(), b.images.len());
    for (x, y) in a.images.iter().zip(&b.images) {
        assert_eq!((&x.id, x.width, x.height), (&y.id, y.width, y.height));
        assert_eq!(x.clicks.len(), y.clicks.len());
        for (c, d) in x.clicks.iter().zip(&y.clicks) {
            assert_eq!(c.target, d.target);
            assert!(close(c.x, d.x) && close(c.y, d.y), "{c:?} vs {d:?}");
        }
    }
}

fn assert_same_cameras(a: &[CameraRecord], b: &[CameraRecord]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.id, y.id);
        let (p, q) = (&x.camera, &y.camera);
        let numbers = |c: &fauna::camera::WeakPerspective| {
            let mut v = vec![c.scale[0], c.scale[1], c.translation[0], c.translation[1]];
            v.extend(c.rotation.matrix().iter());
            v
        };
        assert!(
            numbers(p).iter().zip(numbers(q)).all(|(s, t)| close(*s, t)),
            "{x:?} vs {y:?}"
        );
        assert!(close(x.reprojection_rmse_px, y.reprojection_rmse_px));
    }
}

#[test]
fn write_dataset_writes_every_file() {
    let dir = tempfile::tempdir().unwrap();
    let data = generate(&SynthParams {
        images: 4,
        views_per_pose: 2,
        ..SynthParams::default()
    })
    .unwrap();
    let written = fauna::synth::write_dataset(dir.path(), &data).unwrap();
    let names: Vec<String> = written
        .iter()
        .map(|p| {
            p.strip_prefix(dir.path())
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(
        names,
        [
            "template.obj",
            "template.glb",
            "gt/pose-00.obj",
            "gt/pose-01.obj",
            "joints.json",
            "annotations.json",
            "gt_map.json",
            "cameras_gt.json",
        ]
    );
    assert!(written.iter().all(|p| p.is_file()));
    common::khronos_validate(&dir.path().join("template.glb"));
    let annotations = Annotations::load(&dir.path().join("annotations.json")).unwrap();
    assert_same_annotations(&annotations, &data.annotations);
    let gt_map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("gt_map.json")).unwrap())
            .unwrap();
    assert_eq!(gt_map["img-003"], "pose-01");
    let cameras: Vec<CameraRecord> =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("cameras_gt.json")).unwrap())
            .unwrap();
    assert_same_cameras(&cameras, &data.cameras);
}
