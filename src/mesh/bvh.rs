//! A bounding-volume hierarchy over a triangle mesh, answering the three
//! queries tet meshing needs: the generalised winding number (inside/outside
//! for meshes with holes, slits and several shells), the distance to the
//! surface, and the first hit of a ray.

use super::{Aabb, SurfaceMesh, Vec3};
use std::f64::consts::PI;

const LEAF_SIZE: usize = 4;
/// Far-field acceptance: a node is approximated by its dipole when the query
/// is farther than `FAR_FIELD * radius` from the node's centre. The winding
/// number is then accurate to a few percent, ample for the ½ threshold.
const FAR_FIELD: f64 = 3.0;

#[derive(Debug, Clone)]
struct Node {
    bounds: Aabb,
    /// Area-weighted normal sum Σ ½ (b−a)×(c−a) of the node's triangles.
    dipole: Vec3,
    /// Area-weighted centroid of the node's triangles.
    centre: Vec3,
    /// Radius around `centre` enclosing every vertex of the node.
    radius: f64,
    kind: NodeKind,
}

#[derive(Debug, Clone)]
enum NodeKind {
    Leaf { start: usize, end: usize },
    Inner { left: usize, right: usize },
}

/// A triangle BVH (median split on the longest axis) with per-node dipoles for
/// the fast generalised winding number of Barill et al. (2018).
#[derive(Debug, Clone)]
pub struct TriangleBvh {
    triangles: Vec<[Vec3; 3]>,
    nodes: Vec<Node>,
}

impl TriangleBvh {
    pub fn new(mesh: &SurfaceMesh) -> TriangleBvh {
        let mut triangles: Vec<[Vec3; 3]> =
            (0..mesh.faces.len()).map(|f| mesh.triangle(f)).collect();
        let mut nodes = Vec::with_capacity(2 * triangles.len() / LEAF_SIZE + 1);
        if !triangles.is_empty() {
            let n = triangles.len();
            build(&mut triangles, 0, n, &mut nodes);
        }
        TriangleBvh { triangles, nodes }
    }

    /// The generalised winding number of the surface at `q`: 1 inside a closed
    /// outward-oriented surface, 0 outside, in between near holes.
    pub fn winding_number(&self, q: &Vec3) -> f64 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        let mut total = 0.0;
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let node = &self.nodes[i];
            let d = node.centre - q;
            let dist = d.norm();
            if dist > FAR_FIELD * node.radius {
                total += d.dot(&node.dipole) / (dist * dist * dist);
                continue;
            }
            match node.kind {
                NodeKind::Leaf { start, end } => {
                    total += self.triangles[start..end]
                        .iter()
                        .map(|t| solid_angle(t, q))
                        .sum::<f64>()
                }
                NodeKind::Inner { left, right } => {
                    stack.push(left);
                    stack.push(right);
                }
            }
        }
        total / (4.0 * PI)
    }

    /// Unsigned distance from `q` to the surface.
    pub fn distance(&self, q: &Vec3) -> f64 {
        let mut best = f64::INFINITY;
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let Some(node) = self.nodes.get(i) else { break };
            if box_distance(&node.bounds, q) >= best {
                continue;
            }
            match node.kind {
                NodeKind::Leaf { start, end } => {
                    for t in &self.triangles[start..end] {
                        best = best.min((closest_point_on_triangle(t, q) - q).norm());
                    }
                }
                NodeKind::Inner { left, right } => {
                    // Visit the nearer child first.
                    let (near, far) = if box_distance(&self.nodes[left].bounds, q)
                        <= box_distance(&self.nodes[right].bounds, q)
                    {
                        (left, right)
                    } else {
                        (right, left)
                    };
                    stack.push(far);
                    stack.push(near);
                }
            }
        }
        best
    }

    /// Distance along the unit direction `dir` from `origin` to the first
    /// triangle hit farther than `t_min`, if any.
    pub fn ray_hit(&self, origin: &Vec3, dir: &Vec3, t_min: f64) -> Option<f64> {
        let inv = Vec3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z);
        let mut best = f64::INFINITY;
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let Some(node) = self.nodes.get(i) else { break };
            if !ray_meets_box(&node.bounds, origin, &inv, best) {
                continue;
            }
            match node.kind {
                NodeKind::Leaf { start, end } => {
                    for t in &self.triangles[start..end] {
                        if let Some(h) = ray_triangle(t, origin, dir) {
                            if h > t_min && h < best {
                                best = h;
                            }
                        }
                    }
                }
                NodeKind::Inner { left, right } => {
                    stack.push(left);
                    stack.push(right);
                }
            }
        }
        best.is_finite().then_some(best)
    }
}

fn build(tris: &mut [[Vec3; 3]], start: usize, end: usize, nodes: &mut Vec<Node>) -> usize {
    let slice = &tris[start..end];
    let bounds = Aabb::of_points(slice.iter().flatten()).expect("non-empty node");
    let mut dipole = Vec3::zeros();
    let mut weighted = Vec3::zeros();
    let mut area = 0.0;
    for [a, b, c] in slice {
        let n = 0.5 * (b - a).cross(&(c - a));
        let w = n.norm();
        dipole += n;
        weighted += (a + b + c) / 3.0 * w;
        area += w;
    }
    let centre = if area > 0.0 {
        weighted / area
    } else {
        bounds.center()
    };
    let radius = slice
        .iter()
        .flatten()
        .map(|p| (p - centre).norm())
        .fold(0.0, f64::max);
    let index = nodes.len();
    nodes.push(Node {
        bounds,
        dipole,
        centre,
        radius,
        kind: NodeKind::Leaf { start, end },
    });
    if end - start > LEAF_SIZE {
        let extent = bounds.max - bounds.min;
        let axis = extent.imax();
        let mid = (start + end) / 2;
        let key = |t: &[Vec3; 3]| t[0][axis] + t[1][axis] + t[2][axis];
        tris[start..end].select_nth_unstable_by(mid - start, |a, b| key(a).total_cmp(&key(b)));
        let left = build(tris, start, mid, nodes);
        let right = build(tris, mid, end, nodes);
        nodes[index].kind = NodeKind::Inner { left, right };
    }
    index
}

/// Signed solid angle of triangle `t` seen from `q` (Van Oosterom & Strackee 1983).
fn solid_angle(t: &[Vec3; 3], q: &Vec3) -> f64 {
    let (a, b, c) = (t[0] - q, t[1] - q, t[2] - q);
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let numerator = a.dot(&b.cross(&c));
    let denominator = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
    2.0 * numerator.atan2(denominator)
}

fn box_distance(b: &Aabb, q: &Vec3) -> f64 {
    let d = (b.min - q).sup(&(q - b.max)).sup(&Vec3::zeros());
    d.norm()
}

/// Slab test: does the ray meet the box before `t_max`?
fn ray_meets_box(b: &Aabb, origin: &Vec3, inv_dir: &Vec3, t_max: f64) -> bool {
    let mut t0 = 0.0f64;
    let mut t1 = t_max;
    for k in 0..3 {
        let (mut near, mut far) = (
            (b.min[k] - origin[k]) * inv_dir[k],
            (b.max[k] - origin[k]) * inv_dir[k],
        );
        if near > far {
            std::mem::swap(&mut near, &mut far);
        }
        // NaN (0 * inf) leaves the interval unchanged.
        if near > t0 {
            t0 = near;
        }
        if far < t1 {
            t1 = far;
        }
    }
    t0 <= t1
}

/// Möller–Trumbore ray/triangle intersection: the ray parameter of the hit.
fn ray_triangle(t: &[Vec3; 3], origin: &Vec3, dir: &Vec3) -> Option<f64> {
    let e1 = t[1] - t[0];
    let e2 = t[2] - t[0];
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-300 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - t[0];
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = s.cross(&e1);
    let v = dir.dot(&qv) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some(e2.dot(&qv) * inv)
}

/// The point of triangle `t` closest to `q` (Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_point_on_triangle(t: &[Vec3; 3], q: &Vec3) -> Vec3 {
    let (a, b, c) = (t[0], t[1], t[2]);
    let ab = b - a;
    let ac = c - a;
    let ap = q - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = q - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = q - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    fn brute_winding(mesh: &SurfaceMesh, q: &Vec3) -> f64 {
        (0..mesh.faces.len())
            .map(|f| solid_angle(&mesh.triangle(f), q))
            .sum::<f64>()
            / (4.0 * PI)
    }

    #[test]
    fn winding_number_is_one_inside_zero_outside_and_matches_brute_force() {
        let sphere = uv_sphere(Vec3::zeros(), 1.0, 24, 48);
        let bvh = TriangleBvh::new(&sphere);
        for q in [
            Vec3::zeros(),
            Vec3::new(0.3, -0.2, 0.5),
            Vec3::new(0.0, 0.0, 0.9),
        ] {
            assert!((bvh.winding_number(&q) - 1.0).abs() < 0.03, "{q}");
        }
        for q in [
            Vec3::new(2.0, 0.0, 0.0),
            Vec3::new(0.0, 1.1, 0.3),
            Vec3::new(5.0, 5.0, 5.0),
        ] {
            assert!(bvh.winding_number(&q).abs() < 0.03, "{q}");
        }
        for q in [
            Vec3::new(0.95, 0.1, 0.0),
            Vec3::new(1.05, 0.0, 0.1),
            Vec3::new(0.2, 0.4, -0.3),
        ] {
            assert!((bvh.winding_number(&q) - brute_winding(&sphere, &q)).abs() < 0.03);
        }
    }

    #[test]
    fn winding_number_of_a_sphere_with_a_hole_is_robust_inside() {
        let mut sphere = uv_sphere(Vec3::zeros(), 1.0, 24, 48);
        sphere.faces.truncate(sphere.faces.len() - 40); // cut a hole near the equator
        let bvh = TriangleBvh::new(&sphere);
        assert!(bvh.winding_number(&Vec3::zeros()) > 0.8);
        assert!(bvh.winding_number(&Vec3::new(3.0, 0.0, 0.0)) < 0.1);
    }

    #[test]
    fn distance_and_ray_hit_on_a_sphere() {
        let sphere = uv_sphere(Vec3::new(1.0, 2.0, 3.0), 0.5, 32, 64);
        let bvh = TriangleBvh::new(&sphere);
        let c = Vec3::new(1.0, 2.0, 3.0);
        assert!((bvh.distance(&c) - 0.5).abs() < 5e-3);
        assert!((bvh.distance(&(c + Vec3::new(2.0, 0.0, 0.0))) - 1.5).abs() < 5e-3);
        let hit = bvh.ray_hit(&c, &Vec3::new(0.0, 0.6, 0.8), 0.0).unwrap();
        assert!((hit - 0.5).abs() < 5e-3);
        assert!(bvh
            .ray_hit(&(c + Vec3::new(3.0, 0.0, 0.0)), &Vec3::x(), 0.0)
            .is_none());
    }
}
