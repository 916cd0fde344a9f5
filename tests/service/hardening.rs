//! What a hostile or careless client must not do to the server (issue 19):
//! abort the tet mesher, leave work running after its request, hold every
//! core with uploads, break writes for good with a full disk, or leave
//! files behind.

use super::common::{cube, octahedron, tetrahedron};
use super::harness::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The largest template an upload may ask for: the synthetic animal at it
/// takes a minute or more to prepare.
const SLOW_TETS: u32 = 200_000;

/// `mesh` as an OBJ upload body.
fn obj(mesh: &fauna::mesh::SurfaceMesh) -> Vec<u8> {
    fauna::mesh::io::obj_string(mesh).into_bytes()
}

async fn upload(
    api: &Api,
    obj: Vec<u8>,
    name: &str,
    target_tets: u32,
) -> fauna::service::client::Reply {
    api.send(
        Method::POST,
        &format!("/v1/templates?name={name}&target_tets={target_tets}"),
        &[("content-type", "model/obj")],
        obj,
    )
    .await
}

/// Where the test server (this process) stages under the data directory:
/// `tmp/`, or on PostgreSQL, whose processes may share it, its own folder
/// in `tmp/`.
fn staging(data: &Path) -> PathBuf {
    if postgres() {
        data.join("tmp").join(fauna::service::process_name())
    } else {
        data.join("tmp")
    }
}

/// What is left where the server stages.
fn leftovers(data: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(staging(data))
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default()
}

/// Mesher processes working under `data`.
fn meshers_under(data: &Path) -> usize {
    let needle = data.to_string_lossy().into_owned();
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(fauna::prepare::isolated::CHILD_VERB) && c.contains(&needle))
        .count()
}

/// Waits until no mesher runs under `data` and its `tmp/` is empty.
async fn settles(data: &Path) -> bool {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if meshers_under(data) == 0 && leftovers(data).is_empty() {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn small_solids_prepare_and_leftovers_are_swept_at_start() {
    // On PostgreSQL other processes may share the data directory: what a
    // process of another host keeps in tmp/ stays.
    let other_host = "another-host-pid-1";
    let Some(mut server) = TestServer::start(|config| {
        // what a crashed process left in tmp/ (on PostgreSQL, in the folder
        // of a process of this host that no longer runs: pids stay below
        // 2^22)
        let mut tmp = config.data_dir.join("tmp");
        if postgres() {
            let host = fauna::service::process_name();
            let host = host.rsplit_once("-pid-").unwrap().0;
            tmp = tmp.join(format!("{host}-pid-{}", 1 << 23));
            std::fs::create_dir_all(config.data_dir.join("tmp").join(other_host)).unwrap();
        }
        std::fs::create_dir_all(tmp.join("template-crashed/photos")).unwrap();
        std::fs::write(tmp.join("template-crashed/mesh.obj"), b"v 0 0 0\n").unwrap();
        std::fs::create_dir_all(tmp.join("tets-crashed")).unwrap();
    })
    .await
    else {
        return;
    };
    let data = server.dir.path().join("data");
    assert!(leftovers(&data).is_empty(), "{:?}", leftovers(&data));
    if postgres() {
        let mut kept: Vec<String> = std::fs::read_dir(data.join("tmp"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        kept.sort();
        let mut expected = vec![other_host.to_string(), fauna::service::process_name()];
        expected.sort();
        assert_eq!(kept, expected);
    }
    let api = server.api.clone();
    // each of these aborted TetGen (and the server with it) before
    for (name, obj, target) in [
        ("octahedron", obj(&octahedron()), 100),
        ("tetrahedron", obj(&tetrahedron()), 50),
        ("tetrahedron", obj(&tetrahedron()), 300),
        ("cube", obj(&cube()), 50),
    ] {
        let r = upload(&api, obj, name, target).await;
        assert_eq!(
            r.status,
            201,
            "{name} at {target}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let t = r.json();
        assert!(t["tets"].as_i64().unwrap() > 0, "{t}");
        assert!(
            t["report"]["max_rest_condition"].as_f64().unwrap() <= 15.0,
            "{t}"
        );
    }
    assert_eq!(api.get("/healthz").await.status, 200);
    assert!(settles(&data).await, "{:?}", leftovers(&data));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_prepare_over_its_time_limit_is_stopped_and_leaves_nothing() {
    let Some(mut server) = TestServer::start(|config| {
        config.mesher.wall = Some(Duration::from_secs(1));
    })
    .await
    else {
        return;
    };
    let data = server.dir.path().join("data");
    let api = server.api.clone();
    let started = Instant::now();
    let r = upload(&api, synth().1.clone(), "slow", SLOW_TETS).await;
    assert_eq!(super::code(&r), (503, "mesh_limit".into()));
    assert!(r.json()["error"]["message"]
        .as_str()
        .unwrap()
        .contains("\"slow\""));
    assert!(started.elapsed() < Duration::from_secs(20));
    assert!(settles(&data).await, "{:?}", leftovers(&data));
    // and the server goes on
    let r = upload(&api, obj(&octahedron()), "after", 100).await;
    assert_eq!(r.status, 201);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_prepare_over_its_memory_limit_is_an_error_not_a_crash() {
    let Some(mut server) = TestServer::start(|config| {
        config.mesher.memory_bytes = Some(64 << 20);
    })
    .await
    else {
        return;
    };
    let data = server.dir.path().join("data");
    let api = server.api.clone();
    let r = upload(&api, synth().1.clone(), "big", SLOW_TETS).await;
    assert_eq!(
        super::code(&r),
        (503, "mesh_limit".into()),
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    assert!(settles(&data).await, "{:?}", leftovers(&data));
    assert_eq!(upload(&api, obj(&cube()), "after", 50).await.status, 201);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_out_upload_kills_its_mesher_and_uploads_beyond_the_limit_are_busy() {
    let Some(mut server) = TestServer::start(|config| {
        config.request_timeout = Duration::from_secs(2);
        config.max_concurrent_prepares = 1;
    })
    .await
    else {
        return;
    };
    let data = server.dir.path().join("data");
    let api = server.api.clone();
    let slow = {
        let api = api.clone();
        tokio::spawn(async move { upload(&api, synth().1.clone(), "slow", SLOW_TETS).await })
    };
    // the slow one holds the only permit
    let deadline = Instant::now() + Duration::from_secs(10);
    while meshers_under(&data) == 0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let r = upload(&api, obj(&cube()), "second", 50).await;
    assert_eq!(super::code(&r), (503, "busy".into()));
    assert_eq!(r.header("retry-after"), Some("5"));
    let r = slow.await.unwrap();
    assert_eq!(super::code(&r), (503, "timeout".into()));
    // the request's end stopped its work: no mesher, no staging files
    assert!(settles(&data).await, "{:?}", leftovers(&data));
    assert_eq!(upload(&api, obj(&cube()), "third", 50).await.status, 201);
    server.stop().await;
}

/// Mounts a tmpfs of `megabytes` at `dir` (root only: `None` otherwise).
fn small_disk(dir: &Path, megabytes: u32) -> Option<TmpfsMount> {
    let ok = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={megabytes}m"), "tmpfs"])
        .arg(dir)
        .status()
        .is_ok_and(|s| s.success());
    ok.then(|| TmpfsMount(dir.to_owned()))
}

struct TmpfsMount(PathBuf);

impl Drop for TmpfsMount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// Fills the file system of `dir` with one file; returns its path.
fn fill(dir: &Path) -> PathBuf {
    use std::io::Write;
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).unwrap();
    let block = vec![0u8; 1 << 16];
    while f.write_all(&block).is_ok() {}
    let _ = f.sync_all();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_fails_writes_cleanly_and_they_succeed_once_space_is_back() {
    if postgres() {
        eprintln!("skipped: a full disk under SQLite's file (PostgreSQL's is the server's)");
        return;
    }
    let mount = tempfile::tempdir().unwrap();
    let Some(_disk) = small_disk(mount.path(), 48) else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    let root = mount.path().to_owned();
    let Some(mut server) = TestServer::start(|config| {
        config.db = root.join("fauna.db").into();
        config.data_dir = root.join("data");
    })
    .await
    else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    assert_eq!(api.get("/readyz").await.status, 200);
    let filler = fill(&root);

    let r = api.get("/readyz").await;
    assert_eq!(r.status, 503);
    assert_eq!(r.json()["error"]["details"]["reason"], "disk_full");
    let all: Vec<usize> = (0..5).collect();
    let mut refused = 0;
    for _ in 0..20 {
        let r = api
            .post(
                &format!("/v1/templates/{tid}/annotations"),
                &annotations(&all),
            )
            .await;
        match r.status {
            201 => {}
            507 => {
                assert_eq!(r.json()["error"]["code"], "storage_full");
                refused += 1;
            }
            other => panic!("{other}: {}", String::from_utf8_lossy(&r.body)),
        }
    }
    assert!(refused > 0, "no write failed on the full disk");
    let r = upload(&api, obj(&cube()), "full", 50).await;
    assert_eq!(r.status, 507, "{}", String::from_utf8_lossy(&r.body));

    std::fs::remove_file(filler).unwrap();
    assert_eq!(api.get("/readyz").await.status, 200);
    for _ in 0..3 {
        let r = api
            .post(
                &format!("/v1/templates/{tid}/annotations"),
                &annotations(&[0]),
            )
            .await;
        assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    }
    assert_eq!(upload(&api, obj(&cube()), "after", 50).await.status, 201);
    assert!(leftovers(&root.join("data")).is_empty());
    server.stop().await;
}

/// A short `fauna bench soak` (the figures in EXPERIMENTS.md come from the
/// full one): a real `fauna serve` under 20 clients of every kind gives no
/// unexpected answer, stops cleanly and leaves a sound database.
#[test]
fn a_short_soak_gets_only_expected_answers() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["bench", "soak", "--clients", "20", "--duration-secs", "15"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("unexpected answers: 0 "), "{stdout}");
    assert!(stdout.contains("PRAGMA integrity_check: ok"), "{stdout}");
    // every kind of request was sent
    for kind in [
        "UploadTemplate",
        "Submit",
        "Cancel",
        "Dropped",
        "LongUri",
        "WrongToken",
    ] {
        assert!(
            stdout.contains(&format!("| {kind} |")),
            "no {kind}: {stdout}"
        );
    }
}
