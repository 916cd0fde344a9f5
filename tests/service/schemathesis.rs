//! Schemathesis (PyPI; `.ci/run` installs the version it pins) against a
//! live server with a write token: every operation of openapi.yaml, with
//! requests in and out of its schemas and every check (`--checks all`), must
//! find nothing. `schemathesis.toml` says what the spec cannot.

use super::harness::TestServer;
use fauna::service::auth::Tokens;
use std::process::Command;

/// Cases per operation and the seed: a bounded run that repeats itself.
const MAX_EXAMPLES: &str = "50";
const SEED: &str = "1";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_no_request_or_answer_outside_the_spec() {
    if Command::new("schemathesis")
        .arg("--version")
        .output()
        .is_err()
    {
        assert!(
            std::env::var("FAUNA_REQUIRE_SCHEMATHESIS").as_deref() != Ok("1"),
            "FAUNA_REQUIRE_SCHEMATHESIS=1, but schemathesis is not on the PATH"
        );
        eprintln!("skipping: schemathesis is not installed (pip install schemathesis)");
        return;
    }
    let token = "schemathesis-write-token";
    let tokens = Tokens::parse(&format!("write {token}")).unwrap();
    let Some(mut server) = TestServer::start(|c| c.tokens = Some(tokens)).await else {
        return;
    };
    let root = env!("CARGO_MANIFEST_DIR");
    let base = format!("http://{}", server.addr());
    // Hypothesis keeps its files in the working directory.
    let scratch = tempfile::tempdir().unwrap();
    let mut command = Command::new("schemathesis");
    command
        .current_dir(scratch.path())
        .arg("--config-file")
        .arg(format!("{root}/schemathesis.toml"))
        .arg("--no-color")
        .arg("run")
        .arg(format!("{root}/openapi.yaml"))
        .args(["--url", &base, "--checks", "all"])
        .args(["--header", &format!("Authorization: Bearer {token}")])
        .args(["--max-examples", MAX_EXAMPLES, "--seed", SEED])
        .args(["--generation-database", "none"]);
    let out = tokio::task::spawn_blocking(move || command.output())
        .await
        .unwrap()
        .expect("schemathesis runs");
    let report = String::from_utf8_lossy(&out.stdout);
    let summary: Vec<&str> = report
        .lines()
        .skip_while(|l| !l.contains("SUMMARY"))
        .collect();
    eprintln!("{}", summary.join("\n"));
    assert!(
        out.status.success(),
        "schemathesis failed:\n{report}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    server.stop().await;
}
