//! The quantitative evaluation of §6 (Table 1; docs/design.md §3.7; issue 6):
//! random weak-perspective views of vertex-aligned ground-truth poses, clicks
//! spread over a k-means split of the template into parts, and the
//! `unbounded`, `uniform` and `proposed` fits of the same images scored by
//! [`crate::eval`] against the poses they show.
//!
//! The clicks may carry the errors of real annotation (issue 17): Gaussian
//! pixel noise, mis-clicks (a click's pixel moved to the projection of
//! another surface point at least [`MISCLICK_DISTANCE`] of the pose's
//! bounding-box diagonal away, both in 3D and in the image) and swaps (two
//! clicks at least that far apart in the image exchanging their pixels).
//! Every table row then counts how many of these planted clicks the fit
//! flagged as suspect, and how many good ones it flagged falsely.

use crate::annotations::{self, AnnotatedImage, Annotations};
use crate::camera::WeakPerspective;
use crate::eval::{evaluate, EvalError, Metrics};
use crate::fit::{fit, solver_for, FitError, FitJob, FitParams, FitResult, Mode};
use crate::mesh::{SurfaceMesh, Vec3};
use crate::prepare::PreparedTemplate;
use crate::solve::{SolveError, SolverKind};
use crate::spatial::kmeans;
use crate::synth::{sample_poses, views, SynthError, Template};
use rand::rngs::ChaCha8Rng;
use rand::seq::{index, SliceRandom};
use rand::{Rng, RngExt, SeedableRng};
use rand_distr::Distribution;
use serde::Serialize;
use std::sync::atomic::AtomicBool;
use thiserror::Error;

/// The methods of Table 1, in its row order.
pub const METHODS: [Mode; 3] = [Mode::Unbounded, Mode::Uniform, Mode::Proposed];

/// A template and vertex-aligned ground-truth poses of it.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSet {
    pub template: SurfaceMesh,
    /// (name, posed mesh), in the template's vertex order.
    pub poses: Vec<(String, SurfaceMesh)>,
}

impl PoseSet {
    /// The procedural quadruped and `poses` random poses of it (`pose-00`, …).
    pub fn synthetic(poses: usize, seed: u64) -> Result<PoseSet, SynthError> {
        PoseSet::synthetic_in_detail(poses, seed, 1)
    }

    /// The procedural quadruped polygonised `detail` times finer
    /// ([`Template::quadruped_in_detail`]) and `poses` random poses of it.
    pub fn synthetic_in_detail(
        poses: usize,
        seed: u64,
        detail: u32,
    ) -> Result<PoseSet, SynthError> {
        let template = Template::quadruped_in_detail(detail)?;
        let posed = sample_poses(&template, poses, seed);
        Ok(PoseSet {
            template: template.mesh,
            poses: posed.into_iter().map(|p| (p.name, p.mesh)).collect(),
        })
    }

    /// Every pose must have the template's vertex count.
    pub fn check(&self) -> Result<(), ExperimentError> {
        if self.poses.is_empty() {
            return Err(ExperimentError::Protocol("the set has no poses".into()));
        }
        let n = self.template.positions.len();
        match self.poses.iter().find(|(_, p)| p.positions.len() != n) {
            Some((name, p)) => Err(ExperimentError::Protocol(format!(
                "pose {name} has {} vertices but the template has {n}: the poses must be vertex-aligned",
                p.positions.len()
            ))),
            None => Ok(()),
        }
    }
}

/// How the synthetic views are made (§6: 2 views per pose, 35 clicks, 15
/// parts, exact clicks).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Protocol {
    pub views: usize,
    pub clicks: usize,
    pub parts: usize,
    pub seed: u64,
    /// σ of the Gaussian noise on each pixel coordinate.
    pub noise_px: f64,
    /// Mis-clicks per image (module docs).
    pub outliers: usize,
    /// Pairs of clicks per image whose pixels are exchanged.
    pub swaps: usize,
}

impl Default for Protocol {
    fn default() -> Protocol {
        Protocol {
            views: 2,
            clicks: 35,
            parts: 15,
            seed: 1,
            noise_px: 0.0,
            outliers: 0,
            swaps: 0,
        }
    }
}

/// How far a mis-click's point and a swapped pair lie apart, as a fraction
/// of the posed mesh's bounding-box diagonal (in pixels: times the camera's
/// scale).
pub const MISCLICK_DISTANCE: f64 = 0.15;

/// The annotated views of a [`PoseSet`].
#[derive(Debug, Clone, PartialEq)]
pub struct Views {
    pub annotations: Annotations,
    /// The pose (index into [`PoseSet::poses`]) of every image.
    pub image_poses: Vec<usize>,
    /// The part of every template vertex.
    pub parts: Vec<usize>,
    /// Per image, the indices of its planted wrong clicks (mis-clicks and
    /// both clicks of every swap), ascending.
    pub planted: Vec<Vec<usize>>,
}

#[derive(Debug, Error)]
pub enum ExperimentError {
    #[error("invalid protocol: {0}")]
    Protocol(String),
    #[error(transparent)]
    Synth(#[from] SynthError),
    #[error("{mode}: {source}")]
    Fit { mode: Mode, source: FitError },
    #[error(transparent)]
    Solver(#[from] SolveError),
    #[error("evaluating image {image}: {source}")]
    Eval { image: String, source: EvalError },
}

const PART_STREAM: u64 = 1;
const VIEW_STREAM: u64 = 2;
const ERROR_STREAM: u64 = 3;

fn stream(seed: u64, purpose: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream((purpose << 32) | index as u64);
    rng
}

/// `protocol.views` random views of every pose (image `img-PP-V`), each
/// with `protocol.clicks` clicks on distinct vertices, at least one in each
/// of the template's `protocol.parts` k-means parts. Deterministic.
pub fn make_views(set: &PoseSet, protocol: &Protocol) -> Result<Views, ExperimentError> {
    set.check()?;
    let n = set.template.positions.len();
    let fail = |m: String| Err(ExperimentError::Protocol(m));
    if protocol.views == 0 {
        return fail("at least one view per pose".into());
    }
    if protocol.parts == 0 || protocol.parts > n {
        return fail(format!(
            "parts must be between 1 and the template's {n} vertices"
        ));
    }
    if protocol.clicks < protocol.parts.max(annotations::MIN_CLICKS) || protocol.clicks > n {
        return fail(format!(
            "clicks must be at least the number of parts ({}) and {} and at most the template's {n} vertices, not {}",
            protocol.parts,
            annotations::MIN_CLICKS,
            protocol.clicks
        ));
    }
    if !(protocol.noise_px.is_finite() && protocol.noise_px >= 0.0) {
        return fail(format!(
            "the pixel noise must be a number ≥ 0, not {}",
            protocol.noise_px
        ));
    }
    if protocol.outliers + 2 * protocol.swaps > protocol.clicks / 2 {
        return fail(format!(
            "{} mis-clicks and {} swaps make {} of the {} clicks wrong: at most half may be",
            protocol.outliers,
            protocol.swaps,
            protocol.outliers + 2 * protocol.swaps,
            protocol.clicks
        ));
    }
    let parts = kmeans(
        &set.template.positions,
        protocol.parts,
        &mut stream(protocol.seed, PART_STREAM, 0),
    )
    .labels;
    let noise = rand_distr::Normal::new(0.0, protocol.noise_px)
        .map_err(|e| ExperimentError::Protocol(format!("pixel noise: {e}")))?;
    let (mut images, mut image_poses, mut planted) = (Vec::new(), Vec::new(), Vec::new());
    for (p, (_, posed)) in set.poses.iter().enumerate() {
        for v in 0..protocol.views {
            let index = p * protocol.views + v;
            let rng = &mut stream(protocol.seed, VIEW_STREAM, index);
            let camera = views::random_view(posed, rng);
            let clicked = part_clicks(&parts, protocol.parts, protocol.clicks, rng);
            let id = format!("img-{p:02}-{v}");
            let mut image = views::annotated_view(id, posed, camera, &clicked, &noise, rng).0;
            let errors = &mut stream(protocol.seed, ERROR_STREAM, index);
            planted.push(plant_errors(
                &mut image, posed, &camera, &clicked, protocol, &noise, errors,
            )?);
            images.push(image);
            image_poses.push(p);
        }
    }
    Ok(Views {
        annotations: Annotations {
            version: annotations::VERSION,
            images,
        },
        image_poses,
        parts,
        planted,
    })
}

/// Plants `protocol.outliers` mis-clicks and `protocol.swaps` swaps (module
/// docs) in `image`, whose clicks are on `clicked` of `posed` seen by
/// `camera`; returns their indices, ascending.
fn plant_errors(
    image: &mut AnnotatedImage,
    posed: &SurfaceMesh,
    camera: &WeakPerspective,
    clicked: &[u32],
    protocol: &Protocol,
    noise: &impl Distribution<f64>,
    rng: &mut impl Rng,
) -> Result<Vec<usize>, ExperimentError> {
    let diagonal = posed.bounding_box().map_or(0.0, |b| b.diagonal());
    let far = MISCLICK_DISTANCE * diagonal;
    let far_px = far * 0.5 * (camera.scale[0] + camera.scale[1]);
    let pixel_distance = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let true_pixel = |k: usize| camera.project(&posed.positions[clicked[k] as usize]);
    let mut order: Vec<usize> = (0..clicked.len()).collect();
    order.shuffle(rng);
    let mut wrong: Vec<usize> = Vec::new();
    for &k in order.iter().take(protocol.outliers) {
        let here = posed.positions[clicked[k] as usize];
        let candidates: Vec<usize> = (0..posed.positions.len())
            .filter(|&v| {
                let there = posed.positions[v];
                (there - here).norm() >= far
                    && pixel_distance(camera.project(&there), true_pixel(k)) >= far_px
            })
            .collect();
        if candidates.is_empty() {
            return Err(ExperimentError::Protocol(format!(
                "image {}: no surface point is far enough from click {k} for a mis-click",
                image.id
            )));
        }
        let [x, y] =
            camera.project(&posed.positions[candidates[rng.random_range(0..candidates.len())]]);
        image.clicks[k].x = x + noise.sample(rng);
        image.clicks[k].y = y + noise.sample(rng);
        wrong.push(k);
    }
    for _ in 0..protocol.swaps {
        let free: Vec<usize> = order
            .iter()
            .copied()
            .filter(|k| !wrong.contains(k))
            .collect();
        let pair = free.iter().enumerate().find_map(|(i, &a)| {
            free[i + 1..]
                .iter()
                .find(|&&b| pixel_distance(true_pixel(a), true_pixel(b)) >= far_px)
                .map(|&b| (a, b))
        });
        let Some((a, b)) = pair else {
            return Err(ExperimentError::Protocol(format!(
                "image {}: no two free clicks are far enough apart for a swap",
                image.id
            )));
        };
        let (pa, pb) = (
            (image.clicks[a].x, image.clicks[a].y),
            (image.clicks[b].x, image.clicks[b].y),
        );
        (image.clicks[a].x, image.clicks[a].y) = pb;
        (image.clicks[b].x, image.clicks[b].y) = pa;
        wrong.extend([a, b]);
    }
    wrong.sort_unstable();
    Ok(wrong)
}

/// `count` distinct vertices: one uniformly in each of the `k` parts, the
/// rest uniformly among the remaining vertices.
fn part_clicks(parts: &[usize], k: usize, count: usize, rng: &mut impl Rng) -> Vec<u32> {
    let mut chosen: Vec<u32> = (0..k)
        .filter_map(|part| {
            let members: Vec<u32> = (0..parts.len() as u32)
                .filter(|&v| parts[v as usize] == part)
                .collect();
            (!members.is_empty()).then(|| members[rng.random_range(0..members.len())])
        })
        .collect();
    let rest: Vec<u32> = (0..parts.len() as u32)
        .filter(|v| !chosen.contains(v))
        .collect();
    let extra = count.saturating_sub(chosen.len()).min(rest.len());
    chosen.extend(
        index::sample(rng, rest.len(), extra)
            .iter()
            .map(|i| rest[i]),
    );
    chosen
}

/// One row of Table 1.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// `template` (the undeformed template) or a mode's name.
    pub method: String,
    /// The mean over images.
    pub mean: Metrics,
    /// Per image, in annotation order.
    pub images: Vec<Metrics>,
    /// The fit's wall time (0 for the template).
    pub seconds: f64,
    /// The fit's suspect clicks against the planted ones (`None` for the
    /// template).
    pub flags: Option<Flags>,
}

/// How the suspect clicks of a fit match the planted wrong ones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Flags {
    /// Planted wrong clicks, and how many of them are suspect.
    pub planted: usize,
    pub planted_flagged: usize,
    /// Good clicks, and how many of them are suspect.
    pub good: usize,
    pub good_flagged: usize,
}

impl Flags {
    /// The suspects of `result` against `planted` (per image, by index).
    pub fn of(result: &FitResult, planted: &[Vec<usize>]) -> Flags {
        let mut flags = Flags::default();
        for (image, wrong) in result.images.iter().zip(planted) {
            for click in &image.clicks {
                if wrong.contains(&click.index) {
                    flags.planted += 1;
                    flags.planted_flagged += click.suspect as usize;
                } else {
                    flags.good += 1;
                    flags.good_flagged += click.suspect as usize;
                }
            }
        }
        flags
    }
}

/// Table 1: the undeformed template and every method of [`METHODS`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table1 {
    pub protocol: Protocol,
    pub images: usize,
    pub surface_vertices: usize,
    pub tets: usize,
    pub solver: String,
    pub rows: Vec<Row>,
}

/// Fits `views` with every method of [`METHODS`] on `template` (prepared from
/// `set.template`) and scores each image against its pose; `on_fit` sees
/// every fit as it finishes.
pub fn table1(
    set: &PoseSet,
    views: &Views,
    protocol: &Protocol,
    template: &PreparedTemplate,
    params: &FitParams,
    solver: SolverKind,
    on_fit: &mut dyn FnMut(&FitResult, &str),
) -> Result<Table1, ExperimentError> {
    let ids: Vec<&str> = views
        .annotations
        .images
        .iter()
        .map(|i| i.id.as_str())
        .collect();
    if ids.is_empty() {
        return Err(ExperimentError::Protocol("no images".into()));
    }
    let score = |surfaces: Vec<&[Vec3]>| -> Result<Vec<Metrics>, ExperimentError> {
        surfaces
            .into_iter()
            .zip(&views.image_poses)
            .zip(&ids)
            .map(|((surface, &pose), id)| {
                evaluate(surface, &set.poses[pose].1).map_err(|source| ExperimentError::Eval {
                    image: id.to_string(),
                    source,
                })
            })
            .collect()
    };
    let row = |method: &str, images: Vec<Metrics>, seconds: f64, flags| Row {
        method: method.into(),
        mean: Metrics::mean(&images).expect("checked: at least one image"),
        images,
        seconds,
        flags,
    };
    let undeformed = score(vec![&template.surface.positions[..]; ids.len()])?;
    let mut rows = vec![row("template", undeformed, 0.0, None)];
    for mode in METHODS {
        let mut fitter = solver_for(mode, Some(solver))?;
        let name = fitter.name();
        let job = FitJob {
            template,
            annotations: &views.annotations,
            mode,
            prior: None,
            params,
        };
        let result = fit(&job, fitter.as_mut(), &mut |_| {}, &AtomicBool::new(false))
            .map_err(|source| ExperimentError::Fit { mode, source })?;
        on_fit(&result, name);
        let images = score(result.images.iter().map(|i| &i.surface[..]).collect())?;
        let flags = Flags::of(&result, &views.planted);
        rows.push(row(mode.name(), images, result.seconds, Some(flags)));
    }
    Ok(Table1 {
        protocol: *protocol,
        images: ids.len(),
        surface_vertices: template.surface.positions.len(),
        tets: template.tets.tets.len(),
        solver: solver.name().into(),
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clicks_cover_every_part() {
        let labels: Vec<usize> = (0..100).map(|i| i / 25).collect();
        let clicks = part_clicks(&labels, 4, 10, &mut ChaCha8Rng::seed_from_u64(6));
        assert_eq!(clicks.len(), 10);
        for part in 0..4 {
            assert!(clicks.iter().any(|&v| labels[v as usize] == part));
        }
        let mut unique = clicks.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), 10);
    }
}
