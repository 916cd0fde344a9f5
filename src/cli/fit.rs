//! `fauna fit`: Algorithm 1 on a template and its annotated images.

use super::{read_json, run_prepare, PrepareOptions};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser};
use fauna::annotations::Annotations;
use fauna::fit::output::{write_fit, StiffnessFile};
use fauna::fit::{fit, solver_for, FitJob, FitParams, FitResult, Mode};
use fauna::solve::SolverKind;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

#[derive(Debug, Args)]
pub struct FitArgs {
    /// Template surface mesh (.obj, .off, .ply, .gltf, .glb).
    #[arg(long)]
    template: PathBuf,
    /// annotations.json (DESIGN.md §2).
    #[arg(long)]
    annotations: PathBuf,
    /// unbounded | uniform | proposed | prior.
    #[arg(long)]
    mode: Mode,
    /// stiffness.json of an earlier `proposed` fit on the same template (mode `prior`).
    #[arg(long)]
    prior: Option<PathBuf>,
    /// The convex solver of the bounded modes: `admm` (fauna's own) or `sdp`
    /// (Clarabel, the exact reference; needs --features sdp).
    #[arg(long, default_value = "admm")]
    solver: SolverKind,
    /// Output directory.
    #[arg(long, default_value = "fauna-fit")]
    out: PathBuf,
    /// A directory written by `fauna prepare`: reuse its tetmesh.json.
    #[arg(long)]
    prepared: Option<PathBuf>,
    #[command(flatten)]
    pub method: MethodOptions,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    prepare: PrepareOptions,
}

impl FitArgs {
    /// The demo's fit of the synthetic dataset in `synth`, with the CLI's defaults.
    pub fn demo(synth: &Path, out: &Path, mode: Mode, target_tets: u64, seed: u64) -> FitArgs {
        #[derive(Parser)]
        struct Command {
            #[command(flatten)]
            args: FitArgs,
        }
        let path = |p: PathBuf| p.into_os_string();
        Command::parse_from([
            "fit".into(),
            "--template".into(),
            path(synth.join("template.obj")),
            "--annotations".into(),
            path(synth.join("annotations.json")),
            "--mode".into(),
            mode.name().into(),
            "--out".into(),
            path(out.to_owned()),
            "--target-tets".into(),
            target_tets.to_string().into(),
            "--seed".into(),
            seed.to_string().into(),
        ])
        .args
    }
}

/// The method's parameters (DESIGN.md §3.3–3.5), shared by `fit` and
/// `experiment table1`.
#[derive(Debug, Args)]
pub struct MethodOptions {
    /// ε, the global non-rigidity.
    #[arg(long, default_value_t = FitParams::default().eps)]
    eps: f64,
    /// λ, the weight of the clicks.
    #[arg(long, default_value_t = FitParams::default().lambda)]
    lambda: f64,
    /// η at the first step of `proposed` (log steps down to --eta-min).
    #[arg(long, default_value_t = FitParams::default().eta_max)]
    eta_max: f64,
    /// η at the last step of `proposed`.
    #[arg(long, default_value_t = FitParams::default().eta_min)]
    eta_min: f64,
    /// Steps of the schedule.
    #[arg(long, default_value_t = FitParams::default().steps as u32, value_parser = clap::value_parser!(u32).range(1..=1000))]
    steps: u32,
    /// Outer iterations per step.
    #[arg(long, default_value_t = FitParams::default().max_iter as u32, value_parser = clap::value_parser!(u32).range(1..=1000))]
    max_iter: u32,
    /// Force square pixels (αx = αy).
    #[arg(long)]
    square_pixels: bool,
    /// Robust cameras and clicks (`on`): wrong clicks are found, left out of
    /// the fit and flagged in clicks.json; `off` trusts every click.
    #[arg(long, default_value = "on", value_name = "on|off", value_parser = on_off, action = clap::ArgAction::Set)]
    robust: bool,
}

/// `on` or `off`.
fn on_off(text: &str) -> Result<bool, String> {
    match text {
        "on" => Ok(true),
        "off" => Ok(false),
        _ => Err(format!("expected `on` or `off`, not {text:?}")),
    }
}

impl MethodOptions {
    pub fn params(&self) -> Result<FitParams> {
        for (name, value) in [
            ("--eps", self.eps),
            ("--lambda", self.lambda),
            ("--eta-max", self.eta_max),
            ("--eta-min", self.eta_min),
        ] {
            if !(value.is_finite() && value > 0.0) {
                bail!("{name} must be a positive number, got {value}");
            }
        }
        Ok(FitParams {
            eps: self.eps,
            lambda: self.lambda,
            eta_max: self.eta_max,
            eta_min: self.eta_min,
            steps: self.steps as usize,
            max_iter: self.max_iter as usize,
            square_pixels: self.square_pixels,
            robust: self.robust,
            ..FitParams::default()
        })
    }
}

pub fn run(args: &FitArgs) -> Result<FitResult> {
    let params = args.method.params()?;
    match (&args.prior, args.mode) {
        (Some(_), Mode::Prior) | (None, Mode::Unbounded | Mode::Uniform | Mode::Proposed) => {}
        (Some(_), mode) => bail!("--prior is only used with --mode prior (not {mode})"),
        (None, Mode::Prior) => bail!("--mode prior needs --prior stiffness.json"),
    }
    let (mut solver, solver_name) = solver_for(args.mode, args.solver)?;
    let annotations = Annotations::load(&args.annotations)
        .with_context(|| format!("reading {}", args.annotations.display()))?;
    let mut prepare = PrepareOptions {
        tets: args.prepare.tets.clone(),
        ..args.prepare.clone()
    };
    if let Some(dir) = &args.prepared {
        prepare.tets = Some(dir.join("tetmesh.json"));
    }
    let template = run_prepare(&args.template, &args.out.join("prepared"), &prepare)?;
    let prior = match &args.prior {
        Some(path) => {
            let file: StiffnessFile = read_json(path, "a stiffness.json")?;
            Some(
                file.prior_for(&template)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
            )
        }
        None => None,
    };
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(params.steps as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} step {pos}/{len} {msg}").expect("a valid template"),
    );
    let cancel = AtomicBool::new(false);
    let mut report_step = |r: &fauna::fit::ProgressRecord| {
        bar.set_position(r.step as u64);
        bar.set_message(format!(
            "{} iterations, energy {:.4}, max distortion {:.3}, {}",
            r.iterations, r.energy.total, r.max_distortion, r.solver_status
        ));
    };
    let job = FitJob {
        template: &template,
        annotations: &annotations,
        mode: args.mode,
        prior: prior.as_deref(),
        params: &params,
    };
    let result = fit(&job, solver.as_mut(), &mut report_step, &cancel)?;
    bar.finish_and_clear();
    let files = write_fit(&args.out, &template, &result, solver_name)
        .with_context(|| format!("writing into {}", args.out.display()))?;
    println!(
        "fit ({}, {solver_name}): {} images, energy {:.4}, {:.1} s; wrote {} files to {}",
        args.mode,
        result.images.len(),
        result.energy.total,
        result.seconds,
        files.len(),
        args.out.display()
    );
    Ok(result)
}
