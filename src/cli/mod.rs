//! `fauna` subcommands. Exit codes: 0 success, 1 failure, 2 usage error.

mod bench;
#[cfg(feature = "sdp")]
mod bench_compare;
#[cfg(feature = "service")]
mod bench_preview;
#[cfg(feature = "service")]
mod bench_queue;
#[cfg(feature = "service")]
mod bench_serve;
#[cfg(feature = "service")]
mod bench_soak;
mod eval;
mod experiment;
mod fit;
mod render;
mod segment;
#[cfg(feature = "service")]
mod serve;
mod sumner_cat;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use fauna::fit::Mode;
use fauna::mesh::io::ReadOptions;
use fauna::prepare::{
    prepare_template, ChildLimits, MeshSource, Mesher, PrepareParams, PreparedTemplate,
};
use fauna::synth::{generate, write_dataset, SynthParams};
use fauna::tet::io::read_tet_mesh;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

/// Learn how an animal deforms from a handful of user-clicked photos
/// (Kanazawa et al., Eurographics 2016).
#[derive(Debug, Parser)]
#[command(name = "fauna", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate the synthetic quadruped: template, posed ground truth, joints,
    /// annotated views and their true cameras.
    Synth(SynthArgs),
    /// Build the tet mesh and MLS embedding of a template (OBJ, OFF, PLY, glTF).
    Prepare(PrepareArgs),
    /// Fit a template to annotated images (Algorithm 1) and write the deformed
    /// meshes, stiffness, cameras, progress and report.
    Fit(fit::FitArgs),
    /// Run the main job on the built-in synthetic animal: `synth`, then `fit`.
    Demo(DemoArgs),
    /// The Table-1 metrics (§6) of predicted meshes against vertex-aligned
    /// ground truth, per image and averaged.
    Eval(eval::EvalArgs),
    /// The paper's experiments: `table1` (§6, the quantitative evaluation).
    #[command(subcommand)]
    Experiment(experiment::ExperimentCommand),
    /// Render meshes with their vertex colours (e.g. a fit's stiffness.glb)
    /// to a PNG, side by side.
    Render(render::RenderArgs),
    /// Cut a fit's template into parts that deform together (normalised cuts
    /// of the learned stiffness, §6), and into parts by proximity alone.
    Segment(segment::SegmentArgs),
    /// Measure fauna's stages and print the figures.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Serve the HTTP API and its fitting workers on a SQLite database
    /// (or a PostgreSQL server's).
    #[cfg(feature = "service")]
    Serve(serve::ServeArgs),
    /// Run fits only, for a `fauna serve` on the same PostgreSQL database
    /// and data directory.
    #[cfg(feature = "service")]
    Worker(serve::WorkerArgs),
    /// The tet builder's child process (fauna::prepare::isolated).
    #[cfg(feature = "tetgen")]
    #[command(name = fauna::prepare::isolated::CHILD_VERB, hide = true)]
    BuildTets { dir: PathBuf },
}

#[derive(Debug, Args)]
struct SynthArgs {
    /// Output directory (created if absent).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    params: SynthOptions,
}

#[derive(Debug, Args)]
struct SynthOptions {
    /// Random seed: the same seed gives the same dataset.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of annotated images.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    images: u32,
    /// Clicks per image (at least 6: a weak-perspective camera has up to 8 unknowns).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(6..=100_000))]
    clicks: u32,
    /// Standard deviation of Gaussian pixel noise added to the clicks.
    #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
    noise_px: f64,
    /// Images showing the same pose from different views.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    views_per_pose: u32,
}

impl SynthOptions {
    fn params(&self) -> SynthParams {
        SynthParams {
            seed: self.seed,
            images: self.images as usize,
            clicks: self.clicks as usize,
            noise_px: self.noise_px,
            views_per_pose: self.views_per_pose as usize,
        }
    }
}

#[derive(Debug, Args)]
struct PrepareArgs {
    /// Template surface mesh (.obj, .off, .ply, .gltf, .glb).
    #[arg(long)]
    template: PathBuf,
    /// Output directory (created if absent).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    options: PrepareOptions,
}

#[derive(Debug, Clone, Args)]
pub(crate) struct PrepareOptions {
    /// Approximate number of tets to build.
    #[arg(long, default_value_t = PrepareParams::default().target_tets)]
    pub(crate) target_tets: usize,
    /// Use this tet mesh instead of building one (TetGen .node/.ele or JSON {vertices, tets}).
    #[arg(long)]
    pub(crate) tets: Option<PathBuf>,
    /// Seed of the tet mesher's sliver jitter.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Refuse mesh files larger than this many MiB.
    #[arg(long, default_value_t = 256)]
    pub(crate) max_file_mb: u64,
    /// Keep only the largest connected component of the template (renumbers vertices).
    #[arg(long)]
    pub(crate) keep_largest_component: bool,
}

#[derive(Debug, Args)]
struct DemoArgs {
    /// Output directory.
    #[arg(long, default_value = "fauna-demo")]
    out: PathBuf,
    #[command(flatten)]
    params: SynthOptions,
    /// Approximate number of tets.
    #[arg(long, default_value_t = 1500)]
    target_tets: usize,
    /// The fit's mode.
    #[arg(long, default_value = "proposed")]
    mode: Mode,
}

fn non_negative(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{text:?} is not a finite number ≥ 0")),
    }
}

pub fn run() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let result = match cli.command {
        Command::Synth(args) => synth(&args.out, &args.params).map(|_| ()),
        Command::Prepare(args) => run_prepare(&args.template, &args.out, &args.options).map(|_| ()),
        Command::Fit(args) => fit::run(&args).map(|_| ()),
        Command::Demo(args) => demo(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Experiment(command) => experiment::run(command),
        Command::Render(args) => render::run(&args),
        Command::Segment(args) => segment::run(&args),
        Command::Bench(command) => bench::run(command),
        #[cfg(feature = "service")]
        Command::Serve(args) => serve::run(&args),
        #[cfg(feature = "service")]
        Command::Worker(args) => serve::run_worker(&args),
        #[cfg(feature = "tetgen")]
        Command::BuildTets { dir } => fauna::prepare::isolated::child_main(&dir)
            .with_context(|| format!("building tets in {}", dir.display())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

/// Reads `path` as JSON; the error names the file and `what` it should hold.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not {what}", path.display()))
}

pub(crate) fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))
}

fn synth(out: &Path, options: &SynthOptions) -> Result<Vec<PathBuf>> {
    create_dir(out)?;
    let data = generate(&options.params())?;
    let files = write_dataset(out, &data)?;
    println!("synth: wrote {} files to {}", files.len(), out.display());
    Ok(files)
}

/// Runs `f` with a mesher that runs TetGen in a child process, without
/// limits: TetGen may abort on a user's mesh, and the CLI has no deadline.
pub(crate) fn in_child_mesher<T>(f: impl FnOnce(Mesher) -> T) -> T {
    let limits = ChildLimits::unlimited();
    let cancel = AtomicBool::new(false);
    f(Mesher::Child {
        limits: &limits,
        cancel: &cancel,
    })
}

pub(crate) fn run_prepare(
    template: &Path,
    out: &Path,
    options: &PrepareOptions,
) -> Result<PreparedTemplate> {
    let read = ReadOptions {
        max_bytes: options.max_file_mb.saturating_mul(1 << 20),
        keep_largest_component: options.keep_largest_component,
    };
    let tets = options.tets.as_deref().map(read_tet_mesh).transpose()?;
    let params = PrepareParams {
        target_tets: options.target_tets,
        seed: options.seed,
    };
    let prepared = in_child_mesher(|mesher| {
        prepare_template(MeshSource::File(template), &read, tets, &params, mesher)
    })
    .with_context(|| format!("preparing {}", template.display()))?;
    for w in &prepared.report.warnings {
        eprintln!("warning: {}: {w}", template.display());
    }
    create_dir(out)?;
    let files = prepared.write(out)?;
    let r = &prepared.report;
    println!(
        "prepare: {} surface vertices -> {} tets on {} vertices ({} component), worst rest condition {:.1}, affine error {:.1e}, {:.2} s",
        r.surface_vertices, r.tets, r.tet_vertices, r.tet_components, r.max_rest_condition, r.embedding_affine_error, r.seconds
    );
    for f in files {
        println!("  {}", f.display());
    }
    Ok(prepared)
}

fn demo(args: &DemoArgs) -> Result<()> {
    let synth_dir = args.out.join("synth");
    synth(&synth_dir, &args.params)?;
    let mode = args.mode;
    let fit_args = fit::FitArgs::demo(
        &synth_dir,
        &args.out.join("fit"),
        mode,
        args.target_tets as u64,
        args.params.seed,
    );
    let result = fit::run(&fit_args)?;
    println!("\n{:<12} {:>10}", "image", "rmse (px)");
    for image in &result.images {
        println!("{:<12} {:>10.3}", image.id, image.reprojection_rmse_px);
    }
    if let Some(last) = result.records.last() {
        println!(
            "energy {:.4}, max distortion {:.3} ({:.3} of its bound), {} flipped tets, {:.1} s",
            last.energy.total,
            last.max_distortion,
            last.max_distortion_over_bound,
            last.flipped_tets,
            result.seconds
        );
    }
    println!(
        "demo: synthetic animal in {}, fit ({mode}) in {}",
        synth_dir.display(),
        args.out.join("fit").display()
    );
    Ok(())
}
