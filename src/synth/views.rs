//! Random weak-perspective views of a posed animal and stratified clicks.

use super::body::BodyPart;
use crate::camera::WeakPerspective;
use crate::mesh::{SurfaceMesh, Vec3};
use nalgebra::{Matrix3, Rotation3};
use rand::seq::{index, SliceRandom};
use rand::{Rng, RngExt};

/// Image size of the synthetic views, pixels.
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;
/// Fraction of the image width or height (whichever binds) the animal spans.
const FILL: f64 = 0.7;

/// The regions clicks are spread over: torso (with neck), head (with ears),
/// tail and each leg.
pub const REGIONS: [&[BodyPart]; 7] = [
    &[BodyPart::Torso, BodyPart::Neck],
    &[BodyPart::Head, BodyPart::LeftEar, BodyPart::RightEar],
    &[BodyPart::Tail],
    &[BodyPart::FrontLeftLeg],
    &[BodyPart::FrontRightLeg],
    &[BodyPart::HindLeftLeg],
    &[BodyPart::HindRightLeg],
];

/// The camera looking at the origin from `azimuth` (degrees about +Y, 0 =
/// from the front, +Z) and `elevation` (degrees above the horizon), image y
/// pointing down the world's +Y, scaled and shifted so that `mesh` spans
/// [`FILL`] of the image, centred.
pub fn look_at(mesh: &SurfaceMesh, azimuth: f64, elevation: f64) -> WeakPerspective {
    let (az, el) = (azimuth.to_radians(), elevation.to_radians());
    let eye = Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
    let forward = -eye;
    let down = (-Vec3::y() + forward * Vec3::y().dot(&forward)).normalize();
    let right = down.cross(&forward);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        right.transpose(),
        down.transpose(),
        forward.transpose(),
    ]));
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &mesh.positions {
        for (k, axis) in [right, down].iter().enumerate() {
            let c = axis.dot(p);
            lo[k] = lo[k].min(c);
            hi[k] = hi[k].max(c);
        }
    }
    let scale = FILL * (WIDTH as f64 / (hi[0] - lo[0])).min(HEIGHT as f64 / (hi[1] - lo[1]));
    let center = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    WeakPerspective {
        scale: [scale; 2],
        rotation,
        translation: [
            0.5 * WIDTH as f64 - scale * center[0],
            0.5 * HEIGHT as f64 - scale * center[1],
        ],
    }
}

/// A view from a random azimuth (0-360°) and elevation (−15°..45°).
pub fn random_view(mesh: &SurfaceMesh, rng: &mut impl Rng) -> WeakPerspective {
    let azimuth = rng.random_range(0.0..360.0);
    let elevation = rng.random_range(-15.0..=45.0);
    look_at(mesh, azimuth, elevation)
}

/// `count` distinct vertices spread over the [`REGIONS`] as evenly as the
/// regions' sizes allow (regions visited in a random order, so that when
/// `count` is below the number of regions each is equally likely to miss
/// out), uniformly at random within a region. `count` must not exceed the
/// number of vertices.
pub fn stratified_vertices(parts: &[BodyPart], count: usize, rng: &mut impl Rng) -> Vec<u32> {
    assert!(count <= parts.len(), "more clicks than vertices");
    let members: Vec<Vec<u32>> = REGIONS
        .iter()
        .map(|region| {
            (0..parts.len() as u32)
                .filter(|&v| region.contains(&parts[v as usize]))
                .collect()
        })
        .collect();
    let mut order: Vec<usize> = (0..REGIONS.len()).collect();
    order.shuffle(rng);
    let mut quota = vec![0; REGIONS.len()];
    let mut given = 0;
    while given < count {
        for &r in &order {
            if given < count && quota[r] < members[r].len() {
                quota[r] += 1;
                given += 1;
            }
        }
    }
    let mut chosen = Vec::with_capacity(count);
    for (r, &q) in quota.iter().enumerate() {
        chosen.extend(
            index::sample(rng, members[r].len(), q)
                .iter()
                .map(|i| members[r][i]),
        );
    }
    chosen
}
