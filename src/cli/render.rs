//! `fauna render`: pictures of meshes with their vertex colours.

use anyhow::{bail, Context, Result};
use clap::Args;
use fauna::mesh::io::{read_mesh, ReadOptions};
use fauna::render::{render, Picture};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Meshes to render (.glb/.gltf with COLOR_0, or any mesh format), side by side.
    #[arg(required = true)]
    meshes: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Azimuth and elevation in degrees: azimuth about +Y from the front (+Z),
    /// elevation above the horizon.
    #[arg(long, default_value = "45,20", value_parser = view)]
    view: (f64, f64),
}

fn view(text: &str) -> Result<(f64, f64), String> {
    let parsed: Option<(f64, f64)> = text
        .split_once(',')
        .and_then(|(a, e)| Some((a.trim().parse().ok()?, e.trim().parse().ok()?)));
    match parsed {
        Some((a, e)) if a.is_finite() && e.is_finite() && e.abs() < 90.0 => Ok((a, e)),
        _ => Err(format!(
            "{text:?} is not AZIMUTH,ELEVATION in degrees (elevation strictly between -90 and 90)"
        )),
    }
}

pub fn run(args: &RenderArgs) -> Result<()> {
    if args
        .out
        .extension()
        .is_none_or(|e| !e.eq_ignore_ascii_case("png"))
    {
        bail!("--out {} must end in .png", args.out.display());
    }
    let pictures = args
        .meshes
        .iter()
        .map(|path| {
            let loaded = read_mesh(path, &ReadOptions::default())
                .with_context(|| format!("reading {}", path.display()))?;
            if loaded.mesh.faces.is_empty() {
                bail!("{} has no triangles to render", path.display());
            }
            Ok(render(
                &loaded.mesh,
                loaded.colors.as_deref(),
                args.view.0,
                args.view.1,
            ))
        })
        .collect::<Result<Vec<Picture>>>()?;
    let picture = Picture::side_by_side(&pictures);
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut encoder =
        png::Encoder::new(std::io::BufWriter::new(file), picture.width, picture.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::High);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(&picture.rgb))
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "render: {} mesh(es) to {} ({}×{})",
        pictures.len(),
        args.out.display(),
        picture.width,
        picture.height
    );
    Ok(())
}
