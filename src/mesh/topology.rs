//! Combinatorial checks on a triangle mesh: manifoldness, closedness, components.

use super::SurfaceMesh;
use std::collections::HashMap;

/// Edge-use statistics of a triangle mesh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EdgeReport {
    /// Unique undirected edges.
    pub edges: usize,
    /// Edges used by exactly one face (holes, slits).
    pub boundary_edges: usize,
    /// Edges used by three or more faces.
    pub non_manifold_edges: usize,
    /// Directed edges used twice in the same direction (inconsistent orientation).
    pub misoriented_edges: usize,
}

impl EdgeReport {
    /// Closed, edge-manifold and consistently oriented.
    pub fn is_closed_manifold(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.misoriented_edges == 0
    }
}

/// Counts how each undirected edge is used by the faces.
pub fn edge_report(mesh: &SurfaceMesh) -> EdgeReport {
    // (min, max) -> (uses, uses in the min->max direction)
    let mut uses: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(mesh.faces.len() * 2);
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_insert((0, 0));
            e.0 += 1;
            if a < b {
                e.1 += 1;
            }
        }
    }
    let mut r = EdgeReport {
        edges: uses.len(),
        boundary_edges: 0,
        non_manifold_edges: 0,
        misoriented_edges: 0,
    };
    for &(n, forward) in uses.values() {
        match n {
            1 => r.boundary_edges += 1,
            2 if forward != 1 => r.misoriented_edges += 1,
            2 => {}
            _ => r.non_manifold_edges += 1,
        }
    }
    r
}

/// Connected components of faces (faces sharing a vertex are connected).
/// Returns the component label of every face, labels numbered by decreasing
/// component size (0 = largest), and the number of components.
pub fn face_components(mesh: &SurfaceMesh) -> (Vec<usize>, usize) {
    let n = mesh.positions.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for f in &mesh.faces {
        let a = find(&mut parent, f[0] as usize);
        for &v in &f[1..] {
            let b = find(&mut parent, v as usize);
            if a != b {
                parent[b] = a;
            }
        }
    }
    let roots: Vec<usize> = mesh
        .faces
        .iter()
        .map(|f| find(&mut parent, f[0] as usize))
        .collect();
    let mut sizes: HashMap<usize, usize> = HashMap::new();
    for &r in &roots {
        *sizes.entry(r).or_default() += 1;
    }
    let mut order: Vec<(usize, usize)> = sizes.into_iter().collect();
    order.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let label: HashMap<usize, usize> = order
        .iter()
        .enumerate()
        .map(|(i, &(r, _))| (r, i))
        .collect();
    (roots.iter().map(|r| label[r]).collect(), order.len())
}

/// Marks a vertex dropped by [`largest_component`] in an old-to-new map.
pub const DROPPED_VERTEX: u32 = u32::MAX;

/// The component with the most faces (label 0 of [`face_components`]),
/// its vertices renumbered compactly in their original order, and the map from
/// old vertex ids to new ones ([`DROPPED_VERTEX`] for dropped vertices).
pub fn largest_component(mesh: &SurfaceMesh) -> (SurfaceMesh, Vec<u32>) {
    let (labels, _) = face_components(mesh);
    let faces: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .zip(&labels)
        .filter(|(_, &l)| l == 0)
        .map(|(f, _)| *f)
        .collect();
    let mut old_to_new = vec![DROPPED_VERTEX; mesh.positions.len()];
    for &v in faces.iter().flatten() {
        old_to_new[v as usize] = 0;
    }
    let mut positions = Vec::new();
    for (old, new) in old_to_new.iter_mut().enumerate() {
        if *new != DROPPED_VERTEX {
            *new = positions.len() as u32;
            positions.push(mesh.positions[old]);
        }
    }
    let faces = faces
        .into_iter()
        .map(|f| f.map(|v| old_to_new[v as usize]))
        .collect();
    (SurfaceMesh::new(positions, faces), old_to_new)
}

/// The sorted neighbours of every vertex.
pub fn vertex_neighbours(mesh: &SurfaceMesh) -> Vec<Vec<u32>> {
    let mut n = vec![Vec::new(); mesh.positions.len()];
    for f in &mesh.faces {
        for k in 0..3 {
            n[f[k] as usize].push(f[(k + 1) % 3]);
            n[f[k] as usize].push(f[(k + 2) % 3]);
        }
    }
    for list in &mut n {
        list.sort_unstable();
        list.dedup();
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Vec3;

    fn tetra(offset: f64, base: u32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let o = Vec3::new(offset, 0.0, 0.0);
        (
            vec![o, o + Vec3::x(), o + Vec3::y(), o + Vec3::z()],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
                .into_iter()
                .map(|f: [u32; 3]| f.map(|v| v + base))
                .collect(),
        )
    }

    #[test]
    fn closed_tetrahedron_is_closed_manifold() {
        let (p, f) = tetra(0.0, 0);
        let r = edge_report(&SurfaceMesh::new(p, f));
        assert_eq!(r.edges, 6);
        assert!(r.is_closed_manifold());
    }

    #[test]
    fn open_and_flipped_faces_are_reported() {
        let (p, mut f) = tetra(0.0, 0);
        f.pop();
        let open = edge_report(&SurfaceMesh::new(p.clone(), f.clone()));
        assert_eq!(open.boundary_edges, 3);
        f.push([1, 3, 2]); // wrong orientation
        let flipped = edge_report(&SurfaceMesh::new(p, f));
        assert_eq!(flipped.boundary_edges, 0);
        assert_eq!(flipped.misoriented_edges, 3);
    }

    #[test]
    fn two_shells_are_two_components_largest_first() {
        let (mut p, mut f) = tetra(0.0, 0);
        let (p2, f2) = tetra(5.0, 4);
        p.extend(p2);
        f.extend(f2);
        f.push(f[4]); // make the second shell larger
        let mesh = SurfaceMesh::new(p, f);
        let (labels, n) = face_components(&mesh);
        assert_eq!(n, 2);
        assert_eq!(labels[0], 1);
        assert_eq!(labels[4], 0);
        let (largest, old_to_new) = largest_component(&mesh);
        assert_eq!(largest.positions.len(), 4);
        assert_eq!(old_to_new[..4], [DROPPED_VERTEX; 4]);
        assert_eq!(old_to_new[4..], [0, 1, 2, 3]);
        assert_eq!(vertex_neighbours(&largest)[0], [1, 2, 3]);
    }
}
