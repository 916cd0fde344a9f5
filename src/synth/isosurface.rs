//! Polygonising an implicit function: marching tetrahedra on a cube grid, each
//! cube split into 6 tetrahedra around its main diagonal (Kuhn). The split
//! is conforming and has no ambiguous cases, so for an iso value that no
//! grid sample takes the zero set of the piecewise-linear interpolant is a
//! closed 2-manifold, and every triangle can be oriented from the signs.

use crate::mesh::topology::vertex_neighbours;
use crate::mesh::{Aabb, SurfaceMesh, Vec3};
use rayon::prelude::*;
use std::collections::HashMap;

/// Samples closer to the iso value than this fraction of the grid spacing
/// are pushed outside, so that no crossing lands on a grid point (which would
/// make zero-area triangles).
const NUDGE: f64 = 0.01;

/// The 6 tetrahedra of a cube; corner `c` is at offset
/// `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`.
const CUBE_TETS: [[usize; 4]; 6] = [
    [0, 1, 3, 7],
    [0, 3, 2, 7],
    [0, 2, 6, 7],
    [0, 6, 4, 7],
    [0, 4, 5, 7],
    [0, 5, 1, 7],
];

/// The zero set of `field` (negative inside) over `bounds`, sampled every
/// `spacing`. Faces are oriented outward (towards increasing `field`). The
/// grid is padded so that the surface is closed if `field` is positive near
/// the boundary of `bounds`.
pub fn marching_tetrahedra(
    field: impl Fn(&Vec3) -> f64 + Sync,
    bounds: &Aabb,
    spacing: f64,
) -> SurfaceMesh {
    let origin = bounds.min.add_scalar(-2.0 * spacing);
    let size = bounds.max - bounds.min;
    let dims = size.map(|s| (s / spacing).ceil() as usize + 5);
    let (nx, ny, nz) = (dims.x, dims.y, dims.z);
    // Grid point `g` is (i, j, k) = (g % nx, g / nx % ny, g / (nx ny)).
    let point = |g: usize| {
        let (i, j, k) = (g % nx, (g / nx) % ny, g / (nx * ny));
        origin + Vec3::new(i as f64, j as f64, k as f64) * spacing
    };
    let nudge = NUDGE * spacing;
    let values: Vec<f64> = (0..nx * ny * nz)
        .into_par_iter()
        .map(|g| {
            let f = field(&point(g));
            if f.abs() < nudge {
                nudge
            } else {
                f
            }
        })
        .collect();

    let mut mesh = SurfaceMesh::new(Vec::new(), Vec::new());
    let mut crossings: HashMap<(usize, usize), u32> = HashMap::new();
    let mut crossing = |a: usize, b: usize, mesh: &mut SurfaceMesh| -> u32 {
        let key = (a.min(b), a.max(b));
        *crossings.entry(key).or_insert_with(|| {
            let (fa, fb) = (values[a], values[b]);
            let t = fa / (fa - fb);
            mesh.positions.push(point(a) + (point(b) - point(a)) * t);
            (mesh.positions.len() - 1) as u32
        })
    };
    for k in 0..nz - 1 {
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let corners: [usize; 8] = std::array::from_fn(|c| {
                    (i + (c & 1)) + nx * ((j + ((c >> 1) & 1)) + ny * (k + ((c >> 2) & 1)))
                });
                let inside = corners.iter().filter(|&&g| values[g] < 0.0).count();
                if inside == 0 || inside == 8 {
                    continue;
                }
                for tet in CUBE_TETS {
                    let g = tet.map(|c| corners[c]);
                    let (ins, outs): (Vec<usize>, Vec<usize>) =
                        g.iter().partition(|&&v| values[v] < 0.0);
                    let cycle: Vec<u32> = match (ins.as_slice(), outs.as_slice()) {
                        (&[a], &[b, c, d]) => {
                            vec![
                                crossing(a, b, &mut mesh),
                                crossing(a, c, &mut mesh),
                                crossing(a, d, &mut mesh),
                            ]
                        }
                        (&[a, b, c], &[d]) => {
                            vec![
                                crossing(a, d, &mut mesh),
                                crossing(b, d, &mut mesh),
                                crossing(c, d, &mut mesh),
                            ]
                        }
                        (&[a, b], &[c, d]) => vec![
                            crossing(a, c, &mut mesh),
                            crossing(a, d, &mut mesh),
                            crossing(b, d, &mut mesh),
                            crossing(b, c, &mut mesh),
                        ],
                        _ => continue,
                    };
                    // The interpolant's zero set in a tet is planar and
                    // separates inside from outside corners.
                    emit_polygon(&mut mesh, &cycle, &(point(outs[0]) - point(ins[0])));
                }
            }
        }
    }
    mesh
}

/// Adds a triangle or a planar quad (vertex cycle) as triangles facing
/// `outward`; a quad is split along its shorter diagonal.
fn emit_polygon(mesh: &mut SurfaceMesh, cycle: &[u32], outward: &Vec3) {
    let p = |k: usize| mesh.positions[cycle[k] as usize];
    let normal = match cycle.len() {
        3 => (p(1) - p(0)).cross(&(p(2) - p(0))),
        _ => (p(2) - p(0)).cross(&(p(3) - p(1))),
    };
    let mut c = cycle.to_vec();
    if normal.dot(outward) < 0.0 {
        c.reverse();
    }
    match c.len() {
        3 => mesh.faces.push([c[0], c[1], c[2]]),
        _ => {
            let q = |k: usize| mesh.positions[c[k] as usize];
            if (q(2) - q(0)).norm_squared() <= (q(3) - q(1)).norm_squared() {
                mesh.faces.push([c[0], c[1], c[2]]);
                mesh.faces.push([c[0], c[2], c[3]]);
            } else {
                mesh.faces.push([c[0], c[1], c[3]]);
                mesh.faces.push([c[1], c[2], c[3]]);
            }
        }
    }
}

/// `field(p)` and its forward-difference gradient.
fn value_and_gradient(field: &impl Fn(&Vec3) -> f64, p: &Vec3) -> (f64, Vec3) {
    const H: f64 = 1e-7;
    let f = field(p);
    let g = Vec3::from_fn(|i, _| {
        let mut q = *p;
        q[i] += H;
        (field(&q) - f) / H
    });
    (f, g)
}

/// Improves triangle shapes without changing connectivity: each step moves
/// every vertex half-way to its neighbours' centroid within the tangent
/// plane, then back towards the zero set of `field` by a Newton step.
pub fn smooth_tangential(
    mesh: &mut SurfaceMesh,
    field: &(impl Fn(&Vec3) -> f64 + Sync),
    iterations: usize,
) {
    let neighbours = vertex_neighbours(mesh);
    for _ in 0..iterations {
        let old = &mesh.positions;
        let new: Vec<Vec3> = (0..old.len())
            .into_par_iter()
            .map(|v| {
                let p = old[v];
                let centroid = neighbours[v].iter().map(|&u| old[u as usize]).sum::<Vec3>()
                    / neighbours[v].len() as f64;
                let (_, g) = value_and_gradient(field, &p);
                let n = g.normalize();
                let d = centroid - p;
                let q = p + (d - n * d.dot(&n)) * 0.5;
                q - g * (field(&q) / g.norm_squared())
            })
            .collect();
        mesh.positions = new;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::topology::{edge_report, face_components};

    #[test]
    fn sphere_is_closed_oriented_and_accurate() {
        let sphere = |p: &Vec3| p.norm() - 1.0;
        let bounds = Aabb {
            min: Vec3::repeat(-1.0),
            max: Vec3::repeat(1.0),
        };
        let mut mesh = marching_tetrahedra(sphere, &bounds, 0.1);
        assert!(edge_report(&mesh).is_closed_manifold());
        assert_eq!(face_components(&mesh).1, 1);
        let exact = 4.0 / 3.0 * std::f64::consts::PI;
        assert!((mesh.signed_volume() - exact).abs() < 0.03 * exact);
        smooth_tangential(&mut mesh, &sphere, 3);
        assert!(mesh.positions.iter().all(|p| (p.norm() - 1.0).abs() < 1e-4));
        assert!(edge_report(&mesh).is_closed_manifold());
        assert!(mesh.signed_volume() > 0.0);
    }
}
