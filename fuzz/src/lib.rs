//! What the fuzz targets share: a mesh read with a 1 MiB limit, whose result
//! must be valid, and a small template for annotations.

use fauna::mesh::io::{read_mesh_bytes, MeshFormat, ReadOptions, DROPPED_VERTEX};
use fauna::mesh::validate::validate;
use fauna::mesh::{SurfaceMesh, Vec3};

/// Reads `bytes` as `format`, keeping only the largest component when the
/// input's length is odd. An error is fine; a mesh read must pass validation
/// and its source map must point into it.
pub fn read_mesh_checked(bytes: &[u8], format: MeshFormat) {
    let options = ReadOptions {
        max_bytes: 1 << 20,
        keep_largest_component: bytes.len() % 2 == 1,
    };
    let Ok(loaded) = read_mesh_bytes(bytes, format, &options) else {
        return;
    };
    validate(&loaded.mesh).expect("a mesh read is valid");
    let vertices = loaded.mesh.positions.len();
    for &v in loaded.source_to_vertex.iter().flatten() {
        assert!(
            v == DROPPED_VERTEX || (v as usize) < vertices,
            "a source vertex maps to {v} of {vertices}"
        );
    }
}

/// A tetrahedron: 4 vertices, 4 faces.
pub fn tetrahedron() -> SurfaceMesh {
    SurfaceMesh::new(
        vec![Vec3::zeros(), Vec3::x(), Vec3::y(), Vec3::z()],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
}
