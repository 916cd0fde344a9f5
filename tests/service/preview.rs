//! `POST /v1/templates/{id}/preview` (issue 21): a read token's live fit of
//! one image, its refinements by token, the template's newest prior, a
//! moved click, and bad input.

use super::harness::*;
use base64::Engine;
use fauna::mesh::Vec3;
use serde_json::{json, Value};

/// The deformed surface of a preview's answer.
fn surface(preview: &Value) -> Vec<Vec3> {
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(preview["surface"]["positions"].as_str().unwrap())
        .unwrap();
    let floats: Vec<f64> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
        .collect();
    floats
        .chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect()
}

/// The pixel of `x` under the answer's camera.
fn project(preview: &Value, x: &Vec3) -> [f64; 2] {
    let camera: fauna::camera::WeakPerspective =
        serde_json::from_value(preview["camera"].clone()).unwrap();
    camera.project(x)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_read_token_previews_one_image_and_gets_bad_input_named() {
    let (write, read) = ("write-token-0123456789", "read-token-0123456789");
    let tokens =
        fauna::service::auth::Tokens::parse(&format!("write {write}\nread {read}\n")).unwrap();
    let Some(mut server) = TestServer::start(|c| c.tokens = Some(tokens)).await else {
        return;
    };
    let api = server.api.with_token(write);
    let reader = server.api.with_token(read);
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let path = format!("/v1/templates/{tid}/preview");
    let image = annotations(&[0])["images"][0].clone();

    // cold: the fixed bound, every vertex of the template, clicks fitted
    let r = reader.post(&path, &json!({ "image": image })).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let cold = r.json();
    assert_eq!(cold["prior_id"], Value::Null);
    assert_eq!(cold["bound"], 2.0);
    let template = &synth().0.template.mesh;
    let positions = surface(&cold);
    assert_eq!(positions.len(), template.positions.len());
    assert_eq!(cold["surface"]["vertices"], positions.len());
    let clicks = cold["clicks"].as_array().unwrap();
    assert_eq!(clicks.len(), image["clicks"].as_array().unwrap().len());
    // exact clicks of a posed animal: the bent surface meets them
    let rmse = cold["reprojection_rmse_px"].as_f64().unwrap();
    assert!(rmse < 3.0, "reprojection RMSE {rmse} px");
    assert!(clicks.iter().all(|c| c["suspect"] == false), "{clicks:?}");
    // the verdicts are the answer's own surface under its own camera
    for (click, sent) in clicks.iter().zip(image["clicks"].as_array().unwrap()) {
        if let Some(v) = sent["vertex"].as_u64() {
            let [u, w] = project(&cold, &positions[v as usize]);
            let fitted = [
                click["fitted_x"].as_f64().unwrap(),
                click["fitted_y"].as_f64().unwrap(),
            ];
            assert!((u - fitted[0]).abs() < 1e-2 && (w - fitted[1]).abs() < 1e-2);
        }
    }

    // the same image with one click moved: the fit follows it
    let mut moved = image.clone();
    moved["clicks"][0]["x"] = json!(moved["clicks"][0]["x"].as_f64().unwrap() + 4.0);
    let r = reader.post(&path, &json!({ "image": moved })).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let moved_px = r.json()["clicks"][0]["fitted_x"].as_f64().unwrap();
    assert_ne!(moved_px, clicks[0]["fitted_x"].as_f64().unwrap());
    // without a token, a preview starts from rest: the same clicks, the same answer
    let again = reader.post(&path, &json!({ "image": image })).await.json();
    assert_eq!(again["surface"], cold["surface"]);
    assert_eq!(
        (&again["refinements"], &again["converged"]),
        (&json!(0), &json!(false))
    );
    assert_ne!(again["token"], cold["token"]);
    let mut answered = 3;

    // the same clicks with the token: that fit refined, until it converges
    let token = cold["token"].as_str().unwrap().to_string();
    let mut refined = cold.clone();
    for k in 1..=8 {
        let r = reader
            .post(&path, &json!({ "image": image, "token": token }))
            .await;
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let next = r.json();
        answered += 1;
        assert_eq!(next["token"], token.as_str());
        if refined["converged"] == true {
            // refining a converged fit answers it as it is
            assert_eq!(next["refinements"], refined["refinements"]);
            assert_eq!(next["surface"], refined["surface"]);
            break;
        }
        assert_eq!(next["refinements"], k);
        refined = next;
    }
    assert_eq!(refined["converged"], true, "{}", refined["refinements"]);
    assert_ne!(refined["surface"], cold["surface"]);
    let rmse = refined["reprojection_rmse_px"].as_f64().unwrap();
    assert!(rmse < 3.0, "refined reprojection RMSE {rmse} px");
    // other clicks with it: a preview from rest, under a new token, and the
    // old token is gone
    let r = reader
        .post(&path, &json!({ "image": moved, "token": token }))
        .await
        .json();
    assert_eq!(r["refinements"], 0);
    assert_eq!(r["clicks"][0]["fitted_x"].as_f64().unwrap(), moved_px);
    assert_ne!(r["token"], token.as_str());
    // a token this server does not hold is no error: a preview from rest
    for token in [token.as_str(), "a warm start"] {
        let r = reader
            .post(&path, &json!({ "image": image, "token": token }))
            .await;
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.json()["refinements"], 0);
        assert_eq!(r.json()["surface"], cold["surface"]);
    }
    answered += 3;

    // bad input, each named
    let code = |r: &fauna::service::client::Reply| {
        (
            r.status,
            r.json()["error"]["code"].as_str().unwrap_or("").to_string(),
        )
    };
    let mut few = image.clone();
    few["clicks"] = json!(image["clicks"].as_array().unwrap()[..5]);
    let mut many = image.clone();
    many["clicks"] = json!(vec![image["clicks"][0].clone(); 501]);
    let cases = [
        (json!({ "image": few }), 422, "invalid_annotations"),
        (json!({ "image": many }), 422, "invalid_annotations"),
        (json!({ "image": image, "token": 7 }), 422, "invalid_body"),
        (json!({ "image": image, "prior_id": 999 }), 404, "not_found"),
        (json!({ "clicks": [] }), 422, "invalid_body"),
    ];
    for (body, status, expected) in cases {
        let r = reader.post(&path, &body).await;
        assert_eq!(code(&r), (status, expected.to_string()), "{body}");
    }
    let r = reader
        .post("/v1/templates/999/preview", &json!({ "image": image }))
        .await;
    assert_eq!(code(&r), (404, "not_found".to_string()));
    let r = server.api.post(&path, &json!({ "image": image })).await;
    assert_eq!(r.status, 401);

    // with a stored prior, the template's newest is the default
    let set = api.annotate(tid, &[1, 2]).await;
    let job = api
        .submit(&json!({
            "template_id": tid, "annotation_set_id": set, "mode": "proposed",
            "params": { "steps": 2, "max_iter": 2 }
        }))
        .await;
    let job = job["id"].as_i64().unwrap();
    assert_eq!(
        api.wait_for(job, &["succeeded"]).await["status"],
        "succeeded"
    );
    let r = api
        .post(
            "/v1/priors",
            &json!({ "job_id": job, "species": "quadruped", "name": "preview" }),
        )
        .await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let pid = r.json()["id"].as_i64().unwrap();
    let r = reader.post(&path, &json!({ "image": image })).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let with_prior = r.json();
    assert_eq!(with_prior["prior_id"], pid);
    assert_eq!(with_prior["bound"], Value::Null);
    let named = reader
        .post(&path, &json!({ "image": image, "prior_id": pid }))
        .await
        .json();
    assert_eq!(named["surface"], with_prior["surface"]);
    // a preview's outcomes are counted
    let metrics = String::from_utf8(server.api.get("/metrics").await.body).unwrap();
    answered += 2;
    assert!(
        metrics.contains(&format!(
            "fauna_previews_total{{outcome=\"answered\"}} {answered}"
        )),
        "{answered} answered: {metrics}"
    );
    server.stop().await;
}

/// `/metrics`' line `name value`, as a number (0 when absent).
async fn metric(api: &Api, name: &str) -> f64 {
    let text = String::from_utf8(api.get("/metrics").await.body).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or(0.0)
}

/// Polls `/metrics` until `name` reads `value`.
async fn wait_for_metric(api: &Api, name: &str, value: f64) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while metric(api, name).await != value {
        assert!(
            std::time::Instant::now() < deadline,
            "{name} is not {value} after 120 s"
        );
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_preview_whose_client_leaves_stops() {
    use tokio::io::AsyncWriteExt;
    let Some(mut server) = TestServer::start(|c| c.preview_threads = 1).await else {
        return;
    };
    let api = server.api.clone();
    let tid = api.upload_template("quad", TARGET_TETS).await["id"]
        .as_i64()
        .unwrap();
    let path = format!("/v1/templates/{tid}/preview");
    // the most clicks a preview takes (the image's, repeated a pixel apart):
    // a preview that runs for seconds
    let image = annotations(&[0])["images"][0].clone();
    let mut slow = image.clone();
    let clicks = image["clicks"].as_array().unwrap();
    slow["clicks"] = (0..fauna::preview::MAX_CLICKS)
        .map(|k| {
            let mut click = clicks[k % clicks.len()].clone();
            click["x"] = json!(click["x"].as_f64().unwrap() + (k / clicks.len()) as f64 * 0.1);
            click
        })
        .collect();
    let body = serde_json::to_vec(&json!({ "image": slow })).unwrap();
    let addr = server.addr();
    let mut client = tokio::net::TcpStream::connect(addr).await.unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n\r\n",
        body.len()
    );
    client.write_all(head.as_bytes()).await.unwrap();
    client.write_all(&body).await.unwrap();
    wait_for_metric(&api, "fauna_previews_running", 1.0).await;
    // the client goes away mid-fit: the fit stops, and its thread is free
    drop(client);
    wait_for_metric(&api, "fauna_previews_running", 0.0).await;
    assert_eq!(
        metric(&api, "fauna_previews_total{outcome=\"cancelled\"}").await,
        1.0
    );
    assert_eq!(
        metric(&api, "fauna_previews_total{outcome=\"answered\"}").await,
        0.0
    );
    let r = api.post(&path, &json!({ "image": image })).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    server.stop().await;
}
