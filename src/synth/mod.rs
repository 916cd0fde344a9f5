//! A procedural quadruped with a hidden skeleton, posed ground truth and
//! synthetic annotated views, for tests and the demo.
//!
//! The template is the zero set of a smooth union of primitives laid along a
//! [`Skeleton`] ([`body`]), polygonised by marching tetrahedra
//! ([`isosurface`]). Poses articulate the skeleton ([`pose`]) and move the
//! surface by linear blend skinning with weights that keep bones rigid away
//! from joints ([`skinning`]); every image is a random weak-perspective view
//! of one pose with clicks spread over the body ([`views`]).
//!
//! Axes: +Y up (paws on y = 0), +Z forward, +X the animal's left; faces are
//! counter-clockwise seen from outside.

pub mod body;
pub mod isosurface;
pub mod pose;
pub mod skeleton;
pub mod skinning;
pub mod views;

pub use body::BodyPart;
pub use pose::Pose;
pub use skeleton::{Joint, Skeleton};
pub use skinning::SkinWeights;

use crate::annotations::{self, Annotations};
use crate::camera::CameraRecord;
use crate::mesh::io::{write_glb, write_obj, GlbExtras};
use crate::mesh::topology::{self, edge_report, face_components};
use crate::mesh::{SurfaceMesh, Vec3};
use anyhow::Context;
use rand::rngs::ChaCha8Rng;
use rand::SeedableRng;
use rand_distr::Normal;
use std::path::{Path, PathBuf};

/// Marching-tetrahedra grid spacing (template units; the template's
/// bounding-box diagonal is about 2.1), chosen for 7-8k vertices.
const GRID_SPACING: f64 = 0.034;
/// Tangential smoothing steps after polygonising.
const SMOOTHING_STEPS: usize = 6;

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthParams {
    /// Seed of every random choice (poses, views, clicks, noise).
    pub seed: u64,
    /// Number of annotated images.
    pub images: usize,
    /// Clicks per image (at least [`annotations::MIN_CLICKS`]).
    pub clicks: usize,
    /// Standard deviation of the Gaussian noise added to each pixel
    /// coordinate of a click.
    pub noise_px: f64,
    /// Images per pose; there are `ceil(images / views_per_pose)` poses.
    pub views_per_pose: usize,
}

impl Default for SynthParams {
    fn default() -> SynthParams {
        SynthParams {
            seed: 1,
            images: 8,
            clicks: 30,
            noise_px: 0.0,
            views_per_pose: 1,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SynthError {
    #[error("invalid synth parameters: {0}")]
    InvalidParams(String),
    #[error("the procedural template failed its own check: {0}")]
    Template(String),
}

/// The rest template with everything needed to pose it.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    pub mesh: SurfaceMesh,
    /// The body part of every vertex.
    pub parts: Vec<BodyPart>,
    pub skeleton: Skeleton,
    pub weights: SkinWeights,
}

impl Template {
    /// The procedural quadruped (independent of any seed): a closed,
    /// edge-manifold, outward-oriented, single-component surface.
    pub fn quadruped() -> Result<Template, SynthError> {
        Template::quadruped_in_detail(1)
    }

    /// The procedural quadruped polygonised on a grid `detail` times finer
    /// (about detail² times the vertices: 2 gives about 31,000), for
    /// benchmarks on large templates.
    pub fn quadruped_in_detail(detail: u32) -> Result<Template, SynthError> {
        let skeleton = Skeleton::quadruped();
        let body = body::Body::quadruped(&skeleton);
        let field = |p: &Vec3| body.field(p);
        let spacing = GRID_SPACING / detail.max(1) as f64;
        let raw = isosurface::marching_tetrahedra(field, &body.bounds(), spacing);
        let mut mesh = topology::largest_component(&raw).0;
        isosurface::smooth_tangential(&mut mesh, &field, SMOOTHING_STEPS);
        check_surface(&mesh)?;
        let parts: Vec<BodyPart> = mesh.positions.iter().map(|p| body.part_at(p)).collect();
        if let Some(missing) = BodyPart::ALL.iter().find(|p| !parts.contains(p)) {
            return Err(SynthError::Template(format!(
                "no vertex on the {missing:?}"
            )));
        }
        let weights = SkinWeights::compute(&skeleton, &mesh, &parts);
        Ok(Template {
            mesh,
            parts,
            skeleton,
            weights,
        })
    }
}

fn check_surface(mesh: &SurfaceMesh) -> Result<(), SynthError> {
    let edges = edge_report(mesh);
    let fail = |m: String| Err(SynthError::Template(m));
    if !edges.is_closed_manifold() {
        return fail(format!("not a closed oriented manifold: {edges:?}"));
    }
    let (_, components) = face_components(mesh);
    if components != 1 {
        return fail(format!("{components} components"));
    }
    if mesh.signed_volume() <= 0.0 {
        return fail("faces point inward".into());
    }
    Ok(())
}

/// One posed copy of the template.
#[derive(Debug, Clone, PartialEq)]
pub struct PosedVariant {
    /// File stem under `gt/`, e.g. `pose-00`.
    pub name: String,
    pub pose: Pose,
    /// The template's vertices (same order) and faces, posed.
    pub mesh: SurfaceMesh,
}

/// A generated dataset; [`write_dataset`] puts it on disk.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthDataset {
    pub template: Template,
    pub poses: Vec<PosedVariant>,
    pub annotations: Annotations,
    /// The true camera of every image, in `annotations` order.
    pub cameras: Vec<CameraRecord>,
    /// The pose (index into `poses`) every image shows, in `annotations` order.
    pub image_poses: Vec<usize>,
}

/// Independent random streams, so that e.g. pose 3 is the same whatever the
/// number of images.
fn stream(seed: u64, purpose: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((purpose << 32) | index as u64);
    rng
}

const POSE_STREAM: u64 = 1;
const VIEW_STREAM: u64 = 2;

/// `count` random poses of `template` (`pose-00`, …), from `seed`.
pub fn sample_poses(template: &Template, count: usize, seed: u64) -> Vec<PosedVariant> {
    (0..count)
        .map(|k| {
            let pose = Pose::sample(&template.skeleton, &mut stream(seed, POSE_STREAM, k));
            let mesh = pose.skin(&template.skeleton, &template.weights, &template.mesh);
            PosedVariant {
                name: format!("pose-{k:02}"),
                pose,
                mesh,
            }
        })
        .collect()
}

/// Generates the template, `ceil(images / views_per_pose)` random poses and
/// `images` annotated views (image `i` shows pose `i / views_per_pose`).
/// Deterministic for given parameters.
pub fn generate(params: &SynthParams) -> Result<SynthDataset, SynthError> {
    let invalid = |m: String| Err(SynthError::InvalidParams(m));
    if params.images == 0 {
        return invalid("images must be at least 1".into());
    }
    if params.views_per_pose == 0 {
        return invalid("views_per_pose must be at least 1".into());
    }
    if params.clicks < annotations::MIN_CLICKS {
        return invalid(format!(
            "clicks must be at least {} (the camera has up to 8 unknowns)",
            annotations::MIN_CLICKS
        ));
    }
    if !(params.noise_px.is_finite() && params.noise_px >= 0.0) {
        return invalid(format!(
            "noise_px must be finite and non-negative, not {}",
            params.noise_px
        ));
    }
    let template = Template::quadruped()?;
    if params.clicks > template.mesh.positions.len() {
        return invalid(format!(
            "clicks must not exceed the template's {} vertices",
            template.mesh.positions.len()
        ));
    }
    let noise = Normal::new(0.0, params.noise_px).expect("checked above");

    let poses = sample_poses(
        &template,
        params.images.div_ceil(params.views_per_pose),
        params.seed,
    );

    let mut images = Vec::with_capacity(params.images);
    let mut cameras = Vec::with_capacity(params.images);
    let mut image_poses = Vec::with_capacity(params.images);
    for i in 0..params.images {
        let pose = i / params.views_per_pose;
        let posed = &poses[pose].mesh;
        let rng = &mut stream(params.seed, VIEW_STREAM, i);
        let camera = views::random_view(posed, rng);
        let vertices = views::stratified_vertices(&template.parts, params.clicks, rng);
        let (image, camera) =
            views::annotated_view(format!("img-{i:03}"), posed, camera, &vertices, &noise, rng);
        images.push(image);
        cameras.push(camera);
        image_poses.push(pose);
    }
    Ok(SynthDataset {
        template,
        poses,
        annotations: Annotations {
            version: annotations::VERSION,
            images,
        },
        cameras,
        image_poses,
    })
}

/// Writes `template.obj`, `template.glb`, `gt/<pose>.obj`, `joints.json`,
/// `annotations.json`, `gt_map.json` (image id → pose name) and
/// `cameras_gt.json` into `dir` (created if needed); returns the files
/// written.
pub fn write_dataset(dir: &Path, data: &SynthDataset) -> anyhow::Result<Vec<PathBuf>> {
    let gt = dir.join("gt");
    std::fs::create_dir_all(&gt).with_context(|| format!("creating {}", gt.display()))?;
    let mut written = Vec::new();
    let mut record = |path: PathBuf| {
        written.push(path.clone());
        path
    };
    let mesh = &data.template.mesh;
    write_obj(&record(dir.join("template.obj")), mesh)?;
    write_glb(
        &record(dir.join("template.glb")),
        mesh,
        &GlbExtras::default(),
    )?;
    for posed in &data.poses {
        write_obj(&record(gt.join(format!("{}.obj", posed.name))), &posed.mesh)?;
    }
    let json = |path: PathBuf, value: serde_json::Value| -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(&value)?;
        std::fs::write(&path, text + "\n").with_context(|| format!("writing {}", path.display()))
    };
    json(record(dir.join("joints.json")), joints_json(&data.template))?;
    json(
        record(dir.join("annotations.json")),
        serde_json::to_value(&data.annotations)?,
    )?;
    let names: Vec<&str> = data.poses.iter().map(|p| p.name.as_str()).collect();
    json(
        record(dir.join("gt_map.json")),
        gt_map_json(&data.annotations, &data.image_poses, &names),
    )?;
    json(
        record(dir.join("cameras_gt.json")),
        serde_json::to_value(&data.cameras)?,
    )?;
    Ok(written)
}

/// `gt_map.json`: image id → the name of the pose it shows, for images in
/// `annotations` order showing `poses[image_poses[k]]`.
pub fn gt_map_json(
    annotations: &Annotations,
    image_poses: &[usize],
    poses: &[&str],
) -> serde_json::Value {
    let map: serde_json::Map<String, serde_json::Value> = annotations
        .images
        .iter()
        .zip(image_poses)
        .map(|(image, &p)| (image.id.clone(), poses[p].into()))
        .collect();
    map.into()
}

/// `joints.json`: the axes and, per joint, its name, parent, rest position
/// and the template vertices whose skin weights blend across it.
pub fn joints_json(template: &Template) -> serde_json::Value {
    let skeleton = &template.skeleton;
    let joints: Vec<serde_json::Value> = skeleton
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            serde_json::json!({
                "name": joint.name,
                "parent": joint.parent.map(|p| skeleton.joints[p].name.as_str()),
                "position": [joint.position.x, joint.position.y, joint.position.z],
                "influence": template.weights.influence(j),
            })
        })
        .collect();
    serde_json::json!({
        "axes": {"up": "+y", "forward": "+z", "left": "+x"},
        "joints": joints,
    })
}
