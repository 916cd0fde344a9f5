//! What fuzzing the parsers (`fuzz/`, issue 19) found: a hang, unbounded
//! work and floats that did not read back. Each input must now give its
//! error, its mesh or its value.

use base64::Engine as _;
use fauna::annotations::Annotations;
use fauna::mesh::io::{
    read_mesh_bytes, LoadedMesh, MeshError, MeshErrorKind, MeshFormat, ReadOptions,
};

fn read(bytes: &[u8], format: MeshFormat) -> Result<LoadedMesh, MeshError> {
    read_mesh_bytes(bytes, format, &ReadOptions::default())
}

/// A binary little-endian PLY tetrahedron with `extra` header lines before
/// its vertex element.
fn binary_ply_tetrahedron(extra: &str) -> Vec<u8> {
    let mut ply = format!(
        "ply\nformat binary_little_endian 1.0\n{extra}element vertex 4\nproperty float x\n\
         property float y\nproperty float z\nelement face 4\n\
         property list uchar int vertex_indices\nend_header\n"
    )
    .into_bytes();
    for p in [
        [0.0f32; 3],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ] {
        ply.extend(p.iter().flat_map(|c| c.to_le_bytes()));
    }
    for face in [[0i32, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]] {
        ply.push(3);
        ply.extend(face.iter().flat_map(|v| v.to_le_bytes()));
    }
    ply
}

/// A binary PLY element without properties takes no bytes; its records were
/// read one by one, so a count of 10^12 looped for hours on no input.
#[test]
fn binary_ply_element_without_properties_is_skipped_at_once() {
    let empty = "element empty 1000000000000\n";
    let header = format!("ply\nformat binary_little_endian 1.0\n{empty}end_header\n");
    let err = read(header.as_bytes(), MeshFormat::Ply).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::NoVertices), "{err}");
    let loaded = read(&binary_ply_tetrahedron(empty), MeshFormat::Ply).unwrap();
    assert_eq!(loaded.mesh.faces.len(), 4);
    // In ASCII each record is a line: the file ends long before 10^12 of them.
    let ascii = header.replace("binary_little_endian", "ascii");
    let err = read(ascii.as_bytes(), MeshFormat::Ply).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Parse { .. }), "{err}");
}

/// Instancing repeats a mesh's data without repeating its bytes: here 1,000
/// nodes of a mesh of 1,000 primitives, all on the same 999 positions, name
/// 10^9 vertices in 64 KB. They were all read (8 GB of vertex ids and faces
/// alone); the accessor data a scene reads, counted once per use, is now
/// held to the size limit.
#[test]
fn gltf_instancing_is_held_to_the_size_limit() {
    let (nodes, primitives, vertices) = (1000, 1000, 999);
    let buffer = base64::engine::general_purpose::STANDARD.encode(vec![0u8; vertices * 12]);
    let json = format!(
        r#"{{"asset": {{"version": "2.0"}},
  "scenes": [{{"nodes": [{roots}]}}],
  "nodes": [{nodes}],
  "meshes": [{{"primitives": [{primitives}]}}],
  "buffers": [{{"uri": "data:application/octet-stream;base64,{buffer}", "byteLength": {length}}}],
  "bufferViews": [{{"buffer": 0, "byteLength": {length}}}],
  "accessors": [{{"bufferView": 0, "componentType": 5126, "count": {vertices}, "type": "VEC3",
                  "min": [0, 0, 0], "max": [0, 0, 0]}}]
}}"#,
        roots = (0..nodes)
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(","),
        nodes = vec![r#"{"mesh": 0}"#; nodes].join(","),
        primitives = vec![r#"{"attributes": {"POSITION": 0}}"#; primitives].join(","),
        length = vertices * 12,
    );
    assert!(json.len() < 65_000);
    let err = read(json.as_bytes(), MeshFormat::Gltf).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::Unsupported(_)), "{err}");
    assert!(
        err.to_string()
            .contains("reads 11988000000 bytes of accessor data"),
        "{err}"
    );
}

/// serde_json reads floats correctly rounded only with its `float_roundtrip`
/// feature, which the dev-dependency jsonschema turned on for the tests
/// alone: the binary read about one pixel in ten it wrote 1 ULP off (the
/// fuzzer's `x`, and the `y` here). The feature is now fauna's own.
#[test]
fn annotations_read_back_exactly_as_written() {
    let x = format!("{}100.0", "7".repeat(94));
    let text = format!(
        r#"{{"version": 1, "images": [{{"id": "a", "clicks": [
          {{"vertex": 4, "x": {x}, "y": 985.6906946328695}}]}}]}}"#
    );
    let annotations = Annotations::from_json(&text).unwrap();
    assert_eq!(annotations.images[0].clicks[0].y, 985.6906946328695);
    let written = serde_json::to_string(&annotations).unwrap();
    assert_eq!(Annotations::from_json(&written).unwrap(), annotations);
    let manifest = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml"))
        .expect("Cargo.toml");
    let serde_json = manifest
        .lines()
        .find(|l| l.starts_with("serde_json "))
        .unwrap();
    assert!(serde_json.contains("float_roundtrip"), "{serde_json}");
}
