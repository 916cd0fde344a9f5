//! The service's files, in the object store ([`super::blobs`]: the data
//! directory, or a bucket that hosts without a shared file system reach):
//! uploaded meshes and their prepared tet meshes (`templates/<id>/`) with
//! the photos of their annotated images
//! (`templates/<id>/photos/<set>-<sha256>.<ext>`), fit results
//! (`jobs/<id>/attempt-<n>/`) and priors (`priors/<sha256>.json`). Each is
//! written whole or not at all; the database keeps the keys and checksums.
//! Uploads are staged, and fits written, in the local `tmp/` of the data
//! directory, then stored.
//!
//! Prepared templates are cached in memory; after a restart they are
//! prepared again from the stored mesh with the stored parameters, which
//! gives the same bytes (preparation is deterministic), so a job's results
//! are those `fauna fit --template <mesh> --target-tets N --seed S` writes.
//! The same holds for a template's coarse tet mesh of the live previews
//! ([`crate::preview`]) and for the priors' bounds carried onto it.

use super::blobs::{BlobLocation, Blobs};
use super::db::priors::PriorRow;
use super::db::results::ResultFile;
use super::db::templates::TemplateRow;
use crate::fit::output::{PriorError, StiffnessFile};
use crate::mesh::io::{read_mesh_bytes, MeshError, MeshErrorKind, MeshFormat, ReadOptions};
use crate::mesh::SurfaceMesh;
use crate::prepare::{prepare, ChildLimits, Mesher, PrepareError, PrepareParams, PreparedTemplate};
use crate::preview;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

/// Bytes free for an unprivileged writer on the file system of `path`.
pub fn free_bytes(path: &Path) -> std::io::Result<u64> {
    let stats = rustix::fs::statvfs(path)?;
    Ok(stats.f_bavail.saturating_mul(stats.f_frsize))
}

/// Why a stored prior's `stiffness.json` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum PriorFileError {
    /// The file is unreadable or does not match its checksum.
    #[error("the prior's file: {0}")]
    Io(#[from] std::io::Error),
    #[error("the prior's stiffness.json: {0}")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Prior(#[from] PriorError),
}

/// Why a stored template could not be read or prepared again.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    /// The mesh file is unreadable or does not match its checksum.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Format(#[from] MeshErrorKind),
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error(transparent)]
    Prepare(#[from] PrepareError),
}

/// Prepared templates by template id and target tets (the jobs' and the
/// previews' tet meshes of one template).
type PreparedCache = HashMap<(i64, usize), Arc<PreparedTemplate>>;
/// Bounds of priors on their template's preview tets, by (template, prior).
type BoundsCache = HashMap<(i64, i64), Arc<Vec<f64>>>;

pub struct Store {
    blobs: Blobs,
    /// Where the blocking methods wait for the object store.
    runtime: tokio::runtime::Handle,
    /// `tmp/` of the data directory, or this process's folder in it when the
    /// directory may be shared.
    tmp: PathBuf,
    prepared: Mutex<PreparedCache>,
    preview_bounds: Mutex<BoundsCache>,
    /// How uploads are prepared, and stored templates again after a restart.
    mesher: ChildLimits,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl Store {
    /// Opens the blob store at `blobs` (`None`: the data directory `root`)
    /// and the data directory, creating its `tmp/`, and removes what a
    /// previous process left there (staged uploads, unfinished fits and the
    /// tet mesher's scratch: nothing there outlives its request). When
    /// other processes `share` the directory (on PostgreSQL), this one
    /// stages in `tmp/<process>/` ([`super::process_name`]) and removes only
    /// what dead processes of this host left. Call it in the runtime that
    /// the blocking methods are to wait in.
    pub async fn open(
        root: &Path,
        blobs: Option<&BlobLocation>,
        mut mesher: ChildLimits,
        shared: bool,
    ) -> std::io::Result<Store> {
        let blobs = match blobs {
            Some(location) => Blobs::open(location).await,
            None => Blobs::open(&BlobLocation::Directory(root.to_owned())).await,
        }?;
        std::fs::create_dir_all(root.join("tmp"))?;
        let me = super::process_name();
        for entry in std::fs::read_dir(root.join("tmp"))? {
            let path = entry?.path();
            let name = path.file_name().unwrap_or_default().to_string_lossy();
            if shared && name != me && !left_by_a_dead_process(&name, &me) {
                continue;
            }
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            if let Err(e) = removed {
                tracing::warn!(path = %path.display(), error = %e, "cannot remove a staging leftover");
            }
        }
        let tmp = if shared {
            root.join("tmp").join(me)
        } else {
            root.join("tmp")
        };
        std::fs::create_dir_all(&tmp)?;
        mesher.scratch = Some(tmp.clone());
        Ok(Store {
            blobs,
            runtime: tokio::runtime::Handle::current(),
            tmp,
            prepared: Mutex::new(HashMap::new()),
            preview_bounds: Mutex::new(HashMap::new()),
            mesher,
        })
    }

    /// Whether the object store answers ([`Blobs::ready`]).
    pub async fn ready(&self) -> std::io::Result<()> {
        self.blobs.ready().await
    }

    /// How tet meshes are built here: the mesher's child process, its
    /// limits and its scratch folder, in [`Store::tmp`].
    pub fn mesher(&self) -> &ChildLimits {
        &self.mesher
    }

    /// Where staging directories and the mesher's scratch go.
    pub fn tmp(&self) -> PathBuf {
        self.tmp.clone()
    }

    /// The stored file at `key`.
    pub async fn get(&self, key: &str) -> std::io::Result<Vec<u8>> {
        self.blobs.get(key).await
    }

    /// A fresh private directory for staging a template before its id is
    /// known; it is removed when dropped, unless committed.
    pub fn staging_dir(&self) -> std::io::Result<tempfile::TempDir> {
        tempfile::Builder::new()
            .prefix("template-")
            .tempdir_in(self.tmp())
    }

    /// Stores the files of a staged template directory under
    /// `templates/<id>`; returns that key. The staged files are removed.
    pub async fn put_template(
        &self,
        staged: tempfile::TempDir,
        id: i64,
    ) -> std::io::Result<String> {
        let key = format!("templates/{id}");
        self.put_files(staged.path(), &key).await?;
        Ok(key)
    }

    /// Removes every stored file under `prefix` (best effort: a leftover
    /// only costs space).
    pub async fn remove_under(&self, prefix: &str) {
        if let Err(e) = self.blobs.delete_under(prefix).await {
            tracing::warn!(prefix, error = %e, "cannot remove stored files");
        }
    }

    /// Reads the stored mesh of a template, checking its checksum (blocking).
    pub fn mesh_bytes(&self, t: &TemplateRow) -> std::io::Result<Vec<u8>> {
        let key = format!("{}/{}", t.dir, t.mesh_file);
        self.runtime
            .block_on(self.read_checked(&key, &t.mesh_sha256))
    }

    /// The template's surface as uploaded.
    pub fn surface(&self, t: &TemplateRow) -> Result<SurfaceMesh, TemplateError> {
        if let Some(p) = self.cached(t.id, t.target_tets as usize) {
            return Ok(p.surface.clone());
        }
        self.read_surface(t)
    }

    /// The stored mesh of a template, read again.
    fn read_surface(&self, t: &TemplateRow) -> Result<SurfaceMesh, TemplateError> {
        let bytes = self.mesh_bytes(t)?;
        let format: MeshFormat = t.format.parse()?;
        Ok(read_mesh_bytes(&bytes, format, &ReadOptions::default())?.mesh)
    }

    fn cached(&self, id: i64, target_tets: usize) -> Option<Arc<PreparedTemplate>> {
        self.prepared.lock().ok()?.get(&(id, target_tets)).cloned()
    }

    /// Keeps template `id`'s preparation with `prepared.report.target_tets`.
    pub fn cache(&self, id: i64, prepared: Arc<PreparedTemplate>) {
        if let Ok(mut map) = self.prepared.lock() {
            map.insert((id, prepared.report.target_tets), prepared);
        }
    }

    /// Drops everything cached of template `id`.
    pub fn forget(&self, id: i64) {
        if let Ok(mut map) = self.prepared.lock() {
            map.retain(|&(template, _), _| template != id);
        }
        if let Ok(mut map) = self.preview_bounds.lock() {
            map.retain(|&(template, _), _| template != id);
        }
    }

    /// The prepared template of the jobs (blocking: may prepare it again
    /// after a restart).
    pub fn prepared(&self, t: &TemplateRow) -> Result<Arc<PreparedTemplate>, TemplateError> {
        self.prepared_with(
            t,
            &PrepareParams {
                target_tets: t.target_tets as usize,
                seed: t.seed as u64,
            },
        )
    }

    /// The template's coarse tet mesh of the live previews (blocking, as
    /// [`Store::prepared`]).
    pub fn preview_template(
        &self,
        t: &TemplateRow,
    ) -> Result<Arc<PreparedTemplate>, TemplateError> {
        self.prepared_with(t, &preview::prepare_params(t.seed as u64))
    }

    fn prepared_with(
        &self,
        t: &TemplateRow,
        params: &PrepareParams,
    ) -> Result<Arc<PreparedTemplate>, TemplateError> {
        if let Some(p) = self.cached(t.id, params.target_tets) {
            return Ok(p);
        }
        let surface = self.read_surface(t)?;
        let never = AtomicBool::new(false);
        let mesher = Mesher::Child {
            limits: &self.mesher,
            cancel: &never,
        };
        let prepared = Arc::new(prepare(&surface, None, params, mesher, Vec::new())?);
        self.cache(t.id, prepared.clone());
        Ok(prepared)
    }

    /// The `stiffness.json` of prior `prior`, checked against its checksum
    /// (blocking).
    pub fn prior_file(&self, prior: &PriorRow) -> Result<StiffnessFile, PriorFileError> {
        let bytes = self
            .runtime
            .block_on(self.read_checked(&prior.file, &prior.sha256))?;
        Ok(serde_json::from_slice(&bytes)?)
    }

    /// The bounds of prior `prior` on the preview tets `coarse` of template
    /// `template` (blocking: reads the prior's file on first use).
    pub fn preview_bounds(
        &self,
        template: i64,
        prior: &PriorRow,
        coarse: &PreparedTemplate,
    ) -> Result<Arc<Vec<f64>>, PriorFileError> {
        let key = (template, prior.id);
        if let Some(b) = self
            .preview_bounds
            .lock()
            .ok()
            .and_then(|m| m.get(&key).cloned())
        {
            return Ok(b);
        }
        let bounds = Arc::new(preview::prior_bounds(
            &self.prior_file(prior)?,
            &coarse.tets,
        )?);
        if let Ok(mut map) = self.preview_bounds.lock() {
            map.insert(key, bounds.clone());
        }
        Ok(bounds)
    }

    /// Removes the stored results of job `job`'s attempts numbered below
    /// `below` (attempts that ended, or whose worker died), and of `own` too
    /// unless it is `None`: an attempt that did not succeed keeps no files.
    pub async fn remove_attempts(&self, job: i64, below: i64, own: Option<i64>) {
        for attempt in (1..below).chain(own) {
            self.remove_under(&attempt_key(job, attempt)).await;
        }
    }

    /// A fresh local directory for one attempt of a job to write its fit
    /// into, in [`Store::tmp`]; [`Store::put_results`] stores its files.
    pub fn attempt_dir(&self, job: i64, attempt: i64) -> std::io::Result<PathBuf> {
        let path = self.tmp.join(format!("job-{job}-attempt-{attempt}"));
        if path.exists() {
            std::fs::remove_dir_all(&path)?;
        }
        std::fs::create_dir_all(&path)?;
        Ok(path)
    }

    /// Stores the files of attempt `attempt` of job `job` written in `dir`
    /// (but hidden ones) under `jobs/<job>/attempt-<attempt>`; returns that
    /// key and each file's name, size and checksum.
    pub async fn put_results(
        &self,
        job: i64,
        attempt: i64,
        dir: &Path,
    ) -> std::io::Result<(String, Vec<ResultFile>)> {
        let key = attempt_key(job, attempt);
        let files = self.put_files(dir, &key).await?;
        Ok((key, files))
    }

    /// Stores every file of `dir` (but hidden ones) under `key/`; returns
    /// each one's name, size and checksum, sorted by name.
    async fn put_files(&self, dir: &Path, key: &str) -> std::io::Result<Vec<ResultFile>> {
        let mut files = Vec::new();
        let mut entries = tokio::fs::read_dir(dir).await?;
        while let Some(entry) = entries.next_entry().await? {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || !entry.file_type().await?.is_file() {
                continue;
            }
            let bytes = tokio::fs::read(entry.path()).await?;
            files.push(ResultFile {
                name: name.clone(),
                bytes: bytes.len() as i64,
                sha256: sha256_hex(&bytes),
            });
            self.blobs.put(&format!("{key}/{name}"), bytes).await?;
        }
        files.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(files)
    }

    /// Stores a prior's `stiffness.json` by content; returns (key, sha256).
    pub async fn put_prior(&self, bytes: &[u8]) -> std::io::Result<(String, String)> {
        let sha = sha256_hex(bytes);
        let key = format!("priors/{sha}.json");
        self.blobs.put(&key, bytes.to_vec()).await?;
        Ok((key, sha))
    }

    /// Stores the photo of an image of annotation set `set_id` with the
    /// template's files; returns (key, sha256).
    pub async fn put_photo(
        &self,
        t: &TemplateRow,
        set_id: i64,
        bytes: &[u8],
        extension: &str,
    ) -> std::io::Result<(String, String)> {
        let sha = sha256_hex(bytes);
        let key = format!("{}/photos/{set_id}-{sha}.{extension}", t.dir);
        self.blobs.put(&key, bytes.to_vec()).await?;
        Ok((key, sha))
    }

    /// Removes a stored file (best effort: a leftover only costs space).
    pub async fn remove_file(&self, key: &str) {
        if let Err(e) = self.blobs.delete(key).await {
            tracing::warn!(key, error = %e, "cannot remove a stored file");
        }
    }

    /// Reads a stored file, checking its checksum.
    pub async fn read_checked(&self, key: &str, sha256: &str) -> std::io::Result<Vec<u8>> {
        let bytes = self.blobs.get(key).await?;
        if sha256_hex(&bytes) != sha256 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{key} does not match its checksum"),
            ));
        }
        Ok(bytes)
    }
}

/// The key under which attempt `attempt` of job `job` keeps its results.
fn attempt_key(job: i64, attempt: i64) -> String {
    format!("jobs/{job}/attempt-{attempt}")
}

/// Whether `name` is the staging folder of a process of this host that has
/// ended: `<host>-pid-<pid>` ([`super::process_name`]), `me`'s host, and no
/// such pid.
fn left_by_a_dead_process(name: &str, me: &str) -> bool {
    let Some((host, _)) = me.rsplit_once("-pid-") else {
        return false;
    };
    name.strip_prefix(host)
        .and_then(|rest| rest.strip_prefix("-pid-"))
        .and_then(|pid| pid.parse::<u32>().ok())
        .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists())
}
