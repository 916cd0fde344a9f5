//! The tet builder in a child process (issue 19).
//!
//! TetGen is C++: on some inputs it fails an assertion and aborts, and an
//! abort ends the whole process — for `fauna serve`, every request and fit
//! in flight. So callers that take meshes from users run the builder in a
//! child: the same binary, re-executed with the hidden verb
//! [`CHILD_VERB`], which reads the unit surface and the parameters from a
//! private directory, builds under an address-space limit (setrlimit) and
//! writes the tets back. The parent waits for it under a wall-clock limit
//! and kills it when the caller cancels (a request that timed out or whose
//! client went away). An abort, a limit or a cancel is a [`PrepareError`],
//! never the end of the parent.

use super::PrepareError;
use crate::mesh::SurfaceMesh;
#[cfg(feature = "tetgen")]
use crate::tet::build::{BuildError, BuildReport, TetParams};
use crate::tet::TetMesh;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The hidden CLI verb the child runs: `fauna <CHILD_VERB> DIR`.
pub const CHILD_VERB: &str = "build-tets";

#[cfg(feature = "tetgen")]
/// How often the parent looks at the child, the clock and the cancel flag.
const POLL: Duration = Duration::from_millis(10);

/// Where the tet builder runs.
#[derive(Debug, Clone, Copy)]
pub enum Mesher<'a> {
    /// In this process: for meshes fauna generated itself (benchmarks,
    /// experiments).
    InProcess,
    /// In a child process under `limits`, killed when `cancel` is set.
    Child {
        limits: &'a ChildLimits,
        cancel: &'a AtomicBool,
    },
}

/// The child's executable and limits.
#[derive(Debug, Clone)]
pub struct ChildLimits {
    /// The fauna binary (the caller's own: `std::env::current_exe`).
    pub exe: PathBuf,
    /// Wall-clock limit of one build.
    pub wall: Option<Duration>,
    /// Address-space limit of the child, bytes.
    pub memory_bytes: Option<u64>,
    /// Where the child's private directory goes (the system's temporary
    /// directory when `None`).
    pub scratch: Option<PathBuf>,
}

impl ChildLimits {
    /// This binary as the child, with no limits.
    pub fn unlimited() -> ChildLimits {
        ChildLimits {
            // Linux's name for the running binary, should its path be gone
            exe: std::env::current_exe().unwrap_or_else(|_| PathBuf::from("/proc/self/exe")),
            wall: None,
            memory_bytes: None,
            scratch: None,
        }
    }
}

#[cfg(feature = "tetgen")]
/// What the parent hands the child.
#[derive(Serialize, Deserialize)]
struct ChildRequest {
    surface: SurfaceMesh,
    params: TetParams,
    memory_bytes: Option<u64>,
}

#[cfg(feature = "tetgen")]
/// What the child hands back.
type ChildReply = Result<(TetMesh, BuildReport), BuildError>;

#[cfg(feature = "tetgen")]
const REQUEST: &str = "request.json";
#[cfg(feature = "tetgen")]
const REPLY: &str = "reply.json";
#[cfg(feature = "tetgen")]
/// The child's stdout and stderr.
const OUTPUT: &str = "output.txt";

#[cfg(feature = "tetgen")]
/// Builds the tets of `surface` in a child process (module docs).
pub(super) fn build_in_child(
    surface: &SurfaceMesh,
    params: TetParams,
    limits: &ChildLimits,
    cancel: &AtomicBool,
) -> Result<(TetMesh, BuildReport), PrepareError> {
    let dir = match &limits.scratch {
        Some(root) => tempfile::Builder::new().prefix("tets-").tempdir_in(root),
        None => tempfile::Builder::new().prefix("fauna-tets-").tempdir(),
    }
    .map_err(PrepareError::Child)?;
    let request = ChildRequest {
        surface: surface.clone(),
        params,
        memory_bytes: limits.memory_bytes,
    };
    let json = serde_json::to_vec(&request).map_err(|e| PrepareError::Child(e.into()))?;
    std::fs::write(dir.path().join(REQUEST), json).map_err(PrepareError::Child)?;
    let output = std::fs::File::create(dir.path().join(OUTPUT)).map_err(PrepareError::Child)?;
    let mut child = Command::new(&limits.exe)
        .arg(CHILD_VERB)
        .arg(dir.path())
        .stdin(Stdio::null())
        .stdout(output.try_clone().map_err(PrepareError::Child)?)
        .stderr(output)
        .spawn()
        .map_err(PrepareError::Child)?;
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().map_err(PrepareError::Child)? {
            break status;
        }
        let stop = if cancel.load(Ordering::Relaxed) {
            Some(PrepareError::Cancelled)
        } else {
            limits
                .wall
                .filter(|&wall| start.elapsed() > wall)
                .map(|wall| PrepareError::TimeLimit(wall.as_secs_f64()))
        };
        if let Some(error) = stop {
            let _ = child.kill();
            let _ = child.wait();
            return Err(error);
        }
        std::thread::sleep(POLL);
    };
    let said = std::fs::read_to_string(dir.path().join(OUTPUT)).unwrap_or_default();
    match std::fs::read(dir.path().join(REPLY)) {
        Ok(bytes) if status.success() => {
            let reply: ChildReply =
                serde_json::from_slice(&bytes).map_err(|e| PrepareError::Child(e.into()))?;
            match (reply, limits.memory_bytes) {
                // tritet catches TetGen's error code, prints it and returns
                // what was built; code 1 is TetGen's "out of memory". A
                // C++ exception (std::bad_alloc: TetGen itself throws only
                // codes) is tritet's catch-all "some error occurred".
                (Err(BuildError::TetGen(message)), Some(bytes))
                    if said.contains("status = 1\n") || message.contains(TRITET_CATCH_ALL) =>
                {
                    Err(PrepareError::MemoryLimit(bytes))
                }
                (reply, _) => Ok(reply?),
            }
        }
        _ => Err(ended(status, &said, limits.memory_bytes)),
    }
}

/// tritet's message for an exception of TetGen's other than an error code.
#[cfg(feature = "tetgen")]
const TRITET_CATCH_ALL: &str = "INTERNAL ERROR: some error occurred";

#[cfg(feature = "tetgen")]
/// The error of a child that ended without a reply: its memory limit, or
/// an abort with the last thing it said (TetGen's failed assertion).
fn ended(status: std::process::ExitStatus, said: &str, memory_bytes: Option<u64>) -> PrepareError {
    use std::os::unix::process::ExitStatusExt;
    let out_of_memory = ["memory allocation", "bad_alloc", "Out of memory"]
        .iter()
        .any(|m| said.contains(m));
    if let (true, Some(bytes)) = (out_of_memory, memory_bytes) {
        return PrepareError::MemoryLimit(bytes);
    }
    let last = said
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .to_string();
    let how = match status.signal() {
        Some(signal) => format!("signal {signal}"),
        None => format!("exit code {}", status.code().unwrap_or(-1)),
    };
    PrepareError::Aborted { how, detail: last }
}

#[cfg(feature = "tetgen")]
/// The child's side: reads the request in `dir`, limits its own address
/// space, builds and writes the reply. A failed build is a reply too; only
/// an abort leaves none.
pub fn child_main(dir: &Path) -> std::io::Result<()> {
    let request: ChildRequest = serde_json::from_slice(&std::fs::read(dir.join(REQUEST))?)?;
    if let Some(bytes) = request.memory_bytes {
        limit_address_space(bytes)?;
    }
    let reply: ChildReply = crate::tet::build::build_tet_mesh(&request.surface, &request.params);
    let json = serde_json::to_vec(&reply)?;
    crate::fsutil::write_atomic(&dir.join(REPLY), &json)
}

#[cfg(feature = "tetgen")]
/// setrlimit(RLIMIT_AS): an allocation beyond `bytes` fails (and aborts the
/// child) instead of swapping the machine.
fn limit_address_space(bytes: u64) -> std::io::Result<()> {
    let limit = libc::rlimit {
        rlim_cur: bytes as libc::rlim_t,
        rlim_max: bytes as libc::rlim_t,
    };
    // SAFETY: setrlimit reads the struct it is given and nothing else.
    if unsafe { libc::setrlimit(libc::RLIMIT_AS, &limit) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}
