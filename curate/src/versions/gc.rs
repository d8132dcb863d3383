//! `gc`: removes what no commit names, once it is older than a grace period (younger files
//! may belong to an append in progress): staging folders of appends that never committed,
//! stray files in `data/`, `meta/episodes/` and `videos/` (LeRobot would load them),
//! temporary files of interrupted writes. Committed files are never touched, nor the log.

use std::collections::HashSet;
use std::path::Path;
use std::time::{Duration, SystemTime};

use serde::Serialize;

use crate::error::{CurateError, Result};
use crate::stage::STAGING_DIR;

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GcItem {
    /// Relative to the dataset root (a folder for staging).
    pub path: String,
    pub bytes: u64,
    pub age_s: u64,
    pub why: &'static str,
}

#[derive(Debug, Clone, Serialize)]
pub struct GcReport {
    pub dry_run: bool,
    pub grace_period_s: u64,
    /// Removed (or, in a dry run, what would be).
    pub removed: Vec<GcItem>,
    /// Unnamed but younger than the grace period: kept.
    pub kept: Vec<GcItem>,
    pub bytes_freed: u64,
}

/// Bytes and newest modification time under `p` (a file or a folder).
fn size_and_mtime(p: &Path) -> (u64, SystemTime) {
    let Ok(md) = std::fs::symlink_metadata(p) else {
        return (0, SystemTime::UNIX_EPOCH);
    };
    let mtime = md.modified().unwrap_or(SystemTime::UNIX_EPOCH);
    if !md.is_dir() {
        return (md.len(), mtime);
    }
    let mut total = (0, mtime);
    if let Ok(rd) = std::fs::read_dir(p) {
        for e in rd.flatten() {
            let (b, t) = size_and_mtime(&e.path());
            total.0 += b;
            total.1 = total.1.max(t);
        }
    }
    total
}

/// Every file under `dir` (relative to `root`).
fn files_under(root: &Path, dir: &str, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(root.join(dir)) else {
        return;
    };
    for e in rd.flatten() {
        let rel = format!("{dir}/{}", e.file_name().to_string_lossy());
        if e.path().is_dir() {
            files_under(root, &rel, out);
        } else {
            out.push(rel);
        }
    }
}

/// Runs gc on the dataset at `root`.
pub fn gc(root: impl AsRef<Path>, grace: Duration, dry_run: bool) -> Result<GcReport> {
    let root = root.as_ref();
    if !super::has_log(root) {
        return Err(CurateError::log(
            super::log::LOG_DIR,
            "the dataset has no log, so nothing says which files are committed",
        ));
    }
    let log = super::open_log(root)?;
    // Committed staged files are moved into place first, so their staging can go.
    let head = if dry_run {
        log.snapshot(log.head()?.unwrap_or(0))?
    } else {
        super::repair::roll_forward(&log, None)?.snapshot
    };
    let shown = super::meta::shown_version(root);
    let named: HashSet<&str> = head.files.iter().map(|f| f.path.as_str()).collect();
    let mut committed_txns = HashSet::new();
    for v in 0..=head.version {
        let c = log.get(v)?;
        // A staging folder whose commit is not yet moved into place is still needed.
        let done = shown.is_some_and(|s| v <= s);
        committed_txns.insert((c.txn, done));
    }
    let now = SystemTime::now();
    let mut candidates: Vec<(String, &'static str, bool)> = Vec::new();

    if let Ok(rd) = std::fs::read_dir(root.join(STAGING_DIR)) {
        for e in rd.flatten() {
            let txn = e.file_name().to_string_lossy().into_owned();
            let rel = format!("{STAGING_DIR}/{txn}");
            if committed_txns.contains(&(txn.clone(), true)) {
                // Already in place: these names are extra links, remove now.
                candidates.push((rel, "staging of a commit already in place", true));
            } else if !committed_txns.contains(&(txn, false)) {
                candidates.push((rel, "staging of an append that never committed", false));
            }
        }
    }
    for dir in ["data", "meta/episodes", "videos"] {
        let mut files = Vec::new();
        files_under(root, dir, &mut files);
        for f in files {
            if named.contains(f.as_str()) {
                continue;
            }
            let name = f.rsplit('/').next().unwrap_or_default();
            let why = if name.starts_with('.') && name.contains(".tmp-") {
                "temporary file of an interrupted write"
            } else {
                "no commit names this file"
            };
            candidates.push((f, why, false));
        }
    }
    let mut meta_files = Vec::new();
    files_under(root, "meta", &mut meta_files);
    for f in meta_files {
        let name = f.rsplit('/').next().unwrap_or_default();
        if !f.starts_with("meta/episodes/") && name.starts_with('.') && name.contains(".tmp-") {
            candidates.push((f, "temporary file of an interrupted write", false));
        }
    }
    let mut log_files = Vec::new();
    files_under(root, super::log::LOG_DIR, &mut log_files);
    for f in log_files {
        // object_store stages a put as `<name>#<n>` and renames or links it into place.
        if f.contains('#') {
            candidates.push((f, "temporary file of an interrupted commit", false));
        }
    }

    let mut report = GcReport {
        dry_run,
        grace_period_s: grace.as_secs(),
        removed: Vec::new(),
        kept: Vec::new(),
        bytes_freed: 0,
    };
    for (rel, why, always) in candidates {
        let p = root.join(&rel);
        let (bytes, mtime) = size_and_mtime(&p);
        let age = now.duration_since(mtime).unwrap_or_default();
        let item = GcItem {
            path: rel,
            bytes,
            age_s: age.as_secs(),
            why,
        };
        if !always && age < grace {
            report.kept.push(item);
            continue;
        }
        if !dry_run {
            let res = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            res.map_err(|e| CurateError::io(&p, "remove", e))?;
        }
        if !always {
            // (Staging of a commit in place only held extra links to the same bytes.)
            report.bytes_freed += bytes;
        }
        report.removed.push(item);
    }
    Ok(report)
}
