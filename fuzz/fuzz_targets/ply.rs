#![no_main]
//! The PLY reader: any bytes give a valid mesh or an error.

use fauna::mesh::io::MeshFormat;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    fauna_fuzz::read_mesh_checked(bytes, MeshFormat::Ply);
});
