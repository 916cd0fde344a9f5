//! Shared helpers of the integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use fauna::annotations::{AnnotatedImage, Annotations, Click, ClickTarget};
use fauna::fit::{fit, FitJob, FitParams, FitResult, Mode};
use fauna::mesh::io::{read_mesh, ReadOptions};
use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, Mesher, PrepareParams, PreparedTemplate};
use fauna::solve::admm::AdmmSolver;
use fauna::synth::views::look_at;
use fauna::synth::{generate, SynthDataset, SynthParams};
use nalgebra::UnitQuaternion;
use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

/// The value of `var`, the address of a server a test needs (set by
/// `.ci/run`), or `None` when it is not set; then, with `require` set to 1,
/// the test fails instead of skipping.
pub fn test_server(var: &str, require: &str, what: &str) -> Option<String> {
    let value = std::env::var(var).ok();
    assert!(
        value.is_some() || std::env::var(require).as_deref() != Ok("1"),
        "{require}=1 but {var} ({what}) is not set"
    );
    value
}

/// Runs the `fauna` binary of this build with `args`.
pub fn fauna(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(args)
        .output()
        .expect("fauna runs")
}

/// Starts `fauna` with `args` and returns the child and the first line it
/// prints (trimmed), read before this returns.
pub fn spawn_fauna<S: AsRef<OsStr>>(args: &[S], stderr: Stdio) -> (Child, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_fauna"));
    command.args(args);
    spawn_command(command, stderr)
}

/// Starts `command` and returns the child and the first line it prints.
pub fn spawn_command(mut command: Command, stderr: Stdio) -> (Child, String) {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(stderr)
        .spawn()
        .expect("fauna starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("piped stdout"))
        .read_line(&mut line)
        .expect("reading fauna's stdout");
    (child, line.trim().to_string())
}

/// Starts `fauna` with `args`, a `serve` command line, and returns the child
/// and the base URL (`http://127.0.0.1:PORT`) its first line announces, or
/// that line when it is not the announcement.
pub fn spawn_server<S: AsRef<OsStr>>(args: &[S], stderr: Stdio) -> (Child, Result<String, String>) {
    let (child, line) = spawn_fauna(args, stderr);
    let base = match line.strip_prefix("fauna serve: listening on ") {
        Some(base) => Ok(base.to_string()),
        None => Err(line),
    };
    (child, base)
}

/// An argument of a container's command (the Dockerfile's ENTRYPOINT, a
/// service of docker-compose.yml) with the container's own paths moved to
/// a test's: the token file to `tokens`, `/data/…` under `dir`; any other
/// absolute path fails the test.
pub fn moved_from_container(arg: &str, dir: &Path, tokens: &Path) -> String {
    if arg == "/etc/fauna/tokens" {
        tokens.display().to_string()
    } else if let Some(rest) = arg.strip_prefix("/data/") {
        dir.join(rest).display().to_string()
    } else {
        assert!(
            !arg.starts_with('/'),
            "an absolute path outside /data: {arg}"
        );
        arg.to_string()
    }
}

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

/// Clicks on every 40th vertex of `posed`, seen by weak-perspective views.
pub fn annotate(posed: &[SurfaceMesh]) -> Annotations {
    let images = posed
        .iter()
        .enumerate()
        .map(|(i, mesh)| {
            let camera = look_at(mesh, 40.0 + 70.0 * i as f64, 15.0);
            AnnotatedImage {
                id: format!("view-{i}"),
                width: Some(640),
                height: Some(480),
                clicks: (0..mesh.positions.len())
                    .step_by(40)
                    .map(|v| {
                        let [x, y] = camera.project(&mesh.positions[v]);
                        Click {
                            target: ClickTarget::Vertex(v as u32),
                            x,
                            y,
                        }
                    })
                    .collect(),
            }
        })
        .collect();
    Annotations { version: 1, images }
}

/// The joints that [`articulated_poses`] bend; the other 18 stay rigid.
/// (With all 24 bent, 42% of the surface blends and even the ground truth
/// needs only ~1.6× more distortion at the joints than elsewhere:
/// EXPERIMENTS.md, "Where the learned stiffness goes".)
pub const ARTICULATED: [&str; 6] = ["neck", "head", "elbow_l", "elbow_r", "knee_l", "knee_r"];

/// The first `count` poses of `data` with only the [`ARTICULATED`] joints
/// bent, the others at their rest rotation.
pub fn articulated_poses(data: &SynthDataset, count: usize) -> Vec<SurfaceMesh> {
    let skeleton = &data.template.skeleton;
    data.poses
        .iter()
        .take(count)
        .map(|p| {
            let mut pose = p.pose.clone();
            for (rotation, joint) in pose.rotations.iter_mut().zip(&skeleton.joints) {
                if !ARTICULATED.contains(&joint.name.as_str()) {
                    *rotation = UnitQuaternion::identity();
                }
            }
            pose.skin(skeleton, &data.template.weights, &data.template.mesh)
        })
        .collect()
}

/// The synthetic animal with 6 images of 40 clicks (poses `pose-00`…`pose-05`)
/// and its template prepared with about `target_tets` tets.
pub fn synthetic(target_tets: usize) -> (SynthDataset, PreparedTemplate) {
    let data = generate(&SynthParams {
        images: 6,
        clicks: 40,
        ..SynthParams::default()
    })
    .unwrap();
    let params = PrepareParams {
        target_tets,
        ..PrepareParams::default()
    };
    let template = prepare(
        &data.template.mesh,
        None,
        &params,
        Mesher::InProcess,
        Vec::new(),
    )
    .unwrap();
    (data, template)
}

/// The `proposed` fit (ADMM, default parameters) of six [`articulated_poses`]
/// of the synthetic animal, seen from six directions, on ~1,000 tets (~25 s
/// in release): the dataset, the prepared template and the fit.
pub fn articulated_fit() -> (SynthDataset, PreparedTemplate, FitResult) {
    let (data, template) = synthetic(1000);
    let annotations = annotate(&articulated_poses(&data, 6));
    let job = FitJob {
        template: &template,
        annotations: &annotations,
        mode: Mode::Proposed,
        prior: None,
        params: &FitParams::default(),
    };
    let result = fit(
        &job,
        &mut AdmmSolver::default(),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap();
    (data, template, result)
}

/// The regular octahedron (±1 on each axis), outward faces. Its tet
/// samples are cospherical and coplanar on the lattice, which made TetGen
/// abort (issue 19).
pub fn octahedron() -> SurfaceMesh {
    let positions = vec![
        Vec3::x(),
        -Vec3::x(),
        Vec3::y(),
        -Vec3::y(),
        Vec3::z(),
        -Vec3::z(),
    ];
    let faces = vec![
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    SurfaceMesh::new(positions, faces)
}

/// The tetrahedron (0,0,0), (1,0,0), (0,1,0), (0,0,1), outward faces.
pub fn tetrahedron() -> SurfaceMesh {
    SurfaceMesh::new(
        vec![Vec3::zeros(), Vec3::x(), Vec3::y(), Vec3::z()],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
}

/// Unit cube corners.
pub const CORNERS: [[f64; 3]; 8] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [1.0, 1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 1.0],
    [1.0, 1.0, 1.0],
    [0.0, 1.0, 1.0],
];

/// The cube's faces as quads, counter-clockwise seen from outside.
pub const QUADS: [[u32; 4]; 6] = [
    [0, 3, 2, 1],
    [4, 5, 6, 7],
    [0, 1, 5, 4],
    [2, 3, 7, 6],
    [0, 4, 7, 3],
    [1, 2, 6, 5],
];

/// The quads fanned as the readers do: (a, b, c), (a, c, d).
pub fn cube_triangles() -> Vec<[u32; 3]> {
    QUADS
        .iter()
        .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
        .collect()
}

/// The unit cube, its quads fanned.
pub fn cube() -> SurfaceMesh {
    SurfaceMesh::new(CORNERS.map(Vec3::from).to_vec(), cube_triangles())
}
