//! `diff A B`: what version B holds that version A does not, and the reverse (empty in a
//! linear, append-only history when A <= B). Episodes are matched by identity
//! (`recording_uid/episode_uid`), or by `episode_index` where they have no uids.

use std::collections::HashSet;
use std::path::Path;

use serde::Serialize;

use super::commit::EpisodeEntry;
use super::snapshot::Snapshot;
use crate::error::Result;

/// Frames and who acted on them, over a set of episodes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Share {
    pub episodes: u64,
    pub frames: u64,
    /// None when an episode lacks our `collab/*` columns.
    pub expert_frames: Option<i64>,
    pub policy_frames: Option<i64>,
    /// expert_frames / frames.
    pub expert_share: Option<f64>,
}

impl Share {
    fn of<'a>(eps: impl IntoIterator<Item = &'a EpisodeEntry>) -> Share {
        let mut s = Share {
            expert_frames: Some(0),
            ..Default::default()
        };
        for e in eps {
            s.episodes += 1;
            s.frames += e.length as u64;
            s.expert_frames = match (s.expert_frames, e.expert_frames) {
                (Some(a), Some(b)) => Some(a + b),
                _ => None,
            };
        }
        s.policy_frames = s.expert_frames.map(|x| s.frames as i64 - x);
        s.expert_share = s
            .expert_frames
            .filter(|_| s.frames > 0)
            .map(|x| x as f64 / s.frames as f64);
        s
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VersionDiff {
    pub from: u64,
    pub to: u64,
    pub episodes_added: Vec<EpisodeEntry>,
    pub episodes_removed: Vec<EpisodeEntry>,
    pub tasks_added: Vec<String>,
    pub tasks_removed: Vec<String>,
    pub files_added: usize,
    pub bytes_added: u64,
    /// Over the added episodes.
    pub added: Share,
    /// The whole dataset at each end.
    pub at_from: Share,
    pub at_to: Share,
}

fn identity(e: &EpisodeEntry) -> String {
    e.key().unwrap_or_else(|| format!("#{}", e.episode_index))
}

/// The difference between two snapshots.
pub fn diff_snapshots(a: &Snapshot, b: &Snapshot) -> VersionDiff {
    let ka: HashSet<String> = a.episodes.iter().map(identity).collect();
    let kb: HashSet<String> = b.episodes.iter().map(identity).collect();
    let added: Vec<EpisodeEntry> = b
        .episodes
        .iter()
        .filter(|e| !ka.contains(&identity(e)))
        .cloned()
        .collect();
    let removed: Vec<EpisodeEntry> = a
        .episodes
        .iter()
        .filter(|e| !kb.contains(&identity(e)))
        .cloned()
        .collect();
    let fa: HashSet<&str> = a.files.iter().map(|f| f.path.as_str()).collect();
    let new_files: Vec<_> = b
        .files
        .iter()
        .filter(|f| !fa.contains(f.path.as_str()))
        .collect();
    VersionDiff {
        from: a.version,
        to: b.version,
        tasks_added: b
            .tasks
            .iter()
            .filter(|t| !a.tasks.contains(t))
            .cloned()
            .collect(),
        tasks_removed: a
            .tasks
            .iter()
            .filter(|t| !b.tasks.contains(t))
            .cloned()
            .collect(),
        files_added: new_files.len(),
        bytes_added: new_files.iter().map(|f| f.size).sum(),
        added: Share::of(&added),
        at_from: Share::of(&a.episodes),
        at_to: Share::of(&b.episodes),
        episodes_added: added,
        episodes_removed: removed,
    }
}

/// `diff` of versions `a` and `b` of the dataset at `root`.
pub fn diff(root: impl AsRef<Path>, a: u64, b: u64) -> Result<VersionDiff> {
    let log = super::open_log(root)?;
    // Both must exist (a clear error naming HEAD otherwise).
    for v in [a, b] {
        super::resolve_version(&log, &v.to_string())?;
    }
    let sa = log.snapshot(a)?;
    let sb = if b >= a {
        let mut s = sa.clone();
        log.advance(&mut s, b)?;
        s
    } else {
        log.snapshot(b)?
    };
    Ok(diff_snapshots(&sa, &sb))
}
