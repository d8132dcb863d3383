//! The dataset root as an object store (`object_store::local::LocalFileSystem` now; the same
//! calls work on S3 later). The commit log and the publication of committed files go through
//! here, so their atomicity is the store's: `PutMode::Create` is put-if-absent, and
//! `copy_if_not_exists` never replaces an object.
//!
//! object_store is async; without a tokio runtime its local file system runs each call inline,
//! so `block_on` here costs nothing and needs no runtime.

use std::path::{Path, PathBuf};

use bytes::Bytes;
use futures::executor::block_on;
use object_store::local::LocalFileSystem;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};

use crate::error::{CurateError, Result};

/// What a put-if-absent found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Put {
    Created,
    AlreadyExists,
}

#[derive(Debug, Clone)]
pub(crate) struct Store {
    fs: LocalFileSystem,
    root: PathBuf,
}

fn object_path(rel: &str) -> Result<ObjectPath> {
    ObjectPath::parse(rel)
        .map_err(|e| CurateError::log(rel, format!("not a valid object path: {e}")))
}

impl Store {
    /// The store rooted at an existing dataset directory. Writes are fsynced (file and
    /// directory), which the commit protocol's durability relies on.
    pub(crate) fn open(root: &Path) -> Result<Store> {
        let fs = LocalFileSystem::new_with_prefix(root)
            .map_err(|source| CurateError::Store {
                path: root.display().to_string(),
                op: "open",
                source,
            })?
            .with_fsync(true);
        Ok(Store {
            fs,
            root: root.to_path_buf(),
        })
    }

    pub(crate) fn root(&self) -> &Path {
        &self.root
    }

    fn err<'a>(
        rel: &'a str,
        op: &'static str,
    ) -> impl FnOnce(object_store::Error) -> CurateError + 'a {
        move |source| CurateError::Store {
            path: rel.to_string(),
            op,
            source,
        }
    }

    /// Writes `rel` only if no object is there (atomic: a reader sees all of it or nothing).
    pub(crate) fn put_if_absent(&self, rel: &str, bytes: Vec<u8>) -> Result<Put> {
        let path = object_path(rel)?;
        let opts = PutOptions {
            mode: PutMode::Create,
            ..Default::default()
        };
        match block_on(self.fs.put_opts(&path, PutPayload::from(bytes), opts)) {
            Ok(_) => Ok(Put::Created),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(Put::AlreadyExists),
            Err(e) => Err(Self::err(rel, "put if absent")(e)),
        }
    }

    /// Replaces `rel` atomically (for hints such as `_last_checkpoint`, never for commits).
    pub(crate) fn put(&self, rel: &str, bytes: Vec<u8>) -> Result<()> {
        let path = object_path(rel)?;
        block_on(self.fs.put(&path, PutPayload::from(bytes)))
            .map(|_| ())
            .map_err(Self::err(rel, "put"))
    }

    /// The object's bytes, or None when there is none.
    pub(crate) fn get(&self, rel: &str) -> Result<Option<Bytes>> {
        let path = object_path(rel)?;
        let got = match block_on(self.fs.get(&path)) {
            Ok(g) => g,
            Err(object_store::Error::NotFound { .. }) => return Ok(None),
            Err(e) => return Err(Self::err(rel, "get")(e)),
        };
        block_on(got.bytes())
            .map(Some)
            .map_err(Self::err(rel, "read"))
    }

    /// Whether an object exists at `rel`.
    pub(crate) fn exists(&self, rel: &str) -> Result<bool> {
        let path = object_path(rel)?;
        match block_on(self.fs.head(&path)) {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(Self::err(rel, "head")(e)),
        }
    }

    /// The object's size, or None when there is none.
    pub(crate) fn size(&self, rel: &str) -> Result<Option<u64>> {
        let path = object_path(rel)?;
        match block_on(self.fs.head(&path)) {
            Ok(m) => Ok(Some(m.size)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(Self::err(rel, "head")(e)),
        }
    }

    /// Copies `from` to `to` unless `to` exists (a hard link on the local file system, so no
    /// bytes are copied). Returns whether `to` already existed.
    pub(crate) fn copy_if_absent(&self, from: &str, to: &str) -> Result<Put> {
        let (f, t) = (object_path(from)?, object_path(to)?);
        match block_on(self.fs.copy_if_not_exists(&f, &t)) {
            Ok(()) => Ok(Put::Created),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(Put::AlreadyExists),
            Err(e) => Err(Self::err(from, "copy if absent")(e)),
        }
    }
}
