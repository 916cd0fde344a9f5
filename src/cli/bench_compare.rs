//! `fauna bench compare` (feature `sdp`): the same fit with `--solver sdp`
//! and `--solver admm`, on the synthetic animal or on the Sumner cat with
//! clicks projected from its poses: final energies, the mean vertex distance
//! between the two solvers' surfaces, bound checks and timings. With
//! `--steps 1 --max-iter 1` the fit is a single convex solve from the rest
//! pose (identical cameras and rotations for both): parity on the convex
//! subproblem, to the accuracy `--tolerance` asks for.

use super::sumner_cat::sumner_cat;
use anyhow::{bail, Result};
use clap::Args;
use fauna::annotations::{Annotations, VERSION};
use fauna::fit::{fit, solver_for, FitJob, FitParams, FitResult, Mode};
use fauna::mesh::SurfaceMesh;
use fauna::prepare::{prepare, Mesher, PrepareParams};
use fauna::solve::admm::{AdmmSettings, AdmmSolver};
use fauna::solve::{ConvexSolver, SolverKind};
use fauna::synth::views::annotated_view;
use fauna::synth::{generate, SynthParams};
use rand::rngs::ChaCha8Rng;
use rand::seq::index;
use rand::SeedableRng;
use rand_distr::Normal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct CompareBench {
    /// `synthetic` or `cat` (the Sumner cat poses in --data).
    #[arg(long, default_value = "synthetic")]
    dataset: String,
    /// Directory holding sumner-cat-poses.tgz.
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    #[arg(long, default_value_t = 8)]
    images: usize,
    /// Clicks per image.
    #[arg(long, default_value_t = 40)]
    clicks: usize,
    #[arg(long, default_value = "proposed")]
    mode: Mode,
    #[arg(long, default_value_t = 500)]
    target_tets: usize,
    #[arg(long, default_value_t = 10)]
    steps: usize,
    #[arg(long, default_value_t = 10)]
    max_iter: usize,
    /// The fits' outer tolerance; a step's last solve is asked for a tenth
    /// of it, and ADMM's own tolerance is at most that (`--tolerance 1e-5`:
    /// residuals of 1e-6).
    #[arg(long, default_value_t = 1e-3)]
    tolerance: f64,
    /// ADMM's iteration limit per solve.
    #[arg(long, default_value_t = AdmmSettings::default().max_iterations)]
    admm_max_iterations: usize,
}

/// The template and annotations of `--dataset`.
fn dataset(args: &CompareBench) -> Result<(SurfaceMesh, Annotations)> {
    match args.dataset.as_str() {
        "synthetic" => {
            let data = generate(&SynthParams {
                images: args.images,
                clicks: args.clicks,
                ..SynthParams::default()
            })?;
            Ok((data.template.mesh, data.annotations))
        }
        "cat" => {
            let (reference, poses) = sumner_cat(&args.data)?;
            if poses.len() < args.images {
                bail!(
                    "the cat has {} poses, asked for {} images",
                    poses.len(),
                    args.images
                );
            }
            let rng = &mut ChaCha8Rng::seed_from_u64(1);
            let noise = Normal::new(0.0, 0.0).expect("zero noise");
            let images = poses
                .iter()
                .take(args.images)
                .enumerate()
                .map(|(i, posed)| {
                    let camera = fauna::synth::views::random_view(posed, rng);
                    let vertices: Vec<u32> = index::sample(rng, posed.positions.len(), args.clicks)
                        .into_iter()
                        .map(|v| v as u32)
                        .collect();
                    annotated_view(format!("cat-{i:02}"), posed, camera, &vertices, &noise, rng).0
                })
                .collect();
            Ok((
                reference,
                Annotations {
                    version: VERSION,
                    images,
                },
            ))
        }
        other => bail!("unknown dataset {other:?}: expected synthetic or cat"),
    }
}

pub fn run(args: &CompareBench) -> Result<()> {
    let (mesh, annotations) = dataset(args)?;
    let template = prepare(
        &mesh,
        None,
        &PrepareParams {
            target_tets: args.target_tets,
            ..PrepareParams::default()
        },
        Mesher::InProcess,
        Vec::new(),
    )?;
    let prior = vec![1.3; template.tets.tets.len()];
    let params = FitParams {
        steps: args.steps,
        max_iter: args.max_iter,
        tolerance: args.tolerance,
        ..FitParams::default()
    };
    let job = FitJob {
        template: &template,
        annotations: &annotations,
        mode: args.mode,
        prior: (args.mode == Mode::Prior).then_some(&prior[..]),
        params: &params,
    };
    let mut results: Vec<(SolverKind, FitResult, f64)> = Vec::new();
    for kind in [SolverKind::Sdp, SolverKind::Admm] {
        let mut solver: Box<dyn ConvexSolver + Send> = match kind {
            SolverKind::Admm if args.mode != Mode::Unbounded => {
                let settings = AdmmSettings::default();
                Box::new(AdmmSolver::new(AdmmSettings {
                    tolerance: settings.tolerance.min(params.final_accuracy()),
                    max_iterations: args.admm_max_iterations,
                    ..settings
                }))
            }
            _ => solver_for(args.mode, Some(kind))?,
        };
        let start = Instant::now();
        let result = fit(&job, solver.as_mut(), &mut |_| {}, &AtomicBool::new(false))?;
        results.push((kind, result, start.elapsed().as_secs_f64()));
    }
    println!(
        "{} × {} tets ({}), mode {}, {} steps × ≤ {} iterations",
        args.images,
        template.tets.tets.len(),
        args.dataset,
        args.mode,
        args.steps,
        args.max_iter
    );
    println!(
        "{:<6} {:>14} {:>10} {:>10} {:>13} {:>8} {:>10} {:>9}  statuses",
        "solver",
        "energy",
        "deform",
        "position",
        "max d/bound−1",
        "solves",
        "iterations",
        "seconds"
    );
    for (kind, result, seconds) in &results {
        let last = result.records.last().expect("one record per step");
        println!(
            "{:<6} {:>14.8} {:>10.6} {:>10.6} {:>13.2e} {:>8} {:>10} {:>9.1}  {}",
            kind.name(),
            result.energy.total,
            result.energy.deform,
            result.energy.position,
            last.max_distortion_over_bound - 1.0,
            result.solves.len(),
            result.solves.iter().map(|s| s.iterations).sum::<usize>(),
            seconds,
            result
                .solver_statuses
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    let (sdp, admm) = (&results[0].1, &results[1].1);
    let diagonal = mesh.bounding_box().map_or(1.0, |b| b.diagonal());
    let (mut distance, mut count) = (0.0, 0);
    for (a, b) in sdp.images.iter().zip(&admm.images) {
        for (p, q) in a.surface.iter().zip(&b.surface) {
            distance += (p - q).norm();
            count += 1;
        }
    }
    println!(
        "admm − sdp energy: {:+.3e} relative; mean vertex distance between the solvers' surfaces: {:.3e} of the bounding-box diagonal; time ratio admm/sdp {:.3}",
        (admm.energy.total - sdp.energy.total) / sdp.energy.total,
        distance / count.max(1) as f64 / diagonal,
        results[1].2 / results[0].2
    );
    Ok(())
}
