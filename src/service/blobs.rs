//! Where the service's files live: a directory (the default, the data
//! directory itself) or an S3-compatible bucket, behind the one interface of
//! the `object_store` crate. Keys are the paths the database keeps
//! (`templates/<id>/mesh.obj`, `jobs/<id>/attempt-<n>/fit.glb`,
//! `priors/<sha256>.json`…), so a data directory and a bucket hold the same
//! tree. Checksums stay in the database ([`super::store::Store`]).

use futures_util::stream::{self, StreamExt, TryStreamExt};
use object_store::aws::AmazonS3Builder;
use object_store::local::LocalFileSystem;
use object_store::path::Path as Key;
use object_store::prefix::PrefixStore;
use object_store::{GetOptions, ObjectStore, PutOptions, PutPayload, RetryConfig};
use std::fmt;
use std::io::ErrorKind;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// How long a request to a bucket is retried (the crate's default is three
/// minutes): a store that is down is an error within this, at start and in
/// `/readyz`, not a hang.
const RETRY_FOR: Duration = Duration::from_secs(10);

/// The `--store` of `fauna serve` and `fauna worker`.
#[derive(Debug, Clone, PartialEq)]
pub enum BlobLocation {
    /// A local directory (`file:///…` or a plain path).
    Directory(PathBuf),
    /// `s3://bucket[/prefix]`; the endpoint, region and credentials come
    /// from the usual `AWS_*` variables (`AWS_ENDPOINT_URL`,
    /// `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, and
    /// `AWS_ALLOW_HTTP=true` for a plain-HTTP endpoint).
    S3 { bucket: String, prefix: String },
}

impl BlobLocation {
    pub fn parse(text: &str) -> Result<BlobLocation, String> {
        if let Some(rest) = text.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(format!("{text}: no bucket (s3://BUCKET[/PREFIX])"));
            }
            return Ok(BlobLocation::S3 {
                bucket: bucket.into(),
                prefix: prefix.trim_matches('/').into(),
            });
        }
        if let Some(path) = text.strip_prefix("file://") {
            return Ok(BlobLocation::Directory(path.into()));
        }
        if text.contains("://") {
            return Err(format!(
                "{text}: not a store fauna knows (a directory, file:///DIR or s3://BUCKET[/PREFIX])"
            ));
        }
        Ok(BlobLocation::Directory(text.into()))
    }
}

impl fmt::Display for BlobLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlobLocation::Directory(dir) => write!(f, "{}", dir.display()),
            BlobLocation::S3 { bucket, prefix } if prefix.is_empty() => write!(f, "s3://{bucket}"),
            BlobLocation::S3 { bucket, prefix } => write!(f, "s3://{bucket}/{prefix}"),
        }
    }
}

/// An open store of blobs, addressed by `/`-separated keys.
pub struct Blobs {
    inner: Arc<dyn ObjectStore>,
}

impl Blobs {
    /// Opens `location` (creating a directory) and checks that it answers:
    /// a bucket that does not exist or refuses the credentials is an error
    /// now, not at the first upload.
    pub async fn open(location: &BlobLocation) -> std::io::Result<Blobs> {
        let inner: Arc<dyn ObjectStore> = match location {
            BlobLocation::Directory(dir) => {
                std::fs::create_dir_all(dir)?;
                let local = LocalFileSystem::new_with_prefix(dir)
                    .map_err(io_error)?
                    .with_automatic_cleanup(true)
                    .with_fsync(true);
                Arc::new(local)
            }
            BlobLocation::S3 { bucket, prefix } => {
                let s3 = AmazonS3Builder::from_env()
                    .with_bucket_name(bucket)
                    .with_retry(RetryConfig {
                        max_retries: 3,
                        retry_timeout: RETRY_FOR,
                        ..RetryConfig::default()
                    })
                    .build()
                    .map_err(io_error)?;
                if prefix.is_empty() {
                    Arc::new(s3)
                } else {
                    Arc::new(PrefixStore::new(s3, prefix.as_str()))
                }
            }
        };
        let blobs = Blobs { inner };
        blobs.ready().await?;
        Ok(blobs)
    }

    /// Whether the store answers: a cheap listing.
    pub async fn ready(&self) -> std::io::Result<()> {
        self.inner
            .list_with_delimiter(Some(&Key::from("priors")))
            .await
            .map(|_| ())
            .map_err(io_error)
    }

    /// Stores `bytes` at `key`, replacing what was there; a reader sees the
    /// old blob or the new one, never a part.
    pub async fn put(&self, key: &str, bytes: Vec<u8>) -> std::io::Result<()> {
        self.inner
            .put_opts(
                &Key::from(key),
                PutPayload::from(bytes),
                PutOptions::default(),
            )
            .await
            .map(|_| ())
            .map_err(io_error)
    }

    /// The blob at `key` (`NotFound` when there is none).
    pub async fn get(&self, key: &str) -> std::io::Result<Vec<u8>> {
        let blob = self
            .inner
            .get_opts(&Key::from(key), GetOptions::default())
            .await
            .map_err(io_error)?;
        Ok(blob.bytes().await.map_err(io_error)?.to_vec())
    }

    /// Removes the blob at `key`, if any.
    pub async fn delete(&self, key: &str) -> std::io::Result<()> {
        self.delete_all(vec![Key::from(key)]).await
    }

    /// The keys of the blobs under `prefix/`, sorted.
    pub async fn list_under(&self, prefix: &str) -> std::io::Result<Vec<String>> {
        let mut keys: Vec<String> = self
            .inner
            .list(Some(&Key::from(prefix)))
            .map_ok(|meta| meta.location.to_string())
            .try_collect()
            .await
            .map_err(io_error)?;
        keys.sort();
        Ok(keys)
    }

    /// Removes every blob under `prefix/`.
    pub async fn delete_under(&self, prefix: &str) -> std::io::Result<()> {
        // listed whole first: a listing does not see its own deletions
        let keys = self.list_under(prefix).await?;
        self.delete_all(keys.iter().map(|k| Key::from(k.as_str())).collect())
            .await
    }

    async fn delete_all(&self, keys: Vec<Key>) -> std::io::Result<()> {
        let mut deleted = self
            .inner
            .delete_stream(stream::iter(keys.into_iter().map(Ok)).boxed());
        while let Some(done) = deleted.next().await {
            match done {
                Ok(_) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(io_error(e)),
            }
        }
        Ok(())
    }
}

/// An object store's error as an I/O error of the kind it stands for
/// (`NotFound`, `StorageFull` from a full disk…), naming what failed.
fn io_error(e: object_store::Error) -> std::io::Error {
    if let object_store::Error::NotFound { path, .. } = &e {
        return std::io::Error::new(ErrorKind::NotFound, format!("no stored file {path}"));
    }
    let mut kind = ErrorKind::Other;
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(&e);
    while let Some(s) = source {
        if let Some(io) = s.downcast_ref::<std::io::Error>() {
            kind = io.kind();
            break;
        }
        source = s.source();
    }
    std::io::Error::new(kind, format!("the object store: {e}"))
}
