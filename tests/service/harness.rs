//! A real server on an ephemeral loopback port with a real database (a
//! SQLite file in a temporary directory, or a fresh database on the
//! PostgreSQL server of `FAUNA_TEST_POSTGRES` when this binary is
//! `service_postgres`: [`postgres`], its files then in an S3-compatible
//! store: [`store_of`]), and a client whose every JSON answer
//! is checked against `openapi.yaml` (the route, the status and the body's
//! schema).

use super::common::test_server;
use fauna::mesh::io::obj_string;
use fauna::service::blobs::BlobLocation;
use fauna::service::client::{Client, Reply};
use fauna::service::db::{Conn, Db, Location};
use fauna::service::{self, Config, Server};
use fauna::synth::{generate, SynthDataset, SynthParams};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

pub use axum::http::Method;

/// Tets of the test templates: small, so every fit takes well under a second.
pub const TARGET_TETS: u32 = 300;

/// The synthetic animal with 5 annotated views, generated once per test binary.
pub fn synth() -> &'static (SynthDataset, Vec<u8>) {
    static DATA: OnceLock<(SynthDataset, Vec<u8>)> = OnceLock::new();
    DATA.get_or_init(|| {
        let data = generate(&SynthParams {
            images: 5,
            clicks: 30,
            ..SynthParams::default()
        })
        .unwrap();
        let obj = obj_string(&data.template.mesh).into_bytes();
        (data, obj)
    })
}

/// annotations.json of the synthetic views `images` (indices).
pub fn annotations(images: &[usize]) -> Value {
    let mut a = synth().0.annotations.clone();
    a.images = images.iter().map(|&i| a.images[i].clone()).collect();
    serde_json::to_value(&a).unwrap()
}

/// Whether this binary runs the suite on PostgreSQL (`service_postgres`,
/// tests/service_postgres.rs) rather than SQLite (`service`).
pub fn postgres() -> bool {
    env!("CARGO_CRATE_NAME") == "service_postgres"
}

/// The `--db` of a new test: a SQLite file in `dir`, or a fresh database on
/// the PostgreSQL server of `FAUNA_TEST_POSTGRES` (the URL of a database to
/// connect to, e.g. `postgres://postgres@127.0.0.1:5432/postgres`; `.ci/run`
/// starts one). `None` (the test skips, saying so) on PostgreSQL without
/// that variable, unless `FAUNA_REQUIRE_POSTGRES=1`: then it fails.
pub async fn fresh_db(dir: &Path) -> Option<String> {
    if !postgres() {
        return Some(dir.join("fauna.db").display().to_string());
    }
    let Some(server) = test_server(
        "FAUNA_TEST_POSTGRES",
        "FAUNA_REQUIRE_POSTGRES",
        "a PostgreSQL server's URL",
    ) else {
        eprintln!("skipped: FAUNA_TEST_POSTGRES (a PostgreSQL server's URL) is not set");
        return None;
    };
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let name = format!(
        "fauna_test_{}_{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    let url = fauna::service::db::create_postgres_database(&server, &name)
        .await
        .unwrap_or_else(|e| panic!("FAUNA_TEST_POSTGRES={server}: {e}"));
    Some(url)
}

/// The `--store` of a server whose data directory is `data`: the data
/// directory itself, but on PostgreSQL with `FAUNA_TEST_S3` set (the bucket
/// of an S3-compatible server, e.g. `s3://fauna`, its endpoint and
/// credentials in the `AWS_*` variables; `.ci/run` starts one) a prefix of
/// that bucket named after `data`, so that a server started again on the
/// same directory finds its files. Without the variable the suite keeps
/// the data directory, unless `FAUNA_REQUIRE_S3=1`: then it fails.
pub fn store_of(data: &Path) -> Option<BlobLocation> {
    if !postgres() {
        return None;
    }
    let bucket = test_server("FAUNA_TEST_S3", "FAUNA_REQUIRE_S3", "a bucket's s3:// URL")?;
    let name = data.display().to_string().replace('/', "-");
    let url = format!(
        "{}/{}",
        bucket.trim_end_matches('/'),
        name.trim_matches('-')
    );
    Some(BlobLocation::parse(&url).unwrap())
}

pub struct TestServer {
    pub dir: tempfile::TempDir,
    /// The server's `--db`.
    pub db: String,
    pub server: Option<Server>,
    pub api: Api,
}

impl TestServer {
    /// A server on a fresh database ([`fresh_db`]; `None`: skipped).
    pub async fn start(edit: impl FnOnce(&mut Config)) -> Option<TestServer> {
        let dir = tempfile::tempdir().unwrap();
        let db = fresh_db(dir.path()).await?;
        let mut config = Config::new(
            "127.0.0.1:0".parse().unwrap(),
            Location::parse(&db),
            dir.path().join("data"),
        );
        config.lease = Duration::from_secs(3);
        config.reap_interval = Duration::from_millis(500);
        // the server runs in this test's process: its mesher is fauna's binary
        config.mesher.exe = PathBuf::from(env!("CARGO_BIN_EXE_fauna"));
        edit(&mut config);
        if config.store.is_none() {
            config.store = store_of(&config.data_dir);
        }
        let server = service::start(config).await.unwrap();
        let api = Api::new(&format!("http://{}", server.addr.unwrap()));
        Some(TestServer {
            dir,
            db,
            server: Some(server),
            api,
        })
    }

    /// Where the (running) server listens.
    pub fn addr(&self) -> std::net::SocketAddr {
        self.server.as_ref().unwrap().addr.unwrap()
    }

    /// The keys of the server's stored files under `prefix` (in its data
    /// directory, or its bucket: [`store_of`]).
    pub async fn stored(&self, prefix: &str) -> Vec<String> {
        let data = self.dir.path().join("data");
        let location = store_of(&data).unwrap_or(BlobLocation::Directory(data));
        let blobs = fauna::service::blobs::Blobs::open(&location).await.unwrap();
        blobs.list_under(prefix).await.unwrap()
    }

    /// The server's database, opened again (e.g. after it stopped).
    pub async fn open_db(&self) -> Db {
        Db::open(&Location::parse(&self.db), 1).await.unwrap()
    }

    pub async fn stop(&mut self) {
        if let Some(s) = self.server.take() {
            s.shutdown().await.unwrap();
        }
    }
}

/// The spec, and the response schemas compiled on first use.
struct Spec {
    doc: Value,
    validators: Mutex<HashMap<String, std::sync::Arc<jsonschema::Validator>>>,
}

fn spec() -> &'static Spec {
    static SPEC: OnceLock<Spec> = OnceLock::new();
    SPEC.get_or_init(|| {
        let text =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml"))
                .unwrap();
        let doc: Value = serde_yaml_ng::from_str(&text).unwrap();
        Spec {
            doc,
            validators: Mutex::new(HashMap::new()),
        }
    })
}

pub fn spec_doc() -> &'static Value {
    &spec().doc
}

/// The spec's path template matching a concrete path.
pub fn spec_path(path: &str) -> Option<String> {
    let path = path.split('?').next().unwrap();
    let segments: Vec<&str> = path.split('/').collect();
    let paths = spec_doc()["paths"].as_object().unwrap();
    paths
        .keys()
        .filter(|template| {
            let t: Vec<&str> = template.split('/').collect();
            t.len() == segments.len()
                && t.iter().zip(&segments).all(|(t, s)| {
                    (t.starts_with('{') && t.ends_with('}') && !s.is_empty()) || t == s
                })
        })
        // A literal segment beats a parameter.
        .min_by_key(|t| t.matches('{').count())
        .cloned()
}

/// `v`, or what its `$ref` points to.
pub fn resolve<'a>(doc: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(Value::as_str) {
        Some(r) => doc
            .pointer(r.trim_start_matches('#'))
            .unwrap_or_else(|| panic!("dangling $ref {r}")),
        None => v,
    }
}

/// Checks that `status` is documented for the route and that a JSON body
/// validates against the documented schema.
pub fn check_against_spec(method: &Method, path: &str, reply: &Reply) {
    let doc = spec_doc();
    let Some(template) = spec_path(path) else {
        // Unknown routes answer the JSON 404 of the fallback.
        assert_eq!(reply.status, 404, "{method} {path} is not in openapi.yaml");
        check_schema("#/components/schemas/Error", &reply.json(), method, path);
        return;
    };
    let operation = &doc["paths"][&template][method.as_str().to_ascii_lowercase()];
    if operation.is_null() {
        assert_eq!(
            reply.status, 405,
            "{method} {template} is not in openapi.yaml"
        );
        return;
    }
    let status = reply.status.to_string();
    let response = &operation["responses"][&status];
    assert!(
        !response.is_null(),
        "{method} {template} answered {status}, which openapi.yaml does not document: {}",
        String::from_utf8_lossy(&reply.body)
    );
    let response = resolve(doc, response);
    let json_body = reply
        .header("content-type")
        .is_some_and(|t| t.starts_with("application/json"));
    if let Some(schema) = response["content"]["application/json"]["schema"].as_object() {
        if json_body {
            let pointer = schema
                .get("$ref")
                .and_then(Value::as_str)
                .map(str::to_string);
            if let Some(p) = pointer {
                check_schema(&p, &reply.json(), method, path);
            }
        }
    }
}

/// Checks `instance` against the spec's schema `name` (`components/schemas`).
pub fn check_component(name: &str, instance: &Value) {
    check_schema(
        &format!("#/components/schemas/{name}"),
        instance,
        &Method::GET,
        name,
    );
}

fn check_schema(pointer: &str, instance: &Value, method: &Method, path: &str) {
    let spec = spec();
    let validator = {
        let mut cache = spec.validators.lock().unwrap();
        cache
            .entry(pointer.to_string())
            .or_insert_with(|| {
                // The schema refers into the whole document.
                let mut root = json!({ "$ref": pointer });
                root["components"] = spec.doc["components"].clone();
                std::sync::Arc::new(jsonschema::validator_for(&root).unwrap())
            })
            .clone()
    };
    let errors: Vec<String> = validator
        .iter_errors(instance)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{method} {path}: the answer does not match {pointer}: {errors:?}\n{instance}"
    );
}

/// The client of the tests: every answer is checked against the spec.
#[derive(Clone)]
pub struct Api {
    pub client: Client,
}

impl Api {
    pub fn new(base: &str) -> Api {
        Api {
            client: Client::new(base),
        }
    }

    pub fn with_token(&self, token: &str) -> Api {
        Api {
            client: self.client.with_token(Some(token)),
        }
    }

    pub async fn send(
        &self,
        method: Method,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Reply {
        let reply = self
            .client
            .send(method.clone(), path, headers, body)
            .await
            .unwrap();
        check_against_spec(&method, path, &reply);
        reply
    }

    /// For bodies over the limit: the server answers 413 before reading them
    /// and closes, so the reset may reach a client still writing before the
    /// answer does (an HTTP/1 early-response race); a fresh connection is
    /// tried a few times.
    pub async fn send_oversize(
        &self,
        method: Method,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Reply {
        for _ in 0..5 {
            let fresh = self.client.fresh();
            if let Ok(reply) = fresh
                .send(method.clone(), path, headers, body.clone())
                .await
            {
                check_against_spec(&method, path, &reply);
                return reply;
            }
        }
        panic!("no answer to the oversize {method} {path}");
    }

    pub async fn get(&self, path: &str) -> Reply {
        self.send(Method::GET, path, &[], Vec::new()).await
    }

    pub async fn post(&self, path: &str, body: &Value) -> Reply {
        self.send(
            Method::POST,
            path,
            &[("content-type", "application/json")],
            body.to_string().into_bytes(),
        )
        .await
    }

    pub async fn delete(&self, path: &str) -> Reply {
        self.send(Method::DELETE, path, &[], Vec::new()).await
    }

    /// Uploads the synthetic template as a raw OBJ body; returns its JSON.
    pub async fn upload_template(&self, name: &str, target_tets: u32) -> Value {
        let r = self
            .send(
                Method::POST,
                &format!("/v1/templates?name={name}&species=quadruped&target_tets={target_tets}"),
                &[("content-type", "model/obj")],
                synth().1.clone(),
            )
            .await;
        assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
        r.json()
    }

    /// Posts synthetic views `images` on `template`; returns the set's id.
    pub async fn annotate(&self, template: i64, images: &[usize]) -> i64 {
        let r = self
            .post(
                &format!("/v1/templates/{template}/annotations"),
                &annotations(images),
            )
            .await;
        assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
        r.json()["id"].as_i64().unwrap()
    }

    pub async fn submit(&self, body: &Value) -> Value {
        let r = self.post("/v1/jobs", body).await;
        assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(
            r.header("location").unwrap(),
            format!("/v1/jobs/{}", r.json()["id"])
        );
        r.json()
    }

    pub async fn job(&self, id: i64) -> Value {
        let r = self.get(&format!("/v1/jobs/{id}")).await;
        assert_eq!(r.status, 200);
        r.json()
    }

    /// Polls until the job's status is one of `states` (a generous bound
    /// against a hung test, not a timing assertion).
    pub async fn wait_for(&self, id: i64, states: &[&str]) -> Value {
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let job = self.job(id).await;
            if states.contains(&job["status"].as_str().unwrap()) {
                return job;
            }
            assert!(Instant::now() < deadline, "job {id} stuck: {job}");
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
    }

    /// Follows the job's event stream to its end; returns (id, event, data).
    pub async fn follow(&self, id: i64, last_event_id: Option<i64>) -> Vec<(i64, String, Value)> {
        let last = last_event_id.map(|l| l.to_string());
        let mut headers = vec![("accept-encoding", "gzip")];
        if let Some(l) = &last {
            headers.push(("last-event-id", l.as_str()));
        }
        let (status, head, mut reader) = self
            .client
            .events(&format!("/v1/jobs/{id}/events"), &headers)
            .await
            .unwrap();
        assert_eq!(status, 200);
        assert!(head
            .get("content-type")
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("text/event-stream"));
        assert!(
            head.get("content-encoding").is_none(),
            "the event stream must not be compressed"
        );
        let mut events = Vec::new();
        while let Some(e) = reader.next().await.unwrap() {
            events.push((
                e.id.unwrap().parse().unwrap(),
                e.event.unwrap(),
                serde_json::from_str(&e.data).unwrap(),
            ));
        }
        events
    }
}

/// A long unbounded fit: tolerance 0 runs `max_iter` iterations.
pub fn long_job(template: i64, set: i64, max_iter: u64) -> Value {
    json!({
        "template_id": template, "annotation_set_id": set, "mode": "unbounded",
        "params": { "max_iter": max_iter, "tolerance": 0.0 }
    })
}

/// Row counts of every table and the jobs' states, read from the database.
pub async fn db_snapshot(server: &TestServer) -> Vec<String> {
    let db = server.open_db().await;
    let mut out = Vec::new();
    for table in [
        "templates",
        "annotation_sets",
        "jobs",
        "progress",
        "events",
        "results",
        "priors",
    ] {
        let sql = format!("SELECT COUNT(*) FROM {table}");
        let n: i64 = match db.reader() {
            Conn::Sqlite(pool) => sqlx::query_scalar(&sql).fetch_one(pool).await,
            Conn::Postgres(pool) => sqlx::query_scalar(&sql).fetch_one(pool).await,
        }
        .unwrap();
        out.push(format!("{table}: {n}"));
    }
    let sql = "SELECT id, status, attempt, updated_at, cancel_requested FROM jobs ORDER BY id";
    let jobs: Vec<(i64, String, i64, i64, bool)> = match db.reader() {
        Conn::Sqlite(pool) => sqlx::query_as(sql).fetch_all(pool).await,
        Conn::Postgres(pool) => sqlx::query_as(sql).fetch_all(pool).await,
    }
    .unwrap();
    for (id, status, attempt, updated_at, cancel) in jobs {
        out.push(format!(
            "job {id} {status} {attempt} {updated_at} {}",
            i64::from(cancel)
        ));
    }
    db.close().await;
    out
}

/// The number of vertices of an OBJ text.
pub fn obj_vertices(bytes: &[u8]) -> usize {
    String::from_utf8_lossy(bytes)
        .lines()
        .filter(|l| l.starts_with("v "))
        .count()
}
