//! Writing a version's `meta/` (info.json, stats.json, tasks.parquet) from its snapshot, and
//! `meta/collab.json`, whose `version` says which version `meta/` shows.
//!
//! A version tree's meta/ is written into the tree before the tree is published (see
//! `layout`), so no reader ever sees it half-written; a checkout writes its own.
//!
//! The files are not fsynced one by one: meta/ is derived, and the marker holds a BLAKE3 of the
//! files it vouches for, so files a power cut lost or tore never pass for a version.
//! The marker also seals the size and modification time of every data file the version names:
//! a file changed at rest then shows without hashing the whole dataset.

use std::collections::BTreeMap;
use std::fs::{File, TryLockError};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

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
    /// Version trees: `[size, mtime in ns]` of every immutable file, as published.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub seal: BTreeMap<String, [u64; 2]>,
}

/// Size and modification time (ns since the epoch) of a file.
pub(crate) fn stat_seal(path: &Path) -> Option<[u64; 2]> {
    let md = std::fs::metadata(path).ok()?;
    let mtime = md
        .modified()
        .ok()?
        .duration_since(SystemTime::UNIX_EPOCH)
        .ok()?
        .as_nanos() as u64;
    Some([md.len(), mtime])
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

/// The marker of the meta/ under `root`, if the files are the ones it vouches for (None:
/// missing, or some file was changed or lost).
pub(crate) fn intact_marker(root: &Path) -> Option<CollabMeta> {
    let m = CollabMeta::load(root).ok().flatten()?;
    m.version?;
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
    Some(m)
}

/// Writes `snap`'s meta/ under `root`. `faults`: pass the kill points (the dataset's own
/// refresh), or not (a checkout). `seal`: the files' sizes and times to record.
pub(crate) fn write_meta(
    root: &Path,
    snap: &Snapshot,
    checkout_of: Option<String>,
    faults: bool,
    seal: BTreeMap<String, [u64; 2]>,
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
        seal,
    };
    fsio::write_atomic_unsynced(root, COLLAB_META_PATH, &marker.to_json())
}

/// An exclusive advisory lock on `_collab/meta.lock` (released when dropped, or when the
/// process dies: a crash never leaves it held).
pub(crate) struct MetaLock {
    _file: File,
}

impl MetaLock {
    /// Waits at most `timeout` for the lock: a writer stalled inside publish must not hold
    /// the others forever.
    pub(crate) fn acquire(root: &Path, timeout: Duration) -> Result<MetaLock> {
        Self::acquire_at(root, META_LOCK, timeout)
    }

    /// The same lock on another file (`rel` under `root`).
    pub(crate) fn acquire_at(root: &Path, rel: &str, timeout: Duration) -> Result<MetaLock> {
        let path = root.join(rel);
        fsio::create_parent(&path)?;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| CurateError::io(&path, "open lock", e))?;
        let start = Instant::now();
        loop {
            match file.try_lock() {
                Ok(()) => return Ok(MetaLock { _file: file }),
                Err(TryLockError::WouldBlock) if start.elapsed() < timeout => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                Err(TryLockError::WouldBlock) => {
                    return Err(CurateError::LockTimeout {
                        path: rel.into(),
                        waited_s: start.elapsed().as_secs_f64(),
                    })
                }
                Err(TryLockError::Error(e)) => return Err(CurateError::io(&path, "lock", e)),
            }
        }
    }
}
