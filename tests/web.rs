//! The web UI end to end in headless Chromium (web/e2e/walkthrough.mjs,
//! Playwright): a real `fauna serve` on loopback with a fresh database, a
//! write token and a `fauna synth` dataset; Annotate's preview fits
//! (`POST /v1/templates/{id}/preview`) and the fitted meshes laid over the
//! photos included. Skipped, saying so, when Chromium or the e2e
//! packages (`npm ci` in web/e2e) are absent.

#![cfg(all(feature = "service", feature = "tetgen"))]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

const FAUNA: &str = env!("CARGO_BIN_EXE_fauna");

/// Kills the server when the test ends, passed or not.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_web_ui_goes_from_a_template_to_a_stored_prior_in_chromium() {
    let e2e = Path::new(env!("CARGO_MANIFEST_DIR")).join("web/e2e");
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let missing: Vec<String> = [
        (Path::new(&chromium).to_path_buf(), "chromium"),
        (
            e2e.join("node_modules/playwright-core"),
            "playwright-core (npm ci in web/e2e)",
        ),
        (
            e2e.join("node_modules/axe-core"),
            "axe-core (npm ci in web/e2e)",
        ),
    ]
    .into_iter()
    .filter(|(path, _)| !path.exists())
    .map(|(_, what)| what.to_string())
    .collect();
    if !missing.is_empty() || Command::new("node").arg("--version").output().is_err() {
        eprintln!(
            "skipping the web e2e test: no {} or node",
            missing.join(", ")
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("synth");
    let status = Command::new(FAUNA)
        .args(["synth", "--images", "2", "--out"])
        .arg(&synth)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    // The page must send the token it is given with every request.
    let token = "web-e2e-write-token-0123";
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, format!("write {token}\n")).unwrap();
    let mut server = Server(
        Command::new(FAUNA)
            .args(["serve", "--addr", "127.0.0.1:0", "--token-file"])
            .arg(&tokens)
            .arg("--db")
            .arg(dir.path().join("fauna.db"))
            .arg("--data-dir")
            .arg(dir.path().join("data"))
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut lines = BufReader::new(server.0.stdout.take().unwrap()).lines();
    let url = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|line| line.split("listening on ").nth(1).map(str::to_string))
        .expect("fauna serve printed its address");
    // Keep reading the server's stdout so that it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let status = Command::new("node")
        .arg(e2e.join("run.mjs"))
        .arg(&url)
        .arg(&synth)
        .arg(token)
        .env("CHROMIUM", &chromium)
        .status()
        .unwrap();
    assert!(status.success(), "the web e2e walkthrough failed");
}
