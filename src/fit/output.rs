//! The artefacts of a fit (docs/design.md §2): deformed meshes, stiffness,
//! cameras, the clicks' verdicts, progress and report — the same bytes for
//! the CLI and the service.

use super::robust::ClickVerdict;
use super::{FitParams, FitResult, Mode, ProgressRecord};
use crate::camera::CameraRecord;
use crate::fsutil::write_atomic;
use crate::mesh::io::{glb_bytes, obj_string, GlbExtras};
use crate::mesh::{SurfaceMesh, Vec3};
use crate::prepare::PreparedTemplate;
use crate::solve::{Energy, SolveStatus};
use crate::tet::TetMesh;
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

/// A `stiffness.json` of another tet mesh than the one it is used with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TetMeshMismatch {
    #[error("another tet mesh ({tets} tets on {vertices} vertices, not {expected_tets} on {expected_vertices})")]
    Topology {
        tets: usize,
        vertices: usize,
        expected_tets: usize,
        expected_vertices: usize,
    },
    #[error("another tet mesh (its vertices differ by up to {0:.2e} of the mesh's size)")]
    Vertices(f64),
}

/// A `stiffness.json` that cannot be a template's prior.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PriorError {
    #[error("the prior was learned on {0}")]
    OtherTetMesh(TetMeshMismatch),
    #[error("the prior's bounds must be one finite value ≥ 1 per tet")]
    Bounds,
    #[error("the prior's tets name vertices it does not have")]
    TetMesh,
}

impl StiffnessFile {
    /// Whether this file's tets and rest vertices are `tets`' (within 10⁻⁶ of
    /// the mesh's size 1/`scale`).
    pub fn check_tet_mesh(&self, tets: &TetMesh, scale: f64) -> Result<(), TetMeshMismatch> {
        if self.tets != tets.tets || self.rest_vertices.len() != tets.vertices.len() {
            return Err(TetMeshMismatch::Topology {
                tets: self.tets.len(),
                vertices: self.rest_vertices.len(),
                expected_tets: tets.tets.len(),
                expected_vertices: tets.vertices.len(),
            });
        }
        let far = self
            .rest_vertices
            .iter()
            .zip(&tets.vertices)
            .map(|(a, b)| (a - b).norm() * scale)
            .fold(0.0, f64::max);
        if far > 1e-6 {
            return Err(TetMeshMismatch::Vertices(far));
        }
        Ok(())
    }

    /// The prior bounds c_j, after checking that this file belongs to `template`'s tet mesh.
    pub fn prior_for(&self, template: &PreparedTemplate) -> Result<Vec<f64>, PriorError> {
        self.check_tet_mesh(&template.tets, template.normalization.scale)
            .map_err(PriorError::OtherTetMesh)?;
        Ok(self.checked_bounds()?.to_vec())
    }

    /// The bounds c_j, one finite value ≥ 1 per tet.
    pub fn checked_bounds(&self) -> Result<&[f64], PriorError> {
        if self.bound.len() != self.tets.len()
            || self.bound.iter().any(|c| !(c.is_finite() && *c >= 1.0))
        {
            return Err(PriorError::Bounds);
        }
        Ok(&self.bound)
    }

    /// The tet mesh this file's bounds belong to, when its tets name its
    /// own vertices.
    pub fn tet_mesh(&self) -> Result<TetMesh, PriorError> {
        let n = self.rest_vertices.len();
        if self.tets.iter().flatten().any(|&v| v as usize >= n) {
            return Err(PriorError::TetMesh);
        }
        Ok(TetMesh {
            vertices: self.rest_vertices.clone(),
            tets: self.tets.clone(),
        })
    }
}

/// `report.json` of a fit (docs/design.md §2).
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
    pub solver_statuses: Vec<SolveStatus>,
    pub reprojection_rmse_px: Vec<f64>,
    /// Suspect clicks per image, in image order (`clicks.json`).
    pub suspect_clicks: Vec<usize>,
}

/// `clicks.json`: the fit's verdict on every click (docs/design.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClicksFile {
    pub images: Vec<ImageClicks>,
}

/// One image's entry of [`ClicksFile`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageClicks {
    pub id: String,
    pub clicks: Vec<ClickVerdict>,
}

impl ClicksFile {
    pub fn of(result: &FitResult) -> ClicksFile {
        ClicksFile {
            images: result
                .images
                .iter()
                .map(|i| ImageClicks {
                    id: i.id.clone(),
                    clicks: i.clicks.clone(),
                })
                .collect(),
        }
    }
}

/// Per template vertex stiffness: mean s of the tets at each tet vertex,
/// carried to the surface by the MLS rows (docs/design.md §3.8).
pub fn vertex_stiffness(template: &PreparedTemplate, s: &[f64]) -> Vec<f64> {
    let at_tet_vertices = template.tets.vertex_means(s);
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

/// Added to s before taking the log of the heat map: s below it reads as rigid.
pub const STIFFNESS_FLOOR: f64 = 1e-3;

/// Moreland's "smooth cool-warm" diverging map (2009), sRGB control points at
/// t = 0, 1/8, …, 1: blue (rigid), neutral grey, red (flexible). The web UI
/// colours with the same stops (`/ui/heat-stops.js`).
pub const COOL_WARM: [[u8; 3]; 9] = [
    [59, 76, 192],
    [98, 130, 234],
    [141, 176, 254],
    [184, 208, 249],
    [221, 221, 221],
    [245, 196, 173],
    [244, 154, 123],
    [222, 96, 77],
    [180, 4, 38],
];

/// The colour of t ∈ [0, 1] on `COOL_WARM`, as linear RGB (glTF `COLOR_0`):
/// interpolated in sRGB, then linearised.
pub fn cool_warm(t: f64) -> [f32; 3] {
    let x = t.clamp(0.0, 1.0) * (COOL_WARM.len() - 1) as f64;
    let k = (x.floor() as usize).min(COOL_WARM.len() - 2);
    let f = x - k as f64;
    let (a, b) = (COOL_WARM[k], COOL_WARM[k + 1]);
    [0, 1, 2].map(|c| srgb_to_linear((a[c] as f64 + f * (b[c] as f64 - a[c] as f64)) / 255.0))
}

/// An sRGB channel value in [0, 1] as linear RGB, what glTF's `COLOR_0` holds.
pub fn srgb_to_linear(srgb: f64) -> f32 {
    let linear = if srgb <= 0.04045 {
        srgb / 12.92
    } else {
        ((srgb + 0.055) / 1.055).powf(2.4)
    };
    linear as f32
}

/// The heat map of stiffness `values` (docs/design.md §3.8, issue 6): [`cool_warm`]
/// of log₁₀(s + [`STIFFNESS_FLOOR`]) from log₁₀ of the floor (blue, rigid) to
/// log₁₀ of the largest value plus the floor (red); the grey midpoint is
/// their geometric mean. Returns the colours and the scale, written as the
/// mesh's glTF `extras` so that a viewer can draw the legend.
pub fn heat_colors(values: &[f64]) -> (Vec<[f32; 3]>, serde_json::Value) {
    let log = |v: f64| (v.max(0.0) + STIFFNESS_FLOOR).log10();
    let (low, high) = (log(0.0), log(values.iter().copied().fold(0.0, f64::max)));
    let colors = values
        .iter()
        .map(|&v| {
            let t = if high > low {
                (log(v) - low) / (high - low)
            } else {
                0.0
            };
            cool_warm(t)
        })
        .collect();
    let stops: Vec<serde_json::Value> = [0.0, 0.5, 1.0]
        .map(|t| {
            serde_json::json!({
                "t": t,
                "s": 10f64.powf(low + t * (high - low)) - STIFFNESS_FLOOR,
                "rgb": cool_warm(t),
            })
        })
        .into();
    let scale = serde_json::json!({
        "colour_scale": {
            "attribute": "COLOR_0",
            "quantity": "log10(s + floor), s the per-vertex stiffness (_STIFFNESS)",
            "map": "Moreland smooth cool-warm (diverging), linear RGB",
            "floor": STIFFNESS_FLOOR,
            "log10_min": low,
            "log10_max": high,
            "s_min": 0.0,
            "s_max": 10f64.powf(high) - STIFFNESS_FLOOR,
            "stops": stops,
        }
    });
    (colors, scale)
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
    let (colors, scale) = heat_colors(&per_vertex);
    let raw: Vec<f32> = per_vertex.iter().map(|&v| v as f32).collect();
    let extras = GlbExtras {
        colors: Some(&colors),
        stiffness: Some(&raw),
        mesh_extras: Some(&scale),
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
        "clicks.json".into(),
        serde_json::to_vec_pretty(&ClicksFile::of(result))?,
    ));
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
        suspect_clicks: result
            .images
            .iter()
            .map(|i| i.clicks.iter().filter(|c| c.suspect).count())
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_map_runs_from_blue_through_grey_to_red_on_a_log_scale() {
        let (colors, scale) = heat_colors(&[0.0, 0.999, 0.0309, 0.5]);
        let blue = colors[0];
        assert!(blue[2] > blue[0] && blue[2] > blue[1], "{blue:?}");
        let red = colors[1];
        assert!(red[0] > red[1] && red[0] > red[2], "{red:?}");
        // log10(0.0309 + 0.001) is halfway between log10(0.001) and log10(1): grey.
        let grey = colors[2];
        assert!(
            (grey[0] - grey[2]).abs() < 0.01 && (grey[0] - grey[1]).abs() < 0.01,
            "{grey:?}"
        );
        let s = &scale["colour_scale"];
        assert!((s["log10_min"].as_f64().unwrap() + 3.0).abs() < 1e-12);
        assert!(s["log10_max"].as_f64().unwrap().abs() < 1e-12);
        assert!((s["s_max"].as_f64().unwrap() - 0.999).abs() < 1e-9);
        // No stiffness at all: everything rigid blue.
        let (flat, _) = heat_colors(&[0.0; 3]);
        assert!(flat.iter().all(|c| *c == cool_warm(0.0)));
    }
}
