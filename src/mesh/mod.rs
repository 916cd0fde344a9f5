//! Triangle surface meshes: the template **S** of the paper (§3).

pub mod bvh;
pub mod error;
pub mod io;
pub mod topology;
pub mod validate;

use nalgebra::Vector3;

/// A point or vector in 3D.
pub type Vec3 = Vector3<f64>;

/// A triangle surface mesh. Vertex order is significant: every mesh fauna
/// writes keeps the template's vertex order.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceMesh {
    pub positions: Vec<Vec3>,
    pub faces: Vec<[u32; 3]>,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    /// The box of a set of points (`None` when empty).
    pub fn of_points<'a>(points: impl IntoIterator<Item = &'a Vec3>) -> Option<Aabb> {
        let mut it = points.into_iter();
        let first = *it.next()?;
        Some(it.fold(
            Aabb {
                min: first,
                max: first,
            },
            |b, p| Aabb {
                min: b.min.inf(p),
                max: b.max.sup(p),
            },
        ))
    }

    pub fn diagonal(&self) -> f64 {
        (self.max - self.min).norm()
    }

    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }
}

impl SurfaceMesh {
    pub fn new(positions: Vec<Vec3>, faces: Vec<[u32; 3]>) -> SurfaceMesh {
        SurfaceMesh { positions, faces }
    }

    /// The three corner positions of face `f`.
    pub fn triangle(&self, f: usize) -> [Vec3; 3] {
        let [a, b, c] = self.faces[f];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    pub fn bounding_box(&self) -> Option<Aabb> {
        Aabb::of_points(&self.positions)
    }

    /// Area-weighted unit vertex normals (zero for isolated vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut normals = vec![Vec3::zeros(); self.positions.len()];
        for (f, face) in self.faces.iter().enumerate() {
            let [a, b, c] = self.triangle(f);
            let n = (b - a).cross(&(c - a));
            for &v in face {
                normals[v as usize] += n;
            }
        }
        for n in &mut normals {
            let len = n.norm();
            if len > 0.0 {
                *n /= len;
            }
        }
        normals
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Signed enclosed volume (positive for a closed, outward-oriented mesh).
    pub fn signed_volume(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// The point of face `f` at barycentric coordinates `bary`.
    pub fn surface_point(&self, f: usize, bary: [f64; 3]) -> Vec3 {
        let [a, b, c] = self.triangle(f);
        a * bary[0] + b * bary[1] + c * bary[2]
    }

    /// The same mesh with every position mapped by `map`.
    pub fn map_positions(&self, map: impl Fn(&Vec3) -> Vec3) -> SurfaceMesh {
        SurfaceMesh {
            positions: self.positions.iter().map(map).collect(),
            faces: self.faces.clone(),
        }
    }
}

/// The similarity that centres a mesh's bounding box at the origin and scales
/// its diagonal to 1 (docs/design.md §3.3 normalisation): `x_norm = (x - center) * scale`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Normalization {
    pub center: Vec3,
    pub scale: f64,
}

impl Normalization {
    /// The normalisation of a box (`None` when its diagonal is zero).
    pub fn of_box(b: &Aabb) -> Option<Normalization> {
        let d = b.diagonal();
        (d > 0.0 && d.is_finite()).then(|| Normalization {
            center: b.center(),
            scale: 1.0 / d,
        })
    }

    pub fn apply(&self, x: &Vec3) -> Vec3 {
        (x - self.center) * self.scale
    }

    pub fn invert(&self, x: &Vec3) -> Vec3 {
        x / self.scale + self.center
    }
}

#[cfg(test)]
pub(crate) mod test_shapes {
    use super::{SurfaceMesh, Vec3};
    use std::f64::consts::PI;

    /// A UV sphere of radius `r` centred at `c`, outward oriented.
    pub fn uv_sphere(c: Vec3, r: f64, rings: usize, segments: usize) -> SurfaceMesh {
        let mut positions = vec![c + Vec3::new(0.0, 0.0, r)];
        for i in 1..rings {
            let th = PI * i as f64 / rings as f64;
            for j in 0..segments {
                let ph = 2.0 * PI * j as f64 / segments as f64;
                positions
                    .push(c + r * Vec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()));
            }
        }
        positions.push(c - Vec3::new(0.0, 0.0, r));
        let ring = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
        let south = (positions.len() - 1) as u32;
        let mut faces = Vec::new();
        for j in 0..segments {
            faces.push([0, ring(1, j), ring(1, j + 1)]);
            faces.push([south, ring(rings - 1, j + 1), ring(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
        SurfaceMesh::new(positions, faces)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_tetrahedron() -> SurfaceMesh {
        SurfaceMesh::new(
            vec![Vec3::zeros(), Vec3::x(), Vec3::y(), Vec3::z()],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
    }

    #[test]
    fn closed_tetrahedron_has_positive_volume_and_known_area() {
        let m = unit_tetrahedron();
        assert!((m.signed_volume() - 1.0 / 6.0).abs() < 1e-15);
        let expected = 1.5 + 0.5 * 3f64.sqrt();
        assert!((m.area() - expected).abs() < 1e-14);
    }

    #[test]
    fn normalization_gives_unit_diagonal_and_inverts() {
        let m = unit_tetrahedron().map_positions(|p| p * 7.0 + Vec3::new(1.0, -2.0, 3.0));
        let n = Normalization::of_box(&m.bounding_box().unwrap()).unwrap();
        let normed = m.map_positions(|p| n.apply(p));
        let b = normed.bounding_box().unwrap();
        assert!((b.diagonal() - 1.0).abs() < 1e-14);
        assert!(b.center().norm() < 1e-14);
        assert!((n.invert(&normed.positions[2]) - m.positions[2]).norm() < 1e-12);
    }
}
