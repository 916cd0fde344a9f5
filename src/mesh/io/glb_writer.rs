//! GLB writer: one buffer, one mesh with one indexed triangle primitive, one
//! node, one scene. Attributes `POSITION`, `NORMAL`, and optionally `COLOR_0`
//! and the application-specific `_STIFFNESS`; optionally JSON `extras` on the
//! mesh.

use super::{MeshError, MeshErrorKind};
use crate::fsutil::write_atomic;
use crate::mesh::validate::check_structure;
use crate::mesh::SurfaceMesh;
use gltf_json::accessor::{ComponentType, GenericComponentType, Type};
use gltf_json::buffer::{Target, View};
use gltf_json::mesh::{Mode, Primitive, Semantic};
use gltf_json::validation::{Checked, USize64};
use gltf_json::{Accessor, Asset, Buffer, Index, Mesh, Node, Root, Scene};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;

/// Per-vertex extras written to a `.glb`.
#[derive(Debug, Clone, Copy, Default)]
pub struct GlbExtras<'a> {
    /// `COLOR_0`, linear float RGB per vertex.
    pub colors: Option<&'a [[f32; 3]]>,
    /// `_STIFFNESS`, one float per vertex.
    pub stiffness: Option<&'a [f32]>,
    /// The mesh's glTF `extras` (e.g. the colour scale of `COLOR_0`).
    pub mesh_extras: Option<&'a serde_json::Value>,
}

/// Writes [`glb_bytes`] to `path`, atomically.
pub fn write_glb(path: &Path, mesh: &SurfaceMesh, extras: &GlbExtras) -> Result<(), MeshError> {
    let file = path.display().to_string();
    let bytes = glb_bytes(mesh, extras).map_err(|e| e.in_file(&file))?;
    write_atomic(path, &bytes).map_err(|e| MeshError::new(file, e.into()))
}

/// The mesh as a GLB file, vertices in mesh order. Normals are the
/// area-weighted vertex normals (+Z for vertices without one). Errors (about
/// `<mesh>`) when the mesh fails [`check_structure`], a coordinate or extra is
/// not a finite f32, or an extra's length differs from the vertex count.
pub fn glb_bytes(mesh: &SurfaceMesh, extras: &GlbExtras) -> Result<Vec<u8>, MeshError> {
    check_structure(mesh)?;
    let n = mesh.positions.len();
    let positions: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    check_finite("POSITION", positions.iter().map(|p| &p[..]))?;
    let normals: Vec<[f32; 3]> = mesh
        .vertex_normals()
        .iter()
        .map(|v| {
            let v = v.cast::<f32>();
            let len = v.norm();
            if len > 0.0 && len.is_finite() {
                (v / len).into()
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect();
    if let Some(colors) = extras.colors {
        check_length("COLOR_0", colors.len(), n)?;
        check_finite("COLOR_0", colors.iter().map(|c| &c[..]))?;
    }
    if let Some(stiffness) = extras.stiffness {
        check_length("_STIFFNESS", stiffness.len(), n)?;
        check_finite("_STIFFNESS", stiffness.chunks(1))?;
    }

    let mut glb = GlbBuilder::default();
    let mut attributes = BTreeMap::new();
    let bounds = Some(bounds(&positions));
    let position = glb.accessor(&positions, Type::Vec3, Target::ArrayBuffer, bounds);
    attributes.insert(Checked::Valid(Semantic::Positions), position);
    let normal = glb.accessor(&normals, Type::Vec3, Target::ArrayBuffer, None);
    attributes.insert(Checked::Valid(Semantic::Normals), normal);
    if let Some(colors) = extras.colors {
        let color = glb.accessor(colors, Type::Vec3, Target::ArrayBuffer, None);
        attributes.insert(Checked::Valid(Semantic::Colors(0)), color);
    }
    if let Some(stiffness) = extras.stiffness {
        let values: Vec<[f32; 1]> = stiffness.iter().map(|&s| [s]).collect();
        let accessor = glb.accessor(&values, Type::Scalar, Target::ArrayBuffer, None);
        attributes.insert(
            Checked::Valid(Semantic::Extras("STIFFNESS".into())),
            accessor,
        );
    }
    let indices = glb.accessor(&mesh.faces, Type::Scalar, Target::ElementArrayBuffer, None);
    let mesh_extras =
        match extras.mesh_extras {
            Some(value) => Some(serde_json::value::to_raw_value(value).map_err(|e| {
                MeshError::new("<mesh>", MeshErrorKind::Io(std::io::Error::other(e)))
            })?),
            None => None,
        };
    glb.finish(
        mesh_extras,
        Primitive {
            attributes,
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material: None,
            mode: Checked::Valid(Mode::Triangles),
            targets: None,
        },
    )
}

/// An extra must have one value per vertex.
fn check_length(attribute: &'static str, len: usize, vertices: usize) -> Result<(), MeshError> {
    if len == vertices {
        return Ok(());
    }
    Err(MeshError::new(
        "<mesh>",
        MeshErrorKind::AttributeLength {
            attribute,
            len,
            vertices,
        },
    ))
}

/// Every per-vertex value must be a finite f32.
fn check_finite<'v>(
    attribute: &'static str,
    mut values: impl Iterator<Item = &'v [f32]>,
) -> Result<(), MeshError> {
    match values.position(|v| !v.iter().all(|x| x.is_finite())) {
        Some(vertex) => Err(MeshError::new(
            "<mesh>",
            MeshErrorKind::NotFiniteF32 { attribute, vertex },
        )),
        None => Ok(()),
    }
}

/// Componentwise min and max of the values written.
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    (min, max)
}

/// A value type that [`GlbBuilder::accessor`] can store (4-byte components).
trait Component: Copy {
    const TYPE: ComponentType;
    fn to_le(self) -> [u8; 4];
}

impl Component for f32 {
    const TYPE: ComponentType = ComponentType::F32;
    fn to_le(self) -> [u8; 4] {
        self.to_le_bytes()
    }
}

impl Component for u32 {
    const TYPE: ComponentType = ComponentType::U32;
    fn to_le(self) -> [u8; 4] {
        self.to_le_bytes()
    }
}

/// Accumulates the binary chunk and the JSON document.
#[derive(Default)]
struct GlbBuilder {
    root: Root,
    bin: Vec<u8>,
}

impl GlbBuilder {
    /// Appends `items` as a tightly packed buffer view with its accessor. A
    /// slice of `[T; K]` is `items.len()` elements of `ty`, or, for index data
    /// (`SCALAR`), `K · len` scalars. Components are 4 bytes, so every view
    /// stays 4-byte aligned.
    fn accessor<T: Component, const K: usize>(
        &mut self,
        items: &[[T; K]],
        ty: Type,
        target: Target,
        min_max: Option<([f32; 3], [f32; 3])>,
    ) -> Index<Accessor> {
        let offset = self.bin.len();
        for item in items {
            for &c in item {
                self.bin.extend_from_slice(&c.to_le());
            }
        }
        let count = if ty == Type::Scalar {
            items.len() * K
        } else {
            items.len()
        };
        let view = self.root.push(View {
            buffer: Index::new(0),
            byte_length: USize64::from(self.bin.len() - offset),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            extensions: None,
            extras: Default::default(),
            target: Some(Checked::Valid(target)),
        });
        let json = |v: [f32; 3]| Some(serde_json::json!(v.map(f64::from)));
        self.root.push(Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(GenericComponentType(T::TYPE)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(ty),
            min: min_max.and_then(|(min, _)| json(min)),
            max: min_max.and_then(|(_, max)| json(max)),
            normalized: false,
            sparse: None,
        })
    }

    /// The GLB bytes of one mesh of `primitive` in a one-node scene.
    fn finish(
        mut self,
        extras: gltf_json::extras::Extras,
        primitive: Primitive,
    ) -> Result<Vec<u8>, MeshError> {
        let fail = |message: String| {
            MeshError::new("<mesh>", MeshErrorKind::Io(std::io::Error::other(message)))
        };
        self.root.asset = Asset {
            generator: Some("fauna".into()),
            ..Asset::default()
        };
        self.root.push(Buffer {
            byte_length: USize64::from(self.bin.len()),
            extensions: None,
            extras: Default::default(),
            uri: None,
        });
        let mesh = self.root.push(Mesh {
            extensions: None,
            extras,
            primitives: vec![primitive],
            weights: None,
        });
        let node = self.root.push(Node {
            mesh: Some(mesh),
            ..Node::default()
        });
        let scene = self.root.push(Scene {
            extensions: None,
            extras: Default::default(),
            nodes: vec![node],
        });
        self.root.scene = Some(scene);
        let json = gltf_json::serialize::to_vec(&self.root).map_err(|e| fail(e.to_string()))?;
        // GLB lengths are u32: the file (header, chunk headers, padding) must fit.
        if json.len() as u64 + self.bin.len() as u64 + 40 > u64::from(u32::MAX) {
            return Err(fail("the mesh is too large for a GLB file (4 GiB)".into()));
        }
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0, // computed by `to_vec`
            },
            json: Cow::Owned(json),
            bin: Some(Cow::Owned(self.bin)),
        };
        glb.to_vec().map_err(|e| fail(e.to_string()))
    }
}
