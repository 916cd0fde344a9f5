//! `fauna experiment …`: the paper's experiments on reproducible data.

use super::eval::{metrics_header, metrics_row};
use super::fit::MethodOptions;
use super::{create_dir, in_child_mesher};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use fauna::experiment::{make_views, table1, PoseSet, Protocol, Table1, Views};
use fauna::fit::output::write_fit;
use fauna::fit::FitResult;
use fauna::mesh::io::{read_mesh, write_obj, ReadOptions};
use fauna::prepare::{prepare, PrepareParams};
use fauna::solve::SolverKind;
use fauna::synth::gt_map_json;
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Table 1 (§6): random views of ground-truth poses with clicks on every
    /// part of the template, fitted by unbounded, uniform and proposed, and
    /// scored against the truth, with the undeformed template as a baseline.
    Table1(Table1Args),
}

#[derive(Debug, Args)]
pub struct Table1Args {
    /// `synth` (the procedural quadruped) or a directory holding
    /// `template.obj` and `gt/*.obj`, vertex-aligned poses of it.
    #[arg(long)]
    set: String,
    /// Poses of the synthetic set.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    poses: u32,
    /// Random weak-perspective views per pose.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=100))]
    views: u32,
    /// Clicks per view.
    #[arg(long, default_value_t = 35, value_parser = clap::value_parser!(u32).range(6..=100_000))]
    clicks: u32,
    /// k-means parts of the template, each clicked at least once per view.
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u32).range(1..=1000))]
    parts: u32,
    /// Seed of the poses, views, clicks, parts and click errors.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// σ of Gaussian noise on every pixel coordinate of the clicks.
    #[arg(long, default_value_t = 0.0)]
    noise_px: f64,
    /// Mis-clicks per image: a click moved to the projection of another
    /// surface point at least 15% of the diagonal away.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=50_000))]
    outliers: u32,
    /// Pairs of clicks per image whose pixels are exchanged (at least 15% of
    /// the diagonal apart).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=25_000))]
    swaps: u32,
    /// The convex solver of the bounded modes.
    #[arg(long, default_value = "admm")]
    solver: SolverKind,
    /// Approximate number of tets.
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u64).range(50..=200_000))]
    target_tets: u64,
    #[command(flatten)]
    method: MethodOptions,
    /// Write the views (`template.obj`, `gt/`, `annotations.json`,
    /// `gt_map.json`), every method's fit (`<method>/`) and `table1.json`,
    /// `table1.md` here.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(command: ExperimentCommand) -> Result<()> {
    match command {
        ExperimentCommand::Table1(args) => run_table1(&args).map(|_| ()),
    }
}

fn run_table1(args: &Table1Args) -> Result<Table1> {
    let set = if args.set == "synth" {
        PoseSet::synthetic(args.poses as usize, args.seed)?
    } else {
        load_set(Path::new(&args.set))?
    };
    let protocol = Protocol {
        views: args.views as usize,
        clicks: args.clicks as usize,
        parts: args.parts as usize,
        seed: args.seed,
        noise_px: args.noise_px,
        outliers: args.outliers as usize,
        swaps: args.swaps as usize,
    };
    let views = make_views(&set, &protocol)?;
    // a set's template may be any mesh
    let params = PrepareParams {
        target_tets: args.target_tets as usize,
        seed: args.seed,
    };
    let template =
        in_child_mesher(|mesher| prepare(&set.template, None, &params, mesher, Vec::new()))
            .context("preparing the template")?;
    if let Some(out) = &args.out {
        write_views(out, &set, &views)?;
    }
    let params = args.method.params();
    params.validate()?;
    let mut write_error = None;
    let mut on_fit = |result: &FitResult, solver: &str| {
        eprintln!(
            "table1: {} fitted {} images in {:.1} s",
            result.mode,
            result.images.len(),
            result.seconds
        );
        if let (Some(out), None) = (&args.out, &write_error) {
            let dir = out.join(result.mode.name());
            if let Err(e) = create_dir(&dir).and_then(|()| {
                write_fit(&dir, &template, result, solver)
                    .with_context(|| format!("writing into {}", dir.display()))
            }) {
                write_error = Some(e);
            }
        }
    };
    let table = table1(
        &set,
        &views,
        &protocol,
        &template,
        &params,
        args.solver,
        &mut on_fit,
    )?;
    if let Some(e) = write_error {
        return Err(e);
    }
    println!(
        "Table 1: {} images ({} poses × {} views), {} clicks ({} parts; noise {} px, {} mis-clicks, {} swaps), {} tets, solver {}, robust {}",
        table.images,
        set.poses.len(),
        protocol.views,
        protocol.clicks,
        protocol.parts,
        protocol.noise_px,
        protocol.outliers,
        protocol.swaps,
        table.tets,
        table.solver,
        if params.robust { "on" } else { "off" }
    );
    println!(
        "{} {:>9} {:>15} {:>13}",
        metrics_header("method"),
        "seconds",
        "planted flagged",
        "good flagged"
    );
    for row in &table.rows {
        let (planted, good) = row.flags.map_or((String::new(), String::new()), |f| {
            (
                format!("{}/{}", f.planted_flagged, f.planted),
                format!("{}/{}", f.good_flagged, f.good),
            )
        });
        println!(
            "{} {:>9.1} {:>15} {:>13}",
            metrics_row(&row.method, &row.mean),
            row.seconds,
            planted,
            good
        );
    }
    if let Some(out) = &args.out {
        let json = out.join("table1.json");
        std::fs::write(&json, serde_json::to_string_pretty(&table)? + "\n")
            .with_context(|| format!("writing {}", json.display()))?;
        let md = out.join("table1.md");
        std::fs::write(&md, markdown(&table))
            .with_context(|| format!("writing {}", md.display()))?;
    }
    Ok(table)
}

/// `template.obj` and `gt/*.obj` of `dir`, sorted by name.
pub(super) fn load_set(dir: &Path) -> Result<PoseSet> {
    let read = |path: &Path| {
        read_mesh(path, &ReadOptions::default())
            .map(|m| m.mesh)
            .with_context(|| format!("reading {}", path.display()))
    };
    let template = read(&dir.join("template.obj"))?;
    let gt = dir.join("gt");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&gt)
        .with_context(|| format!("reading the directory {}", gt.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "obj"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no ground-truth poses (.obj) in {}", gt.display());
    }
    let poses = files
        .iter()
        .map(|p| {
            let name = p
                .file_stem()
                .map_or(String::new(), |s| s.to_string_lossy().into_owned());
            Ok((name, read(p)?))
        })
        .collect::<Result<_>>()?;
    let set = PoseSet { template, poses };
    set.check()
        .with_context(|| format!("the set in {}", dir.display()))?;
    Ok(set)
}

/// The set and its views, as `fauna fit` and `fauna eval` read them.
fn write_views(out: &Path, set: &PoseSet, views: &Views) -> Result<()> {
    let gt = out.join("gt");
    create_dir(&gt)?;
    write_obj(&out.join("template.obj"), &set.template)?;
    for (name, mesh) in &set.poses {
        write_obj(&gt.join(format!("{name}.obj")), mesh)?;
    }
    let json = |name: &str, value: serde_json::Value| -> Result<()> {
        let path = out.join(name);
        std::fs::write(&path, serde_json::to_string_pretty(&value)? + "\n")
            .with_context(|| format!("writing {}", path.display()))
    };
    json(
        "annotations.json",
        serde_json::to_value(&views.annotations)?,
    )?;
    let names: Vec<&str> = set.poses.iter().map(|(name, _)| name.as_str()).collect();
    json(
        "gt_map.json",
        gt_map_json(&views.annotations, &views.image_poses, &names),
    )?;
    json(
        "parts.json",
        serde_json::json!({ "vertex_parts": views.parts }),
    )
}

/// The table as Markdown, the paper's layout plus run times and the
/// suspect clicks (planted flagged / planted, good flagged / good).
fn markdown(table: &Table1) -> String {
    let mut text = String::from(
        "| method | mean dist | stretch | edge | area | angle | seconds | planted flagged | good flagged |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for row in &table.rows {
        let m = &row.mean;
        let (planted, good) = row.flags.map_or((String::new(), String::new()), |f| {
            (
                format!("{}/{}", f.planted_flagged, f.planted),
                format!("{}/{}", f.good_flagged, f.good),
            )
        });
        text.push_str(&format!(
            "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} | {planted} | {good} |\n",
            row.method, m.mean_distance, m.stretch, m.edge, m.area, m.angle, row.seconds
        ));
    }
    text
}
