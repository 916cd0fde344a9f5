//! Shared helpers of the integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use fauna::mesh::io::{read_mesh, ReadOptions};
use fauna::mesh::SurfaceMesh;
use std::path::{Path, PathBuf};
use std::process::Command;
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

/// Runs the Khronos glTF validator when it is available: `FAUNA_GLTF_VALIDATOR`
/// names the script (it installs the npm package on first use), otherwise
/// `../shared/tools/gltf-validate` is used if the package is already installed.
pub fn khronos_validate(path: &Path) {
    let script = match std::env::var_os("FAUNA_GLTF_VALIDATOR") {
        Some(script) => PathBuf::from(script),
        None => {
            let script =
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/tools/gltf-validate");
            let package =
                std::env::var("GLTF_VALIDATOR_DIR").unwrap_or("/tmp/gltf-validator".into());
            let installed = Path::new(&package)
                .join("node_modules/gltf-validator")
                .is_dir();
            if !(script.is_file() && installed) {
                eprintln!(
                    "skipping the Khronos glTF validator: set FAUNA_GLTF_VALIDATOR to its script"
                );
                return;
            }
            script
        }
    };
    if Command::new("node").arg("--version").output().is_err() {
        eprintln!("skipping the Khronos glTF validator: node is not installed");
        return;
    }
    let out = Command::new(&script).arg(path).output().unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    eprintln!("{report}");
    assert!(
        out.status.success(),
        "{report}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(report.contains(": 0 errors, 0 warnings"), "{report}");
}
