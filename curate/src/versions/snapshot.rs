//! The state of a dataset at one version: what replaying the log up to it gives, and what a
//! checkpoint stores.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::commit::{Commit, EpisodeEntry, FileEntry, FileKind, Operation};
use crate::error::{CurateError, Result};
use crate::info::DatasetInfo;
use crate::stats::Stats;

/// A file a compaction replaced.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RetiredFile {
    pub path: String,
    /// The compaction that replaced it.
    pub version: u64,
    /// When that compaction was committed (ms since the Unix epoch; `gc` compares).
    pub timestamp_ms: u64,
}

/// What a light snapshot leaves out: the episodes of the checkpoint it starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Omitted {
    pub episodes: u64,
    pub frames: u64,
}

/// A dataset at one version: its meta/ (info, tasks, stats), every file and every episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub version: u64,
    /// When this version was committed (RFC 3339 UTC).
    pub timestamp: String,
    pub repo_id: String,
    /// meta/info.json at this version (totals and splits included).
    pub info: DatasetInfo,
    /// meta/tasks.parquet: `tasks[i]` has task_index `i`.
    pub tasks: Vec<String>,
    /// meta/stats.json (None while there are no episodes), as the log holds it: never with
    /// the in-memory `float32` flags of a writer's fresh episode stats, so replaying the log
    /// from here gives the same stats in every process (a writer keeps its flagged copy
    /// apart, `Dataset::stats`).
    pub stats: Option<Stats>,
    /// Every file, in the order committed.
    pub files: Vec<FileEntry>,
    /// Every episode, in episode_index order (in a light snapshot, only those after the
    /// checkpoint it starts from).
    #[serde(default)]
    pub episodes: Vec<EpisodeEntry>,
    /// The version that added each episode (parallel to `episodes`).
    #[serde(default)]
    pub added_in: Vec<u64>,
    /// Files earlier versions name and this one does not (replaced by a compaction), with
    /// the version that replaced them: they stay in the store for those versions until `gc`
    /// removes them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub retired: Vec<RetiredFile>,
    /// Identity key -> position in `episodes` (rebuilt on load, not stored).
    #[serde(skip)]
    keys: HashMap<String, usize>,
    /// Set in a light snapshot (readers': `Log::snapshot_light`): the episodes and frames
    /// of the checkpoint it starts from, which `episodes` leaves out.
    #[serde(skip)]
    pub(crate) omitted: Option<Omitted>,
}

impl Snapshot {
    /// Version 0 from its commit (create or adopt).
    pub fn from_first(c: &Commit) -> Result<Snapshot> {
        let here = super::log::commit_path(c.version);
        if c.version != 0 || c.parent.is_some() || c.operation == Operation::Append {
            return Err(CurateError::log(
                here,
                "version 0 must be a create or adopt commit without parent",
            ));
        }
        let (Some(info), Some(repo_id)) = (&c.meta.info, &c.meta.repo_id) else {
            return Err(CurateError::log(
                here,
                "version 0 lacks meta.info / meta.repo_id",
            ));
        };
        let mut s = Snapshot {
            version: 0,
            timestamp: c.timestamp.clone(),
            repo_id: repo_id.clone(),
            info: info.clone(),
            tasks: c.meta.tasks_added.clone(),
            stats: c.meta.stats.clone().map(Stats::into_stored),
            files: c.files_added.clone(),
            episodes: c.episodes_added.clone(),
            added_in: vec![0; c.episodes_added.len()],
            retired: Vec::new(),
            keys: HashMap::new(),
            omitted: None,
        };
        s.rebuild_keys();
        // An adopted dataset keeps its splits as they were.
        s.set_totals(c, false)?;
        Ok(s)
    }

    /// Rebuilds the key index (after deserializing a checkpoint).
    pub(crate) fn rebuild_keys(&mut self) {
        self.keys = self
            .episodes
            .iter()
            .enumerate()
            .filter_map(|(i, e)| e.key().map(|k| (k, i)))
            .collect();
    }

    /// Whether this snapshot leaves the episodes of its checkpoint out (a reader's: it has
    /// every file, meta/ and the totals, but `episodes`, `added_in`, the identity index and
    /// `retired` hold only what the commits after the checkpoint added).
    pub fn is_light(&self) -> bool {
        self.omitted.is_some()
    }

    /// A copy without the episode list and the retired files (what a v2 checkpoint stores
    /// beside its episodes part, which holds those).
    pub(crate) fn without_episodes(&self) -> Snapshot {
        Snapshot {
            version: self.version,
            timestamp: self.timestamp.clone(),
            repo_id: self.repo_id.clone(),
            info: self.info.clone(),
            tasks: self.tasks.clone(),
            stats: self.stats.clone(),
            files: self.files.clone(),
            episodes: Vec::new(),
            added_in: Vec::new(),
            retired: Vec::new(),
            keys: HashMap::new(),
            omitted: None,
        }
    }

    fn set_totals(&mut self, c: &Commit, set_splits: bool) -> Result<()> {
        let here = super::log::commit_path(c.version);
        let base = self.omitted.unwrap_or_default();
        let frames: u64 = base.frames + self.episodes.iter().map(|e| e.length as u64).sum::<u64>();
        let episodes = base.episodes + self.episodes.len() as u64;
        if c.meta.total_episodes != episodes
            || c.meta.total_frames != frames
            || c.meta.total_tasks != self.tasks.len() as u64
        {
            return Err(CurateError::log(
                here,
                format!(
                    "meta totals {} episodes / {} frames / {} tasks, but the log up to it holds {} / {} / {}",
                    c.meta.total_episodes,
                    c.meta.total_frames,
                    c.meta.total_tasks,
                    episodes,
                    frames,
                    self.tasks.len()
                ),
            ));
        }
        self.info.total_episodes = c.meta.total_episodes;
        self.info.total_frames = c.meta.total_frames;
        self.info.total_tasks = c.meta.total_tasks;
        if set_splits {
            // What LeRobot's writer does: one split holding everything.
            self.info.splits = [("train".to_string(), format!("0:{}", c.meta.total_episodes))]
                .into_iter()
                .collect();
        }
        Ok(())
    }

    /// Applies the next commit (its parent must be this version).
    pub fn apply(&mut self, c: &Commit) -> Result<()> {
        let here = super::log::commit_path(c.version);
        if c.version != self.version + 1 || c.parent != Some(self.version) {
            return Err(CurateError::log(
                here,
                format!(
                    "version {} with parent {:?} does not follow version {}",
                    c.version, c.parent, self.version
                ),
            ));
        }
        match c.operation {
            Operation::Append => {}
            Operation::Compact => return self.apply_compact(c),
            _ => return Err(CurateError::log(here, "only version 0 may create or adopt")),
        }
        for e in &c.episodes_added {
            if let Some(k) = e.key() {
                if self.keys.contains_key(&k) {
                    return Err(CurateError::log(
                        &here,
                        format!("episode {k} is already in an earlier version"),
                    ));
                }
                self.keys.insert(k, self.episodes.len());
            }
            self.episodes.push(e.clone());
            self.added_in.push(c.version);
        }
        self.files.extend(c.files_added.iter().cloned());
        self.tasks.extend(c.meta.tasks_added.iter().cloned());
        if let Some(st) = &c.meta.stats {
            self.stats = Some(st.clone().into_stored());
        }
        self.version = c.version;
        self.timestamp = c.timestamp.clone();
        self.set_totals(c, true)
    }

    /// A compaction: its files replace `files_removed`, episodes move to their new data
    /// files; episodes, frames, tasks and stats stay as they were.
    fn apply_compact(&mut self, c: &Commit) -> Result<()> {
        let here = super::log::commit_path(c.version);
        if !c.episodes_added.is_empty() || !c.meta.tasks_added.is_empty() {
            return Err(CurateError::log(
                here,
                "a compaction adds no episodes and no tasks",
            ));
        }
        for rel in &c.files_removed {
            let Some(pos) = self.files.iter().position(|f| f.path == *rel) else {
                return Err(CurateError::log(
                    &here,
                    format!(
                        "removes {rel}, which version {} does not name",
                        self.version
                    ),
                ));
            };
            self.files.remove(pos);
            self.retired.push(RetiredFile {
                path: rel.clone(),
                version: c.version,
                timestamp_ms: c.timestamp_ms,
            });
        }
        if c.files_added
            .iter()
            .any(|f| self.files.iter().any(|g| g.path == f.path))
        {
            return Err(CurateError::log(
                &here,
                "adds a file the version before already names",
            ));
        }
        self.files.extend(c.files_added.iter().cloned());
        for e in &mut self.episodes {
            if let Some(to) = c.data_files_moved.get(&e.data_file) {
                e.data_file = to.clone();
            }
        }
        let named: std::collections::HashSet<&str> =
            self.files.iter().map(|f| f.path.as_str()).collect();
        if let Some(e) = self
            .episodes
            .iter()
            .find(|e| !named.contains(e.data_file.as_str()))
        {
            return Err(CurateError::log(
                &here,
                format!(
                    "episode {} is left in {}, which this version does not name",
                    e.episode_index, e.data_file
                ),
            ));
        }
        // Retired files gc has removed since: no version that is still checked out needs
        // them, and the list stays as short as the retention window.
        self.retired
            .retain(|r| !c.files_forgotten.contains(&r.path));
        if let Some(st) = &c.meta.stats {
            self.stats = Some(st.clone().into_stored());
        }
        self.version = c.version;
        self.timestamp = c.timestamp.clone();
        self.set_totals(c, true)
    }

    /// Every file some version still in the log names: this version's and the retired ones
    /// (which `gc` may already have removed).
    pub fn named_paths(&self) -> impl Iterator<Item = &str> {
        self.files
            .iter()
            .map(|f| f.path.as_str())
            .chain(self.retired.iter().map(|r| r.path.as_str()))
    }

    /// The committed episode with this identity (and its position), if any.
    pub fn committed(&self, key: &str) -> Option<(usize, &EpisodeEntry)> {
        self.keys.get(key).map(|&i| (i, &self.episodes[i]))
    }

    /// The version that added the episode at this position.
    pub fn episode_version(&self, pos: usize) -> u64 {
        self.added_in.get(pos).copied().unwrap_or(0)
    }

    pub fn total_frames(&self) -> u64 {
        self.info.total_frames
    }

    /// The files of one kind, in commit order (= path order, as names are assigned in
    /// version order).
    pub fn files_of(&self, kind: FileKind) -> impl Iterator<Item = &FileEntry> {
        self.files.iter().filter(move |f| f.kind == kind)
    }

    /// Frames the expert acted on (None if some episode lacks our columns).
    pub fn expert_frames(&self) -> Option<i64> {
        self.episodes.iter().map(|e| e.expert_frames).sum()
    }
}
