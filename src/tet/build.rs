//! Building the auxiliary tet mesh inside a template surface (§3.1).
//!
//! Real meshes have holes, slits, self-intersections and several shells, so
//! the surface is never handed to TetGen as a piecewise-linear complex
//! (docs/design.md §3.1 records that this fails on every reference mesh). Instead:
//!
//! 1. **Sizing.** Every surface vertex and face centre is a candidate sample;
//!    its local thickness is the distance along the inward normal to the next
//!    surface hit. The local spacing is `min(a, THIN_SPACING · thickness)`
//!    (clamped below), with `a` the bulk spacing, so thin legs, ears and
//!    tails get several samples across.
//! 2. **Points.** A Poisson-disk subset of the candidates on the surface
//!    (finest first); one inner point per surface sample (half-way through a
//!    thin part, else half a spacing deep: a boundary layer); and a
//!    body-centred cubic lattice of spacing `a` deeper inside (its Delaunay
//!    cells are congruent, well-shaped tets).
//! 3. **Delaunay** of all points with TetGen (no `-p`, so no clean surface is
//!    needed), **carved** by the generalised winding number of the original
//!    surface at each tet's centroid (robust to holes and shells).
//! 4. **Slivers.** A tet whose rest matrix D_j has condition number above
//!    [`MAX_CONDITION`] is *peeled* (removed) when it is exposed on the
//!    boundary and its removal keeps its neighbours face-connected — which
//!    costs a sliver of volume and no connectivity. The *stuck* ones (inside,
//!    or bridges in a thin part) get one vertex moved by a fraction of its
//!    spacing (along the surface for a surface sample) and the Delaunay
//!    redone; a move is kept only if its vertex ends up in fewer stuck
//!    slivers. What is still stuck after `SLIVER_ROUNDS` is removed, and
//!    the largest face-connected component kept; if that cut a part off, the
//!    build is retried with other jitter (as the authors' pipeline retried
//!    its mesher).
//! 5. **Count.** The bulk spacing `a` is calibrated on cheap carved counts,
//!    scaled by the fraction of tets the sliver stage kept in the last full
//!    build, until the result is within 10% of the target.

use super::TetMesh;
use crate::mesh::bvh::TriangleBvh;
use crate::mesh::{SurfaceMesh, Vec3};
use crate::spatial::PointGrid;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Mutex;
use thiserror::Error;

/// The worst rest-shape condition number σmax(D_j)/σmin(D_j) allowed in an
/// output tet mesh (a regular tet has 2). Beyond it a distortion bound on
/// A_j = Ũ D_j⁻¹ stops meaning anything: a tiny vertex move changes A_j a lot.
pub const MAX_CONDITION: f64 = 15.0;
/// Local spacing in thin parts, as a fraction of the local thickness.
const THIN_SPACING: f64 = 0.55;
/// Finest spacing, as a fraction of the bulk spacing.
const MIN_SPACING: f64 = 0.12;
/// Lattice points closer than this (× bulk spacing) to the surface are dropped.
const LATTICE_CLEARANCE: f64 = 0.9;
/// Rounds of sliver fixing before the survivors are peeled.
const SLIVER_ROUNDS: usize = 16;
/// Tets searched for a detour around a sliver before it counts as a bridge.
const LOCAL_SEARCH: usize = 64;
/// Largest factor by which thin-part spacing follows a coarser bulk.
const THIN_COARSENING: f64 = 1.25;
/// Rebuilds with other jitter seeds when a part was cut off.
const RETRIES: usize = 4;
/// Recalibrations of the bulk spacing on carved counts, per full build.
const CALIBRATION_ROUNDS: usize = 6;
/// Full builds (with sliver handling) while the count is off by more than 10%.
const FULL_BUILDS: usize = 3;
/// How far TetGen's copy of a sample is moved, × its spacing
/// ([`carved_delaunay`]).
const PERTURBATION: f64 = 1e-9;

/// TetGen is not thread-safe (tritet's documentation): one call at a time.
static TETGEN: Mutex<()> = Mutex::new(());

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TetParams {
    pub target_tets: usize,
    pub seed: u64,
}

impl Default for TetParams {
    fn default() -> Self {
        TetParams {
            target_tets: 1500,
            seed: 1,
        }
    }
}

/// What the builder did, for `report.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BuildReport {
    /// Bulk spacing `a` in units of the surface's bounding-box diagonal.
    pub spacing: f64,
    pub surface_samples: usize,
    pub interior_samples: usize,
    /// Delaunay tets inside the surface, before sliver handling.
    pub carved_tets: usize,
    /// Sample points moved to fix slivers.
    pub sliver_fixes: usize,
    pub peeled_slivers: usize,
    /// Tets dropped because they were not face-connected to the largest part.
    pub dropped_tets: usize,
    /// Jitter seed of the kept build (the given seed unless a retry was needed).
    pub seed: u64,
}

impl BuildReport {
    /// Whether more than 2% of the tets were cut off the main component.
    pub fn lost_a_part(&self) -> bool {
        self.dropped_tets as f64 > 0.02 * (self.carved_tets as f64)
    }
}

#[derive(Debug, Error, serde::Serialize, serde::Deserialize)]
pub enum BuildError {
    #[error("the surface is empty or flat: it encloses no volume")]
    NoVolume,
    #[error("TetGen failed: {0}")]
    TetGen(String),
    #[error("no tet lies inside the surface (is it closed and outward oriented?)")]
    NothingInside,
}

/// A sample point of the tet mesh and how far it may be moved.
#[derive(Debug, Clone, Copy)]
struct Sample {
    position: Vec3,
    /// Local spacing around the sample.
    spacing: f64,
    /// Surface normal and inward thickness of surface samples (their
    /// jitter stays tangential).
    normal: Option<(Vec3, f64)>,
}

/// A candidate surface sample with its inward thickness.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    position: Vec3,
    normal: Vec3,
    thickness: f64,
}

/// Builds a tet mesh of about `params.target_tets` tets filling `surface`.
pub fn build_tet_mesh(
    surface: &SurfaceMesh,
    params: &TetParams,
) -> Result<(TetMesh, BuildReport), BuildError> {
    let diagonal = surface.bounding_box().map_or(0.0, |b| b.diagonal());
    let volume = surface.signed_volume().abs();
    if !(diagonal > 0.0 && volume > 1e-12 * diagonal.powi(3)) {
        return Err(BuildError::NoVolume);
    }
    let bvh = TriangleBvh::new(surface);
    let candidates = candidates(surface, &bvh, diagonal);
    let inside = InsideCache::new(&bvh);
    // A BCC lattice of spacing a has 2/a³ points and ~12/a³ tets per volume.
    let target = params.target_tets.max(1) as f64;
    let initial = (12.0 * volume / target).cbrt();
    let mut spacing = initial;
    // Thin parts coarsen with the bulk, but never beyond THIN_COARSENING.
    let sample = |spacing: f64| {
        samples(
            surface,
            &bvh,
            &candidates,
            spacing,
            (spacing / initial).min(THIN_COARSENING),
        )
    };
    let mut kept_per_carved = 0.9; // measured by each full build
    let mut seed = params.seed;
    let mut best: Option<(TetMesh, BuildReport)> = None;
    let score = |(mesh, report): &(TetMesh, BuildReport)| {
        (
            report.lost_a_part(),
            (mesh.tets.len() as f64 / target - 1.0).abs(),
        )
    };
    for _ in 0..FULL_BUILDS {
        // Calibrate the spacing on carved Delaunay counts: cheap, no slivers.
        for _ in 0..CALIBRATION_ROUNDS {
            let (points, _) = sample(spacing);
            let predicted = carved_delaunay(&inside, &points)?.tets.len() as f64 * kept_per_carved;
            if (predicted / target - 1.0).abs() < 0.04 {
                break;
            }
            spacing *= (predicted / target).cbrt().clamp(0.7, 1.4);
        }
        let (points, surface_count) = sample(spacing);
        let mut built = build_from_samples(&inside, points.clone(), surface_count, spacing, seed)?;
        // A sliver bridge that could not be fixed cut a part off: retry with
        // other jitter, as the authors' pipeline retried its mesher.
        for _ in 0..RETRIES {
            if !built.1.lost_a_part() {
                break;
            }
            seed += 1;
            built = build_from_samples(&inside, points.clone(), surface_count, spacing, seed)?;
        }
        kept_per_carved = built.0.tets.len() as f64 / built.1.carved_tets.max(1) as f64;
        let done = score(&built).1 < 0.1;
        if best.as_ref().is_none_or(|b| score(&built) < score(b)) {
            best = Some(built);
        }
        if done {
            break;
        }
    }
    let (mesh, mut report) = best.expect("at least one full build");
    report.spacing /= diagonal;
    Ok((mesh, report))
}

/// Surface vertices and face centres with normals and inward thickness.
fn candidates(surface: &SurfaceMesh, bvh: &TriangleBvh, diagonal: f64) -> Vec<Candidate> {
    let normals = surface.vertex_normals();
    let mut points: Vec<(Vec3, Vec3)> = surface
        .positions
        .iter()
        .zip(&normals)
        .filter(|(_, n)| n.norm() > 0.5)
        .map(|(p, n)| (*p, *n))
        .collect();
    points.extend((0..surface.faces.len()).filter_map(|f| {
        let [a, b, c] = surface.triangle(f);
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        (len > 0.0).then(|| ((a + b + c) / 3.0, n / len))
    }));
    let eps = 1e-7 * diagonal;
    points
        .into_par_iter()
        .map(|(position, normal)| {
            let thickness = bvh
                .ray_hit(&(position - normal * eps), &(-normal), eps)
                .unwrap_or(diagonal);
            Candidate {
                position,
                normal,
                thickness,
            }
        })
        .collect()
}

/// All sample points for bulk spacing `a` (thin parts scaled by `coarsening`).
fn samples(
    surface: &SurfaceMesh,
    bvh: &TriangleBvh,
    candidates: &[Candidate],
    a: f64,
    coarsening: f64,
) -> (Vec<Sample>, usize) {
    let mut samples = surface_samples(candidates, a, coarsening);
    let surface_count = samples.len();
    samples.extend(interior_samples(surface, bvh, &samples, a));
    (samples, surface_count)
}

/// Fixes and peels the slivers of the carved Delaunay mesh of `samples`,
/// then keeps its largest component.
fn build_from_samples(
    inside: &InsideCache,
    mut samples: Vec<Sample>,
    surface_count: usize,
    a: f64,
    seed: u64,
) -> Result<(TetMesh, BuildReport), BuildError> {
    let mut mesh = carved_delaunay(inside, &samples)?;
    let mut report = BuildReport {
        spacing: a,
        surface_samples: surface_count,
        interior_samples: samples.len() - surface_count,
        carved_tets: mesh.tets.len(),
        sliver_fixes: 0,
        peeled_slivers: 0,
        dropped_tets: 0,
        seed,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..SLIVER_ROUNDS {
        let before = stuck_slivers(&mesh);
        if before.is_empty() {
            break;
        }
        let moves = perturb_slivers(&before, &mut samples, &mut rng);
        mesh = carved_delaunay(inside, &samples)?;
        // Keep a move only if it left its vertex in fewer slivers.
        let after = stuck_slivers(&mesh);
        let (count_before, count_after) = (
            incidence(&before, samples.len()),
            incidence(&after, samples.len()),
        );
        let mut reverted = false;
        for (v, old) in moves {
            if count_after[v] >= count_before[v] {
                samples[v].position = old;
                reverted = true;
            } else {
                report.sliver_fixes += 1;
            }
        }
        if reverted {
            mesh = carved_delaunay(inside, &samples)?;
        }
    }
    report.peeled_slivers = peel_slivers(&mut mesh);
    let (labels, _) = mesh.face_components();
    let before = mesh.tets.len();
    mesh.retain_tets(|j| labels[j] == 0);
    report.dropped_tets = before - mesh.tets.len();
    if mesh.tets.is_empty() {
        return Err(BuildError::NothingInside);
    }
    Ok((mesh, report))
}

/// The slivers that peeling cannot remove: inside the mesh (peeling would
/// leave a void) or bridges (peeling would cut a leg or a tail off), as
/// vertex quadruples.
fn stuck_slivers(mesh: &TetMesh) -> Vec<[u32; 4]> {
    peel_plan(mesh)
        .1
        .into_iter()
        .map(|j| mesh.tets[j])
        .collect()
}

/// How many of `tets` each of `n` vertices belongs to.
fn incidence(tets: &[[u32; 4]], n: usize) -> Vec<usize> {
    let mut count = vec![0; n];
    for t in tets {
        for &v in t {
            count[v as usize] += 1;
        }
    }
    count
}

/// Moves one random vertex of every given sliver (not sharing a vertex with
/// an earlier one) by 0.3 of its spacing in a random direction, along the
/// surface for surface samples. Returns the moved vertices and their old
/// positions.
fn perturb_slivers(
    slivers: &[[u32; 4]],
    samples: &mut [Sample],
    rng: &mut ChaCha8Rng,
) -> Vec<(usize, Vec3)> {
    let mut touched = vec![false; samples.len()];
    let mut moves = Vec::new();
    for tet in slivers {
        if tet.iter().any(|&v| touched[v as usize]) {
            continue; // a neighbour's move already changes this tet
        }
        let v = tet[rng.random_range(0..4)] as usize;
        let sample = &mut samples[v];
        let mut step = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if let Some((n, _)) = sample.normal {
            step -= n * n.dot(&step);
        }
        moves.push((v, sample.position));
        sample.position += step * (0.3 * sample.spacing);
        for &u in tet {
            touched[u as usize] = true;
        }
    }
    moves
}

/// Poisson-disk subset of the candidates, finest spacing first; thin-part
/// spacing is scaled by `coarsening` along with the bulk spacing.
fn surface_samples(candidates: &[Candidate], a: f64, coarsening: f64) -> Vec<Sample> {
    let local = |c: &Candidate| (THIN_SPACING * coarsening * c.thickness).clamp(MIN_SPACING * a, a);
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&x, &y| {
        local(&candidates[x])
            .total_cmp(&local(&candidates[y]))
            .then(x.cmp(&y))
    });
    let mut grid = PointGrid::new(a);
    let mut samples: Vec<Sample> = Vec::new();
    for i in order {
        let c = &candidates[i];
        let h = local(c);
        // samples are sorted by spacing, so every accepted one has spacing ≤ h:
        // the disk test uses the accepted sample's (finer) spacing.
        let crowded = grid
            .within(&c.position, h)
            .any(|k| (samples[k].position - c.position).norm() < samples[k].spacing.max(0.8 * h));
        if !crowded {
            grid.insert(c.position);
            samples.push(Sample {
                position: c.position,
                spacing: h,
                normal: Some((c.normal, c.thickness)),
            });
        }
    }
    samples
}

/// BCC lattice points in the bulk and medial points in thin parts.
fn interior_samples(
    surface: &SurfaceMesh,
    bvh: &TriangleBvh,
    surface_samples: &[Sample],
    a: f64,
) -> Vec<Sample> {
    let bounds = surface.bounding_box().expect("non-empty surface");
    let counts = ((bounds.max - bounds.min) / a).map(|x| x.ceil() as i64 + 1);
    let lattice: Vec<Vec3> = (0..counts.z)
        .flat_map(|k| (0..counts.y).flat_map(move |j| (0..counts.x).map(move |i| (i, j, k))))
        .flat_map(|(i, j, k)| {
            let corner = bounds.min + Vec3::new(i as f64, j as f64, k as f64) * a;
            [corner, corner + Vec3::repeat(0.5 * a)]
        })
        .collect();
    let mut interior: Vec<Sample> = lattice
        .into_par_iter()
        .filter(|p| bvh.distance(p) >= LATTICE_CLEARANCE * a && bvh.winding_number(p) > 0.5)
        .map(|position| Sample {
            position,
            spacing: a,
            normal: None,
        })
        .collect();
    // One inner point per surface sample: the medial point of a thin part,
    // else an offset half a spacing deep (a boundary layer of good tets).
    let mut grid =
        PointGrid::from_points(&interior.iter().map(|s| s.position).collect::<Vec<_>>(), a);
    for s in surface_samples {
        let Some((n, t)) = s.normal else { continue };
        let depth = if t < 2.0 * a {
            0.5 * t
        } else {
            0.5 * s.spacing
        };
        let p = s.position - n * depth;
        if grid.any_within(&p, 0.8 * s.spacing)
            || bvh.distance(&p) < 0.6 * depth
            || bvh.winding_number(&p) <= 0.5
        {
            continue;
        }
        grid.insert(p);
        interior.push(Sample {
            position: p,
            spacing: s.spacing,
            normal: None,
        });
    }
    interior
}

/// Inside tests of tet centroids by winding number, remembered across the
/// many Delaunay rounds (most tets survive a jitter or recalibration).
struct InsideCache<'a> {
    bvh: &'a TriangleBvh,
    known: Mutex<HashMap<[u64; 3], bool>>,
}

impl<'a> InsideCache<'a> {
    fn new(bvh: &'a TriangleBvh) -> InsideCache<'a> {
        InsideCache {
            bvh,
            known: Mutex::new(HashMap::new()),
        }
    }

    /// Whether the centroid of each tet has winding number > ½.
    fn tets_inside(&self, mesh: &TetMesh) -> Vec<bool> {
        let centroid = |t: &[u32; 4]| {
            let mut corners = t.map(|v| mesh.vertices[v as usize]);
            corners.sort_by(|p, q| {
                p.x.total_cmp(&q.x)
                    .then(p.y.total_cmp(&q.y))
                    .then(p.z.total_cmp(&q.z))
            });
            corners.iter().sum::<Vec3>() / 4.0
        };
        let centroids: Vec<Vec3> = mesh.tets.iter().map(centroid).collect();
        let key = |c: &Vec3| [c.x.to_bits(), c.y.to_bits(), c.z.to_bits()];
        let missing: Vec<usize> = {
            let known = self.known.lock().unwrap_or_else(|p| p.into_inner());
            (0..centroids.len())
                .filter(|&j| !known.contains_key(&key(&centroids[j])))
                .collect()
        };
        let fresh: Vec<(usize, bool)> = missing
            .into_par_iter()
            .map(|j| (j, self.bvh.winding_number(&centroids[j]) > 0.5))
            .collect();
        let mut cache = self.known.lock().unwrap_or_else(|p| p.into_inner());
        for &(j, inside) in &fresh {
            cache.insert(key(&centroids[j]), inside);
        }
        centroids.iter().map(|c| cache[&key(c)]).collect()
    }
}

/// Delaunay tetrahedralisation of the samples, keeping the tets whose
/// centroid is inside the surface.
///
/// TetGen sees each sample moved by [`PERTURBATION`] of its spacing in a
/// fixed pseudo-random direction; the tets join the samples where they are.
/// Exactly symmetric point sets (the samples of an octahedron, a cube or a
/// lone tetrahedron: cospherical and coplanar points on the lattice) made
/// TetGen's predicates fail an assertion and abort the process; the moved
/// copies are in general position, and where the samples were not
/// degenerate the tets are the same.
fn carved_delaunay(inside: &InsideCache, samples: &[Sample]) -> Result<TetMesh, BuildError> {
    let mut rng = ChaCha8Rng::seed_from_u64(0x7e7_6e4);
    let moved: Vec<Vec3> = samples
        .iter()
        .map(|s| {
            let direction = Vec3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            s.position + direction * (PERTURBATION * s.spacing)
        })
        .collect();
    let tets = delaunay(&moved)?;
    let points: Vec<Vec3> = samples.iter().map(|s| s.position).collect();
    let mut mesh = TetMesh {
        vertices: points,
        tets,
    };
    mesh.orient_positive();
    let keep = inside.tets_inside(&mesh);
    mesh.tets = mesh
        .tets
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(t, _)| *t)
        .collect();
    Ok(mesh)
}

fn delaunay(points: &[Vec3]) -> Result<Vec<[u32; 4]>, BuildError> {
    let err = |e: &str| BuildError::TetGen(e.to_string());
    let _guard = TETGEN
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let mut tetgen = tritet::Tetgen::new(points.len(), None, None, None).map_err(err)?;
    for (i, p) in points.iter().enumerate() {
        tetgen.set_point(i, 0, p.x, p.y, p.z).map_err(err)?;
    }
    tetgen.generate_delaunay(false).map_err(err)?;
    if tetgen.out_npoint() < points.len() {
        return Err(err("TetGen dropped input points"));
    }
    Ok((0..tetgen.out_ncell())
        .map(|c| [0, 1, 2, 3].map(|m| tetgen.out_cell_point(c, m) as u32))
        .filter(|t| t.iter().all(|&v| (v as usize) < points.len()))
        .collect())
}

/// Tets whose rest shape is too badly conditioned.
fn slivers(mesh: &TetMesh) -> Vec<usize> {
    (0..mesh.tets.len())
        .into_par_iter()
        .filter(|&j| mesh.condition(j) > MAX_CONDITION)
        .collect()
}

/// Splits the slivers into those that can be peeled — repeatedly, a sliver
/// on the (shrinking) boundary whose removal keeps its neighbours connected —
/// and the stuck rest.
fn peel_plan(mesh: &TetMesh) -> (Vec<usize>, Vec<usize>) {
    let neighbours = mesh.face_neighbours();
    let mut bad = slivers(mesh);
    let mut removed = vec![false; mesh.tets.len()];
    let mut peeled = Vec::new();
    let mut changed = true;
    while changed {
        changed = false;
        bad.retain(|&j| {
            let exposed = neighbours[j]
                .iter()
                .any(|n| n.is_none_or(|n| removed[n as usize]));
            let peel = exposed && stays_connected_without(j, &neighbours, &removed);
            if peel {
                removed[j] = true;
                peeled.push(j);
                changed = true;
            }
            !peel
        });
    }
    (peeled, bad)
}

/// Removes every sliver: the peelable ones, then the stuck ones the fixing
/// rounds left (which may split the mesh). Returns how many were removed.
fn peel_slivers(mesh: &mut TetMesh) -> usize {
    let (peeled, stuck) = peel_plan(mesh);
    let mut removed = vec![false; mesh.tets.len()];
    for &j in peeled.iter().chain(&stuck) {
        removed[j] = true;
    }
    mesh.tets = (0..mesh.tets.len())
        .filter(|&j| !removed[j])
        .map(|j| mesh.tets[j])
        .collect();
    peeled.len() + stuck.len()
}

/// Whether the live face neighbours of tet `j` still reach each other
/// through live tets without `j`, searching at most [`LOCAL_SEARCH`] tets
/// (a detour longer than that counts as disconnected: conservative).
fn stays_connected_without(j: usize, neighbours: &[[Option<u32>; 4]], removed: &[bool]) -> bool {
    let live: Vec<u32> = neighbours[j]
        .iter()
        .flatten()
        .copied()
        .filter(|&n| !removed[n as usize])
        .collect();
    if live.len() <= 1 {
        return true;
    }
    let mut seen: Vec<u32> = vec![j as u32, live[0]];
    let mut queue = std::collections::VecDeque::from([live[0]]);
    let mut missing = live.len() - 1;
    while let Some(t) = queue.pop_front() {
        for &n in neighbours[t as usize].iter().flatten() {
            if removed[n as usize] || seen.contains(&n) {
                continue;
            }
            if live.contains(&n) {
                missing -= 1;
                if missing == 0 {
                    return true;
                }
            }
            if seen.len() >= LOCAL_SEARCH {
                return false;
            }
            seen.push(n);
            queue.push_back(n);
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;
    use std::f64::consts::PI;

    #[test]
    fn sphere_is_filled_with_well_shaped_positive_tets_near_the_target_count() {
        let sphere = uv_sphere(Vec3::zeros(), 0.5, 32, 64);
        let (mesh, report) = build_tet_mesh(
            &sphere,
            &TetParams {
                target_tets: 800,
                seed: 3,
            },
        )
        .unwrap();
        let m = mesh.tets.len();
        assert!(
            (560..=1040).contains(&m),
            "{m} tets for a target of 800: {report:?}"
        );
        assert!((0..m).all(|j| mesh.volume(j) > 0.0));
        assert!((0..m).all(|j| mesh.condition(j) <= MAX_CONDITION));
        assert_eq!(mesh.face_components().1, 1);
        let volume: f64 = (0..m).map(|j| mesh.volume(j)).sum();
        let exact = 4.0 / 3.0 * PI * 0.125;
        assert!(
            (volume / exact - 1.0).abs() < 0.15,
            "volume {volume} vs {exact}"
        );
        assert!(mesh.contains(&Vec3::zeros()));
    }

    #[test]
    fn open_or_flat_input_is_an_error_not_a_panic() {
        let flat = SurfaceMesh::new(vec![Vec3::zeros(), Vec3::x(), Vec3::y()], vec![[0, 1, 2]]);
        assert!(matches!(
            build_tet_mesh(&flat, &TetParams::default()),
            Err(BuildError::NoVolume)
        ));
    }
}
