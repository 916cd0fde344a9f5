//! Shared helpers of the integration tests.

use fauna::mesh::io::{read_mesh, ReadOptions};
use fauna::mesh::SurfaceMesh;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// `../shared/data` (or `$FAUNA_DATA`): the reference meshes, never committed.
fn data_dir() -> PathBuf {
    std::env::var_os("FAUNA_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
}

/// The archives of `data_dir()` unpacked once per test process.
fn unpacked() -> Option<&'static Path> {
    static DIR: OnceLock<Option<tempfile::TempDir>> = OnceLock::new();
    DIR.get_or_init(|| {
        let data = data_dir();
        let archives: Vec<PathBuf> = std::fs::read_dir(&data)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with("-poses.tgz"))
            .collect();
        if archives.is_empty() {
            return None;
        }
        let dir = tempfile::tempdir().ok()?;
        for archive in archives {
            let ok = std::process::Command::new("tar")
                .arg("xzf")
                .arg(&archive)
                .arg("-C")
                .arg(dir.path())
                .status()
                .is_ok_and(|s| s.success());
            assert!(ok, "tar could not unpack {}", archive.display());
        }
        Some(dir)
    })
    .as_ref()
    .map(|d| d.path())
}

/// A reference mesh such as `cat-poses/cat-reference.obj`, or `None` (with a
/// message) when the data directory is absent.
pub fn reference_mesh(relative: &str) -> Option<SurfaceMesh> {
    let Some(dir) = unpacked() else {
        eprintln!(
            "skipping: no reference data in {} (set FAUNA_DATA)",
            data_dir().display()
        );
        return None;
    };
    let loaded =
        read_mesh(&dir.join(relative), &ReadOptions::default()).expect("reference mesh reads");
    Some(loaded.mesh)
}

/// The three Sumner reference meshes.
pub const SUMNER: [&str; 3] = [
    "cat-poses/cat-reference.obj",
    "horse-poses/horse_ref.obj",
    "lion-poses/lion-reference.obj",
];
