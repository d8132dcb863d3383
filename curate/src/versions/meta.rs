//! Writing a version's `meta/` (info.json, stats.json, tasks.parquet) from its snapshot, and
//! `meta/collab.json`, whose `version` says which version `meta/` shows.
//!
//! The files are replaced one by one (LeRobot's layout has no single switch), each
//! atomically, the version marker last: a crash in between leaves the marker behind the log,
//! and the next open rewrites everything from the log (the rewrite is deterministic).
//!
//! They are not fsynced: meta/ is derived, and the marker holds a BLAKE3 of the files it
//! vouches for, so files a power cut lost or tore never pass for a version (the next open
//! rebuilds them). That halves a commit's fsyncs.

use std::fs::File;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::fault;
use super::snapshot::Snapshot;
use crate::error::{CurateError, Result};
use crate::info::{INFO_PATH, STATS_PATH, TASKS_PATH};
use crate::{fsio, tasks};

/// Our sidecar in `meta/` (LeRobot ignores it).
pub const COLLAB_META_PATH: &str = "meta/collab.json";
/// Held while `meta/` is rewritten, so concurrent writers never move it backwards.
pub const META_LOCK: &str = "_collab/meta.lock";

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(crate) struct CollabMeta {
    pub repo_id: String,
    /// The version `meta/` shows (absent before the dataset has a log).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
    /// BLAKE3 of info.json, stats.json and tasks.parquet as written for `version`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub meta_blake3: Option<String>,
    /// Set in a checkout: the dataset it was checked out from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkout_of: Option<String>,
}

impl CollabMeta {
    pub(crate) fn load(root: &Path) -> Result<Option<CollabMeta>> {
        match std::fs::read(root.join(COLLAB_META_PATH)) {
            Ok(b) => serde_json::from_slice(&b)
                .map(Some)
                .map_err(|source| CurateError::Json {
                    path: COLLAB_META_PATH.into(),
                    source,
                }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(CurateError::io(root.join(COLLAB_META_PATH), "read", e)),
        }
    }

    pub(crate) fn to_json(&self) -> Vec<u8> {
        fsio::to_json_pretty(self)
    }
}

/// BLAKE3 over the meta/ files a marker vouches for (absent files count as empty).
fn meta_hash(info: &[u8], stats: &[u8], tasks: &[u8]) -> String {
    let mut h = blake3::Hasher::new();
    for part in [info, stats, tasks] {
        h.update(&(part.len() as u64).to_le_bytes());
        h.update(part);
    }
    h.finalize().to_hex().to_string()
}

fn read_or_empty(root: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(root.join(rel)).unwrap_or_default()
}

/// The version `meta/` shows: the marker's, if the files are the ones it vouches for
/// (None: unknown, so the next open rebuilds meta/ from the log).
pub(crate) fn shown_version(root: &Path) -> Option<u64> {
    let m = CollabMeta::load(root).ok().flatten()?;
    let v = m.version?;
    if let Some(want) = &m.meta_blake3 {
        let got = meta_hash(
            &read_or_empty(root, INFO_PATH),
            &read_or_empty(root, STATS_PATH),
            &read_or_empty(root, TASKS_PATH),
        );
        if &got != want {
            return None;
        }
    }
    Some(v)
}

/// Writes `snap`'s meta/ under `root`. `faults`: pass the kill points (the dataset's own
/// refresh), or not (a checkout).
pub(crate) fn write_meta(
    root: &Path,
    snap: &Snapshot,
    checkout_of: Option<String>,
    faults: bool,
) -> Result<()> {
    let point = |p| if faults { fault::point(p) } else { Ok(()) };
    let tasks = if snap.tasks.is_empty() {
        Vec::new()
    } else {
        tasks::to_bytes(&snap.tasks)?
    };
    let stats = snap
        .stats
        .as_ref()
        .map(|s| s.to_json_bytes())
        .unwrap_or_default();
    let info = snap.info.to_json();
    if !tasks.is_empty() {
        fsio::write_atomic_unsynced(root, TASKS_PATH, &tasks)?;
    }
    if !stats.is_empty() {
        fsio::write_atomic_unsynced(root, STATS_PATH, &stats)?;
    }
    point("mid-meta")?;
    fsio::write_atomic_unsynced(root, INFO_PATH, &info)?;
    point("after-meta")?;
    let marker = CollabMeta {
        repo_id: snap.repo_id.clone(),
        version: Some(snap.version),
        meta_blake3: Some(meta_hash(&info, &stats, &tasks)),
        checkout_of,
    };
    fsio::write_atomic_unsynced(root, COLLAB_META_PATH, &marker.to_json())
}

/// An exclusive advisory lock on `_collab/meta.lock` (released when dropped, or when the
/// process dies: a crash never leaves it held).
pub(crate) struct MetaLock {
    _file: File,
}

impl MetaLock {
    pub(crate) fn acquire(root: &Path) -> Result<MetaLock> {
        let path = root.join(META_LOCK);
        fsio::create_parent(&path)?;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| CurateError::io(&path, "open lock", e))?;
        file.lock().map_err(|e| CurateError::io(&path, "lock", e))?;
        Ok(MetaLock { _file: file })
    }
}
