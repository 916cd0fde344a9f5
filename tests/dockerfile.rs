//! The Dockerfile cannot be built here (no Docker engine), so this checks
//! what it relies on without one: the build stage copies every path the
//! crate embeds, asks for features that exist and a committed lock file, and
//! the runtime stage's ENTRYPOINT, run as it is written (with its /data and
//! token paths moved to a temporary directory and its port to a free one),
//! starts the server and answers the HEALTHCHECK's request with 200.

mod common;

use common::{moved_from_container, spawn_server};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Component, Path, PathBuf};
use std::process::Stdio;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Dockerfile's instructions, continuation lines joined, comments dropped.
fn instructions() -> Vec<String> {
    let text = std::fs::read_to_string(root().join("Dockerfile")).expect("a Dockerfile");
    let mut out = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('#') || (line.is_empty() && current.is_empty()) {
            continue;
        }
        match line.strip_suffix('\\') {
            Some(head) => {
                current.push_str(head);
                current.push(' ');
            }
            None => {
                current.push_str(line);
                out.push(std::mem::take(&mut current));
            }
        }
    }
    out
}

/// The instructions of stage `index` (0: the build stage).
fn stage(index: usize) -> Vec<String> {
    let all = instructions();
    let starts: Vec<usize> = (0..all.len())
        .filter(|&k| all[k].starts_with("FROM "))
        .collect();
    let end = starts.get(index + 1).copied().unwrap_or(all.len());
    all[starts[index]..end].to_vec()
}

/// `path` relative to the repository, `..` resolved.
fn normalise(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

/// The paths, relative to the repository, of every `include_str!` and
/// `include_bytes!` literal in `src/` (for `concat!`, its leading literal).
fn embedded_paths() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&path).unwrap();
                for macro_name in ["include_str!(", "include_bytes!("] {
                    for (at, _) in text.match_indices(macro_name) {
                        let rest = &text[at..];
                        let Some(open) = rest.find('"') else { continue };
                        let literal = &rest[open + 1..];
                        let literal = &literal[..literal.find('"').unwrap()];
                        let file = path.strip_prefix(root()).unwrap();
                        out.push(normalise(&file.parent().unwrap().join(literal)));
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    walk(&root().join("src"), &mut out);
    out
}

#[test]
fn the_build_stage_copies_what_the_build_embeds() {
    let build = stage(0);
    let mut copied = Vec::new();
    for line in build.iter().filter(|l| l.starts_with("COPY ")) {
        let words: Vec<&str> = line.split_whitespace().skip(1).collect();
        assert!(!words[0].starts_with("--from"), "{line}");
        for source in &words[..words.len() - 1] {
            assert!(
                root().join(source).exists(),
                "the Dockerfile copies {source}, which is not in the repository"
            );
            copied.push(PathBuf::from(source));
        }
    }
    let embedded = embedded_paths();
    assert!(
        embedded.iter().any(|p| p.starts_with("migrations")),
        "the scan found the migrations: {embedded:?}"
    );
    for path in &embedded {
        assert!(
            copied.iter().any(|c| path.starts_with(c)),
            "src/ embeds {}, which the build stage does not COPY",
            path.display()
        );
    }
    let run = build
        .iter()
        .find(|l| l.contains("cargo build"))
        .expect("a cargo build");
    assert!(run.contains("--locked") && root().join("Cargo.lock").exists());
    let manifest = std::fs::read_to_string(root().join("Cargo.toml")).unwrap();
    let words: Vec<&str> = run.split_whitespace().collect();
    for pair in words.windows(2).filter(|w| w[0] == "--features") {
        for feature in pair[1].split(',') {
            assert!(
                manifest.contains(&format!("\n{feature} = [")),
                "the Dockerfile builds feature {feature}, which Cargo.toml lacks"
            );
        }
    }
}

#[cfg(feature = "service")]
#[test]
fn the_entrypoint_starts_and_answers_the_healthcheck() {
    let runtime = stage(1);
    let entry = runtime
        .iter()
        .find_map(|l| l.strip_prefix("ENTRYPOINT "))
        .expect("an ENTRYPOINT");
    let args: Vec<String> = serde_json::from_str(entry).expect("ENTRYPOINT in exec form");
    assert_eq!(args[0], "fauna");
    let health = runtime
        .iter()
        .find(|l| l.starts_with("HEALTHCHECK"))
        .expect("a HEALTHCHECK");
    let url = health
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .expect("the HEALTHCHECK requests a URL");
    let (authority, path) = url["http://".len()..].split_once('/').unwrap();
    let port = authority.rsplit(':').next().unwrap();
    assert!(
        args.iter().any(|a| a.ends_with(&format!(":{port}"))),
        "the server listens where the HEALTHCHECK asks"
    );
    assert!(runtime.iter().any(|l| l == &format!("EXPOSE {port}")));
    assert!(
        runtime.iter().any(|l| l.contains("\"/data\"")),
        "a /data volume"
    );

    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(
        &tokens,
        "read a-read-token-of-some-length\nwrite a-write-token-of-some-length\n",
    )
    .unwrap();
    let moved: Vec<String> = args[1..]
        .iter()
        .map(|a| {
            if a.ends_with(&format!(":{port}")) {
                "127.0.0.1:0".to_string()
            } else {
                moved_from_container(a, dir.path(), &tokens)
            }
        })
        .collect();
    let (mut server, base) = spawn_server(&moved, Stdio::piped());
    let reply = base
        .as_deref()
        .ok()
        .and_then(|base| base.strip_prefix("http://"))
        .and_then(|addr| TcpStream::connect(addr).ok())
        .map(|mut stream| {
            write!(
                stream,
                "GET /{path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
            )
            .unwrap();
            let mut reply = String::new();
            stream.read_to_string(&mut reply).unwrap();
            reply
        });
    let _ = server.kill();
    let mut stderr = String::new();
    let _ = server.stderr.take().unwrap().read_to_string(&mut stderr);
    let _ = server.wait();
    let reply = reply.unwrap_or_else(|| panic!("the server did not start ({base:?}): {stderr}"));
    assert!(
        reply.starts_with("HTTP/1.1 200"),
        "GET /{path}: {}",
        reply.lines().next().unwrap_or("")
    );
    assert!(
        dir.path().join("fauna.db").exists(),
        "the database is on the volume"
    );
}
