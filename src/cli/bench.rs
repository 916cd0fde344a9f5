//! `fauna bench …`: timings printed as figures (no timed tests).

use super::experiment::load_set;
use super::in_child_mesher;
use super::sumner_cat::sumner_cat;
use anyhow::Result;
use clap::{Args, Subcommand};
use fauna::experiment::{make_views, Protocol};
use fauna::fit::{fit, solver_for, FitJob, FitParams, FitResult, Mode, StopReason};
use fauna::mesh::SurfaceMesh;
use fauna::prepare::{prepare, Mesher, PrepareParams};
use fauna::solve::SolverKind;
use fauna::synth::{generate, SynthParams};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time `prepare` (tet mesh + MLS embedding) on the synthetic template and
    /// on the Sumner cat reference mesh when the data directory has it.
    Prepare(PrepareBench),
    /// Time a fit of the synthetic animal: wall time, peak memory, and the
    /// convex solves (count, iterations, seconds each).
    Fit(FitBench),
    /// The same fit with the sdp and admm solvers: energies, the distance
    /// between their surfaces, timings (needs the `sdp` feature).
    #[cfg(feature = "sdp")]
    Compare(super::bench_compare::CompareBench),
    /// Latency of `GET /v1/jobs/{id}` under concurrent clients while fits
    /// run, and job submissions per second, on an in-process server.
    #[cfg(feature = "service")]
    Serve(super::bench_serve::ServeBench),
    /// A real `fauna serve` under 200 clients mixing reads, uploads,
    /// submissions, cancels and bad requests while fits run (~10 minutes):
    /// unexpected answers, latency, the server's memory, a clean stop.
    #[cfg(feature = "service")]
    Soak(super::bench_soak::SoakBench),
    /// The live preview as an annotator meets it, on an in-process server
    /// with training fits running: latency from request to response, and
    /// how far the preview lies from the full `prior` fit.
    #[cfg(feature = "service")]
    Preview(super::bench_preview::PreviewBench),
    /// The job queue with 1, 2 and 3 workers on SQLite and PostgreSQL:
    /// jobs per hour, claim latency, API latency while the workers are busy.
    #[cfg(feature = "service")]
    Queue(super::bench_queue::QueueBench),
}

#[derive(Debug, Args)]
pub struct FitBench {
    /// Annotated synthetic images.
    #[arg(long, default_value_t = 1)]
    images: usize,
    /// Fit the views of a pose set instead of the synthetic animal: a
    /// directory holding `template.obj` and `gt/*.obj` (as `fauna experiment
    /// table1 --set` reads it), `--views` random views of every pose with
    /// Table 1's clicks (35 per view, seed 1).
    #[arg(long, conflicts_with = "images")]
    set: Option<PathBuf>,
    /// Views per pose of `--set`.
    #[arg(long, default_value_t = 2, requires = "set")]
    views: usize,
    /// `prior` uses a constant prior bound of 1.3 on every tet.
    #[arg(long, default_value = "prior")]
    mode: Mode,
    #[arg(long, default_value_t = 1500)]
    target_tets: usize,
    #[arg(long, default_value_t = 10)]
    steps: usize,
    #[arg(long, default_value_t = 10)]
    max_iter: usize,
    /// The convex solver of the bounded modes.
    #[arg(long, default_value = "admm")]
    solver: SolverKind,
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
        BenchCommand::Fit(args) => bench_fit(&args),
        #[cfg(feature = "sdp")]
        BenchCommand::Compare(args) => super::bench_compare::run(&args),
        #[cfg(feature = "service")]
        BenchCommand::Serve(args) => super::bench_serve::run(&args),
        #[cfg(feature = "service")]
        BenchCommand::Soak(args) => super::bench_soak::run(&args),
        #[cfg(feature = "service")]
        BenchCommand::Preview(args) => super::bench_preview::run(&args),
        #[cfg(feature = "service")]
        BenchCommand::Queue(args) => super::bench_queue::run(&args),
    }
}

fn bench_prepare(args: &PrepareBench) -> Result<()> {
    let mut meshes: Vec<(String, SurfaceMesh)> = vec![(
        "synthetic".into(),
        generate(&SynthParams::default())?.template.mesh,
    )];
    match sumner_cat(&args.data) {
        Ok((cat, _)) => meshes.push(("sumner-cat".into(), cat)),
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
            last = Some(prepare(
                &mesh,
                None,
                &params,
                Mesher::InProcess,
                Vec::new(),
            )?);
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

fn bench_fit(args: &FitBench) -> Result<()> {
    let params = PrepareParams {
        target_tets: args.target_tets,
        ..PrepareParams::default()
    };
    let (mesh, annotations) = match &args.set {
        None => {
            let data = generate(&SynthParams {
                images: args.images,
                ..SynthParams::default()
            })?;
            (data.template.mesh, data.annotations)
        }
        Some(dir) => {
            let set = load_set(dir)?;
            let protocol = Protocol {
                views: args.views,
                ..Protocol::default()
            };
            let views = make_views(&set, &protocol)?;
            (set.template, views.annotations)
        }
    };
    let prepare_with = |mesher: Mesher| prepare(&mesh, None, &params, mesher, Vec::new());
    // a set's template may be any mesh: TetGen runs in a child process
    let template = match &args.set {
        None => prepare_with(Mesher::InProcess),
        Some(_) => in_child_mesher(prepare_with),
    }?;
    let images = annotations.images.len();
    let prior = vec![1.3; template.tets.tets.len()];
    let fit_params = FitParams {
        steps: args.steps,
        max_iter: args.max_iter,
        ..FitParams::default()
    };
    let job = FitJob {
        template: &template,
        annotations: &annotations,
        mode: args.mode,
        prior: (args.mode == Mode::Prior).then_some(&prior[..]),
        params: &fit_params,
    };
    let mut solver = solver_for(args.mode, Some(args.solver))?;
    let name = solver.name();
    let start = Instant::now();
    let result = fit(
        &job,
        solver.as_mut(),
        &mut |r| {
            eprintln!(
                "step {}/{}: {} iterations, {:.1} s, {}",
                r.step, r.of, r.iterations, r.seconds, r.solver_status
            )
        },
        &AtomicBool::new(false),
    )?;
    let wall = start.elapsed().as_secs_f64();
    let solves = &result.solves;
    let seconds: Vec<f64> = solves.iter().map(|s| s.seconds).collect();
    let iterations: Vec<usize> = solves.iter().map(|s| s.iterations).collect();
    println!(
        "fit {} × {} tets ({} surface vertices), mode {}, solver {name}: {:.1} s wall, peak memory {}, {} solves, {:.2} s per solve (max {:.2}), {:.1} solver iterations per solve (max {}), final energy {:.8}, max distortion / bound {:.6}",
        images,
        template.tets.tets.len(),
        template.surface.positions.len(),
        args.mode,
        wall,
        peak_memory().map_or("unknown".into(), |kb| format!("{:.0} MB", kb as f64 / 1024.0)),
        solves.len(),
        seconds.iter().sum::<f64>() / seconds.len().max(1) as f64,
        seconds.iter().copied().fold(0.0, f64::max),
        iterations.iter().sum::<usize>() as f64 / iterations.len().max(1) as f64,
        iterations.iter().copied().max().unwrap_or(0),
        result.energy.total,
        result.records.last().map_or(f64::NAN, |r| r.max_distortion_over_bound),
    );
    println!("{}", loop_counts(&result));
    Ok(())
}

/// The outer loop's work, independent of the machine's load: the outer
/// iterations of each schedule step of the fit (`*` marks a step that
/// ended at `max_iter`), the steps that converged, and the convex solves
/// and ADMM iterations of the fit's pass (those of the robust detection
/// pass before it are not in the result).
fn loop_counts(result: &FitResult) -> String {
    let steps: Vec<String> = result
        .records
        .iter()
        .map(|r| match r.stop_reason {
            StopReason::Converged => r.iterations.to_string(),
            StopReason::MaxIter => format!("{}*", r.iterations),
        })
        .collect();
    let converged = result
        .records
        .iter()
        .filter(|r| r.stop_reason == StopReason::Converged)
        .count();
    format!(
        "outer iterations per step [{}] (* = max_iter), {} of {} steps converged, {} solves and {} ADMM iterations in the fit's pass",
        steps.join(" "),
        converged,
        result.records.len(),
        result.solves.len(),
        result.solves.iter().map(|s| s.iterations).sum::<usize>(),
    )
}

/// Peak resident memory of this process in KiB (Linux `VmHWM`).
fn peak_memory() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}
