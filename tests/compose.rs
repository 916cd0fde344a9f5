//! docker-compose.yml cannot be run here (no Docker engine), so this runs its
//! `api` and `worker` commands as written, with the /data paths (each
//! process's own), the token file, the address, the database and the store
//! moved to the test's own (a fresh database on the PostgreSQL server of
//! `FAUNA_TEST_POSTGRES`, a prefix of the S3-compatible bucket of
//! `FAUNA_TEST_S3`), as many workers as it asks for, and fits jobs through
//! them.

#![cfg(all(feature = "service", feature = "tetgen"))]

mod common;

use common::{moved_from_container, spawn_fauna, test_server};
use fauna::mesh::io::obj_string;
use fauna::service::client::Client;
use fauna::service::db::create_postgres_database;
use fauna::synth::{generate, SynthParams};
use serde_json::json;
use serde_yaml_ng::Value;
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const WRITE_TOKEN: &str = "a-write-token-of-some-length";

fn compose() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docker-compose.yml");
    serde_yaml_ng::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_sequence()
        .unwrap_or_else(|| panic!("a list: {v:?}"))
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

/// Children killed when dropped.
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_compose_files_api_and_workers_run_jobs_together() {
    let Some(server) = test_server(
        "FAUNA_TEST_POSTGRES",
        "FAUNA_REQUIRE_POSTGRES",
        "a PostgreSQL server's URL",
    ) else {
        eprintln!("skipped: FAUNA_TEST_POSTGRES (a PostgreSQL server's URL) is not set");
        return;
    };
    let doc = compose();
    let services = &doc["services"];
    let env = &services["postgres"]["environment"];
    let field = |k: &str| env[k].as_str().unwrap().to_string();
    let url = format!(
        "postgres://{}:{}@postgres:5432/{}",
        field("POSTGRES_USER"),
        field("POSTGRES_PASSWORD"),
        field("POSTGRES_DB")
    );
    let Some(bucket) = test_server("FAUNA_TEST_S3", "FAUNA_REQUIRE_S3", "a bucket's s3:// URL")
    else {
        eprintln!("skipped: FAUNA_TEST_S3 (an S3-compatible bucket, s3://NAME) is not set");
        return;
    };
    let store = format!("{bucket}/compose-{}", std::process::id());
    for role in ["api", "worker"] {
        let volumes = services[role]["volumes"]
            .as_sequence()
            .cloned()
            .unwrap_or_default();
        assert!(
            volumes
                .iter()
                .all(|v| !v.as_str().unwrap().ends_with(":/data")),
            "{role} shares no data volume"
        );
        let env = &services[role]["environment"];
        assert_eq!(env["AWS_ENDPOINT_URL"], "http://s3:9000", "{role}");
    }
    let db = create_postgres_database(&server, &format!("fauna_compose_{}", std::process::id()))
        .await
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, format!("write {WRITE_TOKEN}\n")).unwrap();
    // the command of container `name` of `role` with what is the
    // container's moved to the test's
    let moved = |role: &str, name: &str| -> Vec<String> {
        let args = strings(&services[role]["entrypoint"]);
        assert_eq!(args[0], "fauna", "{role}");
        let own = dir.path().join(name);
        args[1..]
            .iter()
            .map(|a| {
                if *a == url {
                    db.clone()
                } else if a.starts_with("0.0.0.0:") {
                    "127.0.0.1:0".to_string()
                } else if a.starts_with("s3://") {
                    store.clone()
                } else {
                    assert!(!a.starts_with("postgres"), "{role}: another database: {a}");
                    moved_from_container(a, &own, &tokens)
                }
            })
            .collect()
    };
    let mut children = Children(Vec::new());
    let (api, line) = spawn_fauna(&moved("api", "api"), Stdio::null());
    children.0.push(api);
    let base = line
        .strip_prefix("fauna serve: listening on ")
        .unwrap_or_else(|| panic!("api: unexpected first line {line:?}"));
    let replicas = services["worker"]["deploy"]["replicas"].as_u64().unwrap();
    assert!(replicas >= 2, "more than one worker");
    for k in 0..replicas {
        let (worker, line) = spawn_fauna(&moved("worker", &format!("worker-{k}")), Stdio::null());
        children.0.push(worker);
        assert_eq!(line, "fauna worker: running");
    }

    let client = Client::new(base).with_token(Some(WRITE_TOKEN));
    let data = generate(&SynthParams {
        images: 2,
        ..SynthParams::default()
    })
    .unwrap();
    let t = client
        .send(
            axum::http::Method::POST,
            "/v1/templates?name=compose&target_tets=300",
            &[("content-type", "model/obj")],
            obj_string(&data.template.mesh).into_bytes(),
        )
        .await
        .unwrap();
    assert_eq!(t.status, 201, "{}", String::from_utf8_lossy(&t.body));
    let template = t.json()["id"].as_i64().unwrap();
    let a = client
        .post_json(
            &format!("/v1/templates/{template}/annotations"),
            &serde_json::to_value(&data.annotations).unwrap(),
        )
        .await
        .unwrap();
    assert_eq!(a.status, 201, "{}", String::from_utf8_lossy(&a.body));
    let set = a.json()["id"].as_i64().unwrap();
    let mut jobs = Vec::new();
    for mode in ["unbounded", "proposed", "uniform", "unbounded"] {
        let body = json!({
            "template_id": template, "annotation_set_id": set, "mode": mode,
            "params": { "steps": 2, "max_iter": 2 }
        });
        let r = client.post_json("/v1/jobs", &body).await.unwrap();
        assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
        jobs.push(r.json()["id"].as_i64().unwrap());
    }
    // the API runs no fits (`--workers 0`): the workers ran these
    let deadline = Instant::now() + Duration::from_secs(300);
    for id in jobs {
        loop {
            let job = client.get(&format!("/v1/jobs/{id}")).await.unwrap().json();
            match job["status"].as_str().unwrap() {
                "succeeded" => break,
                "queued" | "running" => {}
                _ => panic!("job {id}: {job}"),
            }
            assert!(Instant::now() < deadline, "job {id} stuck: {job}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    // the files went to the bucket: each process kept only its scratch
    let names = ["api".to_string()]
        .into_iter()
        .chain((0..replicas).map(|k| format!("worker-{k}")));
    for name in names {
        let scratch = dir.path().join(&name).join("scratch");
        let kept: Vec<String> = std::fs::read_dir(&scratch)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(kept, ["tmp"], "{name}");
    }
}
