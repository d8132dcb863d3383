//! `collab-data copy`: a dataset with its whole history to another store, verified there.
//!
//! What is copied is the store's durable part: every log object (commits, checkpoints,
//! segments) and every file some version still names (HEAD's, and what compactions retired
//! and gc has not removed). Staging, version trees and quarantine stay behind (a writer's
//! scratch and a local view). The destination must hold no dataset: a copy never merges two
//! histories. After copying, every object is read back from the destination and checked
//! (files against their commit's size and BLAKE3, log objects byte for byte).

use std::path::{Path, PathBuf};

use super::mirror::{self, walk, PullReport, Want};
use super::Remote;
use crate::error::{CurateError, Result};
use crate::layout::Layout;
use crate::options::StoreOptions;
use crate::versions::commit::FileEntry;
use crate::versions::log::LOG_DIR;
use crate::versions::{open_store_log, repair};

/// What a copy moved and checked.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct CopyReport {
    /// HEAD of the copied dataset (every version 0..=head came along).
    pub head: u64,
    pub log_objects: usize,
    pub files: usize,
    pub bytes: u64,
    /// Objects read back from the destination and found equal.
    pub verified: usize,
}

/// Copies the local dataset at `src` (its live path or store) to the empty remote `dst`.
pub fn upload(src: &Path, dst: &Remote) -> Result<CopyReport> {
    let layout = Layout::resolve(src)?;
    if !layout.versioned() {
        return Err(CurateError::not_found(
            src,
            "dataset",
            "no versioned dataset here (no _collab/log/); ingest into it, or append once, first",
        ));
    }
    if !dst.list(LOG_DIR)?.is_empty() {
        return Err(CurateError::Remote {
            url: dst.url().to_string(),
            reason:
                "already holds a dataset (a copy never merges two histories; pick an empty prefix)"
                    .into(),
        });
    }
    let log = open_store_log(&layout, &StoreOptions::default())?;
    let head = log
        .head()?
        .ok_or_else(|| CurateError::log(LOG_DIR, "missing version 0"))?;
    let files = mirror::files_still_named(&log, head, |rel| Ok(layout.store.join(rel).exists()))?;
    let mut objects = Vec::new();
    walk(&layout.store, LOG_DIR, &mut objects);
    objects.retain(|r| !r.rsplit('/').next().unwrap_or("").starts_with('.'));
    objects.sort();
    let items: Vec<(PathBuf, String)> = files
        .iter()
        .map(|f| (layout.store.join(&f.path), f.path.clone()))
        .collect();
    dst.upload_many(&items)?;
    // The log last, oldest first: until the copy is done the destination has no version
    // whose files are not all there.
    let log_items: Vec<(PathBuf, String)> = objects
        .iter()
        .map(|r| (layout.store.join(r), r.clone()))
        .collect();
    for chunk in log_items.chunks(64) {
        dst.upload_many(chunk)?;
    }
    let mut report = CopyReport {
        head,
        log_objects: objects.len(),
        files: files.len(),
        bytes: files.iter().map(|f| f.size).sum(),
        verified: 0,
    };
    report.verified = verify_remote(dst, &layout.store, &files, &objects)?;
    Ok(report)
}

/// Reads every copied object back from `dst` and compares it with the source.
fn verify_remote(
    dst: &Remote,
    store: &Path,
    files: &[FileEntry],
    log_objects: &[String],
) -> Result<usize> {
    let mut verified = 0;
    for chunk in files.chunks(256) {
        let rels: Vec<String> = chunk.iter().map(|f| f.path.clone()).collect();
        for (f, got) in chunk.iter().zip(dst.get_many(&rels)?) {
            let bytes = got.ok_or_else(|| CurateError::Remote {
                url: dst.url().object(&f.path),
                reason: "missing right after the copy".into(),
            })?;
            mirror::check_file(dst, &f.path, f, &bytes)?;
            verified += 1;
        }
    }
    for chunk in log_objects.chunks(256) {
        let got = dst.get_many(chunk)?;
        for (rel, bytes) in chunk.iter().zip(got) {
            let want = std::fs::read(store.join(rel))
                .map_err(|e| CurateError::io(store.join(rel), "read", e))?;
            if bytes.as_deref() != Some(&want[..]) {
                return Err(CurateError::Remote {
                    url: dst.url().object(rel),
                    reason: "differs from the source right after the copy".into(),
                });
            }
            verified += 1;
        }
    }
    Ok(verified)
}

/// Copies the remote dataset `src` to a new local dataset at `dst` (its live path): the
/// whole log and every file, checked as they arrive, then HEAD published as a LeRobot root.
pub fn download(src: &Remote, dst: &Path, opts: &StoreOptions) -> Result<CopyReport> {
    let layout = Layout::resolve(dst)?;
    if layout.kind != crate::layout::LayoutKind::Missing || layout.store.exists() {
        return Err(CurateError::AlreadyExists {
            path: dst.to_path_buf(),
            reason: "something is already there (a copy goes to a new dataset)".into(),
        });
    }
    let pulled: PullReport = mirror::pull(src, dst, &opts.without_upstream(), &Want::All)?;
    let layout = Layout::resolve(dst)?;
    let log = open_store_log(&layout, &opts.without_upstream())?;
    let rf = repair::roll_forward(&log, &layout, None)?;
    let mut objects = Vec::new();
    walk(&layout.store, LOG_DIR, &mut objects);
    Ok(CopyReport {
        head: rf.snapshot.version,
        log_objects: objects.len(),
        files: pulled.files_downloaded,
        bytes: pulled.bytes_downloaded,
        verified: pulled.files_downloaded,
    })
}
