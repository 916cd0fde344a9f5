//! `fauna serve` end to end: real servers on ephemeral loopback ports, real
//! databases (SQLite files in temporary directories; PostgreSQL in
//! tests/service_postgres.rs, which runs this suite again), small templates
//! (300 tets); bounded fits with the default solver (admm).

#![cfg(all(feature = "service", feature = "tetgen"))]

#[path = "../common/mod.rs"]
pub(crate) mod common;
mod hardening;
pub(crate) mod harness;
mod preview;
mod schemathesis;

use common::spawn_server;
use fauna::mesh::io::{read_mesh_bytes, MeshFormat, ReadOptions};
use fauna::service::db::{self, jobs};
use fauna::service::store::sha256_hex;
use harness::*;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::process::{Command, Stdio};

#[test]
fn openapi_routes_are_the_routers_routes() {
    let doc = spec_doc();
    let mut spec = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in ["get", "post", "put", "patch", "delete"] {
            if item.get(method).is_some() {
                spec.insert((method.to_string(), path.clone()));
            }
        }
    }
    let served: BTreeSet<(String, String)> = fauna::service::api::route_list()
        .into_iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    let missing: Vec<_> = served.difference(&spec).collect();
    let extra: Vec<_> = spec.difference(&served).collect();
    assert!(
        missing.is_empty(),
        "served but not in openapi.yaml: {missing:?}"
    );
    assert!(
        extra.is_empty(),
        "in openapi.yaml but not served: {extra:?}"
    );
    // Every operation documents its answers, and every $ref resolves.
    let text = doc.to_string();
    for r in text.split("\"$ref\":\"").skip(1) {
        let pointer = r.split('"').next().unwrap();
        assert!(
            doc.pointer(pointer.trim_start_matches('#')).is_some(),
            "dangling {pointer}"
        );
    }
}

/// The limits and defaults that openapi.yaml and the web form state are the
/// library's own (`FitParams::validate`, `PrepareParams::validate`).
#[test]
fn openapi_and_the_web_form_state_the_librarys_limits() {
    use fauna::fit::{FitParams, MAX_ITERATIONS, MAX_STEPS};
    use fauna::prepare::{PrepareParams, MAX_TARGET_TETS, MIN_TARGET_TETS};
    let doc = spec_doc();
    let p = &doc["components"]["schemas"]["ParamsInput"]["properties"];
    let d = FitParams::default();
    assert_eq!(p["steps"]["minimum"], 1);
    assert_eq!(p["steps"]["maximum"], MAX_STEPS);
    assert_eq!(p["max_iter"]["minimum"], 1);
    assert_eq!(p["max_iter"]["maximum"], MAX_ITERATIONS);
    assert_eq!(p["tolerance"]["minimum"], 0);
    assert_eq!(p["uniform_max"]["exclusiveMinimum"], 1.01);
    for (field, default) in [
        ("eps", d.eps),
        ("lambda", d.lambda),
        ("eta_max", d.eta_max),
        ("eta_min", d.eta_min),
        ("tolerance", d.tolerance),
        ("uniform_max", d.uniform_max),
    ] {
        assert_eq!(p[field]["default"].as_f64(), Some(default), "{field}");
        if field != "tolerance" && field != "uniform_max" {
            assert_eq!(p[field]["exclusiveMinimum"], 0, "{field}");
        }
    }
    assert_eq!(p["steps"]["default"], d.steps);
    assert_eq!(p["max_iter"]["default"], d.max_iter);
    let upload = &doc["paths"]["/v1/templates"]["post"];
    let query = |name: &str| {
        let mut q = upload["parameters"].as_array().unwrap().iter();
        resolve(doc, &q.find(|q| q["name"] == name).unwrap()["schema"])
    };
    let target_tets = query("target_tets");
    assert_eq!(target_tets["minimum"], MIN_TARGET_TETS);
    assert_eq!(target_tets["maximum"], MAX_TARGET_TETS);
    assert_eq!(target_tets["default"], PrepareParams::default().target_tets);
    assert_eq!(query("seed")["maximum"], u64::MAX);
    let fields = &upload["requestBody"]["content"]["multipart/form-data"]["schema"]["properties"];
    for field in ["name", "target_tets", "seed", "format"] {
        assert_eq!(
            resolve(doc, &fields[field]),
            query(field),
            "the form's {field} is the query's"
        );
    }
    let image = &doc["components"]["schemas"]["Annotations"]["properties"]["images"]["items"];
    let clicks = &resolve(doc, image)["properties"]["clicks"];
    assert_eq!(clicks["minItems"], fauna::annotations::MIN_CLICKS);
    let preview = &doc["components"]["schemas"]["PreviewRequest"]["properties"]["image"];
    assert_eq!(
        preview["allOf"][1]["properties"]["clicks"]["maxItems"],
        fauna::preview::MAX_CLICKS
    );
    let form = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/web/ui/view-jobs.js"))
        .unwrap();
    for line in [
        format!(
            "['steps', {}, 'η steps', {{ min: 1, max: {MAX_STEPS}, step: 1 }},",
            d.steps
        ),
        format!(
            "['max_iter', {}, 'iterations per step', {{ min: 1, max: {MAX_ITERATIONS}, step: 1 }},",
            d.max_iter
        ),
        format!("['tolerance', {}, 'tolerance', {{ min: 0 }},", d.tolerance),
    ] {
        assert!(form.contains(&line), "web/ui/view-jobs.js lacks {line}");
    }
}

/// The whole flow: upload → annotate → fit → follow SSE → every result → prior → fit with it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_flow_from_upload_to_a_fit_with_a_stored_prior() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    // Multipart upload.
    let boundary = "fauna-test-boundary";
    let mut body = format!(
        "--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nquad\r\n\
         --{boundary}\r\nContent-Disposition: form-data; name=\"species\"\r\n\r\nquadruped\r\n\
         --{boundary}\r\nContent-Disposition: form-data; name=\"target_tets\"\r\n\r\n{TARGET_TETS}\r\n\
         --{boundary}\r\nContent-Disposition: form-data; name=\"mesh\"; filename=\"template.obj\"\r\n\
         Content-Type: application/octet-stream\r\n\r\n"
    )
    .into_bytes();
    body.extend_from_slice(&synth().1);
    body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
    let content_type = format!("multipart/form-data; boundary={boundary}");
    let r = api
        .send(
            Method::POST,
            "/v1/templates",
            &[("content-type", &content_type)],
            body,
        )
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let template = r.json();
    let tid = template["id"].as_i64().unwrap();
    let vertices = synth().0.template.mesh.positions.len();
    assert_eq!(template["surface_vertices"], vertices);
    assert_eq!(template["format"], "obj");
    let tets = template["tets"].as_u64().unwrap() as usize;
    assert!(tets > 100, "{template}");
    assert_eq!(
        r.header("location").unwrap(),
        format!("/v1/templates/{tid}")
    );
    assert_eq!(
        api.get(&format!("/v1/templates/{tid}")).await.json(),
        template
    );
    let listed = api.get("/v1/templates?species=quadruped").await.json();
    assert_eq!(listed["items"][0]["id"], tid);
    let glb = api.get(&format!("/v1/templates/{tid}/mesh.glb")).await;
    let mesh = read_mesh_bytes(&glb.body, MeshFormat::Glb, &ReadOptions::default()).unwrap();
    assert_eq!(mesh.mesh.positions.len(), vertices);
    let tetmesh = api
        .get(&format!("/v1/templates/{tid}/tetmesh"))
        .await
        .json();
    assert_eq!(tetmesh["tets"].as_array().unwrap().len(), tets);

    let set = api.annotate(tid, &[0, 1, 2]).await;
    let sets = api
        .get(&format!("/v1/templates/{tid}/annotations"))
        .await
        .json();
    assert_eq!(sets["items"][0]["images"], 3);
    let full = api
        .get(&format!("/v1/templates/{tid}/annotations/{set}"))
        .await
        .json();
    assert_eq!(full["annotations"], annotations(&[0, 1, 2]));

    // `proposed` with the default solver (admm)
    let (mode, params) = ("proposed", json!({ "steps": 2, "max_iter": 2 }));
    let job = api
        .submit(&json!({
            "template_id": tid, "annotation_set_id": set, "mode": mode, "params": params
        }))
        .await;
    let id = job["id"].as_i64().unwrap();
    assert_eq!(job["status"], "queued");
    let steps = job["progress"]["steps_total"].as_u64().unwrap() as usize;
    assert_eq!(steps, 2);

    let events = api.follow(id, None).await;
    let ids: Vec<i64> = events.iter().map(|e| e.0).collect();
    assert_eq!(ids, (1..=events.len() as i64).collect::<Vec<_>>());
    let states: Vec<&str> = events
        .iter()
        .filter(|e| e.1 == "state")
        .map(|e| e.2["status"].as_str().unwrap())
        .collect();
    assert_eq!(states, ["queued", "running", "succeeded"]);
    let progress_events = events.iter().filter(|e| e.1 == "progress").count();
    assert_eq!(progress_events, steps);
    // Resuming after event 2 gives exactly the rest.
    let resumed = api.follow(id, Some(2)).await;
    assert_eq!(resumed, events[2..].to_vec());

    let job = api.job(id).await;
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["attempt"], 1);
    assert_eq!(job["progress"]["steps_done"], steps);
    let progress = api.get(&format!("/v1/jobs/{id}/progress")).await.json();
    assert_eq!(progress["records"].as_array().unwrap().len(), steps);

    let index = api.get(&format!("/v1/jobs/{id}/results")).await.json();
    let names: BTreeSet<String> = index["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap().to_string())
        .collect();
    let mut expected: BTreeSet<String> = [
        "stiffness.json",
        "stiffness.glb",
        "cameras.json",
        "clicks.json",
        "progress.jsonl",
        "report.json",
    ]
    .map(String::from)
    .into();
    for image in ["img-000", "img-001", "img-002"] {
        for ext in ["glb", "obj", "tets.json"] {
            expected.insert(format!("{image}.{ext}"));
        }
    }
    assert_eq!(names, expected);
    for file in index["files"].as_array().unwrap() {
        let r = api.get(file["url"].as_str().unwrap()).await;
        assert_eq!(r.status, 200);
        assert_eq!(sha256_hex(&r.body), file["sha256"].as_str().unwrap());
        let name = file["name"].as_str().unwrap();
        if name.ends_with(".obj") {
            assert_eq!(obj_vertices(&r.body), vertices, "{name}");
        } else if name.ends_with(".glb") {
            let m = read_mesh_bytes(&r.body, MeshFormat::Glb, &ReadOptions::default()).unwrap();
            assert_eq!(m.mesh.positions.len(), vertices, "{name}");
        } else if name.ends_with(".tets.json") {
            let v: Value = serde_json::from_slice(&r.body).unwrap();
            assert_eq!(
                v["vertices"].as_array().unwrap().len(),
                tetmesh["vertices"].as_array().unwrap().len()
            );
        }
    }
    let stiffness: Value = serde_json::from_slice(
        &api.get(&format!("/v1/jobs/{id}/results/stiffness.json"))
            .await
            .body,
    )
    .unwrap();
    assert_eq!(stiffness["s"].as_array().unwrap().len(), tets);
    assert_eq!(stiffness["bound"].as_array().unwrap().len(), tets);
    let lines = api
        .get(&format!("/v1/jobs/{id}/results/progress.jsonl"))
        .await;
    assert_eq!(String::from_utf8_lossy(&lines.body).lines().count(), steps);
    let report: Value = serde_json::from_slice(
        &api.get(&format!("/v1/jobs/{id}/results/report.json"))
            .await
            .body,
    )
    .unwrap();
    assert_eq!(report["mode"], mode);
    assert_eq!(report["tets"], tets);
    let missing = api
        .get(&format!("/v1/jobs/{id}/results/../../fauna.db"))
        .await;
    assert_eq!(missing.status, 404);

    // ---- store the prior, fit a new image with it ----
    let r = api
        .post(
            "/v1/priors",
            &json!({ "job_id": id, "species": "quadruped", "name": "lab" }),
        )
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let prior = r.json();
    let pid = prior["id"].as_i64().unwrap();
    assert_eq!(prior["tets"], tets);
    assert_eq!(prior["template_id"], tid);
    let again = api
        .post(
            "/v1/priors",
            &json!({ "job_id": id, "species": "quadruped", "name": "lab" }),
        )
        .await;
    assert_eq!(again.status, 409);
    let priors = api.get("/v1/priors?species=quadruped").await.json();
    assert_eq!(priors["items"].as_array().unwrap().len(), 1);
    let file = api.get(&format!("/v1/priors/{pid}/stiffness.json")).await;
    assert_eq!(
        file.body,
        api.get(&format!("/v1/jobs/{id}/results/stiffness.json"))
            .await
            .body
    );

    let new_image = api.annotate(tid, &[3]).await;
    let fit = api
        .submit(&json!({
            "template_id": tid, "annotation_set_id": new_image, "mode": "prior",
            "prior_id": pid, "params": { "steps": 2, "max_iter": 2 }
        }))
        .await;
    let fid = fit["id"].as_i64().unwrap();
    let done = api.wait_for(fid, &["succeeded", "failed"]).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let index = api.get(&format!("/v1/jobs/{fid}/results")).await.json();
    assert!(index["files"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f["name"] == "img-003.glb"));
    let stiffness: Value = serde_json::from_slice(
        &api.get(&format!("/v1/jobs/{fid}/results/stiffness.json"))
            .await
            .body,
    )
    .unwrap();
    // The last step of the `prior` schedule is the prior's bounds (up to rounding).
    let prior_bounds = serde_json::from_slice::<Value>(&file.body).unwrap()["bound"].clone();
    let fitted = stiffness["bound"].as_array().unwrap();
    assert_eq!(fitted.len(), tets);
    for (a, b) in fitted.iter().zip(prior_bounds.as_array().unwrap()) {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b.max(1.01)).abs() < 1e-9, "{a} vs the prior's {b}");
    }
    assert_eq!(api.delete(&format!("/v1/priors/{pid}")).await.status, 204);
    server.stop().await;
}

/// The service's result files are the bytes `fauna fit` writes (the timings of
/// progress.jsonl and report.json aside).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn results_are_byte_identical_to_fauna_fit() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let id = api
        .submit(&json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded" }))
        .await["id"]
        .as_i64()
        .unwrap();
    assert_eq!(
        api.wait_for(id, &["succeeded", "failed"]).await["status"],
        "succeeded"
    );

    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("template.obj"), &synth().1).unwrap();
    std::fs::write(
        dir.path().join("annotations.json"),
        annotations(&[0, 1]).to_string(),
    )
    .unwrap();
    let out = dir.path().join("fit");
    let status = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["fit", "--mode", "unbounded", "--quiet", "--target-tets"])
        .arg(TARGET_TETS.to_string())
        .arg("--template")
        .arg(dir.path().join("template.obj"))
        .arg("--annotations")
        .arg(dir.path().join("annotations.json"))
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let index = api.get(&format!("/v1/jobs/{id}/results")).await.json();
    for file in index["files"].as_array().unwrap() {
        let name = file["name"].as_str().unwrap();
        if name == "progress.jsonl" || name == "report.json" {
            continue;
        }
        let served = api.get(file["url"].as_str().unwrap()).await.body;
        let written = std::fs::read(out.join(name)).unwrap();
        assert!(served == written, "{name} differs from fauna fit's");
    }
    server.stop().await;
}

/// A click on the wrong side of the animal is left out of the fit and
/// flagged in `clicks.json` (schema `Clicks`), counted in `report.json` and
/// the progress records; with `params.robust: false` every click counts.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_click_is_flagged_in_clicks_json() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    // the click of the first image farthest from the clicks' centroid,
    // moved to its mirror image through it: far across the animal
    let mut annotations = annotations(&[0, 1]);
    let clicks = annotations["images"][0]["clicks"].as_array_mut().unwrap();
    let pixel = |c: &Value| [c["x"].as_f64().unwrap(), c["y"].as_f64().unwrap()];
    let n = clicks.len() as f64;
    let [cx, cy] = clicks
        .iter()
        .map(pixel)
        .fold([0.0, 0.0], |[sx, sy], [x, y]| [sx + x / n, sy + y / n]);
    let far = |c: &Value| {
        let [x, y] = pixel(c);
        (x - cx).hypot(y - cy)
    };
    let wrong = (0..clicks.len())
        .max_by(|&a, &b| far(&clicks[a]).total_cmp(&far(&clicks[b])))
        .unwrap();
    let [x, y] = pixel(&clicks[wrong]);
    clicks[wrong]["x"] = json!(2.0 * cx - x);
    clicks[wrong]["y"] = json!(2.0 * cy - y);
    let r = api
        .post(&format!("/v1/templates/{tid}/annotations"), &annotations)
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let set = r.json()["id"].as_i64().unwrap();
    for robust in [true, false] {
        let params = json!({ "steps": 3, "max_iter": 3, "robust": robust });
        let id = api
            .submit(&json!({
                "template_id": tid, "annotation_set_id": set, "mode": "proposed", "params": params
            }))
            .await["id"]
            .as_i64()
            .unwrap();
        let job = api.wait_for(id, &["succeeded", "failed"]).await;
        assert_eq!(job["status"], "succeeded", "{job}");
        assert_eq!(job["params"]["robust"], robust);
        let base = format!("/v1/jobs/{id}/results");
        let clicks = api.get(&format!("{base}/clicks.json")).await.json();
        check_component("Clicks", &clicks);
        let report = api.get(&format!("{base}/report.json")).await.json();
        let flagged: Vec<Vec<u64>> = clicks["images"]
            .as_array()
            .unwrap()
            .iter()
            .map(|image| {
                image["clicks"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|c| c["suspect"] == true)
                    .map(|c| c["index"].as_u64().unwrap())
                    .collect()
            })
            .collect();
        let counts: Vec<usize> = flagged.iter().map(Vec::len).collect();
        assert_eq!(report["suspect_clicks"], json!(counts));
        let progress = api.get(&format!("/v1/jobs/{id}/progress")).await.json();
        let last = progress["records"]
            .as_array()
            .unwrap()
            .last()
            .unwrap()
            .clone();
        assert_eq!(last["suspect_clicks"], counts.iter().sum::<usize>());
        let weights: Vec<f64> = clicks["images"][0]["clicks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["weight"].as_f64().unwrap())
            .collect();
        if robust {
            // the wrong click, and only it, is left out and flagged
            assert_eq!(flagged, [vec![wrong as u64], vec![]], "{clicks}");
            for (k, &w) in weights.iter().enumerate() {
                assert_eq!(w, if k == wrong { 0.0 } else { 1.0 }, "{weights:?}");
            }
        } else {
            assert!(weights.iter().all(|&w| w == 1.0), "{weights:?}");
        }
    }
    server.stop().await;
}

/// A `fauna serve` child killed with SIGKILL mid-fit: after a restart the job
/// is requeued (attempt 2) and completes; what was stored before is intact.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_server_requeues_its_running_job_after_restart() {
    let dir = tempfile::tempdir().unwrap();
    let Some(db) = fresh_db(dir.path()).await else {
        return;
    };
    let data = dir.path().join("data").display().to_string();
    let spawn = || {
        let (child, base) = spawn_server(
            &[
                "serve",
                "--addr",
                "127.0.0.1:0",
                // On SQLite the restart recovers the job at once (the old
                // process is dead), and a long lease keeps a loaded
                // machine's late heartbeat from requeueing it a second
                // time. On PostgreSQL other processes may hold leases: the
                // job is requeued when its lease expires.
                "--lease-secs",
                if postgres() { "8" } else { "30" },
                "--db",
                &db,
                "--data-dir",
                &data,
            ],
            Stdio::null(),
        );
        let base = base.unwrap_or_else(|line| panic!("unexpected first line {line:?}"));
        (child, Api::new(&base))
    };
    let (mut first, api) = spawn();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1, 2]).await;
    let done = api
        .submit(&json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded" }))
        .await["id"]
        .as_i64()
        .unwrap();
    assert_eq!(
        api.wait_for(done, &["succeeded", "failed"]).await["status"],
        "succeeded"
    );
    let before = api.get(&format!("/v1/jobs/{done}/results")).await.json();
    let template_before = api.get(&format!("/v1/templates/{tid}")).await.json();
    // Long enough to be killed while it runs, short enough to finish after.
    let id = api.submit(&long_job(tid, set, 150)).await["id"]
        .as_i64()
        .unwrap();
    let running = api.wait_for(id, &["running", "succeeded"]).await;
    assert_eq!(
        running["status"], "running",
        "the fit ended before the kill"
    );
    first.kill().unwrap(); // SIGKILL
    first.wait().unwrap();

    let (mut second, api) = spawn();
    let events = api.follow(id, None).await;
    let states: Vec<(String, i64)> = events
        .iter()
        .filter(|e| e.1 == "state")
        .map(|e| {
            (
                e.2["status"].as_str().unwrap().to_string(),
                e.2["attempt"].as_i64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        states,
        [
            ("queued".to_string(), 0),
            ("running".to_string(), 1),
            ("queued".to_string(), 1),
            ("running".to_string(), 2),
            ("succeeded".to_string(), 2)
        ]
    );
    let job = api.job(id).await;
    assert_eq!(
        (job["status"].clone(), job["attempt"].clone()),
        (json!("succeeded"), json!(2))
    );
    assert!(api.get(&format!("/v1/jobs/{id}/results")).await.status == 200);
    // Nothing stored before the crash is lost or corrupted.
    assert_eq!(
        api.get(&format!("/v1/templates/{tid}")).await.json(),
        template_before
    );
    assert_eq!(
        api.get(&format!("/v1/jobs/{done}/results")).await.json(),
        before
    );
    for file in before["files"].as_array().unwrap() {
        let r = api.get(file["url"].as_str().unwrap()).await;
        assert_eq!(sha256_hex(&r.body), file["sha256"].as_str().unwrap());
    }
    let r = api.get("/readyz").await;
    assert_eq!(r.status, 200);
    second.kill().unwrap();
    second.wait().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queued_and_running_jobs_can_be_cancelled() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0]).await;
    let running = api.submit(&long_job(tid, set, 100_000)).await["id"]
        .as_i64()
        .unwrap();
    assert_eq!(
        api.wait_for(running, &["running"]).await["status"],
        "running"
    );
    let queued = api.submit(&long_job(tid, set, 100_000)).await["id"]
        .as_i64()
        .unwrap();

    // The template is in use.
    let r = api.delete(&format!("/v1/templates/{tid}")).await;
    assert_eq!(
        (r.status, r.json()["error"]["code"].clone()),
        (409, json!("template_in_use"))
    );

    let r = api
        .post(&format!("/v1/jobs/{queued}/cancel"), &json!({}))
        .await;
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["status"], "cancelled");
    assert_eq!(r.json()["attempt"], 0);

    let r = api
        .post(&format!("/v1/jobs/{running}/cancel"), &json!({}))
        .await;
    assert_eq!(r.status, 202);
    assert_eq!(r.json()["cancel_requested"], true);
    let events = api.follow(running, None).await;
    assert_eq!(events.last().unwrap().2["status"], "cancelled");
    let job = api.job(running).await;
    assert_eq!(job["status"], "cancelled");
    // a cancelled attempt keeps no files
    let attempts = server.dir.path().join(format!("data/jobs/{running}"));
    let left: Vec<_> = std::fs::read_dir(&attempts)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "{left:?}");

    for id in [queued, running] {
        let r = api.post(&format!("/v1/jobs/{id}/cancel"), &json!({})).await;
        assert_eq!(
            (r.status, r.json()["error"]["code"].clone()),
            (409, json!("job_finished"))
        );
        let r = api.get(&format!("/v1/jobs/{id}/results")).await;
        assert_eq!(
            (r.status, r.json()["error"]["code"].clone()),
            (409, json!("job_not_succeeded"))
        );
    }
    let cancelled = api.get("/v1/jobs?status=cancelled").await.json();
    assert_eq!(cancelled["items"].as_array().unwrap().len(), 2);
    // Nothing uses the template any more.
    assert_eq!(
        api.delete(&format!("/v1/templates/{tid}")).await.status,
        204
    );
    assert_eq!(api.get(&format!("/v1/jobs/{running}")).await.status, 404);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_concurrent_submissions_get_consistent_ids_and_states() {
    let Some(mut server) = TestServer::start(|c| c.workers = 2).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let body = json!({
        "template_id": tid, "annotation_set_id": set, "image_ids": ["img-001"], "mode": "unbounded",
        "params": { "max_iter": 2 }
    });
    let tasks: Vec<_> = (0..50)
        .map(|_| {
            let api = api.clone();
            let body = body.clone();
            tokio::spawn(async move { api.submit(&body).await })
        })
        .collect();
    let mut ids = BTreeSet::new();
    for t in tasks {
        let job = t.await.unwrap();
        assert_eq!(job["image_ids"], json!(["img-001"]));
        assert!(ids.insert(job["id"].as_i64().unwrap()), "duplicate id");
    }
    assert_eq!(ids.len(), 50);
    // Cancel half of them while the workers run the others.
    let cancels: Vec<_> = ids
        .iter()
        .copied()
        .filter(|id| id % 2 == 0)
        .map(|id| {
            let api = api.clone();
            tokio::spawn(async move {
                (
                    id,
                    api.post(&format!("/v1/jobs/{id}/cancel"), &json!({})).await,
                )
            })
        })
        .collect();
    for c in cancels {
        let (id, r) = c.await.unwrap();
        match r.status {
            200 => assert_eq!(r.json()["status"], "cancelled"),
            202 => assert_eq!(r.json()["status"], "running"),
            409 => assert_eq!(
                r.json()["error"]["details"]["status"],
                "succeeded",
                "job {id}"
            ),
            s => panic!("cancel of job {id} answered {s}"),
        }
    }
    let mut finals = Vec::new();
    for &id in &ids {
        let job = api
            .wait_for(id, &["succeeded", "cancelled", "failed"])
            .await;
        assert_ne!(job["status"], "failed", "{job}");
        if id % 2 == 1 {
            assert_eq!(job["status"], "succeeded");
        }
        // Every job's log starts queued and ends with its final state.
        let events = api.follow(id, None).await;
        assert_eq!(events[0].2["status"], "queued");
        assert_eq!(events.last().unwrap().2["status"], job["status"]);
        finals.push(job["status"].as_str().unwrap().to_string());
    }
    let listed = api.get("/v1/jobs?limit=1000").await.json();
    let listed_ids: BTreeSet<i64> = listed["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["id"].as_i64().unwrap())
        .collect();
    assert_eq!(listed_ids, ids);
    let page = api.get("/v1/jobs?limit=20").await.json();
    assert_eq!(page["items"].as_array().unwrap().len(), 20);
    let next = page["next_after"].as_i64().unwrap();
    let rest = api
        .get(&format!("/v1/jobs?limit=1000&after={next}"))
        .await
        .json();
    assert_eq!(rest["items"].as_array().unwrap().len(), 30);
    let metrics = String::from_utf8(api.get("/metrics").await.body).unwrap();
    let succeeded = finals.iter().filter(|s| *s == "succeeded").count();
    assert!(
        metrics.contains(&format!("fauna_jobs{{state=\"succeeded\"}} {succeeded}")),
        "{metrics}"
    );
    assert!(metrics.contains(&format!(
        "fauna_jobs{{state=\"cancelled\"}} {}",
        50 - succeeded
    )));
    assert!(metrics.contains(
        "fauna_http_requests_total{method=\"POST\",route=\"/v1/jobs\",status=\"202\"} 50"
    ));
    assert!(metrics.contains("fauna_fit_seconds_count "));
    server.stop().await;
}

fn code(r: &fauna::service::client::Reply) -> (u16, String) {
    (
        r.status,
        r.json()["error"]["code"].as_str().unwrap_or("").to_string(),
    )
}

/// Sends `request` as raw bytes (hyper's client refuses to write what these
/// tests send) and reads the answer until the server closes the connection.
async fn raw(addr: std::net::SocketAddr, request: &[u8]) -> (u16, String) {
    use std::io::{Read, Write};
    let request = request.to_vec();
    let answer = tokio::task::spawn_blocking(move || {
        let mut stream = std::net::TcpStream::connect(addr).unwrap();
        // The server may answer and close before it has read all of a long request.
        let _ = stream.write_all(&request);
        let mut answer = Vec::new();
        let _ = stream.read_to_end(&mut answer);
        answer
    })
    .await
    .unwrap();
    let answer = String::from_utf8_lossy(&answer);
    let (head, body) = answer.split_once("\r\n\r\n").unwrap_or((&answer, ""));
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: application/json"),
        "{head}"
    );
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let json: Value = serde_json::from_str(body).unwrap_or(Value::Null);
    let code = json["error"]["code"].as_str().unwrap_or("").to_string();
    (status, code)
}

/// Each bad input gets its status and error code, and the database is unchanged.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_its_status_and_code_and_changes_nothing() {
    let write = "write-token-0123456789";
    let read = "read-token-0123456789";
    let tokens =
        fauna::service::auth::Tokens::parse(&format!("write {write}\nread {read}\n")).unwrap();
    let Some(mut server) = TestServer::start(|c| {
        c.tokens = Some(tokens);
        c.max_upload_bytes = 2 << 20;
        c.max_json_bytes = 256 << 10;
    })
    .await
    else {
        return;
    };
    let anon = server.api.clone();
    let api = anon.with_token(write);
    let reader = anon.with_token(read);
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0]).await;
    let done = api
        .submit(&json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded" }))
        .await["id"]
        .as_i64()
        .unwrap();
    assert_eq!(
        api.wait_for(done, &["succeeded", "failed"]).await["status"],
        "succeeded"
    );
    let snapshot = db_snapshot(&server).await;

    let obj = |text: &str| text.as_bytes().to_vec();
    let upload = |api: &Api, ct: &'static str, body: Vec<u8>| {
        let api = api.clone();
        async move {
            api.send(
                Method::POST,
                "/v1/templates?target_tets=300",
                &[("content-type", ct)],
                body,
            )
            .await
        }
    };
    type Case = (&'static str, (u16, String), (u16, &'static str));
    let mut cases: Vec<Case> = Vec::new();
    let mut case = |name: &'static str, got: (u16, String), want: (u16, &'static str)| {
        cases.push((name, got, want))
    };
    // Tokens.
    case(
        "no token",
        code(&anon.get("/v1/jobs").await),
        (401, "unauthorized"),
    );
    case(
        "invalid token",
        code(&anon.with_token("not-a-token-at-all").get("/v1/jobs").await),
        (401, "invalid_token"),
    );
    case(
        "the scheme's name in lower case (RFC 9110 §11.1)",
        code(
            &anon
                .send(
                    Method::GET,
                    "/v1/priors",
                    &[("authorization", &format!("bearer {read}"))],
                    Vec::new(),
                )
                .await,
        ),
        (200, ""),
    );
    case(
        "read token writing",
        code(
            &reader
                .post(&format!("/v1/jobs/{done}/cancel"), &json!({}))
                .await,
        ),
        (403, "forbidden"),
    );
    case(
        "read token uploading",
        code(&upload(&reader, "model/obj", synth().1.clone()).await),
        (403, "forbidden"),
    );
    assert_eq!(reader.get(&format!("/v1/jobs/{done}")).await.status, 200);
    assert_eq!(anon.get("/healthz").await.status, 200);
    // Bodies.
    case(
        "malformed json",
        code(
            &api.send(
                Method::POST,
                "/v1/jobs",
                &[("content-type", "application/json")],
                obj("{\"template_id\": "),
            )
            .await,
        ),
        (400, "malformed_json"),
    );
    case(
        "json of the wrong shape",
        code(&api.post("/v1/jobs", &json!({ "template_id": "one" })).await),
        (422, "invalid_body"),
    );
    case(
        "unknown field",
        code(
            &api.post(
                "/v1/jobs",
                &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "colour": 1 }),
            )
            .await,
        ),
        (422, "invalid_body"),
    );
    case(
        "wrong content type for json",
        code(
            &api.send(
                Method::POST,
                "/v1/jobs",
                &[("content-type", "text/plain")],
                obj("{}"),
            )
            .await,
        ),
        (415, "unsupported_media_type"),
    );
    case(
        "wrong content type for a mesh",
        code(&upload(&api, "application/json", obj("{}")).await),
        (415, "unsupported_media_type"),
    );
    case(
        "oversize upload",
        code(
            &api.send_oversize(
                Method::POST,
                "/v1/templates?target_tets=300",
                &[("content-type", "model/obj")],
                vec![b'#'; 3 << 20],
            )
            .await,
        ),
        (413, "payload_too_large"),
    );
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.resize(3 << 20, 0);
    case(
        "oversize photo (was text/plain)",
        code(
            &api.send_oversize(
                Method::POST,
                &format!("/v1/templates/{tid}/annotations/{set}/photos/img-000"),
                &[("content-type", "image/png")],
                png,
            )
            .await,
        ),
        (413, "payload_too_large"),
    );
    let mut big = annotations(&[0]);
    big["images"][0]["id"] = json!("x".repeat(300 << 10));
    case(
        "oversize json",
        code(
            &api.send_oversize(
                Method::POST,
                &format!("/v1/templates/{tid}/annotations"),
                &[("content-type", "application/json")],
                big.to_string().into_bytes(),
            )
            .await,
        ),
        (413, "payload_too_large"),
    );
    case(
        "empty mesh",
        code(&upload(&api, "model/obj", Vec::new()).await),
        (422, "invalid_mesh"),
    );
    case(
        "non-manifold mesh",
        code(
            &upload(
                &api,
                "model/obj",
                obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 0 -1 0\nf 1 2 3\nf 1 2 4\nf 1 2 5\n"),
            )
            .await,
        ),
        (422, "invalid_mesh"),
    );
    case(
        "mesh of no known format",
        code(&upload(&api, "application/octet-stream", obj("hello")).await),
        (422, "invalid_format"),
    );
    // Clicks.
    let mut out_of_range = annotations(&[0]);
    out_of_range["images"][0]["clicks"][3]["vertex"] = json!(10_000_000);
    let r = api
        .post(&format!("/v1/templates/{tid}/annotations"), &out_of_range)
        .await;
    let issues = r.json()["error"]["details"]["issues"].clone();
    assert_eq!(issues[0]["image"], "img-000");
    assert_eq!(issues[0]["click"], 3);
    case("click out of range", code(&r), (422, "invalid_annotations"));
    let mut outside = annotations(&[0]);
    outside["images"][0]["clicks"][0] =
        json!({ "face": 0, "bary": [-0.5, 1.0, 0.5], "x": 10.0, "y": 10.0 });
    case(
        "a click outside its face (bary sums to 1)",
        code(
            &api.post(&format!("/v1/templates/{tid}/annotations"), &outside)
                .await,
        ),
        (422, "invalid_annotations"),
    );
    let mut few = annotations(&[0]);
    few["images"][0]["clicks"]
        .as_array_mut()
        .unwrap()
        .truncate(5);
    case(
        "too few clicks",
        code(
            &api.post(&format!("/v1/templates/{tid}/annotations"), &few)
                .await,
        ),
        (422, "invalid_annotations"),
    );
    // Unknown ids.
    case(
        "unknown template",
        code(&api.get("/v1/templates/999").await),
        (404, "not_found"),
    );
    case(
        "unknown job",
        code(&api.get("/v1/jobs/999").await),
        (404, "not_found"),
    );
    case(
        "unknown job events",
        code(&api.get("/v1/jobs/999/events").await),
        (404, "not_found"),
    );
    case(
        "unknown prior",
        code(&api.get("/v1/priors/999").await),
        (404, "not_found"),
    );
    case(
        "unknown route",
        code(&api.get("/v1/nothing").await),
        (404, "not_found"),
    );
    case(
        "id not a number",
        code(&api.get("/v1/jobs/abc").await),
        (400, "invalid_path"),
    );
    case(
        "method not allowed",
        code(&api.send(Method::PUT, "/v1/jobs", &[], Vec::new()).await),
        (405, "method_not_allowed"),
    );
    case(
        "job on an unknown template",
        code(
            &api.post(
                "/v1/jobs",
                &json!({ "template_id": 999, "annotation_set_id": set, "mode": "unbounded" }),
            )
            .await,
        ),
        (404, "not_found"),
    );
    case(
        "job with an unknown mode",
        code(
            &api.post(
                "/v1/jobs",
                &json!({ "template_id": tid, "annotation_set_id": set, "mode": "wobbly" }),
            )
            .await,
        ),
        (422, "invalid_mode"),
    );
    case(
        "job with an unknown solver",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "uniform", "solver": "magic" })).await),
        (422, "invalid_solver"),
    );
    case(
        "unbounded job with a solver it would not use",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "solver": "admm" })).await),
        (422, "invalid_solver"),
    );
    case(
        "job with eta_min above eta_max",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "proposed", "params": { "eta_min": 0.6, "eta_max": 0.5 } })).await),
        (422, "invalid_params"),
    );
    case(
        "job naming an image twice",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "image_ids": ["img-000", "img-000"] })).await),
        (422, "duplicate_image_ids"),
    );
    case(
        "job with a negative eps",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "params": { "eps": -1.0 } })).await),
        (422, "invalid_params"),
    );
    let robust_yes = api
        .post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "params": { "robust": "yes" } }))
        .await;
    assert!(
        (400..500).contains(&robust_yes.status)
            && robust_yes.json()["error"]["message"]
                .as_str()
                .unwrap()
                .contains("robust"),
        "params.robust must be a boolean: {}",
        String::from_utf8_lossy(&robust_yes.body)
    );
    case(
        "job with unknown images",
        code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "unbounded", "image_ids": ["nope"] })).await),
        (422, "invalid_image_ids"),
    );
    case(
        "prior from an unbounded job",
        code(
            &api.post(
                "/v1/priors",
                &json!({ "job_id": done, "species": "cat", "name": "x" }),
            )
            .await,
        ),
        (422, "not_a_proposed_job"),
    );
    case(
        "cancel a finished job",
        code(
            &api.post(&format!("/v1/jobs/{done}/cancel"), &json!({}))
                .await,
        ),
        (409, "job_finished"),
    );
    case(
        "bad Last-Event-ID",
        code(
            &api.send(
                Method::GET,
                &format!("/v1/jobs/{done}/events"),
                &[("last-event-id", "x")],
                Vec::new(),
            )
            .await,
        ),
        (400, "invalid_header"),
    );
    // Requests hyper answers itself, before any route (were empty bodies).
    let addr = server.addr();
    let long = format!(
        "GET /v1/jobs?q={} HTTP/1.1\r\nhost: x\r\n\r\n",
        "x".repeat(100 << 10)
    );
    case(
        "a 100 KB query string",
        raw(addr, long.as_bytes()).await,
        (414, "uri_too_long"),
    );
    let big = format!(
        "GET /healthz HTTP/1.1\r\nhost: x\r\nx-big: {}\r\n\r\n",
        "x".repeat(3 << 20)
    );
    case(
        "a 3 MB header",
        raw(addr, big.as_bytes()).await,
        (431, "headers_too_large"),
    );
    case(
        "not HTTP at all",
        raw(addr, b"HELLO THERE\r\n\r\n").await,
        (400, "malformed"),
    );
    if cfg!(not(feature = "sdp")) {
        case(
            "the sdp solver in a build without it",
            code(&api.post("/v1/jobs", &json!({ "template_id": tid, "annotation_set_id": set, "mode": "proposed", "solver": "sdp" })).await),
            (422, "solver_unavailable"),
        );
    }
    // None of the refused requests above wrote anything.
    assert_eq!(db_snapshot(&server).await, snapshot);
    {
        // ---- a prior may not be used on another template ----
        let proposed = api
            .submit(
                &json!({ "template_id": tid, "annotation_set_id": set, "mode": "proposed",
                "params": { "steps": 1, "max_iter": 1 } }),
            )
            .await["id"]
            .as_i64()
            .unwrap();
        assert_eq!(
            api.wait_for(proposed, &["succeeded", "failed"]).await["status"],
            "succeeded"
        );
        let pid = api
            .post(
                "/v1/priors",
                &json!({ "job_id": proposed, "species": "quadruped", "name": "p" }),
            )
            .await
            .json()["id"]
            .as_i64()
            .unwrap();
        let other = api.upload_template("other", 250).await["id"]
            .as_i64()
            .unwrap();
        let other_set = api.annotate(other, &[0]).await;
        let snapshot = db_snapshot(&server).await;
        let r = api
            .post(
                "/v1/jobs",
                &json!({ "template_id": other, "annotation_set_id": other_set,
                "mode": "prior", "prior_id": pid }),
            )
            .await;
        assert_eq!(code(&r), (422, "prior_mismatch".to_string()));
        let r = api
            .post(
                "/v1/jobs",
                &json!({ "template_id": other, "annotation_set_id": set, "mode": "unbounded" }),
            )
            .await;
        assert_eq!(code(&r), (422, "annotation_set_mismatch".to_string()));
        assert_eq!(db_snapshot(&server).await, snapshot);
    }
    let wrong: Vec<_> = cases
        .iter()
        .filter(|(_, got, want)| (got.0, got.1.as_str()) != *want)
        .collect();
    assert!(wrong.is_empty(), "wrong answers: {wrong:#?}");
    server.stop().await;
}

/// Sends each request on one kept-alive connection and reads each answer's
/// head (and its body, by its length): the heads, lowercased.
fn heads_on_one_connection(addr: std::net::SocketAddr, requests: &[Vec<u8>]) -> Vec<String> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    let mut heads = Vec::new();
    for request in requests {
        if stream.write_all(request).is_err() {
            break;
        }
        let mut buffer = Vec::new();
        let mut byte = [0u8; 1];
        while !buffer.ends_with(b"\r\n\r\n") && stream.read(&mut byte).unwrap_or(0) == 1 {
            buffer.push(byte[0]);
        }
        if buffer.is_empty() {
            break;
        }
        let head = String::from_utf8_lossy(&buffer).to_ascii_lowercase();
        let length = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length: "))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0);
        let mut body = vec![0u8; length];
        let _ = stream.read_exact(&mut body);
        heads.push(head);
    }
    heads
}

/// An answer given without reading its request's body tells the client to
/// close the connection (the server closes it): a client that kept it would
/// lose its next request. One that read its body keeps the connection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_answer_to_an_unread_body_closes_its_connection() {
    let tokens = fauna::service::auth::Tokens::parse(
        "write write-token-0123456789\nread read-token-0123456789\n",
    )
    .unwrap();
    let Some(mut server) = TestServer::start(|c| c.tokens = Some(tokens)).await else {
        return;
    };
    let addr = server.addr();
    let request = |method: &str, path: &str, token: &str, body: &str| {
        format!(
            "{method} {path} HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {token}\r\n\
             content-type: application/json\r\ncontent-length: {}\r\n\r\n{body}",
            body.len()
        )
        .into_bytes()
    };
    let upload = "v 0 0 0\n".repeat(2000);
    let heads = tokio::task::spawn_blocking(move || {
        heads_on_one_connection(
            addr,
            &[
                // read to its end: a 422 on a job that names no template
                request("POST", "/v1/jobs", "write-token-0123456789", "{}"),
                request("GET", "/healthz", "read-token-0123456789", ""),
                // refused before its body is read
                request("POST", "/v1/templates", "read-token-0123456789", &upload),
                request("GET", "/healthz", "read-token-0123456789", ""),
            ],
        )
    })
    .await
    .unwrap();
    let status = |head: &String| head.split(' ').nth(1).unwrap_or("").to_string();
    assert_eq!(
        heads.iter().map(status).collect::<Vec<_>>(),
        ["422", "200", "403"],
        "the last request is not answered: {heads:#?}"
    );
    assert!(!heads[0].contains("connection: close"), "{}", heads[0]);
    assert!(!heads[1].contains("connection: close"), "{}", heads[1]);
    assert!(heads[2].contains("connection: close"), "{}", heads[2]);
    server.stop().await;
}

/// A fresh database ([`fresh_db`]) with a template, an annotation set and
/// `jobs` queued jobs of `max_attempts` attempts (their ids).
async fn queue(
    dir: &std::path::Path,
    jobs: usize,
    max_attempts: i64,
) -> Option<(db::Db, Vec<i64>)> {
    let location = fresh_db(dir).await?;
    let db = db::Db::open(&db::Location::parse(&location), 2)
        .await
        .unwrap();
    let mut tx = db.write().await.unwrap();
    let template = db::templates::TemplateRow {
        id: 0,
        name: "t".into(),
        species: None,
        format: "obj".into(),
        target_tets: 300,
        seed: 1,
        surface_vertices: 3,
        surface_faces: 1,
        tet_vertices: 4,
        tets: 1,
        report: "{}".into(),
        dir: "templates/1".into(),
        mesh_file: "mesh.obj".into(),
        mesh_sha256: String::new(),
        created_at: 0,
    };
    let tid = db::templates::insert(&mut tx, &template).await.unwrap();
    let set = db::annotation_sets::insert(&mut tx, tid, None, 1, 6, "{}")
        .await
        .unwrap();
    let job = jobs::NewJob {
        template_id: tid,
        annotation_set_id: set,
        image_ids: None,
        mode: fauna::fit::Mode::Unbounded,
        solver: fauna::solve::SolverKind::Sdp,
        params: fauna::fit::FitParams::default(),
        prior_id: None,
        max_attempts,
    };
    let mut ids = Vec::new();
    for _ in 0..jobs {
        ids.push(jobs::insert(&mut tx, &job).await.unwrap().id);
    }
    tx.commit().await.unwrap();
    Some((db, ids))
}

/// Claims at once (PostgreSQL's run them side by side) take different jobs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_claims_take_different_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let Some((db, ids)) = queue(dir.path(), 4, 1).await else {
        return;
    };
    let claims = futures_util::future::join_all(
        (0..6).map(|i| jobs::claim(&db, if i % 2 == 0 { "a" } else { "b" }, 60_000)),
    )
    .await;
    let mut claimed: Vec<(i64, i64)> = claims
        .into_iter()
        .filter_map(|c| c.unwrap().map(|c| (c.job_id, c.attempt)))
        .collect();
    claimed.sort();
    assert_eq!(claimed, ids.iter().map(|&id| (id, 1)).collect::<Vec<_>>());
    db.close().await;
}

/// Stale attempts, the reaper and max_attempts, on the queue's statements.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_attempt_cannot_write_and_lost_jobs_fail_after_max_attempts() {
    let dir = tempfile::tempdir().unwrap();
    let Some((db, ids)) = queue(dir.path(), 1, 2).await else {
        return;
    };
    let job_id = ids[0];
    // A lease that is already over: the worker "died".
    let first = jobs::claim(&db, "a", -1).await.unwrap().unwrap();
    assert_eq!(first.attempt, 1);
    assert!(
        jobs::claim(&db, "b", -1).await.unwrap().is_none(),
        "claimed twice"
    );
    assert_eq!(
        jobs::reap(&db, false).await.unwrap(),
        vec![(job_id, jobs::JobStatus::Queued)]
    );
    let second = jobs::claim(&db, "b", 60_000).await.unwrap().unwrap();
    assert_eq!(second.attempt, 2);
    let record = json!({ "step": 1 });
    assert!(!jobs::record_progress(&db, first, 1, &record).await.unwrap());
    assert_eq!(
        jobs::heartbeat(&db, first, 60_000).await.unwrap(),
        jobs::Beat::Lost
    );
    assert!(!jobs::finish(&db, first, &jobs::Outcome::Cancelled)
        .await
        .unwrap());
    assert_eq!(
        jobs::heartbeat(&db, second, -1).await.unwrap(),
        jobs::Beat::Held { cancel: false }
    );
    assert!(jobs::record_progress(&db, second, 1, &record)
        .await
        .unwrap());
    let row = jobs::get(&db, job_id).await.unwrap().unwrap();
    assert_eq!((row.status, row.attempt), (jobs::JobStatus::Running, 2));
    assert_eq!(jobs::progress(&db, &row).await.unwrap(), vec![record]);
    // The second lease expired too: that was the last attempt.
    assert_eq!(
        jobs::reap(&db, false).await.unwrap(),
        vec![(job_id, jobs::JobStatus::Failed)]
    );
    let row = jobs::get(&db, job_id).await.unwrap().unwrap();
    assert_eq!(row.status, jobs::JobStatus::Failed);
    assert!(row.error.unwrap().contains("attempt 2 of 2"));
    assert!(!jobs::finish(&db, second, &jobs::Outcome::Cancelled)
        .await
        .unwrap());
    db.close().await;
}

/// Shutdown stops a running fit at its next iteration and gives the job back
/// to the queue; the next server runs it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn graceful_shutdown_releases_the_running_job() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0]).await;
    let id = api.submit(&long_job(tid, set, 100_000)).await["id"]
        .as_i64()
        .unwrap();
    api.wait_for(id, &["running"]).await;
    server.stop().await;
    let db = server.open_db().await;
    let row = jobs::get(&db, id).await.unwrap().unwrap();
    assert_eq!((row.status, row.attempt), (jobs::JobStatus::Queued, 1));
    assert!(row.lease_owner.is_none());
    db.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probes_cors_compression_and_the_spec_are_served() {
    let Some(mut server) =
        TestServer::start(|c| c.cors_origins = vec!["https://lab.example".into()]).await
    else {
        return;
    };
    let api = server.api.clone();
    assert_eq!(api.get("/healthz").await.json()["status"], "ok");
    assert_eq!(api.get("/readyz").await.json()["status"], "ready");
    let metrics = String::from_utf8(api.get("/metrics").await.body).unwrap();
    assert!(
        metrics.contains("fauna_jobs{state=\"queued\"} 0"),
        "{metrics}"
    );
    let spec = api.get("/openapi.yaml").await;
    assert_eq!(
        spec.body,
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap()
    );
    let gz = api
        .send(
            Method::GET,
            "/openapi.yaml",
            &[("accept-encoding", "gzip")],
            Vec::new(),
        )
        .await;
    assert_eq!(gz.header("content-encoding"), Some("gzip"));
    let preflight = api
        .client
        .send(
            Method::OPTIONS,
            "/v1/jobs",
            &[
                ("origin", "https://lab.example"),
                ("access-control-request-method", "POST"),
                (
                    "access-control-request-headers",
                    "authorization,content-type",
                ),
            ],
            Vec::new(),
        )
        .await
        .unwrap();
    assert_eq!(
        preflight.header("access-control-allow-origin"),
        Some("https://lab.example")
    );
    let other = api
        .send(
            Method::GET,
            "/v1/jobs",
            &[("origin", "https://elsewhere.example")],
            Vec::new(),
        )
        .await;
    assert!(other.header("access-control-allow-origin").is_none());
    server.stop().await;
}

/// The web UI: index.html at `/`, its modules and styles under `/ui/`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_web_ui_is_served_with_its_content_types() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let index = api.get("/").await;
    assert_eq!(
        index.header("content-type"),
        Some("text/html; charset=utf-8")
    );
    assert!(String::from_utf8_lossy(&index.body).contains("ui/main.js"));
    let main = api.get("/ui/main.js").await;
    assert_eq!(
        (main.status, main.header("content-type")),
        (200, Some("text/javascript; charset=utf-8"))
    );
    let css = api.get("/ui/style.css").await;
    assert_eq!(css.header("content-type"), Some("text/css; charset=utf-8"));
    assert_eq!(
        code(&api.get("/ui/missing.js").await),
        (404, "not_found".into())
    );
    server.stop().await;
}

/// Photos of a set's images: stored, served with their type, replaced,
/// listed with the set, refused when not a photo of one of its images, and
/// deleted with the template.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn photos_of_annotated_images_are_stored_and_served() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("photos", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let set = api.annotate(tid, &[0]).await;
    let photo = |image: &str| format!("/v1/templates/{tid}/annotations/{set}/photos/{image}");
    let put = |path: String, content_type: &'static str, body: &[u8]| {
        let api = api.clone();
        let body = body.to_vec();
        async move {
            api.send(Method::POST, &path, &[("content-type", content_type)], body)
                .await
        }
    };
    let png = b"\x89PNG\r\n\x1a\nfirst".to_vec();
    let r = put(photo("img-000"), "image/png", &png).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["sha256"], sha256_hex(&png));
    let got = api.get(&photo("img-000")).await;
    assert_eq!(
        (got.status, got.header("content-type")),
        (200, Some("image/png"))
    );
    assert_eq!(got.body, png);
    let full = api
        .get(&format!("/v1/templates/{tid}/annotations/{set}"))
        .await
        .json();
    assert_eq!(full["photos"], json!(["img-000"]));
    let jpeg = b"\xff\xd8\xff\xe0second".to_vec();
    assert_eq!(put(photo("img-000"), "image/jpeg", &jpeg).await.status, 201);
    let got = api.get(&photo("img-000")).await;
    assert_eq!(got.header("content-type"), Some("image/jpeg"));
    assert_eq!(got.body, jpeg);
    let stored = server.stored(&format!("templates/{tid}/photos")).await;
    assert_eq!(
        stored.len(),
        1,
        "the replaced photo's file is removed: {stored:?}"
    );

    assert_eq!(
        code(&put(photo("img-009"), "image/png", &png).await),
        (404, "not_found".into())
    );
    assert_eq!(
        code(&put(photo("img-000"), "text/plain", b"hello").await),
        (415, "unsupported_media_type".into())
    );
    assert_eq!(
        code(&put(photo("img-000"), "image/png", &jpeg).await),
        (422, "invalid_photo".into())
    );
    assert_eq!(
        code(&api.get(&photo("img-009")).await),
        (404, "not_found".into())
    );
    let other = format!("/v1/templates/{tid}/annotations/{}/photos/img-000", set + 1);
    assert_eq!(code(&api.get(&other).await), (404, "not_found".into()));
    assert_eq!(
        api.get(&photo("img-000")).await.body,
        jpeg,
        "refused uploads change nothing"
    );

    assert_eq!(
        api.delete(&format!("/v1/templates/{tid}")).await.status,
        204
    );
    assert_eq!(api.get(&photo("img-000")).await.status, 404);
    server.stop().await;
}

/// A seed is a u64 (`seed=18446744073709551615` used to come back as -1).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_seed_above_two_to_the_63_round_trips() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let r = api
        .send(
            Method::POST,
            &format!("/v1/templates?name=s&target_tets=300&seed={}", u64::MAX),
            &[("content-type", "model/obj")],
            synth().1.clone(),
        )
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["seed"].as_u64(), Some(u64::MAX));
    let id = r.json()["id"].as_i64().unwrap();
    let shown = api.get(&format!("/v1/templates/{id}")).await;
    assert_eq!(shown.json()["seed"].as_u64(), Some(u64::MAX));
    server.stop().await;
}

/// Integers as JSON Schema reads them (`3.0` is 3; openapi.yaml's
/// `integer`), and names of 1 to 200 characters, not bytes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whole_numbers_are_integers_and_names_count_characters() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("t", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let mut a = annotations(&[0, 1]);
    let vertex = a["images"][0]["clicks"][0]["vertex"].as_u64().unwrap();
    a["version"] = json!(1.0);
    a["images"][0]["clicks"][0]["vertex"] = json!(vertex as f64);
    let r = api
        .post(&format!("/v1/templates/{tid}/annotations"), &a)
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let set = r.json()["id"].as_i64().unwrap();
    let stored = api
        .get(&format!("/v1/templates/{tid}/annotations/{set}"))
        .await
        .json();
    assert_eq!(
        stored["annotations"]["images"][0]["clicks"][0]["vertex"],
        json!(vertex)
    );
    let job = |max_attempts: Value| {
        json!({ "template_id": tid as f64, "annotation_set_id": set, "mode": "unbounded",
                "params": { "max_iter": 2.0 }, "max_attempts": max_attempts })
    };
    let queued = api.submit(&job(json!(2.0))).await;
    assert_eq!(
        (&queued["max_attempts"], &queued["params"]["max_iter"]),
        (&json!(2), &json!(2))
    );
    for bad in [json!(2.5), json!(1e300), json!(-9.3e18)] {
        assert_eq!(
            code(&api.post("/v1/jobs", &job(bad)).await),
            (422, "invalid_body".into())
        );
    }
    let prior = |name: String| json!({ "job_id": 999, "species": "s", "name": name });
    // 200 two-byte characters pass the check and find no job; 201 do not.
    assert_eq!(
        code(&api.post("/v1/priors", &prior("é".repeat(200))).await),
        (404, "not_found".into())
    );
    assert_eq!(
        code(&api.post("/v1/priors", &prior("é".repeat(201))).await),
        (422, "invalid_field".into())
    );
    server.stop().await;
}

/// One rule for a fit's parameters: `fauna fit` and `POST /v1/jobs`
/// refuse the same values with the same message.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_and_the_api_refuse_the_same_parameters_alike() {
    let Some(mut server) = TestServer::start(|_| {}).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("t", 300).await["id"].as_i64().unwrap();
    let set = api.annotate(tid, &[0, 1]).await;
    let cases = [
        ("eps", json!(-1.0), "-1"),
        ("lambda", json!(0.0), "0"),
        ("steps", json!(0), "0"),
        ("steps", json!(1001), "1001"),
        ("max_iter", json!(100_001), "100001"),
        ("tolerance", json!(-0.5), "-0.5"),
        ("uniform_max", json!(1.0), "1"),
    ];
    for (field, value, text) in cases {
        let reply = api
            .post(
                "/v1/jobs",
                &json!({ "template_id": tid, "annotation_set_id": set, "mode": "uniform",
                         "params": { field: value } }),
            )
            .await;
        assert_eq!(reply.status, 422, "{field} = {value}");
        let body = reply.json();
        assert_eq!(body["error"]["code"], "invalid_params");
        assert_eq!(body["error"]["details"]["field"], format!("params.{field}"));
        let message = body["error"]["message"].as_str().unwrap().to_string();
        assert!(
            message.starts_with(&format!("{field} must be ")),
            "{message}"
        );
        let flag = format!("--{}={text}", field.replace('_', "-"));
        let cli = common::fauna(&[
            "fit",
            "--template",
            "absent.obj",
            "--annotations",
            "absent.json",
            "--mode",
            "uniform",
            "--out",
            "absent-out",
            &flag,
        ]);
        let stderr = String::from_utf8_lossy(&cli.stderr);
        assert_eq!(cli.status.code(), Some(1), "{flag}: {stderr}");
        assert!(
            stderr.contains(&message),
            "{flag}: {stderr} lacks {message:?}"
        );
    }
    assert!(!std::path::Path::new("absent-out").exists());
    server.stop().await;
}

#[test]
fn serve_refuses_a_public_address_without_tokens() {
    let out = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["serve", "--addr", "0.0.0.0:0", "--db"])
        .arg(std::env::temp_dir().join("fauna-never.db"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("loopback"), "{stderr}");
}

#[test]
fn serve_names_a_database_server_it_cannot_reach() {
    let out = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["serve", "--addr", "127.0.0.1:0", "--db"])
        .arg("postgres://fauna:secret@127.0.0.1:1/fauna")
        .arg("--data-dir")
        .arg(std::env::temp_dir().join("fauna-never-data"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("opening the database postgres://fauna:***@127.0.0.1:1/fauna"),
        "{stderr}"
    );
    assert!(!stderr.contains("secret"), "{stderr}");
}

/// A bucket that does not answer stops the server at start, named.
#[test]
fn serve_names_a_store_it_cannot_reach() {
    let out = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["serve", "--addr", "127.0.0.1:0", "--store", "s3://fauna/x"])
        .arg("--db")
        .arg(std::env::temp_dir().join("fauna-never-store.db"))
        .arg("--data-dir")
        .arg(std::env::temp_dir().join("fauna-never-data"))
        .env("AWS_ENDPOINT_URL", "http://127.0.0.1:1")
        .env("AWS_ALLOW_HTTP", "true")
        .env("AWS_REGION", "us-east-1")
        .env("AWS_ACCESS_KEY_ID", "fauna")
        .env("AWS_SECRET_ACCESS_KEY", "fauna-secret")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("opening the store s3://fauna/x"),
        "{stderr}"
    );
    assert!(!stderr.contains("fauna-secret"), "{stderr}");
    let out = Command::new(env!("CARGO_BIN_EXE_fauna"))
        .args(["serve", "--store", "gs://fauna"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not a store fauna knows"), "{stderr}");
}

/// A SQLite file belongs to one `fauna serve`: neither a worker process nor
/// an API without workers can use it.
#[test]
fn workers_in_other_processes_refuse_a_sqlite_file() {
    let db = std::env::temp_dir().join("fauna-never.db");
    for (args, message) in [
        (
            &["worker"][..],
            "fauna worker needs a database that several processes share",
        ),
        (
            &["serve", "--addr", "127.0.0.1:0", "--workers", "0"][..],
            "--workers 0 needs a database that `fauna worker` processes can share",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_fauna"))
            .args(args)
            .arg("--db")
            .arg(&db)
            .arg("--data-dir")
            .arg(std::env::temp_dir().join("fauna-never-data"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
    }
    assert!(!db.exists(), "the refused database was created");
}

#[test]
#[should_panic(expected = "does not match")]
fn the_spec_check_catches_an_answer_that_breaks_its_schema() {
    let mut headers = axum::http::HeaderMap::new();
    headers.insert("content-type", "application/json".parse().unwrap());
    let reply = fauna::service::client::Reply {
        status: 200,
        headers,
        body: br#"{"id": "seven", "status": "queued"}"#.to_vec(),
    };
    check_against_spec(&Method::GET, "/v1/jobs/7", &reply);
}
