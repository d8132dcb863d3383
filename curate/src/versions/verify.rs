//! `verify`: every commit replayed and checked, every file's size and BLAKE3, every episodes
//! file against the log, every checkpoint against the replay, `meta/` against HEAD, LeRobot's
//! invariants on HEAD (`validate`), and nothing LeRobot would load that no commit names.
//!
//! Every version is checked without building each one: version v is the files and episodes
//! of commits 0..=v, so checking each commit's additions (contiguous indices, tasks, totals,
//! stats counts) and each file once covers them all.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::commit::{Commit, FileKind, Operation};
use super::consistency::{Fix, ProblemKind};
use super::log::{checkpoint2_path, checkpoint_path, commit_path};
use super::snapshot::Snapshot;
use crate::episodes;
use crate::error::CurateError;
use crate::features;
use crate::info::{DatasetInfo, EPISODES_DIR, INFO_PATH, STATS_PATH, TASKS_PATH};
use crate::layout::{Layout, LayoutKind};
use crate::parquet_io;
use crate::stage::{file_digest, STAGING_DIR};
use crate::stats::Stats;
use crate::tasks;
use crate::validate::{validate, Violation};

#[derive(Debug, Clone, Serialize)]
pub struct VerifyReport {
    pub root: PathBuf,
    /// Whether the dataset has a log (without one it is checked as a plain LeRobot root).
    pub versioned: bool,
    pub head: Option<u64>,
    /// `meta/` was behind the log (a writer had not finished, or crashed) and was rolled
    /// forward first.
    pub repaired: bool,
    pub versions_checked: u64,
    pub checkpoints_checked: u64,
    pub files_checked: usize,
    pub bytes_checked: u64,
    pub problems: Vec<Violation>,
    /// Not problems: e.g. staging left by an interrupted append (`gc` removes it).
    pub notes: Vec<String>,
}

impl VerifyReport {
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }

    fn bad(
        &mut self,
        file: impl Into<String>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) {
        self.problems.push(Violation {
            file: file.into(),
            field: field.into(),
            reason: reason.into(),
        });
    }
}

/// Checks what one commit adds, against the snapshot before it.
fn check_commit(r: &mut VerifyReport, before: Option<&Snapshot>, c: &Commit) {
    let here = commit_path(c.version);
    let (mut episodes, mut frames) = before.map_or((0i64, 0i64), |s| {
        (s.episodes.len() as i64, s.info.total_frames as i64)
    });
    // Retired files too: a path an older version names never gets other bytes.
    let known: HashSet<&str> = before
        .map(|s| s.named_paths().collect())
        .unwrap_or_default();
    let mut tasks: Vec<String> = before.map(|s| s.tasks.clone()).unwrap_or_default();
    tasks.extend(c.meta.tasks_added.iter().cloned());
    let data_here: HashSet<&str> = c
        .files_added
        .iter()
        .filter(|f| f.kind == FileKind::Data)
        .map(|f| f.path.as_str())
        .collect();
    for f in &c.files_added {
        let prefix = match f.kind {
            FileKind::Data => "data/",
            FileKind::Episodes => "meta/episodes/",
            FileKind::Video => "videos/",
        };
        if !f.path.starts_with(prefix) || f.path.contains("..") {
            r.bad(
                &here,
                "files_added",
                format!("{} is not a {prefix} path", f.path),
            );
        }
        if known.contains(f.path.as_str()) {
            r.bad(
                &here,
                "files_added",
                format!("{} was already added by an earlier version", f.path),
            );
        }
        if f.blake3.len() != 64 || !f.blake3.bytes().all(|b| b.is_ascii_hexdigit()) {
            r.bad(
                &here,
                "files_added",
                format!("{}: blake3 {:?} is not 64 hex digits", f.path, f.blake3),
            );
        }
    }
    for e in &c.episodes_added {
        let field = format!("episodes_added[{}]", e.episode_index);
        if e.episode_index != episodes {
            r.bad(
                &here,
                &field,
                format!(
                    "episode_index {} should be {episodes} (positional)",
                    e.episode_index
                ),
            );
        }
        if e.dataset_from_index != frames
            || e.dataset_to_index - e.dataset_from_index != e.length
            || e.length <= 0
        {
            r.bad(
                &here,
                &field,
                format!(
                    "frames {}..{} (length {}) do not continue at {frames}",
                    e.dataset_from_index, e.dataset_to_index, e.length
                ),
            );
        }
        if tasks.get(e.task_index as usize) != Some(&e.task) {
            r.bad(
                &here,
                &field,
                format!("task_index {} is not task {:?}", e.task_index, e.task),
            );
        }
        if !data_here.contains(e.data_file.as_str()) {
            r.bad(
                &here,
                &field,
                format!("data file {} is not added by this commit", e.data_file),
            );
        }
        episodes += 1;
        frames += e.length;
    }
    let keys: Vec<String> = c
        .episodes_added
        .iter()
        .filter_map(|e| e.key().map(|k| format!("{k}@{}", e.content_hash)))
        .collect();
    if keys != c.idempotency_keys {
        r.bad(
            &here,
            "idempotency_keys",
            "differ from the episodes the commit adds",
        );
    }
    if let Some(stats) = &c.meta.stats {
        if let Some(s) = stats.get(features::INDEX) {
            if s.count != frames as u64 {
                r.bad(
                    &here,
                    "meta.stats.index.count",
                    format!("{} frames counted, the version has {frames}", s.count),
                );
            }
        }
    } else if frames > 0 && c.operation != Operation::Compact && c.meta.stats_fold.is_none() {
        r.bad(&here, "meta.stats", "missing, but the version has frames");
    }
    if c.operation == Operation::Compact {
        check_compaction(r, before, c);
    }
}

/// A compaction: it removes files the version before names, moves episodes only out of
/// the data files it removes and into the ones it adds, and keeps the totals.
fn check_compaction(r: &mut VerifyReport, before: Option<&Snapshot>, c: &Commit) {
    let here = commit_path(c.version);
    let Some(before) = before else {
        r.bad(&here, "operation", "version 0 cannot be a compaction");
        return;
    };
    let named: HashSet<&str> = before.files.iter().map(|f| f.path.as_str()).collect();
    let removed: HashSet<&str> = c.files_removed.iter().map(String::as_str).collect();
    let added: HashSet<&str> = c.files_added.iter().map(|f| f.path.as_str()).collect();
    for rel in &c.files_removed {
        if !named.contains(rel.as_str()) {
            r.bad(
                &here,
                "files_removed",
                format!("{rel} is not named by version {}", before.version),
            );
        }
    }
    for (from, to) in &c.data_files_moved {
        if !removed.contains(from.as_str()) || !added.contains(to.as_str()) {
            r.bad(
                &here,
                "data_files_moved",
                format!("{from} -> {to}: must move a removed data file to an added one"),
            );
        }
    }
    if c.meta.total_episodes != before.info.total_episodes
        || c.meta.total_frames != before.info.total_frames
        || c.meta.total_tasks != before.info.total_tasks
    {
        r.bad(&here, "meta", "a compaction changed the totals");
    }
}

/// Whether `c`'s episodes file is gone from the store and its staging (gc removes files a
/// compaction replaced).
fn retired_gone(root: &Path, c: &Commit) -> bool {
    c.files_added
        .iter()
        .filter(|f| f.kind == FileKind::Episodes)
        .all(|f| {
            !root.join(&f.path).exists()
                && c.staging
                    .as_ref()
                    .is_none_or(|st| !root.join(st).join(&f.path).exists())
        })
}

/// Every log segment holds exactly the commits its name says, and a commit file that still
/// has its bytes (a gc was interrupted) holds the same commit as the segment.
fn check_segments(r: &mut VerifyReport, log: &super::Log, head: u64) {
    for (first, last, rel) in super::segment::list(log.store().root()) {
        let seg = match super::segment::Segment::load(log.store(), &rel) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(e) => {
                r.bad(&rel, "<file>", e.to_string());
                continue;
            }
        };
        if last > head {
            r.bad(
                &rel,
                "<name>",
                format!("holds versions up to {last}, HEAD is {head}"),
            );
        }
        for v in first..=last.min(head) {
            let line = seg.get(v).unwrap_or_default();
            let parsed: Option<Commit<serde::de::IgnoredAny>> = serde_json::from_slice(&line).ok();
            if parsed.is_none_or(|c| c.version != v) {
                r.bad(
                    &rel,
                    format!("line {}", v - first + 1),
                    format!("is not commit {v}"),
                );
                continue;
            }
            match log.store().get(&commit_path(v)) {
                Ok(Some(b)) if !b.is_empty() && b != line => r.bad(
                    commit_path(v),
                    "<file>",
                    format!("differs from the commit {rel} holds for version {v}"),
                ),
                Ok(None) => r.bad(
                    commit_path(v),
                    "<file>",
                    "missing (a packed commit keeps an empty file, so its version stays taken)",
                ),
                _ => {}
            }
        }
    }
}

/// Size and BLAKE3 of every file, on a few threads.
/// Where a committed file is: the store, or its staging (committed, not yet in place).
type Staged = HashMap<String, PathBuf>;

fn at<'a>(root: &'a Path, staged: &'a Staged, rel: &str) -> &'a Path {
    staged.get(rel).map_or(root, |p| p.as_path())
}

fn check_files(r: &mut VerifyReport, root: &Path, staged: &Staged, snap: &Snapshot) {
    let files = &snap.files;
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 8);
    type Digest = std::result::Result<(u64, String), String>;
    let results: Vec<(usize, Digest)> = std::thread::scope(|s| {
        let jobs: Vec<_> = (0..workers)
            .map(|w| {
                s.spawn(move || {
                    (w..files.len())
                        .step_by(workers)
                        .map(|i| {
                            (
                                i,
                                file_digest(&at(root, staged, &files[i].path).join(&files[i].path))
                                    .map_err(|e| e.to_string()),
                            )
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        jobs.into_iter()
            .flat_map(|j| j.join().expect("hash thread"))
            .collect()
    });
    for (i, res) in results {
        let f = &files[i];
        match res {
            Ok((size, hash)) => {
                r.files_checked += 1;
                r.bytes_checked += size;
                if size != f.size || hash != f.blake3 {
                    r.bad(
                        &f.path,
                        "<file>",
                        format!(
                            "is {size} bytes with blake3 {hash}; the log says {} bytes, {}",
                            f.size, f.blake3
                        ),
                    );
                }
            }
            Err(e) => r.bad(&f.path, "<file>", format!("committed but unreadable: {e}")),
        }
    }
}

/// Every episodes file's rows against the log's entries, every data file's row count.
fn check_contents(r: &mut VerifyReport, root: &Path, staged: &Staged, snap: &Snapshot) {
    let by_index: HashMap<i64, usize> = snap
        .episodes
        .iter()
        .enumerate()
        .map(|(i, e)| (e.episode_index, i))
        .collect();
    let mut seen = 0usize;
    for f in snap.files_of(FileKind::Episodes) {
        let rows = match episodes::load_episodes_file(at(root, staged, &f.path), &f.path) {
            Ok(rows) => rows,
            Err(e) => {
                r.bad(&f.path, "<file>", e.to_string());
                continue;
            }
        };
        for row in rows {
            seen += 1;
            let Some(e) = by_index.get(&row.episode_index).map(|&i| &snap.episodes[i]) else {
                r.bad(
                    &f.path,
                    "episode_index",
                    format!(
                        "row for episode {} that the log does not have",
                        row.episode_index
                    ),
                );
                continue;
            };
            let data_file = snap
                .info
                .data_file(row.data_chunk_index as u64, row.data_file_index as u64);
            let c = row.collab.clone().unwrap_or_default();
            let same = row.length == e.length
                && row.dataset_from_index == e.dataset_from_index
                && row.dataset_to_index == e.dataset_to_index
                && data_file == e.data_file
                && row.tasks.first() == Some(&e.task)
                && c.recording_uid == e.recording_uid
                && c.episode_uid == e.episode_uid
                && c.content_hash == e.content_hash;
            if !same {
                r.bad(
                    &f.path,
                    format!("episode {}", row.episode_index),
                    "its row differs from the log's entry",
                );
            }
        }
    }
    if seen != snap.episodes.len() {
        r.bad(
            EPISODES_DIR,
            "<rows>",
            format!(
                "{seen} episode rows in the committed files, the log has {}",
                snap.episodes.len()
            ),
        );
    }
    let mut rows_of: HashMap<&str, i64> = HashMap::new();
    for e in &snap.episodes {
        *rows_of.entry(e.data_file.as_str()).or_default() += e.length;
    }
    for f in snap.files_of(FileKind::Data) {
        match parquet_io::read_metadata(at(root, staged, &f.path), &f.path) {
            Ok((md, _)) => {
                let n = md.file_metadata().num_rows();
                let want = rows_of.get(f.path.as_str()).copied().unwrap_or(0);
                if n != want {
                    r.bad(
                        &f.path,
                        "<rows>",
                        format!("{n} rows, its episodes have {want} frames"),
                    );
                }
            }
            Err(e) => r.bad(&f.path, "<file>", e.to_string()),
        }
    }
}

fn sorted(s: &Stats) -> Vec<(String, serde_json::Value)> {
    let mut v: Vec<_> = s.0.iter().map(|(k, f)| (k.clone(), f.to_json())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// `meta/` must be HEAD's.
fn check_meta(r: &mut VerifyReport, root: &Path, snap: &Snapshot) {
    match DatasetInfo::load(root) {
        Ok(i) if i == snap.info => {}
        Ok(_) => r.bad(
            INFO_PATH,
            "<file>",
            format!("differs from version {}'s", snap.version),
        ),
        Err(e) => r.bad(INFO_PATH, "<file>", e.to_string()),
    }
    if !snap.tasks.is_empty() {
        match tasks::load(root) {
            Ok(t) if t.by_position() == snap.tasks => {}
            Ok(_) => r.bad(
                TASKS_PATH,
                "<file>",
                format!("differs from version {}'s", snap.version),
            ),
            Err(e) => r.bad(TASKS_PATH, "<file>", e.to_string()),
        }
    }
    if let Some(want) = &snap.stats {
        let got = std::fs::read(root.join(STATS_PATH))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| Stats::from_json(&v, STATS_PATH).ok());
        if got.as_ref().map(sorted) != Some(sorted(want)) {
            r.bad(
                STATS_PATH,
                "<file>",
                format!("differs from version {}'s", snap.version),
            );
        }
    }
    match super::meta::intact_marker(root) {
        Some(m) if m.version == Some(snap.version) => {}
        Some(m) => r.bad(
            super::meta::COLLAB_META_PATH,
            "version",
            format!("says {:?}, not {}", m.version, snap.version),
        ),
        None if !root.join(super::meta::COLLAB_META_PATH).exists() => r.bad(
            super::meta::COLLAB_META_PATH,
            "<file>",
            "missing",
        ),
        None => r.bad(
            super::meta::COLLAB_META_PATH,
            "meta_blake3",
            "the meta/ files are not the ones this marker vouches for (one was changed or lost; see the problems above)",
        ),
    }
}

/// What the cheap consistency check finds, with the advice that fixes it; staging left behind.
fn check_consistency(r: &mut VerifyReport, layout: &Layout, log: &super::Log, snap: &Snapshot) {
    let problems = match super::consistency::check(layout, log, snap) {
        Ok(p) => p,
        Err(e) => {
            r.bad(super::log::LOG_DIR, "<consistency>", e.to_string());
            return;
        }
    };
    for p in problems {
        // Already reported by the checksum pass.
        if matches!(p.kind, ProblemKind::DamagedFile | ProblemKind::MissingFile) {
            continue;
        }
        let advice = match (p.kind, p.fix) {
            (ProblemKind::StrayFile, _) | (ProblemKind::LogBehindLive, _) => format!(
                "`{}` moves it to {} (nothing is deleted: it may be the only copy of a lost commit's episodes)",
                layout.repair_command(),
                crate::layout::LOST_FOUND_DIR
            ),
            (_, Fix::Repair) => format!("`{}` rebuilds the live tree", layout.repair_command()),
            (_, Fix::Restore) => "restore it from a backup".into(),
        };
        r.bad(&p.path, "<file>", format!("{}; {advice}", p.reason));
    }
    if let Ok(rd) = std::fs::read_dir(layout.store.join(STAGING_DIR)) {
        let n = rd.count();
        if n > 0 {
            r.notes.push(format!(
                "{n} staging folder(s) under {STAGING_DIR} (an interrupted append, or one in progress; `gc` removes those no commit needs)"
            ));
        }
    }
}

/// Verifies the dataset at `path`. Reads only: a dataset a crashed writer left behind its
/// log is checked as the log says, and the note says what the next writer (or `repair`)
/// will finish.
pub fn verify(path: impl AsRef<Path>) -> crate::error::Result<VerifyReport> {
    let layout = Layout::resolve(path.as_ref())?;
    let root = layout.store.as_path();
    let mut r = VerifyReport {
        root: layout.live.clone(),
        versioned: layout.versioned() && layout.store.join(commit_path(0)).exists(),
        head: None,
        repaired: false,
        versions_checked: 0,
        checkpoints_checked: 0,
        files_checked: 0,
        bytes_checked: 0,
        problems: Vec::new(),
        notes: Vec::new(),
    };
    if !r.versioned {
        if layout.kind == LayoutKind::Missing {
            return Err(CurateError::not_found(
                &layout.live,
                "dataset",
                "no dataset here",
            ));
        }
        r.notes
            .push("no log: checked as a plain LeRobot root".into());
        r.problems = validate(&layout.live);
        return Ok(r);
    }
    let log = super::open_log(root)?;
    let head = log.head()?.unwrap_or(0);
    r.head = Some(head);
    let mut snap: Option<Snapshot> = None;
    // The first version whose stats could not be folded back (its episodes file was
    // replaced by a compaction and removed by gc), until a commit carries stats again.
    let mut stats_lost: Option<u64> = None;
    for v in 0..=head {
        let c = match log.get(v) {
            Ok(c) => c,
            Err(e) => {
                r.bad(commit_path(v), "<file>", e.to_string());
                break;
            }
        };
        check_commit(&mut r, snap.as_ref(), &c);
        let next = match snap.take() {
            None => Snapshot::from_first(&c),
            Some(mut s) => s.apply(&c).and_then(|_| {
                // An append without stats of its own: its episodes folded in.
                if c.meta.stats.is_some() {
                    if let Some(from) = stats_lost.take() {
                        r.notes.push(format!(
                            "the stats of versions {from}..{} were not folded back: the episodes files of those versions were replaced by a compaction and removed by gc (those versions can no longer be checked out)",
                            v - 1
                        ));
                    }
                }
                if c.meta.stats_fold.is_some() && stats_lost.is_none() {
                    match log.fold_stats(s.stats.take(), &c) {
                        Ok(st) => s.stats = st,
                        Err(_) if retired_gone(root, &c) => {
                            stats_lost = Some(v);
                            return Ok(s);
                        }
                        Err(e) => return Err(e),
                    }
                    let n = s.stats.as_ref().and_then(|st| st.get(features::INDEX));
                    if n.is_none_or(|st| st.count != s.info.total_frames) {
                        r.bad(
                            commit_path(v),
                            "meta.stats_fold",
                            "folding its episodes' stats does not count the version's frames",
                        );
                    }
                }
                Ok(s)
            }),
        };
        match next {
            Ok(s) => snap = Some(s),
            Err(e) => {
                r.bad(commit_path(v), "<commit>", e.to_string());
                break;
            }
        }
        r.versions_checked += 1;
        let cp_path = if log.store().exists(&checkpoint2_path(v)).unwrap_or(false) {
            checkpoint2_path(v)
        } else {
            checkpoint_path(v)
        };
        match log.checkpoint(v) {
            Ok(Some(cp)) => {
                r.checkpoints_checked += 1;
                if let (Some(from), Some(s)) = (stats_lost, snap.as_mut()) {
                    // The stats could not be folded back (their episodes files are gone):
                    // the checkpoint holds them; the rest must still match.
                    s.stats = cp.stats.clone();
                    stats_lost = None;
                    if v > from {
                        r.notes.push(format!(
                            "the stats of versions {from}..{} were not folded back: the episodes files of those versions were replaced by a compaction and removed by gc (those versions can no longer be checked out)",
                            v - 1
                        ));
                    }
                }
                if Some(&cp) != snap.as_ref() {
                    r.bad(&cp_path, "<file>", "differs from replaying the log");
                }
            }
            // A v2 checkpoint whose episodes part is gone (readers skip it).
            Ok(None) if cp_path == checkpoint2_path(v) => r.bad(
                &cp_path,
                "episodes",
                format!(
                    "its episodes part {} is missing",
                    super::log::checkpoint2_episodes_path(v)
                ),
            ),
            Ok(None) => {}
            Err(e) => r.bad(&cp_path, "<file>", e.to_string()),
        }
    }
    check_segments(&mut r, &log, head);
    let Some(snap) = snap else {
        return Ok(r);
    };
    let staged = match super::staged_files(&log, root, &snap) {
        Ok(s) => s,
        Err(e) => {
            r.bad(super::log::LOG_DIR, "<staging>", e.to_string());
            Staged::new()
        }
    };
    check_files(&mut r, root, &staged, &snap);
    check_contents(&mut r, root, &staged, &snap);
    check_consistency(&mut r, &layout, &log, &snap);
    let shown = match layout.kind {
        LayoutKind::Linked => layout.live_version(),
        _ => Some(snap.version),
    };
    if shown.is_some_and(|s| s < snap.version) || shown.is_none() {
        r.repaired = false;
        r.notes.push(format!(
            "the live path shows {}, HEAD is version {}: an append was interrupted after its commit; the next writer or `{}` publishes it",
            shown.map_or("nothing".to_string(), |s| format!("version {s}")),
            snap.version,
            layout.repair_command()
        ));
    } else if shown == Some(snap.version) && layout.live.exists() {
        check_meta(&mut r, &layout.live, &snap);
        r.problems.extend(validate(&layout.live));
    }
    Ok(r)
}
