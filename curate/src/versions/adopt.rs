//! Version 0: the commit that starts a dataset's log. A dataset we create gets a `create`
//! commit (features, no episodes) when it is first written to; a dataset that already has
//! episodes but no log (written before versions existed, or by LeRobot itself) is adopted as
//! it is: every file its episodes reference, hashed, becomes version 0.

use std::collections::BTreeSet;
use std::path::Path;

use super::commit::{Commit, EpisodeEntry, FileEntry, FileKind, MetaState, Operation, LOG_FORMAT};
use crate::episodes::{self, EpisodeRecord};
use crate::error::Result;
use crate::info::DatasetInfo;
use crate::stage::file_digest;
use crate::stats::Stats;

fn writer_name() -> String {
    format!(
        "collab-curate {} (pid {})",
        env!("CARGO_PKG_VERSION"),
        std::process::id()
    )
}

pub(crate) fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// A commit header: the fields every commit has.
pub(crate) fn header(version: u64, operation: Operation, txn: String) -> Commit {
    Commit {
        format: LOG_FORMAT.into(),
        version,
        parent: version.checked_sub(1),
        timestamp: collab_ingest::writer::now_rfc3339(),
        timestamp_ms: now_ms(),
        operation,
        txn,
        writer: writer_name(),
        staging: None,
        files_added: Vec::new(),
        episodes_added: Vec::new(),
        idempotency_keys: Vec::new(),
        files_removed: Vec::new(),
        data_files_moved: Default::default(),
        files_forgotten: Vec::new(),
        imports: Vec::new(),
        meta: MetaState {
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            tasks_added: Vec::new(),
            stats: None,
            stats_fold: None,
            repo_id: None,
            info: None,
        },
    }
}

/// The `create` commit of a new, empty dataset.
pub(crate) fn create_commit(repo_id: &str, info: &DatasetInfo) -> Commit {
    let mut c = header(0, Operation::Create, collab_ingest::writer::new_uid());
    c.meta.repo_id = Some(repo_id.to_string());
    c.meta.info = Some(info.clone());
    c
}

/// The log entry of an episode row.
pub(crate) fn entry_of(info: &DatasetInfo, tasks: &[String], r: &EpisodeRecord) -> EpisodeEntry {
    let task = r.tasks.first().cloned().unwrap_or_default();
    let collab = r.collab.clone().unwrap_or_default();
    EpisodeEntry {
        episode_index: r.episode_index,
        task_index: tasks
            .iter()
            .position(|t| *t == task)
            .map_or(-1, |p| p as i64),
        task,
        recording_uid: collab.recording_uid,
        episode_uid: collab.episode_uid,
        content_hash: collab.content_hash,
        length: r.length,
        dataset_from_index: r.dataset_from_index,
        dataset_to_index: r.dataset_to_index,
        data_file: info.data_file(r.data_chunk_index as u64, r.data_file_index as u64),
        expert_frames: r.collab.as_ref().map(|c| c.expert_steps),
    }
}

/// Version 0 of the dataset at `root` as it is now: `create` when it has no episodes,
/// `adopt` (every referenced file hashed) when it has.
pub(crate) fn first_commit(
    root: &Path,
    repo_id: &str,
    info: &DatasetInfo,
    tasks: &[String],
    stats: Option<Stats>,
) -> Result<Commit> {
    let records = episodes::load_episodes(root)?;
    if records.is_empty() {
        return Ok(create_commit(repo_id, info));
    }
    let mut c = header(0, Operation::Adopt, collab_ingest::writer::new_uid());
    let mut data = BTreeSet::new();
    let mut videos = BTreeSet::new();
    for r in &records {
        data.insert(info.data_file(r.data_chunk_index as u64, r.data_file_index as u64));
        for v in &r.videos {
            if let Some(p) = info.video_file(&v.key, v.chunk_index as u64, v.file_index as u64) {
                videos.insert(p);
            }
        }
    }
    let ep_files: BTreeSet<String> = records.iter().map(|r| r.file.clone()).collect();
    for (paths, kind) in [
        (&data, FileKind::Data),
        (&ep_files, FileKind::Episodes),
        (&videos, FileKind::Video),
    ] {
        for p in paths {
            let (size, blake3) = file_digest(&root.join(p))?;
            c.files_added.push(FileEntry {
                path: p.clone(),
                kind,
                size,
                blake3,
            });
        }
    }
    c.episodes_added = records.iter().map(|r| entry_of(info, tasks, r)).collect();
    c.idempotency_keys = c
        .episodes_added
        .iter()
        .filter_map(|e| e.key().map(|k| format!("{k}@{}", e.content_hash)))
        .collect();
    c.meta = MetaState {
        total_episodes: records.len() as u64,
        total_frames: records.iter().map(|r| r.length as u64).sum(),
        total_tasks: tasks.len() as u64,
        tasks_added: tasks.to_vec(),
        stats,
        stats_fold: None,
        repo_id: Some(repo_id.to_string()),
        info: Some(info.clone()),
    };
    Ok(c)
}
