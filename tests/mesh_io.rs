//! Mesh readers, validation and writers (docs/design.md §2 "Templates").

mod common;

use base64::Engine as _;
use common::{cube, cube_triangles, CORNERS, QUADS};
use fauna::mesh::io::{
    glb_bytes, obj_string, read_mesh, read_mesh_bytes, write_glb, write_obj, GlbExtras, LoadedMesh,
    MeshError, MeshErrorKind, MeshFormat, ReadOptions, DROPPED_VERTEX,
};
use fauna::mesh::validate::{validate, MeshWarning};
use fauna::mesh::{SurfaceMesh, Vec3};
use std::path::{Path, PathBuf};

fn read(bytes: &[u8], format: MeshFormat) -> Result<LoadedMesh, MeshError> {
    read_mesh_bytes(bytes, format, &ReadOptions::default())
}

fn assert_is_cube(loaded: &LoadedMesh) {
    assert_eq!(loaded.mesh, cube());
    assert_eq!(loaded.source_to_vertex, None);
    assert_eq!(loaded.warnings, vec![]);
}

fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

// ---------------------------------------------------------------- OBJ

#[test]
fn obj_quads_are_fanned_and_vertex_ids_are_file_order() {
    // Groups share vertices, faces use v/vt/vn forms and a negative index;
    // none of it may renumber the vertices.
    let mut obj = String::from("# cube\nmtllib cube.mtl\no cube\n");
    for [x, y, z] in CORNERS {
        obj += &format!("v {x} {y} {z}\n");
    }
    obj += "vt 0 0\nvn 0 0 1\ng bottom_and_top\nusemtl fur\n";
    obj += "f 1/1 4/1 3/1 2/1\nf 5//1 6//1 7//1 8//1\ng sides\ns 1\n";
    obj += "f 1/1/1 2/1/1 6/1/1 5/1/1\nf -6 -5 -1 \\\n -2\nf 1 5 8 4  # left\nf 2 3 7 6\n";
    let dir = tempfile::tempdir().unwrap();
    let path = write_file(dir.path(), "Cube.OBJ", obj.as_bytes());
    let loaded = read_mesh(&path, &ReadOptions::default()).unwrap();
    assert_eq!(loaded.format, MeshFormat::Obj);
    assert_is_cube(&loaded);
}

#[test]
fn write_obj_round_trips_f64_exactly() {
    // Coordinates without short decimal forms, and a wide range of magnitudes.
    let mut mesh = cube();
    for (i, p) in mesh.positions.iter_mut().enumerate() {
        let wiggle = Vec3::new(1e-7, f64::EPSILON, 0.1) * i as f64;
        *p = (*p / 3.0 + wiggle) * 12345.678e-9 - Vec3::new(0.1, 2.5e3, 1e-300);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.obj");
    write_obj(&path, &mesh).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(text, obj_string(&mesh));
    assert!(text.contains("\nf 1 4 3\n"), "1-based faces:\n{text}");
    let back = read_mesh(&path, &ReadOptions::default()).unwrap().mesh;
    assert_eq!(back.faces, mesh.faces);
    for (a, b) in back.positions.iter().zip(&mesh.positions) {
        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
    }
    // No temporary file is left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

// ---------------------------------------------------------------- OFF

#[test]
fn off_with_comments_colours_and_separate_counts_line() {
    let mut off = String::from("OFF\n# a cube\n\n8 6 12\n");
    for [x, y, z] in CORNERS {
        off += &format!("{x} {y} {z} 0.5 0.5 0.5 1.0 # colour\n");
    }
    for [a, b, c, d] in QUADS {
        off += &format!("4 {a} {b} {c} {d} 255 0 0\n");
    }
    assert_is_cube(&read(off.as_bytes(), MeshFormat::Off).unwrap());
}

#[test]
fn off_with_counts_on_the_header_line() {
    let mut off = String::from("COFF 8 12 0\n");
    for [x, y, z] in CORNERS {
        off += &format!("{x} {y} {z} 1 0 0 1\n");
    }
    for [a, b, c] in cube_triangles() {
        off += &format!("3 {a} {b} {c}\n");
    }
    assert_is_cube(&read(off.as_bytes(), MeshFormat::Off).unwrap());
}

#[test]
fn off_with_wrong_counts_is_an_error() {
    let mut off = String::from("OFF\n8 7 0\n");
    for [x, y, z] in CORNERS {
        off += &format!("{x} {y} {z}\n");
    }
    for [a, b, c, d] in QUADS {
        off += &format!("4 {a} {b} {c} {d}\n");
    }
    let err = read(off.as_bytes(), MeshFormat::Off).unwrap_err();
    assert!(err.to_string().contains("declares 7 faces"), "{err}");
    let extra = off.replace("8 7 0", "8 5 0");
    let err = read(extra.as_bytes(), MeshFormat::Off).unwrap_err();
    assert!(
        matches!(err.kind, MeshErrorKind::Parse { line: Some(16), .. }),
        "{err}"
    );
}

// ---------------------------------------------------------------- PLY

fn ply_ascii() -> String {
    let mut ply = String::from(
        "ply\nformat ascii 1.0\ncomment a cube\nelement vertex 8\nproperty float x\n\
         property float y\nproperty float z\nproperty uchar red\nelement face 6\n\
         property list uchar int vertex_indices\nend_header\n",
    );
    for [x, y, z] in CORNERS {
        ply += &format!("{x} {y} {z} 200\n");
    }
    for [a, b, c, d] in QUADS {
        ply += &format!("4 {a} {b} {c} {d}\n");
    }
    ply
}

/// Binary PLY: float x y z, then a `uchar uint` list named `vertex_indices`
/// (little endian), or double x y z and a `uchar int` list named
/// `vertex_index` (big endian), with an extra `edge` element.
fn ply_binary(little: bool) -> Vec<u8> {
    let (format, coord, list) = if little {
        ("binary_little_endian", "float", "uint vertex_indices")
    } else {
        ("binary_big_endian", "double", "int vertex_index")
    };
    let mut ply = format!(
        "ply\nformat {format} 1.0\nelement vertex 8\nproperty {coord} x\nproperty {coord} y\n\
         property {coord} z\nelement face 6\nproperty list uchar {list}\nelement edge 1\n\
         property int vertex1\nproperty int vertex2\nend_header\n"
    )
    .into_bytes();
    for p in CORNERS {
        for c in p {
            match little {
                true => ply.extend((c as f32).to_le_bytes()),
                false => ply.extend(c.to_be_bytes()),
            }
        }
    }
    for quad in QUADS {
        ply.push(4);
        for v in quad {
            match little {
                true => ply.extend(v.to_le_bytes()),
                false => ply.extend((v as i32).to_be_bytes()),
            }
        }
    }
    ply.extend([0u8; 8]);
    ply
}

#[test]
fn ply_ascii_cube() {
    assert_is_cube(&read(ply_ascii().as_bytes(), MeshFormat::Ply).unwrap());
}

#[test]
fn ply_binary_little_and_big_endian_cubes() {
    for little in [true, false] {
        assert_is_cube(&read(&ply_binary(little), MeshFormat::Ply).unwrap());
    }
}

#[test]
fn truncated_binary_ply_is_an_error() {
    let ply = ply_binary(true);
    let header = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    for len in [
        header,
        header + 5,
        header + 96,
        ply.len() - 9,
        ply.len() - 1,
    ] {
        let err = read(&ply[..len], MeshFormat::Ply).unwrap_err();
        assert!(
            matches!(err.kind, MeshErrorKind::Parse { .. }),
            "{len}: {err}"
        );
    }
}

#[test]
fn ply_negative_index_and_missing_coordinate_are_errors() {
    let negative = ply_ascii().replace("4 0 3 2 1", "4 0 -3 2 1");
    let err = read(negative.as_bytes(), MeshFormat::Ply).unwrap_err();
    assert!(
        err.to_string()
            .contains("face 0 has a negative vertex index"),
        "{err}"
    );
    let no_z = ply_ascii().replace("property float z\n", "");
    let err = read(no_z.as_bytes(), MeshFormat::Ply).unwrap_err();
    assert!(err.to_string().contains("no property z"), "{err}");
}

// ---------------------------------------------------------------- glTF

/// The cube with split vertices (4 per side, as exporters write it for flat
/// normals): 24 positions, u16 indices.
fn seam_cube() -> (Vec<[f32; 3]>, Vec<u16>) {
    let mut positions = Vec::new();
    let mut indices = Vec::new();
    for quad in QUADS {
        let base = positions.len() as u16;
        positions.extend(quad.map(|v| CORNERS[v as usize].map(|c| c as f32)));
        indices.extend([0, 1, 2, 0, 2, 3].map(|k| base + k));
    }
    (positions, indices)
}

/// A glTF document of the seam cube (buffer 0: positions then indices) with
/// the given `nodes` and scene roots, and its binary buffer.
fn seam_cube_gltf(buffer_uri: Option<&str>, nodes: &str, roots: &str) -> (String, Vec<u8>) {
    let (positions, indices) = seam_cube();
    let mut bin: Vec<u8> = positions
        .iter()
        .flatten()
        .flat_map(|c| c.to_le_bytes())
        .collect();
    let index_offset = bin.len();
    bin.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    let uri = buffer_uri.map_or(String::new(), |u| format!(r#""uri": "{u}", "#));
    let json = format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  "scene": 0,
  "scenes": [{{"nodes": {roots}}}],
  "nodes": {nodes},
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "indices": 1}},
                               {{"attributes": {{"POSITION": 0}}, "mode": 0}}]}}],
  "buffers": [{{{uri}"byteLength": {len}}}],
  "bufferViews": [{{"buffer": 0, "byteLength": {index_offset}, "target": 34962}},
                  {{"buffer": 0, "byteOffset": {index_offset}, "byteLength": {ilen}, "target": 34963}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 24, "type": "VEC3",
                  "min": [0, 0, 0], "max": [1, 1, 1]}},
                {{"bufferView": 1, "componentType": 5123, "count": 36, "type": "SCALAR"}}]
}}"#,
        len = bin.len(),
        ilen = bin.len() - index_offset,
    );
    (json, bin)
}

fn data_uri(bin: &[u8]) -> String {
    let b64 = base64::engine::general_purpose::STANDARD.encode(bin);
    format!("data:application/octet-stream;base64,{b64}")
}

/// A GLB container of `json` and `bin`, padded to 4 bytes.
fn glb_container(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut json = json.as_bytes().to_vec();
    let mut bin = bin.to_vec();
    json.resize(json.len().div_ceil(4) * 4, b' ');
    bin.resize(bin.len().div_ceil(4) * 4, 0);
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut glb = b"glTF".to_vec();
    glb.extend(2u32.to_le_bytes());
    glb.extend((total as u32).to_le_bytes());
    glb.extend((json.len() as u32).to_le_bytes());
    glb.extend(b"JSON");
    glb.extend(json);
    glb.extend((bin.len() as u32).to_le_bytes());
    glb.extend(b"BIN\0");
    glb.extend(bin);
    glb
}

/// The seam cube's 24 source vertices must weld to 8, each at its source
/// position, with the source triangles mapped through `source_to_vertex`.
fn assert_welded_seam_cube(loaded: &LoadedMesh) {
    let (positions, indices) = seam_cube();
    let map = loaded.source_to_vertex.as_ref().unwrap();
    assert_eq!(map.len(), 24);
    assert_eq!(loaded.mesh.positions.len(), 8);
    for (s, p) in positions.iter().enumerate() {
        assert_eq!(
            loaded.mesh.positions[map[s] as usize],
            Vec3::from(p.map(f64::from))
        );
    }
    let faces: Vec<[u32; 3]> = indices
        .chunks(3)
        .map(|t| [0, 1, 2].map(|k| map[t[k] as usize]))
        .collect();
    assert_eq!(loaded.mesh.faces, faces);
    // Welded, the cube is closed and consistently oriented.
    assert!(!loaded
        .warnings
        .iter()
        .any(|w| matches!(w, MeshWarning::BoundaryEdges { .. })));
    assert!((loaded.mesh.signed_volume() - 1.0).abs() < 1e-12);
}

const ONE_NODE: &str = r#"[{"mesh": 0}]"#;

#[test]
fn gltf_with_data_uri_buffer_is_welded() {
    let (_, bin) = seam_cube_gltf(None, ONE_NODE, "[0]");
    let (json, _) = seam_cube_gltf(Some(&data_uri(&bin)), ONE_NODE, "[0]");
    let dir = tempfile::tempdir().unwrap();
    let path = write_file(dir.path(), "cube.gltf", json.as_bytes());
    let loaded = read_mesh(&path, &ReadOptions::default()).unwrap();
    assert_eq!(loaded.format, MeshFormat::Gltf);
    assert_welded_seam_cube(&loaded);
    // The POINTS primitive is skipped with a warning.
    let skipped = MeshWarning::SkippedPrimitive {
        mesh: 0,
        primitive: 1,
        mode: "Points".into(),
    };
    assert_eq!(loaded.warnings, vec![skipped]);
}

#[test]
fn glb_is_welded() {
    let (json, bin) = seam_cube_gltf(None, ONE_NODE, "[0]");
    let glb = glb_container(&json, &bin);
    let loaded = read(&glb, MeshFormat::Glb).unwrap();
    assert_welded_seam_cube(&loaded);
}

#[test]
fn gltf_node_transforms_are_applied_and_mirrors_keep_orientation() {
    // Node 0: the cube as is. Node 1 translates by 10 along x; its child,
    // node 2, mirrors x (negative determinant: the winding must be flipped).
    let nodes = r#"[{"mesh": 0}, {"translation": [10, 0, 0], "children": [2]},
                    {"mesh": 0, "scale": [-1, 2, 1]}]"#;
    let (json, bin) = seam_cube_gltf(None, nodes, "[0, 1]");
    let loaded = read(&glb_container(&json, &bin), MeshFormat::Glb).unwrap();
    let mesh = &loaded.mesh;
    assert_eq!(mesh.positions.len(), 16);
    assert_eq!(mesh.faces.len(), 24);
    let map = loaded.source_to_vertex.as_ref().unwrap();
    assert_eq!(map.len(), 48);
    let (positions, _) = seam_cube();
    for (s, p) in positions.iter().enumerate() {
        let expected = Vec3::new(10.0 - p[0] as f64, 2.0 * p[1] as f64, p[2] as f64);
        assert_eq!(mesh.positions[map[24 + s] as usize], expected);
    }
    // Volumes 1 and 2, both outward.
    assert!((mesh.signed_volume() - 3.0).abs() < 1e-12);
    assert!(loaded.warnings.contains(&MeshWarning::Components {
        faces: vec![12, 12]
    }));
}

#[test]
fn gltf_external_buffer_and_bad_accessor_ranges_are_errors() {
    let (json, _) = seam_cube_gltf(Some("cube.bin"), ONE_NODE, "[0]");
    let err = read(json.as_bytes(), MeshFormat::Gltf).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Unsupported(_)), "{err}");
    assert!(err.to_string().contains("cube.bin"), "{err}");

    let (json, bin) = seam_cube_gltf(None, ONE_NODE, "[0]");
    let too_many = json.replace(r#""count": 36"#, r#""count": 37"#);
    let err = read(&glb_container(&too_many, &bin), MeshFormat::Glb).unwrap_err();
    assert!(err.to_string().contains("runs past the end"), "{err}");
}

// ---------------------------------------------------------------- GLB writer

/// An octahedron with one extra, unused vertex (whose normal is zero).
fn octahedron() -> SurfaceMesh {
    let mut mesh = common::octahedron();
    for p in &mut mesh.positions {
        *p = *p * 0.3 + Vec3::new(0.1, 0.2, -1.7);
    }
    mesh.positions.push(Vec3::new(3.0, 3.0, 3.0));
    mesh
}

/// The values of a float accessor, read straight from the GLB's BIN chunk.
fn floats(blob: &[u8], accessor: &gltf::Accessor) -> Vec<f32> {
    let view = accessor.view().unwrap();
    assert_eq!(view.offset() % 4, 0);
    assert_eq!(accessor.data_type(), gltf::accessor::DataType::F32);
    let start = view.offset() + accessor.offset();
    let n = accessor.count() * accessor.dimensions().multiplicity();
    blob[start..start + 4 * n]
        .chunks(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn written_glb_reads_back_and_is_valid() {
    let mesh = octahedron();
    let n = mesh.positions.len();
    let colors: Vec<[f32; 3]> = (0..n).map(|i| [i as f32 / n as f32, 0.5, 1.0]).collect();
    let stiffness: Vec<f32> = (0..n).map(|i| 0.25 * i as f32).collect();
    let scale = serde_json::json!({"colour_scale": {"min": 0.0, "max": 1.5}});
    let dir = tempfile::tempdir().unwrap();
    for with_extras in [false, true] {
        let extras = match with_extras {
            true => GlbExtras {
                colors: Some(&colors),
                stiffness: Some(&stiffness),
                mesh_extras: Some(&scale),
            },
            false => GlbExtras::default(),
        };
        let path = dir.path().join(format!("octahedron-{with_extras}.glb"));
        write_glb(&path, &mesh, &extras).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes, glb_bytes(&mesh, &extras).unwrap());

        // Our reader: same faces and vertex order, positions to f32 precision.
        let back = read_mesh(&path, &ReadOptions::default()).unwrap();
        assert_eq!(back.mesh.faces, mesh.faces);
        assert_eq!(back.source_to_vertex, Some((0..n as u32).collect()));
        assert_eq!(back.colors, with_extras.then(|| colors.clone()));
        for (a, b) in back.mesh.positions.iter().zip(&mesh.positions) {
            assert!((a - b).norm() <= 1e-6 * b.norm(), "{a} vs {b}");
        }

        // The structure, through the gltf crate.
        let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = gltf.blob.as_deref().unwrap();
        assert_eq!(
            gltf.document.as_json().asset.generator.as_deref(),
            Some("fauna")
        );
        assert_eq!(gltf.document.buffers().count(), 1);
        assert!(gltf.document.views().all(|v| v.target().is_some()));
        let scene = gltf.document.default_scene().unwrap();
        assert_eq!(scene.nodes().count(), 1);
        let primitive = scene
            .nodes()
            .next()
            .unwrap()
            .mesh()
            .unwrap()
            .primitives()
            .next()
            .unwrap();
        let indices = primitive.indices().unwrap();
        assert_eq!(indices.data_type(), gltf::accessor::DataType::U32);
        assert_eq!(indices.count(), 3 * mesh.faces.len());
        let attributes: Vec<(String, gltf::Accessor)> = primitive
            .attributes()
            .map(|(s, a)| (s.to_string(), a))
            .collect();
        let get = |name: &str| attributes.iter().find(|(s, _)| s == name).map(|(_, a)| a);
        let mut names: Vec<&str> = attributes.iter().map(|(s, _)| s.as_str()).collect();
        names.sort();
        let expected = match with_extras {
            true => vec!["COLOR_0", "NORMAL", "POSITION", "_STIFFNESS"],
            false => vec!["NORMAL", "POSITION"],
        };
        assert_eq!(names, expected);
        let mesh_extras = gltf.document.as_json().meshes[0].extras.as_ref();
        let mesh_extras: Option<serde_json::Value> =
            mesh_extras.map(|raw| serde_json::from_str(raw.get()).unwrap());
        assert_eq!(mesh_extras, with_extras.then(|| scale.clone()));

        let position = get("POSITION").unwrap();
        let written = floats(blob, position);
        for k in 0..3 {
            let axis = written.iter().skip(k).step_by(3);
            let min = axis.clone().copied().fold(f32::INFINITY, f32::min);
            let max = axis.copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(position.min().unwrap()[k].as_f64(), Some(min as f64));
            assert_eq!(position.max().unwrap()[k].as_f64(), Some(max as f64));
        }
        let normals = floats(blob, get("NORMAL").unwrap());
        for (v, normal) in normals.chunks(3).enumerate() {
            let len = normal.iter().map(|c| c * c).sum::<f32>().sqrt();
            assert!((len - 1.0).abs() < 1e-6, "normal {v}: {normal:?}");
        }
        assert_eq!(
            &normals[18..21],
            &[0.0, 0.0, 1.0],
            "the unused vertex gets +Z"
        );
        assert!(
            (normals[0] - 1.0).abs() < 1e-6,
            "vertex 0 is at +x: {:?}",
            &normals[..3]
        );
        if with_extras {
            assert_eq!(floats(blob, get("COLOR_0").unwrap()), colors.concat());
            assert_eq!(floats(blob, get("_STIFFNESS").unwrap()), stiffness);
        }
        common::khronos_validate(&path);
    }
}

#[test]
fn glb_writer_refuses_what_it_cannot_write() {
    let mesh = octahedron();
    let short = [1.0f32; 3];
    let err = glb_bytes(
        &mesh,
        &GlbExtras {
            stiffness: Some(&short),
            ..GlbExtras::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            err.kind,
            MeshErrorKind::AttributeLength {
                len: 3,
                vertices: 7,
                ..
            }
        ),
        "{err}"
    );
    let mut huge = mesh.clone();
    huge.positions[2].y = 1e300;
    let err = glb_bytes(&huge, &GlbExtras::default()).unwrap_err();
    assert_eq!(
        err.to_string(),
        "<mesh>: POSITION of vertex 2 is not a finite 32-bit float"
    );
    let mut broken = mesh;
    broken.faces[1][2] = 99;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.glb");
    let err = write_glb(&path, &broken, &GlbExtras::default()).unwrap_err();
    assert!(
        err.to_string()
            .ends_with("broken.glb: face 1 references vertex 99 but the mesh has 7 vertices"),
        "{err}"
    );
    assert!(!path.exists());
}

// ---------------------------------------------------------------- errors

fn obj_error(obj: &str) -> MeshErrorKind {
    read(obj.as_bytes(), MeshFormat::Obj).unwrap_err().kind
}

const TRIANGLE: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

#[test]
fn bad_meshes_give_their_errors() {
    assert!(matches!(obj_error(""), MeshErrorKind::NoVertices));
    assert!(matches!(obj_error(TRIANGLE), MeshErrorKind::NoFaces));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}f 1 2 3\nf 1 2 9\n")),
        MeshErrorKind::FaceIndexOutOfRange {
            face: 1,
            vertex: 8,
            vertices: 3
        }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}f 1 2 3\nf 3 2 3\n")),
        MeshErrorKind::RepeatedVertex { face: 1, vertex: 2 }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}v 2 0 0\nf 1 2 3\nf 1 2 4\n")),
        MeshErrorKind::ZeroArea { face: 1 }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}v 0 nan 1\nf 1 2 3\n")),
        MeshErrorKind::NonFinite {
            vertex: 3,
            axis: 'y',
            ..
        }
    ));
    let off_inf = "OFF\n3 1 0\n0 0 0\n1 0 inf\n0 1 0\n3 0 1 2\n";
    let err = read(off_inf.as_bytes(), MeshFormat::Off).unwrap_err();
    assert_eq!(
        err.to_string(),
        "<bytes>: vertex 1 has a non-finite coordinate z = inf"
    );
    assert!(matches!(
        obj_error("v 0 0 zero\n"),
        MeshErrorKind::Parse { line: Some(1), .. }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}f 1 0 2\n")),
        MeshErrorKind::Parse { line: Some(4), .. }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}f 1 -5 2\n")),
        MeshErrorKind::Parse { line: Some(4), .. }
    ));
    assert!(matches!(
        obj_error(&format!("{TRIANGLE}f 1 2\n")),
        MeshErrorKind::Parse { line: Some(4), .. }
    ));
}

#[test]
fn errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut obj = String::new();
    for i in 0..640 {
        obj += &format!("v {i} {} 0\n", i % 7);
    }
    obj += &"f 1 2 8\n".repeat(12);
    obj += "f 1 2 900\n";
    let path = write_file(dir.path(), "template.obj", obj.as_bytes());
    let err = read_mesh(&path, &ReadOptions::default()).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: face 12 references vertex 899 but the mesh has 640 vertices",
            path.display()
        )
    );
}

#[test]
fn too_large_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_file(dir.path(), "big.ply", ply_ascii().as_bytes());
    let opts = ReadOptions {
        max_bytes: 100,
        ..ReadOptions::default()
    };
    let err = read_mesh(&path, &opts).unwrap_err();
    assert!(matches!(
        err.kind,
        MeshErrorKind::TooLarge { limit: 100, .. }
    ));
    let message = err.to_string();
    assert!(
        message.starts_with(&path.display().to_string()) && message.contains("limit of 100 bytes"),
        "{message}"
    );
    let err = read_mesh_bytes(ply_ascii().as_bytes(), MeshFormat::Ply, &opts).unwrap_err();
    assert!(
        err.to_string().starts_with("<bytes>: the input is"),
        "{err}"
    );
}

#[test]
fn unknown_extension_is_an_error() {
    let err = read_mesh(Path::new("cat.stl"), &ReadOptions::default()).unwrap_err();
    assert_eq!(
        err.to_string(),
        "cat.stl: unknown mesh format \"stl\" (expected obj, off, ply, gltf or glb)"
    );
}

/// Every format's sample, for the robustness tests.
fn samples() -> Vec<(MeshFormat, Vec<u8>)> {
    let (json, bin) = seam_cube_gltf(None, ONE_NODE, "[0]");
    let (embedded, _) = seam_cube_gltf(Some(&data_uri(&bin)), ONE_NODE, "[0]");
    vec![
        (MeshFormat::Obj, obj_string(&cube()).into_bytes()),
        (
            MeshFormat::Off,
            b"OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"
                .to_vec(),
        ),
        (MeshFormat::Ply, ply_ascii().into_bytes()),
        (MeshFormat::Ply, ply_binary(true)),
        (MeshFormat::Ply, ply_binary(false)),
        (MeshFormat::Gltf, embedded.into_bytes()),
        (MeshFormat::Glb, glb_container(&json, &bin)),
        (
            MeshFormat::Glb,
            glb_bytes(&octahedron(), &GlbExtras::default()).unwrap(),
        ),
    ]
}

#[test]
fn garbage_is_an_error_for_every_format() {
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let garbage: Vec<u8> = (0..4096)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state as u8
        })
        .collect();
    let formats = [
        MeshFormat::Obj,
        MeshFormat::Off,
        MeshFormat::Ply,
        MeshFormat::Gltf,
        MeshFormat::Glb,
    ];
    for format in formats {
        for bytes in [
            &garbage[..],
            b"",
            b"glTF\x02\0\0\0\x04\0\0\0",
            b"ply\nformat ascii 1.0\n",
        ] {
            assert!(
                read(bytes, format).is_err(),
                "{format} accepted {} garbage bytes",
                bytes.len()
            );
        }
    }
}

#[test]
fn truncated_and_corrupted_inputs_never_panic() {
    for (format, bytes) in samples() {
        assert!(read(&bytes, format).is_ok(), "{format} sample");
        for len in 0..bytes.len() {
            let _ = read(&bytes[..len], format);
        }
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        for _ in 0..2000 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let mut corrupted = bytes.clone();
            let at = (state >> 33) as usize % corrupted.len();
            corrupted[at] = (state >> 25) as u8;
            let _ = read(&corrupted, format);
        }
    }
}

#[test]
fn formats_are_sniffed_and_parsed() {
    let sniffed: Vec<Option<MeshFormat>> = samples()
        .iter()
        .map(|(_, b)| MeshFormat::sniff(b))
        .collect();
    use MeshFormat::*;
    let expected = [Obj, Off, Ply, Ply, Ply, Gltf, Glb, Glb].map(Some);
    assert_eq!(sniffed, expected);
    assert_eq!(MeshFormat::sniff(b"hello world"), None);
    assert_eq!(MeshFormat::sniff(b"# only a comment\n"), None);
    assert_eq!(
        MeshFormat::sniff(b"# cube\n\nv 0 0 0\nf 1 1 1\n"),
        Some(Obj)
    );
    assert_eq!("GLB".parse::<MeshFormat>().unwrap(), Glb);
    assert_eq!(MeshFormat::from_extension("Off"), Some(Off));
    assert_eq!(MeshFormat::from_extension("stl"), None);
}

// ---------------------------------------------------------------- warnings

/// The cube, then a tetrahedron at x = 5 (vertices 8..12).
fn cube_and_tetrahedron() -> SurfaceMesh {
    let mut mesh = cube();
    let o = Vec3::new(5.0, 0.0, 0.0);
    mesh.positions
        .extend([o, o + Vec3::x(), o + Vec3::y(), o + Vec3::z()]);
    mesh.faces
        .extend([[8, 10, 9], [8, 9, 11], [8, 11, 10], [9, 10, 11]]);
    mesh
}

#[test]
fn non_manifold_edge_is_a_warning() {
    // Three triangles on the edge 0-1.
    let obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n";
    let loaded = read(obj.as_bytes(), MeshFormat::Obj).unwrap();
    assert!(
        loaded
            .warnings
            .contains(&MeshWarning::NonManifoldEdges { count: 1 }),
        "{:?}",
        loaded.warnings
    );
    assert!(loaded
        .warnings
        .contains(&MeshWarning::BoundaryEdges { count: 6 }));
}

#[test]
fn two_components_warn_and_the_largest_can_be_kept() {
    // The tetrahedron first, so keeping the cube renumbers its vertices.
    let mesh = cube_and_tetrahedron();
    let mut obj = String::new();
    let order: Vec<usize> = (8..12).chain(0..8).collect();
    let mut new_id = [0u32; 12];
    for (i, &v) in order.iter().enumerate() {
        let p = mesh.positions[v];
        obj += &format!("v {} {} {}\n", p.x, p.y, p.z);
        new_id[v] = i as u32 + 1;
    }
    obj += "v 9 9 9\n"; // unreferenced
    for f in mesh.faces.iter().rev() {
        obj += &format!(
            "f {} {} {}\n",
            new_id[f[0] as usize], new_id[f[1] as usize], new_id[f[2] as usize]
        );
    }

    let loaded = read(obj.as_bytes(), MeshFormat::Obj).unwrap();
    assert_eq!(loaded.mesh.positions.len(), 13);
    assert_eq!(
        loaded.warnings,
        vec![
            MeshWarning::UnreferencedVertices {
                count: 1,
                first: 12
            },
            MeshWarning::Components { faces: vec![12, 4] },
        ]
    );
    assert_eq!(
        loaded.warnings[1].to_string(),
        "the mesh has 2 connected components (faces: 12, 4)"
    );

    let opts = ReadOptions {
        keep_largest_component: true,
        ..ReadOptions::default()
    };
    let kept = read_mesh_bytes(obj.as_bytes(), MeshFormat::Obj, &opts).unwrap();
    let mut expected_faces = cube().faces;
    expected_faces.reverse();
    assert_eq!(
        kept.mesh,
        SurfaceMesh::new(cube().positions, expected_faces)
    );
    let mut expected_map = vec![DROPPED_VERTEX; 4];
    expected_map.extend(0..8);
    expected_map.push(DROPPED_VERTEX);
    assert_eq!(kept.source_to_vertex, Some(expected_map));
    assert_eq!(
        kept.warnings,
        vec![
            MeshWarning::Components { faces: vec![12, 4] },
            MeshWarning::KeptLargestComponent {
                dropped_faces: 4,
                dropped_vertices: 5
            },
        ]
    );
}

#[test]
fn validate_works_on_its_own() {
    assert_eq!(validate(&cube()).unwrap(), vec![]);
    let mut open = cube();
    open.faces.pop();
    assert_eq!(
        validate(&open).unwrap(),
        vec![MeshWarning::BoundaryEdges { count: 3 }]
    );
    let mut flipped = cube();
    flipped.faces[0].swap(1, 2);
    assert_eq!(
        validate(&flipped).unwrap(),
        vec![MeshWarning::InconsistentOrientation { edges: 3 }]
    );
    let err = validate(&SurfaceMesh::new(vec![], vec![])).unwrap_err();
    assert_eq!(err.to_string(), "<mesh>: the mesh has no vertices");
}
