//! The commit log, `_collab/log/`: numbered commits, checkpoints every
//! [`CHECKPOINT_INTERVAL`] versions, `_last_checkpoint` (a hint to the newest one), and log
//! segments (commits `gc` packed, [`super::segment`]).
//!
//! Versions are contiguous (a writer only creates N+1 after reading N), so HEAD is found by
//! probing object existence, galloping forward from the last checkpoint: O(log d) probes for
//! d commits since it, never a listing of the whole log. A snapshot of version v is the
//! newest checkpoint <= v plus at most a few commits replayed on it. A checkpoint
//! (`collab.checkpoint.v2`) is the snapshot without its episodes plus an episodes part
//! (zstd): readers read the first only (`Want::Light`), writers both; v1 checkpoints (one
//! JSON) are still read. The whole stats.json is in checkpoints; appends after one carry
//! `stats_fold` and are folded in from their episodes files (readers: when asked).

use serde::{Deserialize, Serialize};

use super::commit::{Commit, EpisodeEntry, FileKind, LightCommit, LOG_FORMAT, LOG_FORMAT_V2};
use super::segment;
use super::snapshot::{Omitted, RetiredFile, Snapshot};
use super::store::{Put, Store};
use crate::error::{CurateError, Result};
use crate::options::StoreOptions;
use crate::stats::Stats;

pub const LOG_DIR: &str = "_collab/log";
pub const LAST_CHECKPOINT: &str = "_collab/log/_last_checkpoint";
/// A checkpoint every this many versions (Delta Lake's default too).
pub const CHECKPOINT_INTERVAL: u64 = 10;
const CHECKPOINT_FORMAT: &str = "collab.checkpoint.v1";
const CHECKPOINT2_FORMAT: &str = "collab.checkpoint.v2";
const EPISODES_PART_FORMAT: &str = "collab.checkpoint.v2.episodes";
/// zstd level of a checkpoint's episodes part.
const EPISODES_PART_LEVEL: i32 = 3;

pub fn commit_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.json")
}

/// A checkpoint as written before `collab.checkpoint.v2` (the whole snapshot in one JSON;
/// still read, and pruned by `gc`).
pub fn checkpoint_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.checkpoint.json")
}

/// A `collab.checkpoint.v2` checkpoint: everything but the episodes (what a reader opening
/// the version needs), naming its episodes part.
pub fn checkpoint2_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.checkpoint2.json")
}

/// The episodes part of a v2 checkpoint (zstd JSON; what writers need to dedup and place).
pub fn checkpoint2_episodes_path(version: u64) -> String {
    format!("{LOG_DIR}/{version:020}.checkpoint2.episodes.json.zst")
}

/// The version of a checkpoint file name (either format, either part), and whether it is
/// the part a checkpoint is read from (`.checkpoint.json`, `.checkpoint2.json`).
pub(crate) fn parse_checkpoint_name(name: &str) -> Option<(u64, bool)> {
    for (suffix, head) in [
        (".checkpoint.json", true),
        (".checkpoint2.json", true),
        (".checkpoint2.episodes.json.zst", false),
    ] {
        if let Some(v) = name.strip_suffix(suffix).and_then(|n| n.parse().ok()) {
            return Some((v, head));
        }
    }
    None
}

#[derive(Serialize, Deserialize)]
struct Checkpoint {
    format: String,
    snapshot: Snapshot,
}

/// A v2 checkpoint's own file: the snapshot without its episodes (`episodes`, `added_in`
/// and `retired` left out), and where they are.
#[derive(Serialize, Deserialize)]
struct Checkpoint2 {
    format: String,
    snapshot: Snapshot,
    episodes: EpisodesPart,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct EpisodesPart {
    path: String,
    /// Episodes and frames in it (what a light snapshot counts without reading it).
    count: u64,
    frames: u64,
    /// Of the compressed file.
    size: u64,
    blake3: String,
}

#[derive(Serialize, Deserialize)]
struct EpisodesBody {
    format: String,
    version: u64,
    episodes: Vec<EpisodeEntry>,
    added_in: Vec<u64>,
    /// The snapshot's retired files (what writers and gc need; readers do not).
    #[serde(default)]
    retired: Vec<RetiredFile>,
}

/// How much of a version a caller needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Want {
    /// Everything (writers, verify, diff).
    Full,
    /// No episode list (a v2 checkpoint's episodes part is not read): readers, checkout.
    Light,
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
    /// Segments read so far (commits `gc` packed).
    segments: segment::Cache,
}

impl Log {
    pub(crate) fn new(store: Store, opts: &StoreOptions) -> Log {
        Log {
            store,
            interval: opts.checkpoint_interval,
            opts: opts.clone(),
            segments: segment::Cache::default(),
        }
    }

    pub(crate) fn segments(&self) -> &segment::Cache {
        &self.segments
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
        let Some(mut bytes) = self.store.get(&rel)? else {
            return Ok(None);
        };
        if bytes.is_empty() {
            // Packed by gc: the commit is in a segment.
            bytes = self.segments.commit(&self.store, version)?;
        }
        let c: Commit<S> = serde_json::from_slice(&bytes)
            .map_err(|e| CurateError::log(&rel, format!("not a valid commit: {e}")))?;
        if (c.format != LOG_FORMAT && c.format != LOG_FORMAT_V2) || c.version != version {
            return Err(CurateError::log(
                &rel,
                format!(
                    "holds format {:?} version {}, expected {LOG_FORMAT:?} or {LOG_FORMAT_V2:?} version {version}",
                    c.format, c.version
                ),
            ));
        }
        Ok(Some(c))
    }

    /// The bytes of a commit as it was committed (from its file, or from the log segment
    /// `gc` packed it into: the same bytes), or None if that version does not exist. What
    /// a record of "this version's commit" should hash: after packing, the commit file
    /// itself is empty.
    pub fn commit_bytes(&self, version: u64) -> Result<Option<bytes::Bytes>> {
        match self.store.get(&commit_path(version))? {
            Some(b) if b.is_empty() => Ok(Some(self.segments.commit(&self.store, version)?)),
            other => Ok(other),
        }
    }

    /// A commit that must exist.
    pub fn get(&self, version: u64) -> Result<Commit> {
        self.read(version)?
            .ok_or_else(|| CurateError::log(commit_path(version), "missing from the log"))
    }

    /// Creates the commit's version if no other writer has (put-if-absent).
    pub(crate) fn try_commit(&self, c: &Commit) -> Result<Put> {
        let bytes = serde_json::to_vec(c).expect("a commit serializes");
        if let Some(up) = &self.opts.upstream {
            return up.commit(self, c, bytes);
        }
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

    /// The checkpoint at `version` (v2, else v1), if one is there. `Light`: a v2
    /// checkpoint's episodes are left out.
    fn read_checkpoint(&self, version: u64, want: Want) -> Result<Option<Snapshot>> {
        if let Some(s) = self.read_checkpoint2(version, want)? {
            return Ok(Some(s));
        }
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

    fn read_checkpoint2(&self, version: u64, want: Want) -> Result<Option<Snapshot>> {
        let rel = checkpoint2_path(version);
        let Some(b) = self.store.get(&rel)? else {
            return Ok(None);
        };
        let cp: Checkpoint2 = serde_json::from_slice(&b)
            .map_err(|e| CurateError::log(&rel, format!("not a valid checkpoint: {e}")))?;
        if cp.format != CHECKPOINT2_FORMAT
            || cp.snapshot.version != version
            || cp.episodes.path != checkpoint2_episodes_path(version)
        {
            return Err(CurateError::log(
                &rel,
                format!(
                    "holds format {:?} version {} (episodes in {}), expected {CHECKPOINT2_FORMAT:?} version {version}",
                    cp.format, cp.snapshot.version, cp.episodes.path
                ),
            ));
        }
        let mut s = cp.snapshot;
        let part = cp.episodes;
        if want == Want::Light {
            s.omitted = Some(Omitted {
                episodes: part.count,
                frames: part.frames,
            });
            return Ok(Some(s));
        }
        // Written before its checkpoint; gone only if gc removed both meanwhile.
        let Some(packed) = self.store.get(&part.path)? else {
            return Ok(None);
        };
        if packed.len() as u64 != part.size
            || blake3::hash(&packed).to_hex().as_str() != part.blake3
        {
            return Err(CurateError::log(
                &part.path,
                format!(
                    "{} bytes that are not the {}-byte episodes part checkpoint {version} names",
                    packed.len(),
                    part.size
                ),
            ));
        }
        let raw = zstd::decode_all(&packed[..])
            .map_err(|e| CurateError::log(&part.path, format!("not zstd: {e}")))?;
        let body: EpisodesBody = serde_json::from_slice(&raw)
            .map_err(|e| CurateError::log(&part.path, format!("not a valid episodes part: {e}")))?;
        if body.format != EPISODES_PART_FORMAT
            || body.version != version
            || body.episodes.len() as u64 != part.count
            || body.added_in.len() != body.episodes.len()
        {
            return Err(CurateError::log(
                &part.path,
                format!(
                    "holds format {:?} version {} with {} episodes, expected {EPISODES_PART_FORMAT:?} version {version} with {}",
                    body.format,
                    body.version,
                    body.episodes.len(),
                    part.count
                ),
            ));
        }
        s.episodes = body.episodes;
        s.added_in = body.added_in;
        // (Heads leave them out; extended, not replaced, should one hold some.)
        s.retired.extend(body.retired);
        s.rebuild_keys();
        Ok(Some(s))
    }

    /// The checkpoint at exactly this version, if one was written (whole).
    pub fn checkpoint(&self, version: u64) -> Result<Option<Snapshot>> {
        self.read_checkpoint(version, Want::Full)
    }

    /// Whether a whole checkpoint (either format; a v2 one with its episodes part) is at
    /// this version. One without its part is rewritten by the next refresh.
    pub fn has_checkpoint(&self, version: u64) -> Result<bool> {
        Ok((self.store.exists(&checkpoint2_path(version))?
            && self.store.exists(&checkpoint2_episodes_path(version))?)
            || self.store.exists(&checkpoint_path(version))?)
    }

    /// The newest checkpoint at or below `version`: the multiples of the interval going down
    /// (one probe when checkpoints are up to date; one a crashed writer never wrote is
    /// skipped), no further down than the hint.
    fn checkpoint_at_or_below(&self, version: u64, want: Want) -> Result<Option<Snapshot>> {
        if self.interval == 0 {
            return Ok(None);
        }
        let floor = self
            .last_checkpoint()?
            .filter(|h| *h <= version)
            .unwrap_or(0);
        let mut v = version - version % self.interval;
        while v > 0 && v >= floor {
            if let Some(s) = self.read_checkpoint(v, want)? {
                return Ok(Some(s));
            }
            v -= self.interval;
        }
        if floor > 0 {
            return self.read_checkpoint(floor, want);
        }
        Ok(None)
    }

    /// The dataset at `version`.
    pub fn snapshot(&self, version: u64) -> Result<Snapshot> {
        Ok(self.resolve(version, Want::Full, false)?.0)
    }

    /// The dataset at `version` without its episode list where a checkpoint lets it leave
    /// it out (see [`Snapshot::is_light`]): files, meta/ and totals, what a reader opening
    /// it needs (a v2 checkpoint's episodes part is not read).
    pub fn snapshot_light(&self, version: u64) -> Result<Snapshot> {
        Ok(self.resolve(version, Want::Light, false)?.0)
    }

    /// The dataset at `version`; `defer_stats`: the `stats_fold` commits whose episodes are
    /// still to be folded into its stats are returned instead of folded (a reader folds
    /// them when it is asked for stats).
    pub(crate) fn resolve(
        &self,
        version: u64,
        want: Want,
        defer_stats: bool,
    ) -> Result<(Snapshot, Vec<Commit>)> {
        let mut s = match self.checkpoint_at_or_below(version, want)? {
            Some(s) => s,
            None => Snapshot::from_first(&self.get(0)?)?,
        };
        let folds = self.advance_deferred(&mut s, version)?;
        if defer_stats {
            return Ok((s, folds));
        }
        for c in &folds {
            s.stats = self.fold_stats(s.stats.take(), c)?;
        }
        Ok((s, Vec::new()))
    }

    /// Applies the commits after `snap` up to `to`. Their stats are not parsed: only the
    /// newest commit that carries stats is read in full (a commit's stats replace the ones
    /// before), and the appends after it that carry none (`stats_fold`) are folded in from
    /// their episodes files.
    pub fn advance(&self, snap: &mut Snapshot, to: u64) -> Result<()> {
        for c in self.advance_deferred(snap, to)? {
            snap.stats = self.fold_stats(snap.stats.take(), &c)?;
        }
        Ok(())
    }

    /// [`advance`](Self::advance), leaving the `stats_fold` commits after the newest stats
    /// unfolded: returned, in order.
    pub(crate) fn advance_deferred(&self, snap: &mut Snapshot, to: u64) -> Result<Vec<Commit>> {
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
            snap.stats = self.get(v)?.meta.stats.map(Stats::into_stored);
        }
        Ok(folds)
    }

    /// `base` (the stats of the version before `c`) with `c`'s episodes folded in, when `c`
    /// carries no stats of its own (`stats_fold`); else `base`.
    pub(crate) fn fold_stats(&self, base: Option<Stats>, c: &Commit) -> Result<Option<Stats>> {
        fold_commit_stats(self.store.root(), base, c)
    }

    /// Whether `version` is due a checkpoint.
    pub fn due(&self, version: u64) -> bool {
        self.interval > 0 && version > 0 && version.is_multiple_of(self.interval)
    }

    /// Writes the checkpoint of `snap` (`collab.checkpoint.v2`: its episodes part first,
    /// then the checkpoint naming it; replacing one a crashed writer half-wrote is
    /// impossible: puts are atomic; a second writer writes the same content) and moves the
    /// hint forward.
    pub(crate) fn write_checkpoint(&self, snap: &Snapshot) -> Result<()> {
        if snap.is_light() {
            return Err(CurateError::log(
                checkpoint2_path(snap.version),
                "a checkpoint needs the whole snapshot (this one leaves its episodes out)",
            ));
        }
        #[derive(Serialize)]
        struct BodyOut<'a> {
            format: &'a str,
            version: u64,
            episodes: &'a [EpisodeEntry],
            added_in: &'a [u64],
            retired: &'a [RetiredFile],
        }
        let body = serde_json::to_vec(&BodyOut {
            format: EPISODES_PART_FORMAT,
            version: snap.version,
            episodes: &snap.episodes,
            added_in: &snap.added_in,
            retired: &snap.retired,
        })
        .expect("episodes serialize");
        let part_rel = checkpoint2_episodes_path(snap.version);
        let packed = zstd::encode_all(&body[..], EPISODES_PART_LEVEL)
            .map_err(|e| CurateError::log(&part_rel, format!("zstd: {e}")))?;
        let part = EpisodesPart {
            path: part_rel.clone(),
            count: snap.episodes.len() as u64,
            frames: snap.episodes.iter().map(|e| e.length as u64).sum(),
            size: packed.len() as u64,
            blake3: blake3::hash(&packed).to_hex().to_string(),
        };
        self.store.put(&part_rel, packed)?;
        let cp = Checkpoint2 {
            format: CHECKPOINT2_FORMAT.into(),
            snapshot: snap.without_episodes(),
            episodes: part,
        };
        let bytes = serde_json::to_vec(&cp).expect("a checkpoint serializes");
        self.store.put(&checkpoint2_path(snap.version), bytes)?;
        if self.last_checkpoint()?.is_none_or(|h| h < snap.version) {
            let hint = serde_json::to_vec(&LastCheckpoint {
                version: snap.version,
            })
            .expect("serializes");
            self.store.put(LAST_CHECKPOINT, hint)?;
        }
        Ok(())
    }

    /// Writes `snap` as a `collab.checkpoint.v1` checkpoint, as the code before v2 did (for
    /// tests of old logs).
    #[doc(hidden)]
    pub fn write_checkpoint_v1(&self, snap: &Snapshot) -> Result<()> {
        let cp = Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            snapshot: snap.clone(),
        };
        let bytes = serde_json::to_vec(&cp).expect("a checkpoint serializes");
        self.store.put(&checkpoint_path(snap.version), bytes)
    }
}

/// `base` (the stats of the version before `c`) with `c`'s episodes folded in, when `c`
/// carries no stats of its own (`stats_fold`); else `base`. `root`: the store (or a copy of
/// its files).
pub(crate) fn fold_commit_stats(
    root: &std::path::Path,
    base: Option<Stats>,
    c: &Commit,
) -> Result<Option<Stats>> {
    let Some(fold) = &c.meta.stats_fold else {
        return Ok(base);
    };
    let here = commit_path(c.version);
    let f = c
        .files_added
        .iter()
        .find(|f| f.kind == FileKind::Episodes)
        .ok_or_else(|| CurateError::log(&here, "stats_fold without an episodes file"))?;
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
