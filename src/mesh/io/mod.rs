//! Reading and writing surface meshes. (Stub: the I/O helper fills this in.)

mod error;

pub use error::{MeshError, MeshErrorKind};

use super::SurfaceMesh;
use std::path::Path;

/// Per-vertex extras written to a `.glb`.
#[derive(Debug, Clone, Copy, Default)]
pub struct GlbExtras<'a> {
    /// `COLOR_0`, linear float RGB per vertex.
    pub colors: Option<&'a [[f32; 3]]>,
    /// `_STIFFNESS`, one float per vertex.
    pub stiffness: Option<&'a [f32]>,
}

pub fn write_obj(_path: &Path, _mesh: &SurfaceMesh) -> anyhow::Result<()> {
    todo!("mesh I/O helper")
}

pub fn write_glb(_path: &Path, _mesh: &SurfaceMesh, _extras: &GlbExtras) -> anyhow::Result<()> {
    todo!("mesh I/O helper")
}
