//! Phase 1 of an append: the new immutable files, written under
//! `_collab/staging/<txn>/` with the names they will have once committed.
//!
//! LeRobot loads every `data/*/*.parquet` it finds, so nothing uncommitted may ever be there:
//! staged files only move into `data/` and `meta/episodes/` after their commit exists. Their
//! names and contents (`episode_index`, `index`, `task_index`, the episodes file's
//! `data/file_index`...) depend on the version they are staged on; a writer that loses the
//! race for that version throws its staging away and stages again on the new HEAD (per-episode
//! stats, the expensive part, are kept: only the index columns' stats change).

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use arrow_schema::SchemaRef;
use collab_ingest::Episode;
use parquet::schema::types::ColumnPath;

use crate::episodes::{self, CollabEpisode, EpisodeRecord};
use crate::error::{CurateError, Result};
use crate::features::Features;
use crate::frames::{self, Placement};
use crate::info::{self, DatasetInfo};
use crate::parquet_io::{self, ColumnOptions};
use crate::stats::{self, Stats};
use crate::versions::commit::{identity_key, EpisodeEntry, FileEntry, FileKind};
use crate::versions::fault;
use crate::versions::snapshot::Snapshot;

pub const STAGING_DIR: &str = "_collab/staging";

/// An episode an append did not add, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedEpisode {
    pub recording_uid: String,
    pub episode_uid: String,
    pub content_hash: String,
    /// Where the same episode already is (None: it came twice in this append).
    pub episode_index: Option<i64>,
    pub version: Option<u64>,
    pub reason: &'static str,
}

/// The staged files of an append, not yet committed (invisible to every reader).
#[derive(Debug, Clone)]
pub struct StagedAppend {
    /// The version this was staged on; the commit will be `base_version + 1`.
    pub base_version: u64,
    pub txn: String,
    /// `_collab/staging/<txn>`, relative to the root (empty when nothing was staged).
    pub staging: String,
    /// Final paths of the new data files, in order.
    pub data_files: Vec<String>,
    /// Final path of the new episodes file (empty when nothing was staged).
    pub episodes_file: String,
    /// Every staged file with its size and hash (data files, then the episodes file).
    pub files: Vec<FileEntry>,
    /// The new episode rows.
    pub episodes: Vec<EpisodeRecord>,
    /// The same episodes, as the log records them.
    pub entries: Vec<EpisodeEntry>,
    /// Each new episode's stats, in order.
    pub episode_stats: Vec<Stats>,
    /// stats.json after this append.
    pub stats_after: Option<Stats>,
    /// The whole task table after this append.
    pub tasks: Vec<String>,
    /// The tasks this append adds.
    pub new_tasks: Vec<String>,
    /// Frames added.
    pub frames: u64,
    /// Episodes not added (already committed, or twice in the input).
    pub skipped: Vec<SkippedEpisode>,
    /// Position in the input of each new episode.
    pub input_positions: Vec<usize>,
    /// Validation reports of the imported files whose episodes this append holds
    /// (`collab-data import`), kept in the commit.
    pub imports: Vec<serde_json::Value>,
}

impl StagedAppend {
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }
}

/// Per-episode stats kept across rebases, by `key@hash`.
pub(crate) type StatsCache = HashMap<String, Stats>;

/// Splits the input into new episodes and skipped ones; an episode whose uid is committed (or
/// earlier in the input) with other content is an error, and nothing is staged.
fn classify(snap: &Snapshot, episodes: &[Episode]) -> Result<(Vec<usize>, Vec<SkippedEpisode>)> {
    let mut new = Vec::new();
    let mut skipped = Vec::new();
    let mut seen: HashMap<String, String> = HashMap::new();
    for (i, ep) in episodes.iter().enumerate() {
        let hash = ep.content_hash_hex();
        let Some(key) = identity_key(&ep.recording_uid, &ep.uid) else {
            new.push(i);
            continue;
        };
        let conflict = |what: String, committed: &str| CurateError::EpisodeConflict {
            recording_uid: ep.recording_uid.clone(),
            episode_uid: ep.uid.clone(),
            committed: what,
            committed_hash: committed.to_string(),
            new_hash: hash.clone(),
        };
        if let Some((pos, e)) = snap.committed(&key) {
            if e.content_hash != hash {
                return Err(conflict(
                    format!("was committed in version {}", snap.episode_version(pos)),
                    &e.content_hash,
                ));
            }
            skipped.push(SkippedEpisode {
                recording_uid: ep.recording_uid.clone(),
                episode_uid: ep.uid.clone(),
                content_hash: hash,
                episode_index: Some(e.episode_index),
                version: Some(snap.episode_version(pos)),
                reason: "already committed",
            });
            continue;
        }
        match seen.get(&key) {
            Some(h) if *h != hash => {
                return Err(conflict("appears earlier in this append".into(), h));
            }
            Some(_) => skipped.push(SkippedEpisode {
                recording_uid: ep.recording_uid.clone(),
                episode_uid: ep.uid.clone(),
                content_hash: hash,
                episode_index: None,
                version: None,
                reason: "given twice",
            }),
            None => {
                seen.insert(key, hash);
                new.push(i);
            }
        }
    }
    Ok((new, skipped))
}

/// `chunk-XXX/file-YYY.parquet` -> (XXX, YYY).
pub(crate) fn parse_chunk_file(rel: &str) -> Option<(u64, u64)> {
    let mut parts = rel.rsplit('/');
    let file = parts
        .next()?
        .strip_prefix("file-")?
        .strip_suffix(".parquet")?
        .parse()
        .ok()?;
    let chunk = parts.next()?.strip_prefix("chunk-")?.parse().ok()?;
    Some((chunk, file))
}

/// The (chunk, file) after the last committed file of `kind`, skipping any name already taken
/// on disk (a stray file is never overwritten, and never named by a commit).
fn next_free(
    root: &Path,
    snap: &Snapshot,
    kind: FileKind,
    name: &dyn Fn(u64, u64) -> String,
) -> (u64, u64) {
    let cs = snap.info.chunks_size;
    let last = snap
        .files_of(kind)
        .filter_map(|f| parse_chunk_file(&f.path))
        .max();
    let mut at = match last {
        Some((c, f)) => info::next_chunk_file(c, f, cs),
        None => (0, 0),
    };
    while root.join(name(at.0, at.1)).exists() {
        at = info::next_chunk_file(at.0, at.1, cs);
    }
    at
}

pub(crate) fn data_column_options(features: &Features) -> Vec<(ColumnPath, ColumnOptions)> {
    let mut out = Vec::new();
    let off = ColumnOptions {
        no_dictionary: true,
        no_statistics: true,
    };
    let floats = ColumnOptions {
        no_dictionary: true,
        no_statistics: false,
    };
    for (k, f) in features.iter() {
        if f.is_image() {
            for part in ["bytes", "path"] {
                out.push((
                    ColumnPath::new(vec![k.to_string(), part.into()]),
                    off.clone(),
                ));
            }
        } else if f.shape.len() == 1 && f.shape[0] > 1 && f.dtype.starts_with("float") {
            out.push((
                ColumnPath::new(vec![k.to_string(), "list".into(), "element".into()]),
                floats.clone(),
            ));
        } else if f.dtype.starts_with("float") {
            out.push((ColumnPath::new(vec![k.to_string()]), floats.clone()));
        }
    }
    out
}

fn estimated_bytes(ep: &Episode) -> u64 {
    let images: usize = ep
        .cameras
        .values()
        .flat_map(|c| c.frames.iter().map(Vec::len))
        .sum();
    (images + 4 * (ep.states.len() + ep.actions.len()) + 64 * ep.len()) as u64
}

/// Size and hex BLAKE3 of a written file.
pub(crate) fn file_digest(path: &Path) -> Result<(u64, String)> {
    collab_ingest::fsio::file_digest(path).map_err(|e| CurateError::io(path, "read", e))
}

pub(crate) fn collab_of(ep: &Episode) -> CollabEpisode {
    let m = &ep.meta;
    CollabEpisode {
        recording_uid: ep.recording_uid.clone(),
        episode_uid: ep.uid.clone(),
        content_hash: ep.content_hash_hex(),
        task_name: m.task.clone(),
        source: m.source.clone(),
        robot_type: m.robot_type.clone(),
        policy: m.policy.clone(),
        expert_kind: m.expert_kind.clone(),
        operator_id: m.operator_id.clone(),
        schedule: m.schedule.clone(),
        success: m.success,
        expert_steps: ep.expert_steps() as i64,
        end_reason: m.end_reason.clone(),
        extra_json: m.extra.to_string(),
    }
}

/// The episodes' stats at their placements: cached ones get fresh index-column stats,
/// the others are computed on worker threads (mostly image decoding) while `encode` runs on
/// this thread.
fn stats_while<T>(
    features: &Features,
    episodes: &[&Episode],
    placements: &[Placement],
    cache: &mut StatsCache,
    encode: impl FnOnce() -> Result<T>,
) -> Result<(Vec<Stats>, T)> {
    let keys: Vec<String> = episodes
        .iter()
        .map(|e| format!("{}/{}@{}", e.recording_uid, e.uid, e.content_hash_hex()))
        .collect();
    let todo: Vec<usize> = (0..episodes.len())
        .filter(|&i| !cache.contains_key(&keys[i]))
        .collect();
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .max(1);
    let ep_workers = workers.min(todo.len()).max(1);
    let decode_threads = (workers / ep_workers).max(1);
    let next = AtomicUsize::new(0);
    let (computed, encoded) = std::thread::scope(|s| -> Result<(Vec<(usize, Stats)>, T)> {
        let jobs: Vec<_> = (0..ep_workers.min(todo.len()))
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let j = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&i) = todo.get(j) else {
                            return done;
                        };
                        done.push((
                            i,
                            frames::episode_stats(
                                features,
                                episodes[i],
                                placements[i],
                                decode_threads,
                            ),
                        ));
                    }
                })
            })
            .collect();
        let encoded = encode();
        let mut all = Vec::new();
        for j in jobs {
            for (i, r) in j.join().expect("stats thread panicked") {
                all.push((i, r?));
            }
        }
        Ok((all, encoded?))
    })?;
    for (i, st) in computed {
        cache.insert(keys[i].clone(), st);
    }
    let mut out = Vec::with_capacity(episodes.len());
    for (i, ep) in episodes.iter().enumerate() {
        let mut st = cache[&keys[i]].clone();
        // Only these depend on where the episode lands.
        for (k, fs) in frames::placement_stats(features, ep, placements[i])? {
            if let Some(slot) = st.0.iter_mut().find(|(key, _)| *key == k) {
                slot.1 = fs;
            }
        }
        out.push(st);
    }
    Ok((out, encoded))
}

/// Stages `episodes` on `snap`: skips what is committed, writes the rest under
/// `root/_collab/staging/<txn>/`. `base_stats` is stats.json at `snap` (in memory, so
/// successive appends fold stats exactly as LeRobot's writer does).
pub(crate) fn stage(
    root: &Path,
    snap: &Snapshot,
    base_stats: Option<&Stats>,
    episodes: &[Episode],
    cache: &mut StatsCache,
) -> Result<StagedAppend> {
    in_new_staging(root, |txn| {
        stage_files(root, snap, base_stats, episodes, cache, txn)
    })
}

/// Runs `f` with a fresh transaction id whose staging folder it fills. A failed (not
/// killed) stage removes its own files, so a retry after, say, a full disk does not need
/// the space twice; a killed one leaves them for repair and gc, as a crash would.
pub(crate) fn in_new_staging<T>(root: &Path, f: impl FnOnce(&str) -> Result<T>) -> Result<T> {
    let txn = collab_ingest::writer::new_uid();
    match f(&txn) {
        Err(e) if !e.is_injected_fault() => {
            let _ = std::fs::remove_dir_all(root.join(STAGING_DIR).join(&txn));
            Err(e)
        }
        r => r,
    }
}

fn stage_files(
    root: &Path,
    snap: &Snapshot,
    base_stats: Option<&Stats>,
    episodes: &[Episode],
    cache: &mut StatsCache,
    txn: &str,
) -> Result<StagedAppend> {
    let (new, skipped) = classify(snap, episodes)?;
    let info: &DatasetInfo = &snap.info;
    let mut staged = StagedAppend {
        base_version: snap.version,
        txn: String::new(),
        staging: String::new(),
        data_files: Vec::new(),
        episodes_file: String::new(),
        files: Vec::new(),
        episodes: Vec::new(),
        entries: Vec::new(),
        episode_stats: Vec::new(),
        stats_after: base_stats.cloned(),
        tasks: snap.tasks.clone(),
        new_tasks: Vec::new(),
        frames: 0,
        skipped,
        input_positions: new.clone(),
        imports: Vec::new(),
    };
    if new.is_empty() {
        return Ok(staged);
    }
    let eps: Vec<&Episode> = new.iter().map(|&i| &episodes[i]).collect();
    let features = &info.features;
    let fps = info.fps;

    // Tasks: existing ones keep their index; new ones are added in order of appearance.
    let mut placements = Vec::with_capacity(eps.len());
    let mut start = info.total_frames as i64;
    for (i, ep) in eps.iter().enumerate() {
        let task = frames::episode_task(ep);
        let task_index = match staged.tasks.iter().position(|t| *t == task) {
            Some(p) => p,
            None => {
                staged.tasks.push(task.clone());
                staged.new_tasks.push(task);
                staged.tasks.len() - 1
            }
        };
        placements.push(Placement {
            episode_index: (info.total_episodes + i as u64) as i64,
            start_index: start,
            task_index: task_index as i64,
            fps,
        });
        start += ep.len() as i64;
    }
    staged.frames = (start - info.total_frames as i64) as u64;

    // Data files of at most data_files_size_in_mb (an episode is never split).
    let limit = info.data_files_size_in_mb.saturating_mul(1024 * 1024);
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut cur_bytes = 0u64;
    for (i, ep) in eps.iter().enumerate() {
        let b = estimated_bytes(ep);
        match groups.last_mut() {
            Some(g) if cur_bytes + b <= limit => {
                g.push(i);
                cur_bytes += b;
            }
            _ => {
                groups.push(vec![i]);
                cur_bytes = b;
            }
        }
    }

    staged.txn = txn.to_string();
    staged.staging = format!("{STAGING_DIR}/{}", staged.txn);
    let staging_root = root.join(&staged.staging);
    let schema = features.data_schema()?;
    let kv = [("huggingface", features.hf_metadata_json())];
    let schema: SchemaRef = parquet_io::with_metadata(&schema, &kv);
    let col_opts = data_column_options(features);
    let data_name = |c, f| info.data_file(c, f);
    let first_data = next_free(root, snap, FileKind::Data, &data_name);
    let mut file_of = vec![(0u64, 0u64); eps.len()];

    let (episode_stats, data_files) = stats_while(features, &eps, &placements, cache, || {
        let mut written = Vec::new();
        let mut cursor = first_data;
        for g in &groups {
            let rel = info.data_file(cursor.0, cursor.1);
            let props = parquet_io::writer_properties(&kv, &col_opts);
            let batches = g
                .iter()
                .map(|&i| frames::data_batch(features, schema.clone(), eps[i], placements[i]));
            parquet_io::write_row_groups(&staging_root, &rel, schema.clone(), props, batches)?
                .publish_new()?;
            if written.is_empty() {
                fault::point("stage")?;
            }
            for &i in g {
                file_of[i] = cursor;
            }
            written.push(rel);
            cursor = info::next_chunk_file(cursor.0, cursor.1, info.chunks_size);
        }
        Ok(written)
    })?;

    let ep_name = |c, f| info::episodes_file(c, f);
    let meta_at = next_free(root, snap, FileKind::Episodes, &ep_name);
    let meta_rel = info::episodes_file(meta_at.0, meta_at.1);
    for (i, ep) in eps.iter().enumerate() {
        let at = placements[i];
        staged.episodes.push(EpisodeRecord {
            episode_index: at.episode_index,
            tasks: vec![staged.tasks[at.task_index as usize].clone()],
            length: ep.len() as i64,
            data_chunk_index: file_of[i].0 as i64,
            data_file_index: file_of[i].1 as i64,
            dataset_from_index: at.start_index,
            dataset_to_index: at.start_index + ep.len() as i64,
            meta_chunk_index: meta_at.0 as i64,
            meta_file_index: meta_at.1 as i64,
            videos: Vec::new(),
            collab: Some(collab_of(ep)),
            file: meta_rel.clone(),
        });
        staged.entries.push(EpisodeEntry {
            episode_index: at.episode_index,
            recording_uid: ep.recording_uid.clone(),
            episode_uid: ep.uid.clone(),
            content_hash: ep.content_hash_hex(),
            length: ep.len() as i64,
            task: staged.tasks[at.task_index as usize].clone(),
            task_index: at.task_index,
            dataset_from_index: at.start_index,
            dataset_to_index: at.start_index + ep.len() as i64,
            data_file: info.data_file(file_of[i].0, file_of[i].1),
            expert_frames: Some(ep.expert_steps() as i64),
        });
    }
    let rows: Vec<(EpisodeRecord, Stats)> = staged
        .episodes
        .iter()
        .cloned()
        .zip(episode_stats.iter().cloned())
        .collect();
    let batch = episodes::episodes_batch(features, &rows, &meta_rel)?;
    let props = parquet_io::writer_properties(&[], &[]);
    parquet_io::write_row_groups(&staging_root, &meta_rel, batch.schema(), props, [Ok(batch)])?
        .publish_new()?;

    for (rel, kind) in data_files
        .iter()
        .map(|r| (r, FileKind::Data))
        .chain([(&meta_rel, FileKind::Episodes)])
    {
        let (size, blake3) = file_digest(&staging_root.join(rel))?;
        staged.files.push(FileEntry {
            path: rel.clone(),
            kind,
            size,
            blake3,
        });
    }

    // LeRobot folds each saved episode into the running stats
    // (`aggregate_stats([self.stats, episode_stats])`); the same order gives the same result.
    let mut folded = base_stats.cloned();
    for ep in &episode_stats {
        folded = Some(match folded {
            None => ep.clone(),
            Some(prev) => stats::aggregate(&[&prev, ep]),
        });
    }
    staged.stats_after = folded;
    staged.episode_stats = episode_stats;
    staged.data_files = data_files;
    staged.episodes_file = meta_rel;
    Ok(staged)
}

/// Removes an uncommitted staging folder (best effort: `gc` removes what is left).
pub(crate) fn discard(root: &Path, staged: &StagedAppend) {
    if !staged.staging.is_empty() {
        let _ = std::fs::remove_dir_all(root.join(&staged.staging));
    }
}
