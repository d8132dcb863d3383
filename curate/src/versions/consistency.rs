//! The cheap check a writer runs before it extends a dataset, and `repair`, which fixes what
//! can be fixed without a backup.
//!
//! The check reads HEAD's snapshot and stats (never hashes) every file HEAD names; a file is
//! hashed only when its size or modification time differs from what the live tree's marker
//! sealed at publication. It lists the store's `data/`, `meta/episodes/` and `videos/` and the
//! live tree, so a file nobody committed is found before a new version is built around it.
//! What it finds is a [`Problem`]; an append refuses to run on any
//! ([`CurateError::NeedsRepair`]), naming the first and the command that repairs it.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::log::{commit_path, Log};
use super::meta::{self, CollabMeta, MetaLock};
use super::repair::{build_version_tree, roll_forward};
use super::snapshot::Snapshot;
use crate::error::{CurateError, Result};
use crate::info::{INFO_PATH, STATS_PATH, TASKS_PATH};
use crate::layout::{self, Layout, LayoutKind, LOST_FOUND_DIR};
use crate::stage::file_digest;

/// Folders whose files are the immutable ones a version names.
pub(crate) const FILE_DIRS: [&str; 3] = ["data", "meta/episodes", "videos"];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    /// The live path shows a version the log does not have (commits were deleted).
    LogBehindLive,
    /// A file HEAD names is not in the store.
    MissingFile,
    /// A file HEAD names has other bytes than committed.
    DamagedFile,
    /// A file in the store that no commit names.
    StrayFile,
    /// The live tree lacks a file, has one its version does not name, or its meta/ changed.
    LiveTreeDamaged,
}

/// Who can fix a problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fix {
    /// `collab-data repair` (moves strays aside, relinks, rebuilds the live tree).
    Repair,
    /// Only a backup of the file (or re-ingesting its recordings into a new dataset).
    Restore,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    /// Relative to the store (a live tree's file: relative to the live path).
    pub path: String,
    pub kind: ProblemKind,
    pub reason: String,
    pub fix: Fix,
}

/// Every file under `root/dir`, relative to `root`.
pub fn files_under(root: &Path, dir: &str, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(root.join(dir)) else {
        return;
    };
    for e in rd.flatten() {
        let rel = format!("{dir}/{}", e.file_name().to_string_lossy());
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            files_under(root, &rel, out);
        } else {
            out.push(rel);
        }
    }
}

/// A temporary file of an interrupted write (ours: `.name.tmp-…`).
pub(crate) fn is_temp(rel: &str) -> bool {
    let name = rel.rsplit('/').next().unwrap_or_default();
    name.starts_with('.') && name.contains(".tmp-")
}

/// Staging folders of the commits after `shown` (their files may not be in place yet).
fn pending_staging(log: &Log, shown: Option<u64>, head: u64) -> Result<Vec<String>> {
    let first = shown.map_or(0, |s| s + 1);
    let mut out = Vec::new();
    for v in first..=head {
        if let Some(s) = log.get(v)?.staging {
            out.push(s);
        }
    }
    Ok(out)
}

/// Checks the dataset at `layout` (HEAD = `head`) as an append needs it. Reads only.
pub fn check(layout: &Layout, log: &Log, head: &Snapshot) -> Result<Vec<Problem>> {
    let mut problems = Vec::new();
    let store = &layout.store;
    let shown = layout.live_version();
    if let Some(s) = shown.filter(|&s| s > head.version) {
        problems.push(Problem {
            path: commit_path(head.version + 1),
            kind: ProblemKind::LogBehindLive,
            reason: format!(
                "the live path shows version {s}, but the log's newest commit is {}: the commits after it are missing",
                head.version
            ),
            fix: Fix::Repair,
        });
    }
    let live_tree = layout.live_tree().map(|t| store.join(t));
    let marker: Option<CollabMeta> = live_tree
        .as_deref()
        .and_then(|t| CollabMeta::load(t).ok().flatten());
    let pending = if shown.is_none_or(|s| s < head.version) {
        pending_staging(log, shown, head.version)?
    } else {
        Vec::new()
    };
    for f in &head.files {
        let p = store.join(&f.path);
        let Some(now) = meta::stat_seal(&p) else {
            if pending.iter().any(|s| store.join(s).join(&f.path).exists()) {
                continue; // committed, not yet in place: rolling forward moves it
            }
            let in_tree = live_tree.as_ref().is_some_and(|t| t.join(&f.path).exists());
            problems.push(Problem {
                path: f.path.clone(),
                kind: ProblemKind::MissingFile,
                reason: if in_tree {
                    format!("named by version {} but missing from the store (the live tree still links it)", head.version)
                } else {
                    format!("named by version {} but missing", head.version)
                },
                fix: if in_tree { Fix::Repair } else { Fix::Restore },
            });
            continue;
        };
        if now[0] != f.size {
            problems.push(Problem {
                path: f.path.clone(),
                kind: ProblemKind::DamagedFile,
                reason: format!("{} bytes, but committed with {}", now[0], f.size),
                fix: Fix::Restore,
            });
            continue;
        }
        let sealed = marker.as_ref().and_then(|m| m.seal.get(&f.path));
        if sealed.is_some_and(|s| *s != now) {
            let (_, blake3) = file_digest(&p)?;
            if blake3 != f.blake3 {
                problems.push(Problem {
                    path: f.path.clone(),
                    kind: ProblemKind::DamagedFile,
                    reason: "changed since it was committed (its BLAKE3 differs from the commit's)"
                        .into(),
                    fix: Fix::Restore,
                });
            }
        }
    }
    let named: HashSet<&str> = head.files.iter().map(|f| f.path.as_str()).collect();
    // Files a compaction replaced are still named by the versions before it.
    let kept: HashSet<&str> = head.named_paths().collect();
    for dir in FILE_DIRS {
        let mut files = Vec::new();
        files_under(store, dir, &mut files);
        for rel in files {
            if !kept.contains(rel.as_str()) && !is_temp(&rel) {
                problems.push(Problem {
                    path: rel,
                    kind: ProblemKind::StrayFile,
                    reason: "in the store, but no commit names it".into(),
                    fix: Fix::Repair,
                });
            }
        }
    }
    if let (Some(tree), Some(shown)) = (&live_tree, shown) {
        if shown == head.version {
            check_live_tree(tree, head, &named, &mut problems);
        }
    }
    Ok(problems)
}

/// The live tree against its version: the same files, and meta/ as the marker vouches.
fn check_live_tree(tree: &Path, head: &Snapshot, named: &HashSet<&str>, out: &mut Vec<Problem>) {
    let bad = |out: &mut Vec<Problem>, path: String, reason: String| {
        out.push(Problem {
            path,
            kind: ProblemKind::LiveTreeDamaged,
            reason,
            fix: Fix::Repair,
        })
    };
    for rel in [INFO_PATH, STATS_PATH, TASKS_PATH] {
        let expected = match rel {
            STATS_PATH => head.stats.is_some(),
            TASKS_PATH => !head.tasks.is_empty(),
            _ => true,
        };
        if expected && !tree.join(rel).exists() {
            bad(out, rel.into(), "missing from the live tree".into());
        }
    }
    if meta::intact_marker(tree).is_none()
        && out.iter().all(|p| p.kind != ProblemKind::LiveTreeDamaged)
    {
        bad(
            out,
            meta::COLLAB_META_PATH.into(),
            "the live tree's meta/ files are not the ones its marker vouches for (changed or lost)"
                .into(),
        );
    }
    let mut present = Vec::new();
    for dir in FILE_DIRS {
        files_under(tree, dir, &mut present);
    }
    let present: HashSet<String> = present.into_iter().collect();
    for f in named {
        if !present.contains(*f) {
            bad(
                out,
                f.to_string(),
                "missing from the live tree (LeRobot would not see its frames)".into(),
            );
        }
    }
    let mut extra: Vec<&String> = present
        .iter()
        .filter(|p| !named.contains(p.as_str()))
        .collect();
    extra.sort();
    for p in extra {
        bad(
            out,
            p.clone(),
            "in the live tree, but its version does not name it (LeRobot would load it)".into(),
        );
    }
}

/// The error an append gives when `check` found problems.
pub(crate) fn refusal(layout: &Layout, problems: &[Problem]) -> CurateError {
    let first = &problems[0];
    let more = match problems.len() {
        1 => String::new(),
        n => format!(" (and {} more problem(s))", n - 1),
    };
    let repair = if problems.iter().any(|p| p.fix == Fix::Restore) {
        format!(
            "restore the damaged or missing file(s) from a backup; `collab-data verify {}` lists them",
            layout.live.display()
        )
    } else {
        layout.repair_command()
    };
    CurateError::NeedsRepair {
        path: PathBuf::from(&first.path),
        reason: format!("{}{more}", first.reason),
        repair,
    }
}

/// What `repair` did.
#[derive(Debug, Clone, Serialize)]
pub struct RepairReport {
    pub dataset: PathBuf,
    /// The version the live path shows afterwards.
    pub version: u64,
    /// Problems found before repairing.
    pub found: Vec<Problem>,
    /// What was done, one line each.
    pub actions: Vec<String>,
    /// Problems only a backup fixes (left as they are).
    pub unrepaired: Vec<Problem>,
    /// Where files moved aside went (relative to the store), if any were.
    pub lost_found: Option<String>,
}

/// Repairs the dataset at `path`: finishes an interrupted publish (or a migration to the
/// linked layout), moves files no commit names into `_collab/lost+found/<time>/` (never
/// deletes), relinks files the live tree still holds, and rebuilds the live tree when it was
/// damaged or shows a version the log lost. Files whose bytes are gone are reported.
pub fn repair(path: impl AsRef<Path>, opts: &crate::StoreOptions) -> Result<RepairReport> {
    let layout = Layout::resolve(path.as_ref())?;
    let layout = match layout.kind {
        LayoutKind::Linked => layout,
        LayoutKind::InPlace => crate::writer::migrate(&layout)?,
        LayoutKind::Plain | LayoutKind::Missing => {
            return Err(CurateError::not_found(
                &layout.live,
                "_collab/log",
                "not a versioned dataset: nothing to repair",
            ))
        }
    };
    let log = super::open_store_log(&layout, opts)?;
    let head = log.snapshot(
        log.head()?
            .ok_or_else(|| CurateError::log(super::log::LOG_DIR, "the dataset has no log"))?,
    )?;
    let found = check(&layout, &log, &head)?;
    let mut report = RepairReport {
        dataset: layout.live.clone(),
        version: head.version,
        found: found.clone(),
        actions: Vec::new(),
        unrepaired: Vec::new(),
        lost_found: None,
    };
    let _lock = MetaLock::acquire(&layout.store, opts.lock_timeout)?;
    let stamp = chrono_like_stamp();
    let aside = format!("{LOST_FOUND_DIR}/{stamp}");
    let mut rebuild = false;
    for p in &found {
        match (p.kind, p.fix) {
            (ProblemKind::StrayFile, _) => {
                let to = layout.store.join(&aside).join(&p.path);
                crate::fsio::create_parent(&to)?;
                std::fs::rename(layout.store.join(&p.path), &to)
                    .map_err(|e| CurateError::io(layout.store.join(&p.path), "move aside", e))?;
                report
                    .actions
                    .push(format!("moved {} to {aside}/{}", p.path, p.path));
                report.lost_found = Some(aside.clone());
            }
            (ProblemKind::MissingFile, Fix::Repair) => {
                let tree = layout.store.join(layout.live_tree().unwrap_or_default());
                layout::link_into(&tree, &layout.store, &p.path)?;
                report
                    .actions
                    .push(format!("relinked {} from the live tree", p.path));
            }
            (ProblemKind::LogBehindLive, _) | (ProblemKind::LiveTreeDamaged, _) => rebuild = true,
            _ => report.unrepaired.push(p.clone()),
        }
    }
    drop(_lock);
    if rebuild {
        let _lock = MetaLock::acquire(&layout.store, opts.lock_timeout)?;
        let old = layout.live_tree();
        let tree = build_version_tree(&layout.store, &head, false)?;
        layout::switch_live(&layout, &tree)?;
        report.actions.push(format!(
            "rebuilt the live tree for version {} ({tree})",
            head.version
        ));
        if let Some(old) = old {
            let to = layout.store.join(&aside).join("trees");
            std::fs::create_dir_all(&to)
                .map_err(|e| CurateError::io(&to, "create directory", e))?;
            let name = old.rsplit('/').next().unwrap_or_default().to_string();
            if std::fs::rename(layout.store.join(&old), to.join(&name)).is_ok() {
                report.actions.push(format!(
                    "moved the damaged tree {old} to {aside}/trees/{name}"
                ));
                report.lost_found = Some(aside.clone());
            }
        }
    }
    let rf = roll_forward(&log, &layout, Some(head))?;
    if rf.repaired {
        report.actions.push(format!(
            "published version {} (an interrupted append)",
            rf.snapshot.version
        ));
    }
    report.version = rf.snapshot.version;
    Ok(report)
}

/// A lost+found folder name from the clock (`2026-12-15T04-07-14Z`-like, no colons).
fn chrono_like_stamp() -> String {
    collab_ingest::writer::now_rfc3339().replace(':', "-")
}
