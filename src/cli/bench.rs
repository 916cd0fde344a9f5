//! `fauna bench …`: timings printed as figures (no timed tests).

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use fauna::mesh::io::{read_mesh, ReadOptions};
use fauna::mesh::SurfaceMesh;
use fauna::prepare::{prepare, PrepareParams};
use fauna::synth::{generate, SynthParams};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time `prepare` (tet mesh + MLS embedding) on the synthetic template and
    /// on the Sumner cat reference mesh when the data directory has it.
    Prepare(PrepareBench),
}

#[derive(Debug, Args)]
pub struct PrepareBench {
    /// Directory holding sumner-cat-poses.tgz (skipped with a message if absent).
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// Runs per mesh; the median is reported.
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    #[arg(long, default_value_t = 1500)]
    target_tets: usize,
}

pub fn run(command: BenchCommand) -> Result<()> {
    match command {
        BenchCommand::Prepare(args) => bench_prepare(&args),
    }
}

fn bench_prepare(args: &PrepareBench) -> Result<()> {
    let mut meshes: Vec<(String, SurfaceMesh)> = vec![(
        "synthetic".into(),
        generate(&SynthParams::default())?.template.mesh,
    )];
    match sumner_cat(&args.data) {
        Ok(cat) => meshes.push(("sumner-cat".into(), cat)),
        Err(e) => println!("skipping the Sumner cat: {e:#}"),
    }
    let params = PrepareParams {
        target_tets: args.target_tets,
        ..PrepareParams::default()
    };
    println!(
        "{:<12} {:>8} {:>6} {:>8} {:>10} {:>10}",
        "mesh", "vertices", "tets", "cond", "median s", "max s"
    );
    for (name, mesh) in meshes {
        let mut seconds = Vec::new();
        let mut last = None;
        for _ in 0..args.repeat.max(1) {
            let start = Instant::now();
            last = Some(prepare(&mesh, None, &params, Vec::new())?);
            seconds.push(start.elapsed().as_secs_f64());
        }
        seconds.sort_by(f64::total_cmp);
        let r = &last.expect("at least one run").report;
        println!(
            "{:<12} {:>8} {:>6} {:>8.1} {:>10.3} {:>10.3}",
            name,
            r.surface_vertices,
            r.tets,
            r.max_rest_condition,
            seconds[seconds.len() / 2],
            seconds[seconds.len() - 1]
        );
    }
    Ok(())
}

/// The Sumner cat reference mesh, unpacked from the data directory's archive
/// into a temporary directory with the system `tar`.
fn sumner_cat(data: &Path) -> Result<SurfaceMesh> {
    let archive = data.join("sumner-cat-poses.tgz");
    if !archive.is_file() {
        bail!("{} not found", archive.display());
    }
    let dir = std::env::temp_dir().join(format!("fauna-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let status = std::process::Command::new("tar")
        .arg("xzf")
        .arg(&archive)
        .arg("-C")
        .arg(&dir)
        .status()
        .context("running tar")?;
    if !status.success() {
        bail!("tar could not unpack {}", archive.display());
    }
    let mesh = read_mesh(
        &dir.join("cat-poses/cat-reference.obj"),
        &ReadOptions::default(),
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(mesh?.mesh)
}
