//! Building the auxiliary tet mesh inside a template surface (§3.1).
//!
//! Real meshes have holes, slits, self-intersections and several shells, so
//! the surface is never handed to TetGen as a piecewise-linear complex
//! (DESIGN.md §3.1 records that this fails on every reference mesh). Instead:
//!
//! 1. **Sizing.** Every surface vertex and face centre is a candidate sample;
//!    its local thickness is the distance along the inward normal to the next
//!    surface hit. The local spacing is `min(a, THIN_SPACING · thickness)`,
//!    with `a` the bulk spacing, so thin legs, ears and tails get several
//!    samples across.
//! 2. **Points.** A Poisson-disk subset of the candidates on the surface
//!    (finest first); one inner point per surface sample (half-way through a
//!    thin part, else half a spacing deep: a boundary layer); and a
//!    body-centred cubic lattice of spacing `a` deeper inside (its Delaunay
//!    cells are congruent, well-shaped tets).
//! 3. **Delaunay** of all points with TetGen (no `-p`, so no clean surface is
//!    needed), **carved** by the generalised winding number of the original
//!    surface at each tet's centroid (robust to holes and shells).
//! 4. **Slivers.** A tet whose rest matrix D_j has condition number above
//!    [`MAX_CONDITION`] is *fixed* when it lies inside or in a thin part (one
//!    of its interior vertices is deleted, or a surface vertex is moved along
//!    the surface, and the Delaunay redone); on the boundary of the bulk it is
//!    *peeled* (removed), which costs a sliver of volume and no connectivity.
//!    Then the largest face-connected component is kept.
//! 5. The bulk spacing `a` is recalibrated until the tet count is near the target.

use super::TetMesh;
use crate::mesh::bvh::TriangleBvh;
use crate::mesh::{SurfaceMesh, Vec3};
use crate::spatial::PointGrid;
use rand::rngs::StdRng;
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
const SLIVER_ROUNDS: usize = 8;
/// Recalibrations of the bulk spacing towards the target tet count.
const CALIBRATION_ROUNDS: usize = 6;

/// TetGen is not thread-safe (tritet's documentation): one call at a time.
static TETGEN: Mutex<()> = Mutex::new(());

#[derive(Debug, Clone, Copy, PartialEq)]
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
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BuildReport {
    /// Bulk spacing `a` in units of the surface's bounding-box diagonal.
    pub spacing: f64,
    pub surface_samples: usize,
    pub interior_samples: usize,
    pub delaunay_tets: usize,
    pub carved_tets: usize,
    /// Sample points deleted or moved to fix slivers.
    pub sliver_fixes: usize,
    pub peeled_slivers: usize,
    /// Tets dropped because they were not face-connected to the largest part.
    pub dropped_tets: usize,
}

#[derive(Debug, Error)]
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
    let mut best: Option<(TetMesh, BuildReport)> = None;
    for _ in 0..CALIBRATION_ROUNDS {
        let built = build_with_spacing(
            surface,
            &inside,
            &candidates,
            spacing,
            spacing / initial,
            params.seed,
        )?;
        let count = built.0.tets.len() as f64;
        let error = (count / target - 1.0).abs();
        let better = best
            .as_ref()
            .is_none_or(|(m, _)| error < (m.tets.len() as f64 / target - 1.0).abs());
        if better {
            best = Some(built);
        }
        if error < 0.08 {
            break;
        }
        spacing *= (count / target).cbrt().clamp(0.7, 1.4);
    }
    let (mesh, mut report) = best.expect("at least one calibration round");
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

fn build_with_spacing(
    surface: &SurfaceMesh,
    inside: &InsideCache,
    candidates: &[Candidate],
    a: f64,
    coarsening: f64,
    seed: u64,
) -> Result<(TetMesh, BuildReport), BuildError> {
    let mut samples = surface_samples(candidates, a, coarsening);
    let surface_count = samples.len();
    samples.extend(interior_samples(surface, inside.bvh, &samples, a));
    let mut report = BuildReport {
        spacing: a,
        surface_samples: surface_count,
        interior_samples: samples.len() - surface_count,
        delaunay_tets: 0,
        carved_tets: 0,
        sliver_fixes: 0,
        peeled_slivers: 0,
        dropped_tets: 0,
    };
    let mut rng = StdRng::seed_from_u64(seed);
    let mut mesh = carved_delaunay(inside, &samples, &mut report)?;
    for _ in 0..SLIVER_ROUNDS {
        let fixes = fix_slivers(&mesh, &mut samples, a, &mut rng);
        if fixes == 0 {
            break;
        }
        report.sliver_fixes += fixes;
        mesh = carved_delaunay(inside, &samples, &mut report)?;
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

/// One round of sliver fixing: for every sliver inside the mesh or in a thin
/// part (where peeling could cut a leg off), delete one of its interior
/// vertices, or move one of its surface vertices tangentially by 0.3 of its
/// spacing. Returns how many samples changed.
fn fix_slivers(mesh: &TetMesh, samples: &mut Vec<Sample>, a: f64, rng: &mut StdRng) -> usize {
    let boundary = boundary_tets(mesh);
    let thin = |j: usize| {
        mesh.tets[j]
            .iter()
            .any(|&v| samples[v as usize].spacing < a)
    };
    let bad: Vec<usize> = slivers(mesh)
        .into_iter()
        .filter(|&j| !boundary[j] || thin(j))
        .collect();
    let mut touched = vec![false; samples.len()];
    let mut deleted = vec![false; samples.len()];
    let mut fixes = 0;
    for j in bad {
        let tet = mesh.tets[j];
        if tet.iter().any(|&v| touched[v as usize]) {
            continue; // a neighbour's fix already changes this tet
        }
        if let Some(&v) = tet.iter().find(|&&v| samples[v as usize].normal.is_none()) {
            deleted[v as usize] = true;
        } else {
            let sample = &mut samples[tet[rng.random_range(0..4)] as usize];
            let (n, _) = sample
                .normal
                .expect("a tet without interior vertices has only surface samples");
            let mut step = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            step -= n * n.dot(&step);
            sample.position += step * (0.3 * sample.spacing);
        }
        fixes += 1;
        for &v in &tet {
            touched[v as usize] = true;
        }
    }
    let mut index = 0;
    samples.retain(|_| {
        index += 1;
        !deleted[index - 1]
    });
    fixes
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
        let known = self.known.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let fresh: Vec<(usize, bool)> = (0..centroids.len())
            .into_par_iter()
            .filter(|&j| !known.contains_key(&key(&centroids[j])))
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
fn carved_delaunay(
    inside: &InsideCache,
    samples: &[Sample],
    report: &mut BuildReport,
) -> Result<TetMesh, BuildError> {
    let points: Vec<Vec3> = samples.iter().map(|s| s.position).collect();
    let tets = delaunay(&points)?;
    report.delaunay_tets = tets.len();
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
    report.carved_tets = mesh.tets.len();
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

/// Whether each tet has a face on the mesh boundary.
fn boundary_tets(mesh: &TetMesh) -> Vec<bool> {
    let mut uses: HashMap<[u32; 3], u32> = HashMap::new();
    for j in 0..mesh.tets.len() {
        for f in mesh.faces_of(j) {
            *uses.entry(f).or_default() += 1;
        }
    }
    (0..mesh.tets.len())
        .map(|j| mesh.faces_of(j).iter().any(|f| uses[f] == 1))
        .collect()
}

/// Removes slivers from the boundary inwards (peeling one exposes the next);
/// returns how many were removed, interior ones that remain included.
fn peel_slivers(mesh: &mut TetMesh) -> usize {
    let before = mesh.tets.len();
    loop {
        let bad = slivers(mesh);
        if bad.is_empty() {
            break;
        }
        let boundary = boundary_tets(mesh);
        let peel: Vec<usize> = bad.iter().copied().filter(|&j| boundary[j]).collect();
        let remove: std::collections::HashSet<usize> = if peel.is_empty() { bad } else { peel }
            .into_iter()
            .collect();
        mesh.tets = (0..mesh.tets.len())
            .filter(|j| !remove.contains(j))
            .map(|j| mesh.tets[j])
            .collect();
    }
    before - mesh.tets.len()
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
