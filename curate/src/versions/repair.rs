//! Rolling forward: making the live path show HEAD.
//!
//! After a commit, its files are moved from `_collab/staging/<txn>/` to their place in the
//! store (hard links, put-if-absent), HEAD's tree is built and the live link switched to it
//! (see `layout`). The same routine finishes the job after a crash anywhere after the
//! commit: the log is the truth, everything else is derived from it. It runs under the meta
//! lock, so two writers never interleave and the live link never moves backwards.

use std::collections::BTreeMap;
use std::path::Path;

use super::commit::Commit;
use super::fault;
use super::log::Log;
use super::meta::{self, MetaLock};
use super::snapshot::Snapshot;
use super::store::Put;
use crate::error::{CurateError, Result};
use crate::layout::{self, Layout};

/// Moves a commit's files into place, from its staging folder; files already in place (with
/// the committed size) are left alone, so running it twice, or in two processes, is fine.
pub(crate) fn publish(log: &Log, c: &Commit, faults: bool) -> Result<()> {
    let store = log.store();
    let mut moved = 0usize;
    for f in &c.files_added {
        match store.size(&f.path)? {
            Some(s) if s == f.size => continue,
            Some(s) => {
                return Err(CurateError::log(
                    &f.path,
                    format!(
                    "version {} names this file with {} bytes, but a {s}-byte file is in its place",
                    c.version, f.size
                ),
                ))
            }
            None => {}
        }
        let Some(staging) = &c.staging else {
            return Err(CurateError::log(
                &f.path,
                format!("committed in version {} but missing", c.version),
            ));
        };
        let from = format!("{staging}/{}", f.path);
        match store.copy_if_absent(&from, &f.path) {
            Ok(Put::Created) => {}
            Ok(Put::AlreadyExists) => {}
            // Another process published it and removed the staging folder meanwhile.
            Err(_) if store.size(&f.path)? == Some(f.size) => {}
            Err(e) => {
                return Err(CurateError::log(
                    &f.path,
                    format!(
                        "committed in version {} but neither in place nor staged ({e})",
                        c.version
                    ),
                ))
            }
        }
        if store.size(&f.path)? != Some(f.size) {
            return Err(CurateError::log(
                &f.path,
                format!(
                    "not the {}-byte file version {} committed",
                    f.size, c.version
                ),
            ));
        }
        moved += 1;
        if faults && moved == 1 {
            fault::point("mid-publish")?;
        }
    }
    if let Some(staging) = &c.staging {
        // Every file is in place: the staged names are only extra links now.
        let dir = store.root().join(staging);
        if dir.exists() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    Ok(())
}

/// What rolling forward found.
#[derive(Debug)]
pub struct RollForward {
    /// The dataset at HEAD.
    pub snapshot: Snapshot,
    /// Whether the live path was behind the log (a writer had not finished, or crashed).
    pub repaired: bool,
}

/// Brings the live path to HEAD: publishes the files of every version it does not show yet,
/// builds HEAD's tree, switches the live link to it, writes a checkpoint that is due. `known`
/// is a snapshot the caller already has (at or below HEAD), to avoid reading the log again.
/// Writers only: readers never call this.
#[tracing::instrument(level = "debug", skip_all, fields(dataset = %layout.live.display()))]
pub fn roll_forward(log: &Log, layout: &Layout, known: Option<Snapshot>) -> Result<RollForward> {
    let head = log
        .head()?
        .ok_or_else(|| CurateError::log(super::log::LOG_DIR, "the dataset has no log"))?;
    let load = |known: Option<Snapshot>, to: u64| -> Result<Snapshot> {
        match known {
            Some(mut s) if s.version <= to => {
                log.advance(&mut s, to)?;
                Ok(s)
            }
            _ => log.snapshot(to),
        }
    };
    if layout.live_version() == Some(head) {
        return Ok(RollForward {
            snapshot: load(known, head)?,
            repaired: false,
        });
    }
    let lock = MetaLock::acquire(&layout.store, log.options().lock_timeout)?;
    // Under the lock: what is HEAD now, and what does the live path show?
    let head = log.head()?.unwrap_or(head);
    let shown = layout.live_version();
    if shown.is_some_and(|s| s >= head) {
        return Ok(RollForward {
            snapshot: load(known, head)?,
            repaired: false,
        });
    }
    let first = shown.map_or(0, |s| s + 1);
    for v in first..=head {
        publish(log, &log.get(v)?, true)?;
    }
    fault::point("after-publish")?;
    let snap = load(known, head)?;
    let tree = build_version_tree(&layout.store, &snap, true)?;
    layout::switch_live(layout, &tree)?;
    tracing::debug!(version = head, tree = %tree, "live link switched");
    drop(lock);
    layout::prune_trees(&layout.store, Some(&tree), None);
    ensure_checkpoint(log, &snap)?;
    Ok(RollForward {
        snapshot: snap,
        repaired: true,
    })
}

/// Builds the tree of `snap` in the store: a hard link to each of its files, its meta/ (sealing
/// every file's size and time), `_collab -> ../..`. Returns its path relative to the store.
pub(crate) fn build_version_tree(store: &Path, snap: &Snapshot, faults: bool) -> Result<String> {
    layout::build_tree(store, snap.version, |dir| {
        let mut seal = BTreeMap::new();
        for f in &snap.files {
            layout::link_into(store, dir, &f.path)?;
            if let Some(s) = meta::stat_seal(&store.join(&f.path)) {
                seal.insert(f.path.clone(), s);
            }
        }
        meta::write_meta(dir, snap, None, faults, seal)
    })
}

/// Writes the newest due checkpoint at or below HEAD if it is missing.
pub(crate) fn ensure_checkpoint(log: &Log, head: &Snapshot) -> Result<()> {
    let k = log.checkpoint_interval();
    if k == 0 || head.version < k {
        return Ok(());
    }
    let due = head.version - head.version % k;
    if log.has_checkpoint(due)? {
        return Ok(());
    }
    fault::point("before-checkpoint")?;
    if due == head.version && !head.is_light() {
        log.write_checkpoint(head)
    } else {
        log.write_checkpoint(&log.snapshot(due)?)
    }
}
