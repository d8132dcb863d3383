//! Datasets on object storage: `s3://bucket/prefix` (docs/deploy.md, "Datasets on S3").
//!
//! A remote dataset holds what a local store `NAME.collab/` holds, at the same relative paths:
//! `_collab/log/` (the commits, created with a conditional `PUT` `If-None-Match: *`, the same
//! put-if-absent the local log uses), the immutable files (`data/`, `meta/episodes/`,
//! `videos/`), and `_collab/staging/<txn>/` for an append whose commit is being decided.
//! Nothing else: no version trees, no live link (object stores have neither links nor renames).
//!
//! Every process works on a **mirror**: a local linked dataset (`<cache>/s3/<bucket>/<prefix>`)
//! that [`pull`](mirror::pull) brings up to the remote log and whose files are downloaded as a
//! version needs them (checked against the commit's size and BLAKE3). Readers read the mirror,
//! so every local reader (the loader, checkout, LeRobot on the mirror's live link) works
//! unchanged. A writer opens the mirror with [`StoreOptions::upstream`] set, and its log then
//! commits remotely first ([`Upstream::commit`]): staged files are uploaded to the remote
//! staging, the commit is put-if-absent on the remote (losing there is a lost race: pull, stage
//! again), and once the version is published locally its files are uploaded to their places
//! ([`Upstream::publish`]). A writer killed between commit and publish leaves the files in the
//! remote staging, which readers fall back to and the next writer moves into place.
//!
//! object_store's S3 client is async on tokio; [`Remote`] drives it on its own current-thread
//! runtime, so callers stay synchronous (collabd calls this from blocking threads).

pub mod copy;
pub mod mirror;
mod resolve;
mod url;

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bytes::Bytes;
use futures::StreamExt;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};

use crate::error::{CurateError, Result};
use crate::versions::store::Put;

pub use resolve::{local_ref, url_of as resolve_url, writer, Need};
pub use url::RemoteUrl;

/// How many downloads or uploads run at once.
const PARALLEL: usize = 16;

/// Settings for remote stores: object_store's S3 keys (`aws_endpoint_url`, `aws_region`,
/// `aws_access_key_id`, `aws_allow_http`, ...) and where mirrors live. Callers fill it (the
/// CLI and the service from the environment, [`RemoteSettings::from_env`]); the library reads
/// no environment by itself.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RemoteSettings {
    /// `(key, value)` pairs, keys as object_store names them (lower case).
    pub s3: Vec<(String, String)>,
    /// Mirrors go under `<cache_dir>/s3/<bucket>/<prefix>`.
    pub cache_dir: PathBuf,
}

impl RemoteSettings {
    /// Every `AWS_*` variable (lower-cased, as object_store's `from_env` reads them) and the
    /// cache folder: `COLLAB_CACHE`, else `$XDG_CACHE_HOME/collab`, else `~/.cache/collab`.
    pub fn from_env() -> RemoteSettings {
        let s3 = std::env::vars()
            .filter(|(k, _)| k.starts_with("AWS_"))
            .map(|(k, v)| (k.to_ascii_lowercase(), v))
            .collect();
        let cache_dir = std::env::var_os("COLLAB_CACHE")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("XDG_CACHE_HOME").map(|d| PathBuf::from(d).join("collab")))
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/collab")))
            .unwrap_or_else(|| std::env::temp_dir().join("collab-cache"));
        RemoteSettings { s3, cache_dir }
    }

    /// The mirror (live path) of `url`.
    pub fn mirror_path(&self, url: &RemoteUrl) -> PathBuf {
        url.mirror_under(&self.cache_dir)
    }
}

/// One remote dataset root: an object store and the prefix the dataset's objects are under.
pub struct Remote {
    url: RemoteUrl,
    store: Arc<dyn ObjectStore>,
    rt: tokio::runtime::Runtime,
}

impl fmt::Debug for Remote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Remote({})", self.url)
    }
}

/// An object's path under the dataset root, and its size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Listed {
    pub rel: String,
    pub size: u64,
}

impl Remote {
    /// The S3 dataset at `url`, with `settings.s3` (conditional put is object_store's
    /// default, `etag`: `If-None-Match: *` on a create; a store that lacks it refuses commits
    /// instead of letting two writers win one version).
    pub fn s3(url: &RemoteUrl, settings: &RemoteSettings) -> Result<Remote> {
        use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey};
        let mut b = AmazonS3Builder::new().with_bucket_name(url.bucket());
        for (k, v) in &settings.s3 {
            match k.parse::<AmazonS3ConfigKey>() {
                // The URL names the bucket; a stray AWS_BUCKET must not redirect it.
                Ok(AmazonS3ConfigKey::Bucket) => {}
                Ok(key) => b = b.with_config(key, v),
                Err(_) => {} // Other AWS_* variables (profiles, CLI settings) are not ours.
            }
        }
        let store = b.build().map_err(|e| CurateError::Remote {
            url: url.to_string(),
            reason: format!("S3 settings: {e}"),
        })?;
        Self::with_store(url.clone(), Arc::new(store))
    }

    /// A remote over any object store (tests use the local file system).
    pub fn with_store(url: RemoteUrl, store: Arc<dyn ObjectStore>) -> Result<Remote> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| CurateError::Remote {
                url: url.to_string(),
                reason: format!("could not start the S3 client's runtime: {e}"),
            })?;
        Ok(Remote { url, store, rt })
    }

    pub fn url(&self) -> &RemoteUrl {
        &self.url
    }

    fn path(&self, rel: &str) -> Result<ObjectPath> {
        let full = self.url.key(rel);
        ObjectPath::parse(&full).map_err(|e| CurateError::Remote {
            url: self.url.object(rel),
            reason: format!("not a valid object path: {e}"),
        })
    }

    fn err(&self, rel: &str, op: &'static str, source: object_store::Error) -> CurateError {
        CurateError::Store {
            path: self.url.object(rel),
            op,
            source,
        }
    }

    /// The object's bytes, or None when there is none.
    pub fn get(&self, rel: &str) -> Result<Option<Bytes>> {
        Ok(self.get_many(&[rel.to_string()])?.pop().flatten())
    }

    /// The object's size, or None when there is none.
    pub fn size(&self, rel: &str) -> Result<Option<u64>> {
        let p = self.path(rel)?;
        match self.rt.block_on(self.store.head(&p)) {
            Ok(m) => Ok(Some(m.size)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.err(rel, "head", e)),
        }
    }

    /// Writes (or replaces) `rel`. A single PUT: readers see the old object or the new one.
    pub fn put(&self, rel: &str, bytes: impl Into<Bytes>) -> Result<()> {
        let p = self.path(rel)?;
        self.rt
            .block_on(self.store.put(&p, PutPayload::from(bytes.into())))
            .map(|_| ())
            .map_err(|e| self.err(rel, "put", e))
    }

    /// Writes `rel` only if no object is there (`If-None-Match: *`).
    pub fn put_if_absent(&self, rel: &str, bytes: impl Into<Bytes>) -> Result<Put> {
        let p = self.path(rel)?;
        let opts = PutOptions {
            mode: PutMode::Create,
            ..Default::default()
        };
        match self
            .rt
            .block_on(self.store.put_opts(&p, PutPayload::from(bytes.into()), opts))
        {
            Ok(_) => Ok(Put::Created),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(Put::AlreadyExists),
            Err(object_store::Error::NotImplemented { .. }) => Err(CurateError::Remote {
                url: self.url.object(rel),
                reason: "this store has no conditional put (If-None-Match: *); commits need it (docs/deploy.md)".into(),
            }),
            Err(e) => Err(self.err(rel, "put if absent", e)),
        }
    }

    /// Uploads a local file to `rel` (replacing what is there).
    pub fn upload(&self, local: &Path, rel: &str) -> Result<()> {
        self.upload_many(&[(local.to_path_buf(), rel.to_string())])
    }

    /// Server-side copy (replacing `to`).
    pub fn copy(&self, from: &str, to: &str) -> Result<()> {
        let (f, t) = (self.path(from)?, self.path(to)?);
        self.rt
            .block_on(self.store.copy(&f, &t))
            .map_err(|e| self.err(from, "copy", e))
    }

    /// Deletes `rel` (nothing there is not an error).
    pub fn delete(&self, rel: &str) -> Result<()> {
        let p = self.path(rel)?;
        match self.rt.block_on(self.store.delete(&p)) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.err(rel, "delete", e)),
        }
    }

    /// Several objects at once (None for those not there), in order.
    pub fn get_many(&self, rels: &[String]) -> Result<Vec<Option<Bytes>>> {
        use futures::{StreamExt, TryStreamExt};
        let paths = rels
            .iter()
            .map(|r| self.path(r).map(|p| (r.clone(), p)))
            .collect::<Result<Vec<_>>>()?;
        self.rt.block_on(async {
            futures::stream::iter(paths.into_iter().map(|(rel, p)| async move {
                use object_store::ObjectStoreExt;
                match self.store.get(&p).await {
                    Ok(g) => g
                        .bytes()
                        .await
                        .map(Some)
                        .map_err(|e| self.err(&rel, "read", e)),
                    Err(object_store::Error::NotFound { .. }) => Ok(None),
                    Err(e) => Err(self.err(&rel, "get", e)),
                }
            }))
            .buffered(PARALLEL)
            .try_collect()
            .await
        })
    }

    /// Uploads local files (`(local path, rel)`), several at once.
    pub fn upload_many(&self, items: &[(PathBuf, String)]) -> Result<()> {
        use futures::{StreamExt, TryStreamExt};
        let jobs = items
            .iter()
            .map(|(local, rel)| self.path(rel).map(|p| (local.clone(), rel.clone(), p)))
            .collect::<Result<Vec<_>>>()?;
        self.rt.block_on(async {
            futures::stream::iter(jobs.into_iter().map(|(local, rel, p)| async move {
                use object_store::ObjectStoreExt;
                let bytes =
                    std::fs::read(&local).map_err(|e| CurateError::io(&local, "read", e))?;
                self.store
                    .put(&p, object_store::PutPayload::from(bytes))
                    .await
                    .map(|_| ())
                    .map_err(|e| self.err(&rel, "put", e))
            }))
            .buffer_unordered(PARALLEL)
            .try_collect::<Vec<()>>()
            .await
        })?;
        Ok(())
    }

    /// Every object under `dir` (relative to the dataset root, recursively), sorted.
    pub fn list(&self, dir: &str) -> Result<Vec<Listed>> {
        let p = self.path(dir)?;
        let root = self.url.key("");
        let mut out = self.rt.block_on(async {
            let mut s = self.store.list(Some(&p));
            let mut out = Vec::new();
            while let Some(m) = s.next().await {
                let m = m.map_err(|e| self.err(dir, "list", e))?;
                let full = m.location.to_string();
                let rel = full
                    .strip_prefix(&root)
                    .unwrap_or(&full)
                    .trim_start_matches('/')
                    .to_string();
                out.push(Listed { rel, size: m.size });
            }
            Ok::<_, CurateError>(out)
        })?;
        out.sort_by(|a, b| a.rel.cmp(&b.rel));
        Ok(out)
    }
}

/// The remote a writer's log commits to first (set in [`StoreOptions`](crate::StoreOptions)
/// for a mirror's writers). Compared by URL.
#[derive(Clone)]
pub struct Upstream(pub Arc<Remote>);

impl fmt::Debug for Upstream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Upstream({})", self.0.url)
    }
}

impl PartialEq for Upstream {
    fn eq(&self, other: &Self) -> bool {
        self.0.url == other.0.url
    }
}

impl Upstream {
    pub fn new(remote: Remote) -> Upstream {
        Upstream(Arc::new(remote))
    }

    pub fn remote(&self) -> &Remote {
        &self.0
    }
}
