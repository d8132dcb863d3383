//! One commit of the log: `_collab/log/<version, 20 digits>.json`, created put-if-absent, so a
//! version is written by exactly one writer and a commit is all-or-nothing. Schema
//! `collab.log.v1` (docs/dataset-format.md, Versions).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::info::DatasetInfo;
use crate::stats::Stats;

pub const LOG_FORMAT: &str = "collab.log.v1";
/// A commit that leaves its stats out (`meta.stats_fold`): readers must fold them from its
/// episodes file. Its own format, so code that predates it refuses the log instead of
/// silently taking an older version's stats.json for this one.
pub const LOG_FORMAT_V2: &str = "collab.log.v2";

/// What a commit did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Operation {
    /// Version 0 of a dataset we created: its features, no episodes.
    Create,
    /// Version 0 of a dataset that existed before it had a log (ours from before versions,
    /// or LeRobot's own): everything it held, as it was.
    Adopt,
    /// Episodes added.
    Append,
    /// Small files merged into larger ones (`collab-data compact`): the same frames and
    /// episodes, other files. The files it replaces stay in the store for the older
    /// versions that name them, until `gc` removes them.
    Compact,
}

impl Operation {
    pub fn as_str(self) -> &'static str {
        match self {
            Operation::Create => "create",
            Operation::Adopt => "adopt",
            Operation::Append => "append",
            Operation::Compact => "compact",
        }
    }
}

/// What kind of file a commit adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FileKind {
    /// `data/chunk-XXX/file-YYY.parquet`
    Data,
    /// `meta/episodes/chunk-XXX/file-YYY.parquet`
    Episodes,
    /// `videos/...` (adopted LeRobot datasets only; we never write video).
    Video,
}

/// An immutable file a commit adds. Paths are relative to the dataset root.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    pub path: String,
    pub kind: FileKind,
    pub size: u64,
    /// Hex BLAKE3 of the file's bytes.
    pub blake3: String,
}

/// An episode a commit adds. `episode_index` is LeRobot's positional index; the identity
/// that survives renumbering is `(recording_uid, episode_uid)`, with `content_hash` saying
/// whether a re-sent episode is the same one.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub episode_index: i64,
    pub recording_uid: String,
    pub episode_uid: String,
    pub content_hash: String,
    pub length: i64,
    pub task: String,
    pub task_index: i64,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
    /// The data file holding its frames.
    pub data_file: String,
    /// Frames the expert acted on (None for episodes without our `collab/*` columns).
    pub expert_frames: Option<i64>,
}

impl EpisodeEntry {
    /// The idempotency key: `recording_uid/episode_uid` (None for episodes without uids,
    /// e.g. adopted from LeRobot's own writer).
    pub fn key(&self) -> Option<String> {
        identity_key(&self.recording_uid, &self.episode_uid)
    }
}

/// `recording_uid/episode_uid`, the identity of an episode across re-sends.
pub fn identity_key(recording_uid: &str, episode_uid: &str) -> Option<String> {
    (!episode_uid.is_empty()).then(|| format!("{recording_uid}/{episode_uid}"))
}

/// The meta/ state after the commit, enough to rebuild `meta/info.json`, `stats.json` and
/// `tasks.parquet` for this version from the log alone (no data file is read).
///
/// `S` is the type the stats are read as: [`Stats`], or [`serde::de::IgnoredAny`] when
/// replaying commits whose stats a later commit replaces (they are skipped, not parsed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetaState<S = Stats> {
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    /// Tasks this commit adds, in task_index order (they follow the parent's).
    pub tasks_added: Vec<String>,
    /// meta/stats.json after this commit (None while the dataset has no episodes).
    #[serde(default = "none")]
    pub stats: Option<S>,
    /// Set instead of `stats` (then absent), in appends between checkpoints: this
    /// version's stats.json is the version before's with this commit's episodes folded in,
    /// in order, from their per-episode stats (the `stats/*` columns of its episodes file),
    /// as LeRobot's writer folds them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stats_fold: Option<StatsFold>,
    /// Version 0 only: the dataset's repo id and its info.json (features, fps, sizes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repo_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<DatasetInfo>,
}

/// How a commit's episodes fold into the stats before it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StatsFold {
    /// Features whose per-episode stats fold as float32 arrays (a fresh episode's stats of
    /// float32, bool or image data are, in LeRobot's memory: their `std` is squared in
    /// float32).
    pub float32: Vec<String>,
}

fn none<S>() -> Option<S> {
    None
}

/// One version (`S`: see [`MetaState`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Commit<S = Stats> {
    pub format: String,
    pub version: u64,
    /// None for version 0.
    pub parent: Option<u64>,
    /// RFC 3339 UTC.
    pub timestamp: String,
    /// Milliseconds since the Unix epoch (what `gc` compares ages with).
    pub timestamp_ms: u64,
    pub operation: Operation,
    /// The transaction id; its staged files were under `staging`.
    pub txn: String,
    /// Who wrote it (tool, version, process id).
    pub writer: String,
    /// Where the files were staged before this commit (`_collab/staging/<txn>`): a crash
    /// after the commit and before they were moved into place is finished from there.
    pub staging: Option<String>,
    pub files_added: Vec<FileEntry>,
    pub episodes_added: Vec<EpisodeEntry>,
    /// `recording_uid/episode_uid@content_hash` of every episode added: a re-sent episode
    /// with the same key is skipped, one with the same uid and another hash refused.
    pub idempotency_keys: Vec<String>,
    /// Compact only: files this version no longer names (older versions still do).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files_removed: Vec<String>,
    /// Compact only: old data file -> the data file now holding its episodes' frames.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub data_files_moved: BTreeMap<String, String>,
    /// Compact only: files earlier compactions retired that `gc` has removed since (the
    /// versions naming them can no longer be checked out); dropped from the snapshot.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files_forgotten: Vec<String>,
    /// Append from `collab-data import`: each imported file's validation report
    /// (`collab_ingest::ImportReport`: topics, alignment, steps dropped and why).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub imports: Vec<serde_json::Value>,
    pub meta: MetaState<S>,
}

/// A commit read without its stats.
pub(crate) type LightCommit = Commit<serde::de::IgnoredAny>;

impl LightCommit {
    /// The commit with its stats left out (`meta.stats` None), and whether it had some.
    pub(crate) fn without_stats(self) -> (Commit, bool) {
        let had = self.meta.stats.is_some();
        let m = self.meta;
        let c = Commit {
            format: self.format,
            version: self.version,
            parent: self.parent,
            timestamp: self.timestamp,
            timestamp_ms: self.timestamp_ms,
            operation: self.operation,
            txn: self.txn,
            writer: self.writer,
            staging: self.staging,
            files_added: self.files_added,
            episodes_added: self.episodes_added,
            idempotency_keys: self.idempotency_keys,
            files_removed: self.files_removed,
            data_files_moved: self.data_files_moved,
            files_forgotten: self.files_forgotten,
            imports: self.imports,
            meta: MetaState {
                total_episodes: m.total_episodes,
                total_frames: m.total_frames,
                total_tasks: m.total_tasks,
                tasks_added: m.tasks_added,
                stats: None,
                stats_fold: m.stats_fold,
                repo_id: m.repo_id,
                info: m.info,
            },
        };
        (c, had)
    }
}

impl Commit {
    pub fn frames_added(&self) -> u64 {
        self.episodes_added.iter().map(|e| e.length as u64).sum()
    }

    pub fn bytes_added(&self) -> u64 {
        self.files_added.iter().map(|f| f.size).sum()
    }
}
