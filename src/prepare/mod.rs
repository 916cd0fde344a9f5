//! Template preparation (§3.1): normalise the surface, build (or take) the
//! auxiliary tet mesh, embed the surface by MLS, and check the result.

pub mod isolated;

use crate::mesh::io::{read_mesh, read_mesh_bytes, MeshError, MeshFormat, ReadOptions};
use crate::mesh::validate::MeshWarning;
use crate::mesh::{Normalization, SurfaceMesh, Vec3};
use crate::tet::deform::{DeformError, DeformationGradient};
use crate::tet::embed::{mls_embedding, EmbedError, Embedding};
use crate::tet::TetMesh;
pub use isolated::{ChildLimits, Mesher};
use nalgebra::Matrix3;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrepareParams {
    pub target_tets: usize,
    pub seed: u64,
}

/// The fewest and the most tets a template may ask for.
pub const MIN_TARGET_TETS: usize = 50;
pub const MAX_TARGET_TETS: usize = 200_000;

impl PrepareParams {
    /// The one check of a preparation's parameters, whoever asks for it.
    pub fn validate(&self) -> Result<(), PrepareError> {
        if !(MIN_TARGET_TETS..=MAX_TARGET_TETS).contains(&self.target_tets) {
            return Err(PrepareError::TargetTets(self.target_tets));
        }
        Ok(())
    }
}

impl Default for PrepareParams {
    fn default() -> Self {
        PrepareParams {
            target_tets: 1500,
            seed: 1,
        }
    }
}

#[derive(Debug, Error)]
pub enum PrepareError {
    #[error("target_tets must be {min} to {max}, not {0}", min = MIN_TARGET_TETS, max = MAX_TARGET_TETS)]
    TargetTets(usize),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("the mesh has {0} non-manifold edges (used by three or more faces)")]
    NonManifold(usize),
    #[error("the template has no extent (all vertices coincide)")]
    Flat,
    #[cfg(feature = "tetgen")]
    #[error("tet meshing failed: {0}")]
    Build(#[from] crate::tet::build::BuildError),
    #[error(
        "no tet mesh given and fauna was built without the `tetgen` feature: pass --tets FILE"
    )]
    NoMesher,
    #[error("the tet mesh's surface embedding failed: {0}")]
    Embed(#[from] EmbedError),
    #[error("the tet mesh is unusable: {0}")]
    Deform(#[from] DeformError),
    #[error("writing {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the tet mesher aborted ({how}){}", if detail.is_empty() { String::new() } else { format!(": {detail}") })]
    Aborted { how: String, detail: String },
    #[error("the tet mesher ran out of its memory limit ({} MiB)", .0 >> 20)]
    MemoryLimit(u64),
    #[error("the tet mesher ran out of its time limit ({0:.0} s)")]
    TimeLimit(f64),
    #[error("the preparation was cancelled")]
    Cancelled,
    #[error("the tet mesher's process failed: {0}")]
    Child(std::io::Error),
}

/// A template ready for fitting, everything in template units.
#[derive(Debug, Clone)]
pub struct PreparedTemplate {
    pub surface: SurfaceMesh,
    /// Template units → unit-diagonal units used by the solvers.
    pub normalization: Normalization,
    pub tets: TetMesh,
    pub embedding: Embedding,
    pub report: PrepareReport,
}

/// `report.json` of `fauna prepare`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PrepareReport {
    pub surface_vertices: usize,
    pub surface_faces: usize,
    pub tet_vertices: usize,
    pub tets: usize,
    pub target_tets: usize,
    /// Face-connected components of the tet mesh.
    pub tet_components: usize,
    /// Smallest tet volume, template units.
    pub min_tet_volume: f64,
    /// Worst σmax(D_j)/σmin(D_j) over the tets (regular tet: 2).
    pub max_rest_condition: f64,
    /// Largest distance from a surface vertex to the tet mesh (0 inside), in
    /// units of the template's bounding-box diagonal: a missing leg shows here.
    pub max_surface_to_tet_distance: f64,
    /// Max relative error of x = Vα when the tets are deformed by an affine map.
    pub embedding_affine_error: f64,
    /// Mean number of tet vertices per surface vertex's MLS row.
    pub embedding_mean_support: f64,
    /// Meshing details (absent when the tet mesh was given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesher: Option<serde_json::Value>,
    pub warnings: Vec<String>,
    pub seconds: f64,
}

/// Where a template's mesh comes from: a file (its format from its
/// extension), or bytes in a known format.
#[derive(Debug, Clone, Copy)]
pub enum MeshSource<'a> {
    File(&'a Path),
    Bytes { bytes: &'a [u8], format: MeshFormat },
}

/// The one way from a template's mesh to a prepared template, for the CLI,
/// the upload handler and any other caller: check `params`, read the mesh
/// (`read`: its size limit, …), refuse non-manifold edges (the tet builder
/// and the MLS distances need a surface that bounds a volume), and prepare
/// it ([`prepare`]); the reader's other warnings go into the report.
pub fn prepare_template(
    source: MeshSource,
    read: &ReadOptions,
    tets: Option<TetMesh>,
    params: &PrepareParams,
    mesher: Mesher,
) -> Result<PreparedTemplate, PrepareError> {
    params.validate()?;
    let loaded = match source {
        MeshSource::File(path) => read_mesh(path, read)?,
        MeshSource::Bytes { bytes, format } => read_mesh_bytes(bytes, format, read)?,
    };
    for warning in &loaded.warnings {
        if let MeshWarning::NonManifoldEdges { count } = warning {
            return Err(PrepareError::NonManifold(*count));
        }
    }
    let warnings = loaded.warnings.iter().map(|w| w.to_string()).collect();
    prepare(&loaded.mesh, tets, params, mesher, warnings)
}

/// Prepares `surface`; `tets` (template units) replaces the built mesh when
/// given, else `mesher` builds it.
pub fn prepare(
    surface: &SurfaceMesh,
    tets: Option<TetMesh>,
    params: &PrepareParams,
    mesher: Mesher,
    warnings: Vec<String>,
) -> Result<PreparedTemplate, PrepareError> {
    let start = Instant::now();
    let normalization = surface
        .bounding_box()
        .and_then(|b| Normalization::of_box(&b))
        .ok_or(PrepareError::Flat)?;
    let unit_surface = surface.map_positions(|p| normalization.apply(p));
    let (unit_tets, meshing) = match tets {
        Some(t) => (
            TetMesh {
                vertices: t.vertices.iter().map(|p| normalization.apply(p)).collect(),
                tets: t.tets,
            },
            None,
        ),
        None => build(&unit_surface, params, mesher)?,
    };
    if let Mesher::Child { cancel, .. } = mesher {
        if cancel.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(PrepareError::Cancelled);
        }
    }
    DeformationGradient::new(&unit_tets)?;
    let embedding = mls_embedding(&unit_surface, &unit_tets)?;
    let probe = Matrix3::new(1.3, 0.2, -0.4, -0.1, 0.7, 0.3, 0.5, -0.2, 1.1);
    let embedding_affine_error = embedding.affine_reproduction_error(
        &unit_surface,
        &unit_tets,
        &probe,
        &Vec3::new(0.3, -0.7, 0.2),
    );
    let max_surface_to_tet_distance = unit_tets.max_distance_outside(&unit_surface.positions);
    let m = unit_tets.tets.len();
    let volume_scale = normalization.scale.powi(-3);
    let report = PrepareReport {
        surface_vertices: surface.positions.len(),
        surface_faces: surface.faces.len(),
        tet_vertices: unit_tets.vertices.len(),
        tets: m,
        target_tets: params.target_tets,
        tet_components: unit_tets.face_components().1,
        min_tet_volume: (0..m)
            .map(|j| unit_tets.volume(j))
            .fold(f64::INFINITY, f64::min)
            * volume_scale,
        max_rest_condition: (0..m).map(|j| unit_tets.condition(j)).fold(0.0, f64::max),
        max_surface_to_tet_distance,
        embedding_affine_error,
        embedding_mean_support: embedding.rows.iter().map(Vec::len).sum::<usize>() as f64
            / embedding.rows.len().max(1) as f64,
        mesher: meshing,
        warnings,
        seconds: start.elapsed().as_secs_f64(),
    };
    let tets = TetMesh {
        vertices: unit_tets
            .vertices
            .iter()
            .map(|p| normalization.invert(p))
            .collect(),
        tets: unit_tets.tets,
    };
    Ok(PreparedTemplate {
        surface: surface.clone(),
        normalization,
        tets,
        embedding,
        report,
    })
}

#[cfg(feature = "tetgen")]
fn build(
    unit_surface: &SurfaceMesh,
    params: &PrepareParams,
    mesher: Mesher,
) -> Result<(TetMesh, Option<serde_json::Value>), PrepareError> {
    use crate::tet::build::{build_tet_mesh, TetParams};
    let params = TetParams {
        target_tets: params.target_tets,
        seed: params.seed,
    };
    let (mesh, report) = match mesher {
        Mesher::InProcess => build_tet_mesh(unit_surface, &params)?,
        Mesher::Child { limits, cancel } => {
            isolated::build_in_child(unit_surface, params, limits, cancel)?
        }
    };
    Ok((mesh, serde_json::to_value(report).ok()))
}

#[cfg(not(feature = "tetgen"))]
fn build(
    _: &SurfaceMesh,
    _: &PrepareParams,
    _: Mesher,
) -> Result<(TetMesh, Option<serde_json::Value>), PrepareError> {
    Err(PrepareError::NoMesher)
}

impl PreparedTemplate {
    /// Writes `tetmesh.json`, `embedding.json` and `report.json` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, PrepareError> {
        let files = [
            ("tetmesh.json", serde_json::to_string(&self.tets)),
            ("embedding.json", serde_json::to_string(&self.embedding)),
            ("report.json", serde_json::to_string_pretty(&self.report)),
        ];
        let mut written = Vec::new();
        for (name, json) in files {
            let path = dir.join(name);
            let fail = |source: std::io::Error| PrepareError::Write {
                path: path.clone(),
                source,
            };
            let json = json.map_err(|e| fail(e.into()))?;
            crate::fsutil::write_atomic(&path, json.as_bytes()).map_err(fail)?;
            written.push(path);
        }
        Ok(written)
    }
}
