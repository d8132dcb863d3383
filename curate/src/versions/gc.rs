//! `gc`: removes what no commit names, once it is older than a grace period (younger files
//! may belong to an append in progress): staging folders of appends that never committed,
//! stray files in `data/`, `meta/episodes/` and `videos/` (LeRobot would load them),
//! temporary files of interrupted writes. Committed files are never touched, nor the log.

use std::collections::HashSet;
use std::path::Path;
use std::time::{Duration, SystemTime};

use serde::Serialize;

use super::consistency::{files_under, is_temp, ProblemKind, FILE_DIRS};
use crate::error::{CurateError, Result};
use crate::layout::{Layout, LayoutKind, TREES_DIR};
use crate::stage::STAGING_DIR;

/// Checkpoints `gc` keeps (the newest; one more in case the newest is being read).
const KEEP_CHECKPOINTS: usize = 2;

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
    /// The commits up to the newest checkpoint packed into one log segment (their files
    /// emptied; every version still reads from the segment). None: no checkpoint yet.
    pub log_packed: Option<super::segment::PackReport>,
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

/// Runs gc on the dataset at `path`. It refuses while the consistency check finds the log
/// behind the live tree (files no commit names may then be a lost commit's only copy); files
/// in `data/`, `meta/episodes/` or `videos/` that no commit names are never deleted here:
/// `collab-data repair` moves them to `_collab/lost+found/`.
pub fn gc(path: impl AsRef<Path>, grace: Duration, dry_run: bool) -> Result<GcReport> {
    gc_with(
        path,
        &GcOptions {
            grace_period: grace,
            dry_run,
            pack_log: false,
        },
    )
}

/// What [`gc_with`] does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GcOptions {
    /// Unnamed files younger than this are kept (an append may still be writing them).
    pub grace_period: Duration,
    /// Only say what would be removed (and packed).
    pub dry_run: bool,
    /// Also pack the commits up to the newest checkpoint into a log segment, emptying their
    /// files (`versions::segment`): the log then stays a few MB however many versions it
    /// has. Off in [`gc`]: whoever reads a commit file's bytes directly (a lineage record's
    /// hash of it) must read them through [`Log::commit_bytes`](super::Log::commit_bytes)
    /// first, which gives the same bytes from the segment.
    pub pack_log: bool,
}

/// [`gc`] with options (log packing).
pub fn gc_with(path: impl AsRef<Path>, o: &GcOptions) -> Result<GcReport> {
    let (grace, dry_run) = (o.grace_period, o.dry_run);
    let mut layout = Layout::resolve(path.as_ref())?;
    if !layout.versioned() {
        return Err(CurateError::log(
            super::log::LOG_DIR,
            "the dataset has no log, so nothing says which files are committed",
        ));
    }
    if layout.kind == LayoutKind::InPlace && !dry_run {
        layout = crate::writer::migrate(&layout)?;
    }
    let root = layout.store.as_path();
    let log = super::open_store_log(&layout, &Default::default())?;
    let head_v = log
        .head()?
        .ok_or_else(|| CurateError::log(super::log::LOG_DIR, "missing version 0"))?;
    // Committed staged files are moved into place first, so their staging can go.
    let head = if dry_run || layout.kind != LayoutKind::Linked {
        log.snapshot(head_v)?
    } else {
        super::repair::roll_forward(&log, &layout, None)?.snapshot
    };
    let problems = super::consistency::check(&layout, &log, &head)?;
    if let Some(p) = problems
        .iter()
        .find(|p| p.kind == ProblemKind::LogBehindLive)
    {
        return Err(CurateError::NeedsRepair {
            path: p.path.clone().into(),
            reason: format!(
                "{}; gc removes nothing while files may be their only copy",
                p.reason
            ),
            repair: layout.repair_command(),
        });
    }
    let shown = match layout.kind {
        LayoutKind::Linked => layout.live_version(),
        _ => Some(head.version),
    };
    let mut committed_txns = HashSet::new();
    for v in 0..=head.version {
        let (c, _) = log
            .read_light(v)?
            .ok_or_else(|| CurateError::log(super::log::commit_path(v), "missing from the log"))?;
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
    for dir in FILE_DIRS.iter().chain(["meta"].iter()) {
        let mut files = Vec::new();
        files_under(root, dir, &mut files);
        for f in files {
            if is_temp(&f) && !candidates.iter().any(|(c, _, _)| *c == f) {
                candidates.push((f, "temporary file of an interrupted write", false));
            }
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

    // Files a compaction replaced: only the versions before it name them.
    for r in &head.retired {
        if root.join(&r.path).exists() {
            let age_ms = super::adopt::now_ms().saturating_sub(r.timestamp_ms);
            if age_ms >= grace.as_millis() as u64 {
                candidates.push((
                    r.path.clone(),
                    "replaced by a compaction older than the grace period (the versions before it can no longer be checked out)",
                    true,
                ));
            }
        }
    }
    // Checkpoints but the newest two, whatever their age (they are derived: any version can
    // be replayed without them, from an older one or from version 0): older versions are
    // then replayed from further back. An episodes part whose checkpoint is gone goes too
    // (one younger than the grace period may be a checkpoint being written).
    let mut heads: Vec<(u64, String)> = Vec::new();
    let mut parts: Vec<(u64, String)> = Vec::new();
    if let Ok(rd) = std::fs::read_dir(root.join(super::log::LOG_DIR)) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some((v, head)) = super::log::parse_checkpoint_name(&name) {
                let rel = format!("{}/{name}", super::log::LOG_DIR);
                if head {
                    heads.push((v, rel));
                } else {
                    parts.push((v, rel));
                }
            }
        }
    }
    heads.sort();
    let mut versions: Vec<u64> = heads.iter().map(|(v, _)| *v).collect();
    versions.dedup();
    let kept_cps: Vec<u64> = versions
        .iter()
        .rev()
        .take(KEEP_CHECKPOINTS)
        .copied()
        .collect();
    for (v, rel) in &heads {
        if !kept_cps.contains(v) {
            candidates.push((rel.clone(), "checkpoint older than the newest two", true));
        }
    }
    for (v, rel) in parts {
        if !kept_cps.contains(&v) {
            // A part whose checkpoint is pruned above goes now; one without any checkpoint
            // waits for the grace period.
            let pruned = heads.iter().any(|(h, _)| *h == v);
            candidates.push((
                rel,
                "episodes part of a checkpoint older than the newest two",
                pruned,
            ));
        }
    }
    let packable = kept_cps.first().copied().unwrap_or(0);

    if let Ok(rd) = std::fs::read_dir(root.join(TREES_DIR)) {
        let live = layout.live_tree();
        let mut trees: Vec<String> = rd
            .flatten()
            .map(|e| format!("{TREES_DIR}/{}", e.file_name().to_string_lossy()))
            .collect();
        trees.sort();
        let finished: Vec<&String> = trees.iter().filter(|t| !t.contains("/.")).collect();
        let newest = finished.last().cloned().cloned();
        for t in &trees {
            if Some(t) == live.as_ref() || Some(t) == newest.as_ref() {
                continue;
            }
            let why = if t.contains("/.") {
                "tree of an interrupted publish"
            } else {
                "tree of an older version (hard links only)"
            };
            candidates.push((t.clone(), why, false));
        }
    }
    let mut report = GcReport {
        dry_run,
        grace_period_s: grace.as_secs(),
        removed: Vec::new(),
        kept: Vec::new(),
        bytes_freed: 0,
        log_packed: None,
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
        // Staging of a commit in place, and trees, only held extra links.
        let extra_links =
            item.path.starts_with(TREES_DIR) || (always && item.path.starts_with(STAGING_DIR));
        if !extra_links {
            report.bytes_freed += bytes;
        }
        report.removed.push(item);
    }
    // Commits up to the newest checkpoint into the log segment (HEAD never reads them).
    if o.pack_log && packable > 1 {
        let _lock = super::meta::MetaLock::acquire_at(
            root,
            super::segment::PACK_LOCK,
            log.options().lock_timeout,
        )?;
        report.log_packed = Some(super::segment::pack(&log, packable, dry_run)?);
    }
    Ok(report)
}
