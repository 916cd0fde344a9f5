//! Linear blend skinning weights that keep bones rigid away from joints.
//!
//! Every vertex belongs to a body part, and a part hangs from a chain of
//! joints (root to the part's last joint). Each joint J has a blend factor
//! σ_J(x) ∈ [0, 1] rising smoothly from 0 on its parent's side to 1 on its
//! own across a window of width 2·`J.blend`. A vertex with chain j₀..jₙ
//! weighs bone jᵢ by σ₁⋯σᵢ(1 − σᵢ₊₁), so outside every window exactly one
//! weight is 1.
//!
//! - Where a body part begins (neck, head, tail, legs), the window is the
//!   band of that width measured along the surface from the part's border
//!   with its parent part, so σ_J = 0 on the border and the weights are
//!   continuous across it, however obliquely a leg leaves the torso.
//! - Inside a part (spine, knee, …), the window is a slab centred on the
//!   joint across its axis, the bisector of the parent bone and J's bone,
//!   pushed forward if it would reach the border with a part that does not
//!   follow J (e.g. the spine slab stays in front of the hind legs).

use super::body::BodyPart;
use super::skeleton::Skeleton;
use crate::mesh::topology::vertex_neighbours;
use crate::mesh::{SurfaceMesh, Vec3};

/// Sparse skinning weights: per vertex, (joint, weight) pairs with positive
/// weights summing to 1.
#[derive(Debug, Clone, PartialEq)]
pub struct SkinWeights {
    per_vertex: Vec<Vec<(usize, f64)>>,
    /// Per joint, the vertices whose weights blend across it.
    influence: Vec<Vec<u32>>,
}

/// Where a joint's blend window lies.
enum Window {
    /// Surface distance from the border, per vertex (∞ where unreachable).
    Band { distance: Vec<f64>, half_width: f64 },
    /// A slab across `axis` centred `center` beyond `origin`.
    Slab {
        axis: Vec3,
        origin: Vec3,
        center: f64,
        half_width: f64,
    },
}

impl Window {
    /// σ_J at vertex `v` (position `x`): 0 on the parent's side, 1 on J's.
    fn factor(&self, v: usize, x: &Vec3) -> f64 {
        let t = match self {
            Window::Band {
                distance,
                half_width,
            } => distance[v] / (2.0 * half_width),
            Window::Slab {
                axis,
                origin,
                center,
                half_width,
            } => ((x - origin).dot(axis) - center) / (2.0 * half_width) + 0.5,
        }
        .clamp(0.0, 1.0);
        t * t * (3.0 - 2.0 * t)
    }
}

/// Shortest edge-path lengths from `sources`, moving only through vertices
/// where `allowed` holds.
fn surface_distance(
    mesh: &SurfaceMesh,
    neighbours: &[Vec<u32>],
    sources: &[usize],
    allowed: impl Fn(usize) -> bool,
) -> Vec<f64> {
    #[derive(PartialEq)]
    struct Entry(f64, usize);
    impl Eq for Entry {}
    impl Ord for Entry {
        fn cmp(&self, other: &Self) -> std::cmp::Ordering {
            other.0.total_cmp(&self.0).then(other.1.cmp(&self.1))
        }
    }
    impl PartialOrd for Entry {
        fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(other))
        }
    }
    let mut distance = vec![f64::INFINITY; mesh.positions.len()];
    let mut heap = std::collections::BinaryHeap::new();
    for &s in sources {
        distance[s] = 0.0;
        heap.push(Entry(0.0, s));
    }
    while let Some(Entry(d, v)) = heap.pop() {
        if d > distance[v] {
            continue;
        }
        for &u in &neighbours[v] {
            let u = u as usize;
            let du = d + (mesh.positions[u] - mesh.positions[v]).norm();
            if allowed(u) && du < distance[u] {
                distance[u] = du;
                heap.push(Entry(du, u));
            }
        }
    }
    distance
}

impl SkinWeights {
    /// Weights for `mesh`, whose vertex `v` belongs to `parts[v]`.
    pub fn compute(skeleton: &Skeleton, mesh: &SurfaceMesh, parts: &[BodyPart]) -> SkinWeights {
        let n_joints = skeleton.joints.len();
        let chains: Vec<Vec<usize>> = parts
            .iter()
            .map(|p| {
                let end = skeleton.index(p.end_joint()).expect("part joints exist");
                skeleton.chain(end)
            })
            .collect();
        let neighbours = vertex_neighbours(mesh);
        let part_roots: Vec<usize> = BodyPart::ALL
            .iter()
            .map(|p| skeleton.index(p.first_joint()).expect("part joints exist"))
            .collect();
        let windows: Vec<Window> = (0..n_joints)
            .map(|j| {
                let joint = &skeleton.joints[j];
                let follows = |v: usize| chains[v].contains(&j);
                // J's side of the border with parts that do not follow J.
                let border: Vec<usize> = (0..mesh.positions.len())
                    .filter(|&v| follows(v) && neighbours[v].iter().any(|&u| !follows(u as usize)))
                    .collect();
                if part_roots.contains(&j) && joint.parent.is_some() {
                    return Window::Band {
                        distance: surface_distance(mesh, &neighbours, &border, follows),
                        half_width: joint.blend,
                    };
                }
                let axis = match joint.parent.map(|p| &skeleton.joints[p]) {
                    Some(p) if p.tip == joint.position => {
                        (p.direction() + joint.direction()).normalize()
                    }
                    _ => joint.direction(),
                };
                let reach = border
                    .iter()
                    .map(|&v| (mesh.positions[v] - joint.position).dot(&axis))
                    .fold(f64::NEG_INFINITY, f64::max);
                Window::Slab {
                    axis,
                    origin: joint.position,
                    center: (reach + joint.blend).max(0.0),
                    half_width: joint.blend,
                }
            })
            .collect();

        let mut influence = vec![Vec::new(); n_joints];
        let per_vertex = (0..mesh.positions.len())
            .map(|v| {
                let x = &mesh.positions[v];
                let chain = &chains[v];
                let mut weights = Vec::new();
                let mut reached = 1.0;
                for pair in chain.windows(2) {
                    let sigma = windows[pair[1]].factor(v, x);
                    if reached > 0.0 && sigma > 0.0 && sigma < 1.0 {
                        influence[pair[1]].push(v as u32);
                    }
                    let w = reached * (1.0 - sigma);
                    if w > 0.0 {
                        weights.push((pair[0], w));
                    }
                    reached *= sigma;
                }
                if reached > 0.0 {
                    weights.push((*chain.last().unwrap(), reached));
                }
                weights
            })
            .collect();
        SkinWeights {
            per_vertex,
            influence,
        }
    }

    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.per_vertex.len()
    }

    pub fn is_empty(&self) -> bool {
        self.per_vertex.is_empty()
    }

    /// The (joint, weight) pairs of vertex `v`.
    pub fn of(&self, v: usize) -> &[(usize, f64)] {
        &self.per_vertex[v]
    }

    /// The joint that alone moves vertex `v` (weight exactly 1), if any.
    pub fn rigid_joint(&self, v: usize) -> Option<usize> {
        match self.per_vertex[v].as_slice() {
            &[(j, 1.0)] => Some(j),
            _ => None,
        }
    }

    /// The vertices whose weights blend across `joint` (empty for the root).
    pub fn influence(&self, joint: usize) -> &[u32] {
        &self.influence[joint]
    }
}
