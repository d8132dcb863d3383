//! The commit log, `_collab/log/`: numbered commits, checkpoints every
//! [`CHECKPOINT_INTERVAL`] versions, and `_last_checkpoint` (a hint to the newest one).
//!
//! Versions are contiguous (a writer only creates N+1 after reading N), so HEAD is found by
//! probing object existence, galloping forward from the last checkpoint: O(log d) probes for
//! d commits since it, never a listing of the whole log. A snapshot of version v is the
//! newest checkpoint <= v plus at most a few commits replayed on it.

use serde::{Deserialize, Serialize};

use super::commit::{Commit, FileKind, LightCommit, LOG_FORMAT};
use super::snapshot::Snapshot;
use super::store::{Put, Store};
use crate::error::{CurateError, Result};
use crate::options::StoreOptions;
use crate::stats::Stats;

pub const LOG_DIR: &str = "_collab/log";
pub const LAST_CHECKPOINT: &str = "_collab/log/_last_checkpoint";
/// A checkpoint every this many versions (Delta Lake's default too).
pub const CHECKPOINT_INTERVAL: u64 = 10;
const CHECKPOINT_FORMAT: &str = "collab.checkpoint.v1";

pub fn commit_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.json")
}

pub fn checkpoint_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.checkpoint.json")
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    format: String,
    snapshot: Snapshot,
}

#[derive(Serialize, Deserialize)]
struct LastCheckpoint {
    version: u64,
}

/// The log of one dataset.
#[derive(Debug, Clone)]
pub struct Log {
    store: Store,
    interval: u64,
    opts: StoreOptions,
}

impl Log {
    pub(crate) fn new(store: Store, opts: &StoreOptions) -> Log {
        Log {
            store,
            interval: opts.checkpoint_interval,
            opts: opts.clone(),
        }
    }

    pub(crate) fn store(&self) -> &Store {
        &self.store
    }

    pub fn checkpoint_interval(&self) -> u64 {
        self.interval
    }

    pub(crate) fn options(&self) -> &StoreOptions {
        &self.opts
    }

    /// Whether the dataset has a log (version 0 exists).
    pub fn exists(&self) -> Result<bool> {
        self.store.exists(&commit_path(0))
    }

    /// One commit, or None if that version does not exist.
    pub fn read(&self, version: u64) -> Result<Option<Commit>> {
        self.read_as::<crate::stats::Stats>(version)
    }

    /// One commit with its stats skipped (not parsed), and whether it had some.
    pub(crate) fn read_light(&self, version: u64) -> Result<Option<(Commit, bool)>> {
        Ok(self
            .read_as::<serde::de::IgnoredAny>(version)?
            .map(LightCommit::without_stats))
    }

    fn read_as<S: serde::de::DeserializeOwned>(&self, version: u64) -> Result<Option<Commit<S>>> {
        let rel = commit_path(version);
        let Some(bytes) = self.store.get(&rel)? else {
            return Ok(None);
        };
        let c: Commit<S> = serde_json::from_slice(&bytes)
            .map_err(|e| CurateError::log(&rel, format!("not a valid commit: {e}")))?;
        if c.format != LOG_FORMAT || c.version != version {
            return Err(CurateError::log(
                &rel,
                format!(
                    "holds format {:?} version {}, expected {LOG_FORMAT:?} version {version}",
                    c.format, c.version
                ),
            ));
        }
        Ok(Some(c))
    }

    /// A commit that must exist.
    pub fn get(&self, version: u64) -> Result<Commit> {
        self.read(version)?
            .ok_or_else(|| CurateError::log(commit_path(version), "missing from the log"))
    }

    /// Creates the commit's version if no other writer has (put-if-absent).
    pub(crate) fn try_commit(&self, c: &Commit) -> Result<Put> {
        let bytes = serde_json::to_vec(c).expect("a commit serializes");
        self.store.put_if_absent(&commit_path(c.version), bytes)
    }

    fn has(&self, version: u64) -> Result<bool> {
        self.store.exists(&commit_path(version))
    }

    /// The `_last_checkpoint` hint, if present and readable.
    pub fn last_checkpoint(&self) -> Result<Option<u64>> {
        let Some(b) = self.store.get(LAST_CHECKPOINT)? else {
            return Ok(None);
        };
        Ok(serde_json::from_slice::<LastCheckpoint>(&b)
            .ok()
            .map(|l| l.version))
    }

    /// The newest version (None when there is no log).
    pub fn head(&self) -> Result<Option<u64>> {
        let hint = self.last_checkpoint()?.unwrap_or(0);
        let mut lo = if hint > 0 && self.has(hint)? { hint } else { 0 };
        if !self.has(lo)? {
            return Ok(None);
        }
        // Gallop: lo exists; find hi that does not.
        let mut step = 1u64;
        let mut hi = lo + step;
        while self.has(hi)? {
            lo = hi;
            step = step.saturating_mul(2);
            hi = lo.saturating_add(step);
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if self.has(mid)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(Some(lo))
    }

    fn read_checkpoint(&self, version: u64) -> Result<Option<Snapshot>> {
        let rel = checkpoint_path(version);
        let Some(b) = self.store.get(&rel)? else {
            return Ok(None);
        };
        let cp: Checkpoint = serde_json::from_slice(&b)
            .map_err(|e| CurateError::log(&rel, format!("not a valid checkpoint: {e}")))?;
        if cp.format != CHECKPOINT_FORMAT || cp.snapshot.version != version {
            return Err(CurateError::log(
                &rel,
                format!(
                    "holds format {:?} version {}, expected {CHECKPOINT_FORMAT:?} version {version}",
                    cp.format, cp.snapshot.version
                ),
            ));
        }
        let mut s = cp.snapshot;
        s.rebuild_keys();
        Ok(Some(s))
    }

    /// The checkpoint at exactly this version, if one was written.
    pub fn checkpoint(&self, version: u64) -> Result<Option<Snapshot>> {
        self.read_checkpoint(version)
    }

    /// The newest checkpoint at or below `version`: the multiples of the interval going down
    /// (one probe when checkpoints are up to date; one a crashed writer never wrote is
    /// skipped), no further down than the hint.
    fn checkpoint_at_or_below(&self, version: u64) -> Result<Option<Snapshot>> {
        if self.interval == 0 {
            return Ok(None);
        }
        let floor = self
            .last_checkpoint()?
            .filter(|h| *h <= version)
            .unwrap_or(0);
        let mut v = version - version % self.interval;
        while v > 0 && v >= floor {
            if let Some(s) = self.read_checkpoint(v)? {
                return Ok(Some(s));
            }
            v -= self.interval;
        }
        if floor > 0 {
            return self.read_checkpoint(floor);
        }
        Ok(None)
    }

    /// The dataset at `version`.
    pub fn snapshot(&self, version: u64) -> Result<Snapshot> {
        let mut s = match self.checkpoint_at_or_below(version)? {
            Some(s) => s,
            None => Snapshot::from_first(&self.get(0)?)?,
        };
        self.advance(&mut s, version)?;
        Ok(s)
    }

    /// Applies the commits after `snap` up to `to`. Their stats are not parsed: only the
    /// newest commit that carries stats is read in full (a commit's stats replace the ones
    /// before), and the appends after it that carry none (`stats_fold`) are folded in from
    /// their episodes files.
    pub fn advance(&self, snap: &mut Snapshot, to: u64) -> Result<()> {
        let mut newest_stats = None;
        let mut folds: Vec<Commit> = Vec::new();
        while snap.version < to {
            let v = snap.version + 1;
            let (c, had_stats) = self
                .read_light(v)?
                .ok_or_else(|| CurateError::log(commit_path(v), "missing from the log"))?;
            snap.apply(&c)?;
            if had_stats {
                newest_stats = Some(v);
                folds.clear();
            } else if c.meta.stats_fold.is_some() {
                folds.push(c);
            }
        }
        if let Some(v) = newest_stats {
            snap.stats = self.get(v)?.meta.stats;
        }
        for c in &folds {
            snap.stats = self.fold_stats(snap.stats.take(), c)?;
        }
        Ok(())
    }

    /// `base` (the stats of the version before `c`) with `c`'s episodes folded in, when `c`
    /// carries no stats of its own (`stats_fold`); else `base`.
    pub(crate) fn fold_stats(&self, base: Option<Stats>, c: &Commit) -> Result<Option<Stats>> {
        let Some(fold) = &c.meta.stats_fold else {
            return Ok(base);
        };
        let here = commit_path(c.version);
        let f = c
            .files_added
            .iter()
            .find(|f| f.kind == FileKind::Episodes)
            .ok_or_else(|| CurateError::log(&here, "stats_fold without an episodes file"))?;
        let root = self.store.root();
        // In place, or (committed, not yet moved) in its staging.
        let rows = match crate::episodes::load_episode_stats(root, &f.path) {
            Ok(rows) => rows,
            Err(e) => match &c.staging {
                Some(st) if root.join(st).join(&f.path).exists() => {
                    crate::episodes::load_episode_stats(&root.join(st), &f.path)?
                }
                _ => {
                    return Err(CurateError::log(
                        &f.path,
                        format!(
                            "version {}'s stats are folded from this file's per-episode stats, and it cannot be read ({e}); restore it from a backup (`collab-data verify` lists every damaged file)",
                            c.version
                        ),
                    ))
                }
            },
        };
        let mut by_index: std::collections::HashMap<i64, Stats> = rows.into_iter().collect();
        // The version before's stats as the log holds them: a writer's in-memory float32
        // flags (its own fresh episode) must not change what folding gives, or a writer
        // replaying another's commit would compute other stats than a reader does.
        let mut out = base.map(Stats::into_stored);
        for e in &c.episodes_added {
            let mut ep = by_index.remove(&e.episode_index).ok_or_else(|| {
                CurateError::log(
                    &f.path,
                    format!(
                        "no stats row for episode {} (version {})",
                        e.episode_index, c.version
                    ),
                )
            })?;
            for (k, fs) in ep.0.iter_mut() {
                fs.float32 = fold.float32.iter().any(|x| x == k);
            }
            out = Some(match out {
                None => ep,
                Some(prev) => crate::stats::aggregate(&[&prev, &ep]),
            });
        }
        Ok(out)
    }

    /// Whether `version` is due a checkpoint.
    pub fn due(&self, version: u64) -> bool {
        self.interval > 0 && version > 0 && version.is_multiple_of(self.interval)
    }

    /// Writes the checkpoint of `snap` (replacing one a crashed writer half-wrote is
    /// impossible: puts are atomic; a second writer writes the same content) and moves the
    /// hint forward.
    pub(crate) fn write_checkpoint(&self, snap: &Snapshot) -> Result<()> {
        let cp = Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            snapshot: snap.clone(),
        };
        let bytes = serde_json::to_vec(&cp).expect("a checkpoint serializes");
        self.store.put(&checkpoint_path(snap.version), bytes)?;
        if self.last_checkpoint()?.is_none_or(|h| h < snap.version) {
            let hint = serde_json::to_vec(&LastCheckpoint {
                version: snap.version,
            })
            .expect("serializes");
            self.store.put(LAST_CHECKPOINT, hint)?;
        }
        Ok(())
    }
}
