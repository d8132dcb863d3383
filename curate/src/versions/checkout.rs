//! `checkout`: one version as a plain LeRobot root. Its files are hard links to the
//! dataset's (copies where the file system cannot link), so a checkout costs no data; `meta/`
//! is rebuilt for that version from the log. LeRobot loads every `data/*/*.parquet` it finds:
//! the checkout holds exactly that version's files, so it sees exactly that version's frames.

use std::path::{Path, PathBuf};

use super::meta;
use super::snapshot::Snapshot;
use crate::dataset_ref::{DatasetRef, VersionSpec};
use crate::error::{CurateError, Result};
use crate::fsio;
use crate::layout::Layout;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckoutReport {
    pub version: u64,
    pub out: PathBuf,
    pub episodes: u64,
    pub frames: u64,
    /// Files hard-linked, and copied (where linking failed, e.g. across file systems).
    pub linked: usize,
    pub copied: usize,
    pub bytes: u64,
}

fn link_or_copy(from: &Path, to: &Path) -> Result<bool> {
    fsio::create_parent(to)?;
    match std::fs::hard_link(from, to) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(CurateError::io(from, "link", e)),
        Err(_) => {
            std::fs::copy(from, to).map_err(|e| CurateError::io(from, "copy", e))?;
            Ok(false)
        }
    }
}

/// Writes `version` of the dataset at `path` to `out` (which must not exist, or be empty).
/// Reads only: a version a crashed writer committed but did not move into place is taken
/// from its staging.
pub fn checkout(
    path: impl AsRef<Path>,
    version: u64,
    out: impl AsRef<Path>,
) -> Result<CheckoutReport> {
    checkout_ref(
        &DatasetRef::new(path.as_ref(), VersionSpec::Number(version)),
        out,
    )
}

/// [`checkout`] of what a [`DatasetRef`] names.
pub fn checkout_ref(r: &DatasetRef, out: impl AsRef<Path>) -> Result<CheckoutReport> {
    let layout = Layout::resolve(r.path())?;
    if !layout.versioned() {
        return Err(CurateError::not_found(
            &layout.live,
            "_collab/log",
            "the dataset has no log, so it has no versions to check out",
        ));
    }
    let root = layout.store.as_path();
    let out = out.as_ref().to_path_buf();
    let log = super::open_log(root)?;
    let version = r.resolve(&log)?;
    // Files, meta/ and totals: no episode list needed.
    let snap: Snapshot = log.snapshot_light(version)?;
    if snap.info.total_episodes == 0 {
        return Err(CurateError::not_found(
            r.path(),
            "total_episodes",
            format!(
                "version {version} holds no episodes, and LeRobot cannot load an empty dataset \
                 (it requires at least one data file); check out a later version"
            ),
        ));
    }
    let staged = super::staged_files(&log, root, &snap)?;
    if out.exists() {
        let mut rd = std::fs::read_dir(&out).map_err(|e| CurateError::io(&out, "list", e))?;
        if rd.next().is_some() {
            return Err(CurateError::AlreadyExists {
                path: out,
                reason: "the checkout folder is not empty".into(),
            });
        }
    }
    // Built beside its final place and renamed into it: a failed checkout leaves nothing
    // that looks like a dataset.
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkout".into());
    let tmp = out.with_file_name(format!(".{name}.checkout-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let mut report = CheckoutReport {
        version,
        out: out.clone(),
        episodes: snap.info.total_episodes,
        frames: snap.info.total_frames,
        linked: 0,
        copied: 0,
        bytes: 0,
    };
    let mut build = || -> Result<()> {
        std::fs::create_dir_all(tmp.join("meta"))
            .map_err(|e| CurateError::io(&tmp, "create directory", e))?;
        for f in &snap.files {
            let from = staged.get(&f.path).map_or(root, |p| p.as_path());
            if link_or_copy(&from.join(&f.path), &tmp.join(&f.path))? {
                report.linked += 1;
            } else {
                report.copied += 1;
            }
            report.bytes += f.size;
        }
        meta::write_meta(&tmp, &snap, Some(r.to_string()), false, Default::default())
    };
    if let Err(e) = build() {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if out.exists() {
        std::fs::remove_dir(&out).map_err(|e| CurateError::io(&out, "remove empty folder", e))?;
    }
    std::fs::rename(&tmp, &out).map_err(|e| CurateError::io(&out, "rename", e))?;
    Ok(report)
}

/// Runs `f` on a plain LeRobot root showing what `r` names: the live path for HEAD (or a
/// dataset without a log), else a temporary checkout (hard links where the temporary folder
/// is on the same file system, copies otherwise), removed afterwards. Never writes to the
/// dataset.
pub fn with_version_root<T>(r: &DatasetRef, f: impl FnOnce(&Path) -> T) -> Result<T> {
    if !r.is_pinned() {
        return Ok(f(r.path()));
    }
    let tmp = std::env::temp_dir().join(format!(
        "collab-{}-{}",
        std::process::id(),
        super::adopt::now_ms()
    ));
    let out = tmp.join("root");
    let guard = RemoveOnDrop(tmp);
    checkout_ref(r, &out)?;
    let result = f(&out);
    drop(guard);
    Ok(result)
}

struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
