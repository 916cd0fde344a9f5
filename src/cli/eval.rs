//! `fauna eval`: the Table-1 metrics of a fit's meshes against ground truth.

use super::read_json;
use anyhow::{bail, Context, Result};
use clap::Args;
use fauna::eval::{evaluate, Metrics};
use fauna::mesh::io::{read_mesh, ReadOptions};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Directory of predicted `<image-id>.obj` meshes (e.g. a `fauna fit --out`).
    #[arg(long)]
    pred: PathBuf,
    /// Directory of ground-truth `.obj` meshes in the same vertex order.
    #[arg(long)]
    gt: PathBuf,
    /// JSON object image id → ground-truth name (without `.obj`), e.g. the
    /// `gt_map.json` of `fauna synth`; without it `<image-id>.obj` is looked
    /// up in --gt.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// One evaluated image.
#[derive(Debug, Serialize)]
struct ImageMetrics {
    id: String,
    ground_truth: String,
    #[serde(flatten)]
    metrics: Metrics,
}

#[derive(Debug, Serialize)]
struct EvalReport {
    images: Vec<ImageMetrics>,
    mean: Metrics,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let map: Option<(&Path, BTreeMap<String, String>)> = match &args.map {
        Some(path) => Some((path, read_json(path, "a JSON object of image id → name")?)),
        None => None,
    };
    let mut predictions: Vec<(String, PathBuf)> = std::fs::read_dir(&args.pred)
        .with_context(|| format!("reading the directory {}", args.pred.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "obj") && p.is_file())
        .filter_map(|p| Some((p.file_stem()?.to_str()?.to_owned(), p)))
        .collect();
    predictions.sort();
    if predictions.is_empty() {
        bail!("no .obj meshes in {}", args.pred.display());
    }
    let mut images = Vec::with_capacity(predictions.len());
    for (id, path) in predictions {
        let name = match &map {
            Some((path, map)) => map
                .get(&id)
                .cloned()
                .with_context(|| format!("image {id} has no entry in {}", path.display()))?,
            None => id.clone(),
        };
        let metrics = evaluate_file(&path, &args.gt.join(format!("{name}.obj")))?;
        images.push(ImageMetrics {
            id,
            ground_truth: name,
            metrics,
        });
    }
    let all: Vec<Metrics> = images.iter().map(|i| i.metrics).collect();
    let mean = Metrics::mean(&all).expect("at least one image");
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&EvalReport { images, mean })?
        );
    } else {
        println!("{}", metrics_header("image"));
        for image in &images {
            println!("{}", metrics_row(&image.id, &image.metrics));
        }
        println!("{}", metrics_row("mean", &mean));
    }
    Ok(())
}

/// The metrics of the mesh at `prediction` against the one at `ground_truth`.
pub fn evaluate_file(prediction: &Path, ground_truth: &Path) -> Result<Metrics> {
    let read = |path: &Path| {
        read_mesh(path, &ReadOptions::default())
            .map(|m| m.mesh)
            .with_context(|| format!("reading {}", path.display()))
    };
    let (pred, gt) = (read(prediction)?, read(ground_truth)?);
    evaluate(&pred.positions, &gt).with_context(|| {
        format!(
            "evaluating {} against {}",
            prediction.display(),
            ground_truth.display()
        )
    })
}

/// The column header of [`metrics_row`].
pub fn metrics_header(first: &str) -> String {
    format!(
        "{first:<12} {:>10} {:>8} {:>8} {:>8} {:>8}",
        "mean dist", "stretch", "edge", "area", "angle"
    )
}

/// One row of a metrics table.
pub fn metrics_row(name: &str, m: &Metrics) -> String {
    format!(
        "{name:<12} {:>10.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
        m.mean_distance, m.stretch, m.edge, m.area, m.angle
    )
}
