#![no_main]
//! The glTF reader: any bytes, as `.glb` when they start with the GLB magic
//! and as `.gltf` JSON otherwise, give a valid mesh or an error.

use fauna::mesh::io::MeshFormat;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let format = match bytes.starts_with(b"glTF") {
        true => MeshFormat::Glb,
        false => MeshFormat::Gltf,
    };
    fauna_fuzz::read_mesh_checked(bytes, format);
});
