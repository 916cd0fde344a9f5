//! glTF 2.0 reader (`.gltf` with embedded data-URI buffers, and `.glb`).
//!
//! Takes every `TRIANGLES` primitive of every mesh instanced by the default
//! scene (the first scene if none is marked default, every root node if there
//! are no scenes), with the node transforms applied (in f64; a transform with
//! negative determinant flips the winding back). Morph targets and skins are
//! ignored (the rest pose is read). Vertices are welded by exact transformed
//! position, so glTF seams (points split for normals or UVs) become one
//! vertex. Only float `POSITION`s are read (no `KHR_mesh_quantization`), and
//! sparse accessors are not supported. Float `COLOR_0` (RGB or RGBA; the
//! first colour of a welded vertex) is read when every primitive has it.

use super::{MeshErrorKind, Parsed};
use crate::mesh::validate::MeshWarning;
use crate::mesh::{SurfaceMesh, Vec3};
use ::gltf::accessor::{DataType, Dimensions};
use ::gltf::buffer::Source;
use ::gltf::mesh::Mode;
use ::gltf::scene::Transform;
use ::gltf::{Accessor, Document, Node, Semantic};
use base64::Engine as _;
use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use std::borrow::Cow;
use std::collections::HashMap;

/// Parses a `.gltf` or `.glb`; `max_bytes` bounds the accessor data read
/// (see [`check_instanced_size`]).
pub(super) fn parse(bytes: &[u8], max_bytes: u64) -> Result<Parsed, MeshErrorKind> {
    if bytes.starts_with(b"glTF") {
        check_glb_header(bytes)?;
    }
    let invalid = |e: ::gltf::Error| MeshErrorKind::malformed(format!("invalid glTF: {e}"));
    let gltf = ::gltf::Gltf::from_slice_without_validation(bytes).map_err(invalid)?;
    let root = gltf.document.into_json();
    check_position_indices(&root)?;
    let doc = &Document::from_json(root).map_err(invalid)?;
    let mut buffers = Buffers {
        doc,
        blob: gltf.blob.as_deref(),
        data: vec![None; doc.buffers().len()],
    };

    let mut positions = Vec::new();
    let mut faces = Vec::new();
    let mut source_to_vertex = Vec::new();
    let mut warnings = Vec::new();
    let mut welded: HashMap<[u64; 3], u32> = HashMap::new();
    let mut colors = Some(Vec::new());
    let instances = mesh_instances(doc)?;
    check_instanced_size(&instances, max_bytes)?;
    for (world, mesh) in instances {
        let flips = world.fixed_view::<3, 3>(0, 0).determinant() < 0.0;
        for primitive in mesh.primitives() {
            let at = format!("glTF mesh {} primitive {}", mesh.index(), primitive.index());
            if primitive.mode() != Mode::Triangles {
                let warning = MeshWarning::SkippedPrimitive {
                    mesh: mesh.index(),
                    primitive: primitive.index(),
                    mode: format!("{:?}", primitive.mode()),
                };
                if !warnings.contains(&warning) {
                    warnings.push(warning);
                }
                continue;
            }
            let accessor = primitive
                .get(&Semantic::Positions)
                .ok_or_else(|| MeshErrorKind::malformed(format!("{at} has no POSITION")))?;
            let local = read_positions(&accessor, &mut buffers)?;
            let local_colors = match primitive.get(&Semantic::Colors(0)) {
                Some(accessor) => read_colors(&accessor, &mut buffers)?,
                None => None,
            };
            if local_colors.as_ref().is_none_or(|c| c.len() != local.len()) {
                colors = None;
            }
            let indices = match primitive.indices() {
                Some(accessor) => read_indices(&accessor, &mut buffers)?,
                None => (0..local.len() as u32).collect(),
            };
            if indices.len() % 3 != 0 {
                return Err(MeshErrorKind::malformed(format!(
                    "{at} has {} indices, not a multiple of 3",
                    indices.len()
                )));
            }
            if let Some(&i) = indices.iter().find(|&&i| i as usize >= local.len()) {
                return Err(MeshErrorKind::malformed(format!(
                    "{at}: index {i} is out of range for its {} vertices",
                    local.len()
                )));
            }

            let base = source_to_vertex.len();
            for (i, p) in local.into_iter().enumerate() {
                let p = world * Vector4::new(p[0].into(), p[1].into(), p[2].into(), 1.0);
                let p = Vec3::new(p.x, p.y, p.z);
                let vertex = source_to_vertex.len();
                if let Some((axis, &value)) = ['x', 'y', 'z']
                    .into_iter()
                    .zip(p.iter())
                    .find(|(_, v)| !v.is_finite())
                {
                    return Err(MeshErrorKind::NonFinite {
                        vertex,
                        axis,
                        value,
                    });
                }
                // `+ 0.0` turns -0.0 into 0.0 so that both weld.
                let key = [p.x, p.y, p.z].map(|c| (c + 0.0).to_bits());
                let id = *welded.entry(key).or_insert_with(|| {
                    positions.push(p);
                    if let (Some(all), Some(these)) = (&mut colors, &local_colors) {
                        all.push(these[i]);
                    }
                    positions.len() as u32 - 1
                });
                source_to_vertex.push(id);
            }
            for t in indices.chunks_exact(3) {
                let [a, b, c] = [t[0], t[1], t[2]].map(|i| source_to_vertex[base + i as usize]);
                faces.push(if flips { [a, c, b] } else { [a, b, c] });
            }
        }
    }
    let colors = colors.filter(|c| c.len() == positions.len());
    Ok(Parsed {
        mesh: SurfaceMesh::new(positions, faces),
        source_to_vertex: Some(source_to_vertex),
        colors,
        warnings,
    })
}

/// The GLB header's declared length must cover the header itself (the
/// `gltf` crate assumes it does).
fn check_glb_header(bytes: &[u8]) -> Result<(), MeshErrorKind> {
    let length = bytes
        .get(8..12)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    match length {
        Some(length) if length >= 12 => Ok(()),
        _ => Err(MeshErrorKind::malformed("invalid GLB header")),
    }
}

/// `gltf-json` 1.4.1's validation indexes the accessors with every
/// primitive's `POSITION` before checking the index: check it first.
fn check_position_indices(root: &::gltf::json::Root) -> Result<(), MeshErrorKind> {
    let positions = ::gltf::json::validation::Checked::Valid(Semantic::Positions);
    let accessors = root.accessors.len();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive.attributes.get(&positions) {
                if index.value() >= accessors {
                    return Err(MeshErrorKind::malformed(format!(
                        "glTF mesh {m} primitive {p}: POSITION accessor {} does not exist",
                        index.value()
                    )));
                }
            }
        }
    }
    Ok(())
}

/// Instancing (nodes sharing a mesh, primitives sharing an accessor) repeats
/// data without repeating its bytes: a file of a few kilobytes can name
/// billions of vertices. The POSITION, COLOR_0 and index accessors read,
/// counted once per use, must fit in `max_bytes`, as they would in a file
/// at the size limit without instancing.
fn check_instanced_size(
    instances: &[(Matrix4<f64>, ::gltf::Mesh<'_>)],
    max_bytes: u64,
) -> Result<(), MeshErrorKind> {
    let mut total = 0u64;
    for (_, mesh) in instances {
        for primitive in mesh.primitives().filter(|p| p.mode() == Mode::Triangles) {
            let read = [Semantic::Positions, Semantic::Colors(0)]
                .iter()
                .filter_map(|semantic| primitive.get(semantic))
                .chain(primitive.indices());
            for accessor in read {
                let bytes = (accessor.count() as u64).saturating_mul(accessor.size() as u64);
                total = total.saturating_add(bytes);
            }
        }
    }
    if total > max_bytes {
        return Err(MeshErrorKind::Unsupported(format!(
            "the glTF scene reads {total} bytes of accessor data (a mesh counts once per \
             instance), over the limit of {max_bytes} bytes"
        )));
    }
    Ok(())
}

/// Every (world transform, mesh) pair of the scene, depth first.
fn mesh_instances(doc: &Document) -> Result<Vec<(Matrix4<f64>, ::gltf::Mesh<'_>)>, MeshErrorKind> {
    let roots: Vec<Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for child in doc.nodes().flat_map(|n| n.children()) {
                is_child[child.index()] = true;
            }
            doc.nodes().filter(|n| !is_child[n.index()]).collect()
        }
    };
    let mut visited = vec![false; doc.nodes().len()];
    let mut stack: Vec<(Node, Matrix4<f64>)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, Matrix4::identity()))
        .collect();
    let mut instances = Vec::new();
    while let Some((node, parent)) = stack.pop() {
        if std::mem::replace(&mut visited[node.index()], true) {
            return Err(MeshErrorKind::malformed(format!(
                "glTF node {} is reached twice: the node hierarchy is not a tree",
                node.index()
            )));
        }
        let world = parent * local_transform(&node);
        if let Some(mesh) = node.mesh() {
            instances.push((world, mesh));
        }
        let children: Vec<Node> = node.children().collect();
        stack.extend(children.into_iter().rev().map(|c| (c, world)));
    }
    Ok(instances)
}

fn local_transform(node: &Node) -> Matrix4<f64> {
    match node.transform() {
        Transform::Matrix { matrix } => Matrix4::from_fn(|r, c| matrix[c][r].into()),
        Transform::Decomposed {
            translation: t,
            rotation: [x, y, z, w],
            scale: s,
        } => {
            let r = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z).cast::<f64>());
            Matrix4::new_translation(&Vector3::from(t).cast::<f64>())
                * r.to_homogeneous()
                * Matrix4::new_nonuniform_scaling(&Vector3::from(s).cast::<f64>())
        }
    }
}

/// The document's buffers, decoded on first use.
struct Buffers<'a> {
    doc: &'a Document,
    blob: Option<&'a [u8]>,
    data: Vec<Option<Cow<'a, [u8]>>>,
}

impl<'a> Buffers<'a> {
    /// Buffer `index`, `byteLength` bytes long.
    fn get(&mut self, index: usize) -> Result<&[u8], MeshErrorKind> {
        if self.data[index].is_none() {
            let buffer = self.doc.buffers().nth(index).ok_or_else(|| {
                MeshErrorKind::malformed(format!("glTF buffer {index} does not exist"))
            })?;
            let bytes = match buffer.source() {
                Source::Bin => Cow::Borrowed(self.blob.ok_or_else(|| {
                    MeshErrorKind::malformed(format!(
                        "glTF buffer {index} refers to a missing GLB BIN chunk"
                    ))
                })?),
                Source::Uri(uri) => Cow::Owned(decode_data_uri(index, uri)?),
            };
            if bytes.len() < buffer.length() {
                return Err(MeshErrorKind::malformed(format!(
                    "glTF buffer {index} has {} bytes but declares {}",
                    bytes.len(),
                    buffer.length()
                )));
            }
            self.data[index] = Some(match bytes {
                Cow::Borrowed(b) => Cow::Borrowed(&b[..buffer.length()]),
                Cow::Owned(mut b) => {
                    b.truncate(buffer.length());
                    Cow::Owned(b)
                }
            });
        }
        Ok(self.data[index].as_deref().unwrap_or_default())
    }
}

/// The bytes of a base64 `data:` URI; other URIs are refused.
fn decode_data_uri(index: usize, uri: &str) -> Result<Vec<u8>, MeshErrorKind> {
    let Some(rest) = uri.strip_prefix("data:") else {
        return Err(MeshErrorKind::Unsupported(format!(
            "glTF buffer {index} is the external file {uri:?}; only embedded buffers \
             (base64 data: URIs, or .glb) are read"
        )));
    };
    let (media, data) = rest.split_once(',').ok_or_else(|| {
        MeshErrorKind::malformed(format!("glTF buffer {index}: malformed data: URI"))
    })?;
    if !media.ends_with(";base64") {
        return Err(MeshErrorKind::Unsupported(format!(
            "glTF buffer {index}: data: URI that is not base64"
        )));
    }
    base64::engine::general_purpose::STANDARD
        .decode(data.trim())
        .map_err(|e| MeshErrorKind::malformed(format!("glTF buffer {index}: bad base64 ({e})")))
}

/// Reads the `count` elements of `size` bytes of a non-sparse accessor.
fn decode<T>(
    accessor: &Accessor,
    buffers: &mut Buffers,
    size: usize,
    read: impl Fn(&[u8]) -> T,
) -> Result<Vec<T>, MeshErrorKind> {
    let name = format!("glTF accessor {}", accessor.index());
    if accessor.sparse().is_some() {
        return Err(MeshErrorKind::Unsupported(format!("{name} is sparse")));
    }
    let view = accessor
        .view()
        .ok_or_else(|| MeshErrorKind::Unsupported(format!("{name} has no bufferView")))?;
    let buffer = buffers.get(view.buffer().index())?;
    let bytes = view
        .offset()
        .checked_add(view.length())
        .and_then(|end| buffer.get(view.offset()..end))
        .ok_or_else(|| {
            MeshErrorKind::malformed(format!(
                "glTF bufferView {} runs past the end of its buffer",
                view.index()
            ))
        })?;
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(MeshErrorKind::malformed(format!(
            "glTF bufferView {} has byteStride {stride}, less than its elements' {size} bytes",
            view.index()
        )));
    }
    let (count, offset) = (accessor.count(), accessor.offset());
    if count == 0 {
        return Ok(Vec::new());
    }
    let end = (count - 1)
        .checked_mul(stride)
        .and_then(|n| n.checked_add(offset))
        .and_then(|n| n.checked_add(size));
    if end.is_none_or(|end| end > bytes.len()) {
        return Err(MeshErrorKind::malformed(format!(
            "{name} ({count} elements from byte {offset}) runs past the end of bufferView {}",
            view.index()
        )));
    }
    Ok((0..count)
        .map(|i| read(&bytes[offset + i * stride..][..size]))
        .collect())
}

/// The little-endian f32 at byte `i` of `b`.
fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

fn read_positions(
    accessor: &Accessor,
    buffers: &mut Buffers,
) -> Result<Vec<[f32; 3]>, MeshErrorKind> {
    if accessor.data_type() != DataType::F32 || accessor.dimensions() != Dimensions::Vec3 {
        return Err(MeshErrorKind::Unsupported(format!(
            "glTF POSITION accessor {} is {:?} {:?}; only float VEC3 is read",
            accessor.index(),
            accessor.data_type(),
            accessor.dimensions()
        )));
    }
    decode(accessor, buffers, 12, |b| {
        [f32_at(b, 0), f32_at(b, 4), f32_at(b, 8)]
    })
}

/// Float RGB or RGBA colours as RGB; `None` for other encodings.
fn read_colors(
    accessor: &Accessor,
    buffers: &mut Buffers,
) -> Result<Option<Vec<[f32; 3]>>, MeshErrorKind> {
    let size = match accessor.dimensions() {
        Dimensions::Vec3 => 12,
        Dimensions::Vec4 => 16,
        _ => return Ok(None),
    };
    if accessor.data_type() != DataType::F32 {
        return Ok(None);
    }
    decode(accessor, buffers, size, |b| {
        [f32_at(b, 0), f32_at(b, 4), f32_at(b, 8)]
    })
    .map(Some)
}

fn read_indices(accessor: &Accessor, buffers: &mut Buffers) -> Result<Vec<u32>, MeshErrorKind> {
    if accessor.dimensions() != Dimensions::Scalar {
        return Err(MeshErrorKind::malformed(format!(
            "glTF index accessor {} is not SCALAR",
            accessor.index()
        )));
    }
    match accessor.data_type() {
        DataType::U8 => decode(accessor, buffers, 1, |b| b[0].into()),
        DataType::U16 => decode(accessor, buffers, 2, |b| {
            u16::from_le_bytes([b[0], b[1]]).into()
        }),
        DataType::U32 => decode(accessor, buffers, 4, |b| {
            u32::from_le_bytes([b[0], b[1], b[2], b[3]])
        }),
        other => Err(MeshErrorKind::malformed(format!(
            "glTF index accessor {} has component type {other:?}",
            accessor.index()
        ))),
    }
}
