//! The artefacts of a fit (DESIGN.md §2): deformed meshes, stiffness,
//! cameras, progress and report — the same bytes for the CLI and the service.

use super::{FitParams, FitResult, Mode, ProgressRecord};
use crate::camera::CameraRecord;
use crate::fsutil::write_atomic;
use crate::mesh::io::{glb_bytes, obj_string, GlbExtras};
use crate::mesh::{SurfaceMesh, Vec3};
use crate::prepare::PreparedTemplate;
use crate::solve::Energy;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `stiffness.json`: the tet mesh, s and the bounds; reusable as a prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StiffnessFile {
    pub eps: f64,
    pub tets: Vec<[u32; 4]>,
    pub rest_vertices: Vec<Vec3>,
    pub s: Vec<f64>,
    /// c_j = 1 + ε + s_j.
    pub bound: Vec<f64>,
    /// Per template surface vertex: the tet-vertex means of s carried to the
    /// surface by the MLS coordinates (clamped at 0).
    pub vertex_stiffness: Vec<f64>,
}

impl StiffnessFile {
    /// The prior bounds c_j, after checking that this file belongs to `template`'s tet mesh.
    pub fn prior_for(&self, template: &PreparedTemplate) -> Result<Vec<f64>, String> {
        let tets = &template.tets;
        if self.tets != tets.tets || self.rest_vertices.len() != tets.vertices.len() {
            return Err(format!(
                "the prior was learned on another tet mesh ({} tets on {} vertices; this template has {} on {})",
                self.tets.len(),
                self.rest_vertices.len(),
                tets.tets.len(),
                tets.vertices.len()
            ));
        }
        let scale = template.normalization.scale;
        let far = self
            .rest_vertices
            .iter()
            .zip(&tets.vertices)
            .map(|(a, b)| (a - b).norm() * scale)
            .fold(0.0, f64::max);
        if far > 1e-6 {
            return Err(format!("the prior's tet vertices differ from this template's by up to {far:.2e} of its size"));
        }
        if self.bound.len() != self.tets.len()
            || self.bound.iter().any(|c| !(c.is_finite() && *c >= 1.0))
        {
            return Err("the prior's bounds must be one finite value ≥ 1 per tet".into());
        }
        Ok(self.bound.clone())
    }
}

/// `report.json` of a fit (DESIGN.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub mode: Mode,
    pub solver: String,
    pub params: FitParams,
    pub images: usize,
    pub surface_vertices: usize,
    pub tets: usize,
    pub seconds: f64,
    pub energy: Energy,
    pub max_distortion: f64,
    pub max_distortion_over_bound: f64,
    pub flipped_tets: usize,
    pub solver_statuses: Vec<String>,
    pub reprojection_rmse_px: Vec<f64>,
}

/// Per template vertex stiffness: mean s of the tets at each tet vertex,
/// carried to the surface by the MLS rows (DESIGN.md §3.8).
pub fn vertex_stiffness(template: &PreparedTemplate, s: &[f64]) -> Vec<f64> {
    let n = template.tets.vertices.len();
    let (mut sum, mut count) = (vec![0.0; n], vec![0usize; n]);
    for (tet, &value) in template.tets.tets.iter().zip(s) {
        for &v in tet {
            sum[v as usize] += value;
            count[v as usize] += 1;
        }
    }
    let at_tet_vertices: Vec<f64> = sum
        .iter()
        .zip(&count)
        .map(|(s, &c)| s / c.max(1) as f64)
        .collect();
    template
        .embedding
        .rows
        .iter()
        .map(|row| {
            row.iter()
                .map(|&(k, a)| a * at_tet_vertices[k as usize])
                .sum::<f64>()
                .max(0.0)
        })
        .collect()
}

/// The heat map of `values` on a log scale: blue (0, rigid) to red (the largest).
pub fn heat_colors(values: &[f64]) -> Vec<[f32; 3]> {
    const FLOOR: f64 = 1e-3;
    let top = values.iter().copied().fold(0.0, f64::max);
    let scale = (1.0 + top / FLOOR).ln();
    values
        .iter()
        .map(|&v| {
            let t = if scale > 0.0 {
                ((1.0 + v.max(0.0) / FLOOR).ln() / scale) as f32
            } else {
                0.0
            };
            [t, 0.15 * (1.0 - (2.0 * t - 1.0).abs()), 1.0 - t]
        })
        .collect()
}

/// Writes every artefact of `result` into `dir`; returns the files written.
pub fn write_fit(
    dir: &Path,
    template: &PreparedTemplate,
    result: &FitResult,
    solver: &str,
) -> std::io::Result<Vec<PathBuf>> {
    let s = result.stiffness();
    let per_vertex = vertex_stiffness(template, &s);
    let colors = heat_colors(&per_vertex);
    let raw: Vec<f32> = per_vertex.iter().map(|&v| v as f32).collect();
    let extras = GlbExtras {
        colors: Some(&colors),
        stiffness: Some(&raw),
    };
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let invalid = |e: crate::mesh::io::MeshError| {
        std::io::Error::new(std::io::ErrorKind::InvalidData, e.to_string())
    };
    for image in &result.images {
        let mesh = SurfaceMesh::new(image.surface.clone(), template.surface.faces.clone());
        files.push((
            format!("{}.glb", image.id),
            glb_bytes(&mesh, &extras).map_err(invalid)?,
        ));
        files.push((format!("{}.obj", image.id), obj_string(&mesh).into_bytes()));
        files.push((
            format!("{}.tets.json", image.id),
            serde_json::to_vec(&serde_json::json!({ "vertices": image.tet_vertices }))?,
        ));
    }
    let stiffness = StiffnessFile {
        eps: result.params.eps,
        tets: template.tets.tets.clone(),
        rest_vertices: template.tets.vertices.clone(),
        s,
        bound: result.bounds.clone(),
        vertex_stiffness: per_vertex,
    };
    files.push(("stiffness.json".into(), serde_json::to_vec(&stiffness)?));
    files.push((
        "stiffness.glb".into(),
        glb_bytes(&template.surface, &extras).map_err(invalid)?,
    ));
    let cameras: Vec<CameraRecord> = result
        .images
        .iter()
        .map(|i| CameraRecord {
            id: i.id.clone(),
            camera: i.camera,
            reprojection_rmse_px: i.reprojection_rmse_px,
        })
        .collect();
    files.push(("cameras.json".into(), serde_json::to_vec_pretty(&cameras)?));
    files.push((
        "progress.jsonl".into(),
        progress_lines(&result.records)?.into_bytes(),
    ));
    files.push((
        "report.json".into(),
        serde_json::to_vec_pretty(&report(template, result, solver))?,
    ));
    let mut written = Vec::new();
    for (name, bytes) in files {
        let path = dir.join(name);
        write_atomic(&path, &bytes)?;
        written.push(path);
    }
    Ok(written)
}

/// One JSON object per line.
pub fn progress_lines(records: &[ProgressRecord]) -> serde_json::Result<String> {
    let mut text = String::new();
    for r in records {
        text.push_str(&serde_json::to_string(r)?);
        text.push('\n');
    }
    Ok(text)
}

pub fn report(template: &PreparedTemplate, result: &FitResult, solver: &str) -> FitReport {
    let last = result.records.last();
    FitReport {
        mode: result.mode,
        solver: solver.into(),
        params: result.params,
        images: result.images.len(),
        surface_vertices: template.surface.positions.len(),
        tets: template.tets.tets.len(),
        seconds: result.seconds,
        energy: result.energy,
        max_distortion: last.map_or(0.0, |r| r.max_distortion),
        max_distortion_over_bound: last.map_or(0.0, |r| r.max_distortion_over_bound),
        flipped_tets: last.map_or(0, |r| r.flipped_tets),
        solver_statuses: result.solver_statuses.clone(),
        reprojection_rmse_px: result
            .images
            .iter()
            .map(|i| i.reprojection_rmse_px)
            .collect(),
    }
}
