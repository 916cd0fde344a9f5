//! Reading and writing surface meshes (docs/design.md §2 "Templates").
//!
//! Readers accept OBJ, OFF, PLY (ASCII and binary) and glTF 2.0 (`.gltf` with
//! embedded data-URI buffers, and `.glb`), fan polygons into triangles and
//! [`validate`] the result. Vertex ids keep their meaning: for OBJ, OFF and PLY
//! vertex `i` is the file's `i`-th vertex; glTF seams are welded (see
//! [`LoadedMesh::source_to_vertex`]). Writers produce OBJ and GLB, atomically.

mod glb_writer;
mod gltf;
mod obj;
mod off;
mod ply;

pub use super::error::{MeshError, MeshErrorKind};
pub use glb_writer::{glb_bytes, write_glb, GlbExtras};

use super::validate::{check_structure, validate, MeshWarning};
use super::{topology, SurfaceMesh};
use std::fmt::{self, Write as _};
use std::io::Read;
use std::path::Path;
use std::str::FromStr;

/// A mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    Obj,
    Off,
    Ply,
    Gltf,
    Glb,
}

impl MeshFormat {
    /// The format of a file extension (without the dot, any case).
    pub fn from_extension(ext: &str) -> Option<MeshFormat> {
        ext.parse().ok()
    }

    /// Guesses the format from the content: the GLB magic, a JSON object
    /// (glTF), a `ply` or `OFF` header, or OBJ statements with `v ` lines.
    pub fn sniff(bytes: &[u8]) -> Option<MeshFormat> {
        const SNIFFED: usize = 64 * 1024;
        if bytes.starts_with(b"glTF") {
            return Some(MeshFormat::Glb);
        }
        let head = String::from_utf8_lossy(&bytes[..bytes.len().min(SNIFFED)]);
        let text = head.trim_start_matches('\u{feff}');
        if text.trim_start().starts_with('{') {
            return Some(MeshFormat::Gltf);
        }
        if text.starts_with("ply\n") || text.starts_with("ply\r\n") {
            return Some(MeshFormat::Ply);
        }
        let mut statements = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        let first = statements.next()?;
        if first.split_whitespace().next().is_some_and(off::is_header) {
            return Some(MeshFormat::Off);
        }
        let keyword = first.split_whitespace().next()?;
        (obj::is_keyword(keyword) && text.lines().any(|l| l.starts_with("v ")))
            .then_some(MeshFormat::Obj)
    }

    /// The usual file extension.
    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Obj => "obj",
            MeshFormat::Off => "off",
            MeshFormat::Ply => "ply",
            MeshFormat::Gltf => "gltf",
            MeshFormat::Glb => "glb",
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.extension())
    }
}

impl FromStr for MeshFormat {
    type Err = MeshErrorKind;

    /// `obj`, `off`, `ply`, `gltf` or `glb`, in any case.
    fn from_str(s: &str) -> Result<MeshFormat, MeshErrorKind> {
        [
            MeshFormat::Obj,
            MeshFormat::Off,
            MeshFormat::Ply,
            MeshFormat::Gltf,
            MeshFormat::Glb,
        ]
        .into_iter()
        .find(|f| f.extension().eq_ignore_ascii_case(s))
        .ok_or_else(|| MeshErrorKind::UnknownFormat(s.to_string()))
    }
}

/// How to read a mesh.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReadOptions {
    /// Larger inputs are refused before they are read (default 256 MiB).
    pub max_bytes: u64,
    /// Keep only the component with the most faces, drop unreferenced
    /// vertices and renumber the rest compactly (default false). This changes
    /// vertex ids: [`LoadedMesh::source_to_vertex`] then maps the file's
    /// vertices to the kept ones.
    pub keep_largest_component: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            max_bytes: 256 << 20,
            keep_largest_component: false,
        }
    }
}

/// Marks a file vertex in [`LoadedMesh::source_to_vertex`] that is not in the
/// mesh (dropped by [`ReadOptions::keep_largest_component`]).
pub use super::topology::DROPPED_VERTEX;

/// A mesh as read, with how its vertices relate to the file's.
#[derive(Debug, Clone)]
pub struct LoadedMesh {
    pub mesh: SurfaceMesh,
    /// For every vertex of the file in file order, its vertex in `mesh` (or
    /// [`DROPPED_VERTEX`]). `None` means the identity. glTF vertices are
    /// counted over the triangle primitives in the order the default scene's
    /// nodes are visited (depth first), and welded by exact position.
    pub source_to_vertex: Option<Vec<u32>>,
    /// glTF `COLOR_0` (linear RGB) per vertex of `mesh`, when every primitive
    /// read has one.
    pub colors: Option<Vec<[f32; 3]>>,
    pub warnings: Vec<MeshWarning>,
    pub format: MeshFormat,
}

/// Reads a mesh file; the format comes from the extension (any case).
pub fn read_mesh(path: &Path, opts: &ReadOptions) -> Result<LoadedMesh, MeshError> {
    let file = path.display().to_string();
    let fail = |kind| MeshError::new(&file, kind);
    let ext = path
        .extension()
        .map_or(String::new(), |e| e.to_string_lossy().into_owned());
    let format: MeshFormat = ext.parse().map_err(fail)?;
    let handle = std::fs::File::open(path).map_err(|e| fail(e.into()))?;
    let size = handle.metadata().map_err(|e| fail(e.into()))?.len();
    check_size(size, opts).map_err(fail)?;
    let mut bytes = Vec::with_capacity(size as usize);
    // `take` guards against a file that grows after the size check.
    handle
        .take(opts.max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| fail(e.into()))?;
    load(&bytes, format, opts, &file)
}

/// Reads a mesh from memory (errors are attributed to `<bytes>`).
pub fn read_mesh_bytes(
    bytes: &[u8],
    format: MeshFormat,
    opts: &ReadOptions,
) -> Result<LoadedMesh, MeshError> {
    load(bytes, format, opts, "<bytes>")
}

fn check_size(size: u64, opts: &ReadOptions) -> Result<(), MeshErrorKind> {
    if size > opts.max_bytes {
        return Err(MeshErrorKind::TooLarge {
            size,
            limit: opts.max_bytes,
        });
    }
    Ok(())
}

/// What a format reader produces before validation.
struct Parsed {
    mesh: SurfaceMesh,
    source_to_vertex: Option<Vec<u32>>,
    colors: Option<Vec<[f32; 3]>>,
    warnings: Vec<MeshWarning>,
}

impl From<SurfaceMesh> for Parsed {
    fn from(mesh: SurfaceMesh) -> Parsed {
        Parsed {
            mesh,
            source_to_vertex: None,
            colors: None,
            warnings: Vec::new(),
        }
    }
}

fn load(
    bytes: &[u8],
    format: MeshFormat,
    opts: &ReadOptions,
    file: &str,
) -> Result<LoadedMesh, MeshError> {
    let fail = |kind| MeshError::new(file, kind);
    check_size(bytes.len() as u64, opts).map_err(fail)?;
    let parsed = match format {
        MeshFormat::Obj => obj::parse(bytes).map(Parsed::from),
        MeshFormat::Off => off::parse(bytes).map(Parsed::from),
        MeshFormat::Ply => ply::parse(bytes).map(Parsed::from),
        MeshFormat::Gltf | MeshFormat::Glb => gltf::parse(bytes, opts.max_bytes),
    }
    .map_err(fail)?;
    let Parsed {
        mut mesh,
        mut source_to_vertex,
        mut colors,
        mut warnings,
    } = parsed;
    let mut found = validate(&mesh).map_err(|e| e.in_file(file))?;
    let components = found
        .iter()
        .any(|w| matches!(w, MeshWarning::Components { .. }));
    if opts.keep_largest_component && components {
        let (kept, old_to_new) = topology::largest_component(&mesh);
        warnings.extend(
            found
                .into_iter()
                .filter(|w| matches!(w, MeshWarning::Components { .. })),
        );
        warnings.push(MeshWarning::KeptLargestComponent {
            dropped_faces: mesh.faces.len() - kept.faces.len(),
            dropped_vertices: mesh.positions.len() - kept.positions.len(),
        });
        colors = colors.map(|c| {
            let mut kept_colors = vec![[0.0; 3]; kept.positions.len()];
            for (old, &new) in old_to_new.iter().enumerate() {
                if new != DROPPED_VERTEX {
                    kept_colors[new as usize] = c[old];
                }
            }
            kept_colors
        });
        source_to_vertex = Some(match source_to_vertex {
            Some(map) => map.iter().map(|&v| old_to_new[v as usize]).collect(),
            None => old_to_new,
        });
        mesh = kept;
        found = validate(&mesh).map_err(|e| e.in_file(file))?;
    }
    warnings.extend(found);
    Ok(LoadedMesh {
        mesh,
        source_to_vertex,
        colors,
        warnings,
        format,
    })
}

/// Fans polygon `corners` (at least 3) into triangles (c0, ci, ci+1).
fn fan(corners: &[u32], faces: &mut Vec<[u32; 3]>) {
    faces.extend(corners.windows(2).skip(1).map(|w| [corners[0], w[0], w[1]]));
}

/// The mesh as OBJ text: `v x y z` with shortest round-trip f64 formatting,
/// then `f a b c` with 1-based indices.
pub fn obj_string(mesh: &SurfaceMesh) -> String {
    let mut s = String::with_capacity(32 * mesh.positions.len() + 24 * mesh.faces.len());
    s.push_str("# fauna\n");
    for p in &mesh.positions {
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    for [a, b, c] in &mesh.faces {
        let _ = writeln!(s, "f {} {} {}", a + 1, b + 1, c + 1);
    }
    s
}

/// Writes the mesh as OBJ ([`obj_string`]), atomically.
pub fn write_obj(path: &Path, mesh: &SurfaceMesh) -> Result<(), MeshError> {
    let file = path.display().to_string();
    check_structure(mesh).map_err(|e| e.in_file(&file))?;
    crate::fsutil::write_atomic(path, obj_string(mesh).as_bytes())
        .map_err(|e| MeshError::new(file, e.into()))
}
