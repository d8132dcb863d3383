//! Creating, opening and appending to a dataset.
//!
//! An append has two phases, kept apart so a commit log can slot in between them:
//! 1. [`Dataset::write_files`] writes the new immutable files (data files, one episodes
//!    file), each under a temporary name and then published put-if-absent; nothing in
//!    `meta/` changes, so readers do not see them yet (but see the note on orphans there).
//! 2. [`Dataset::refresh_meta`] replaces `meta/tasks.parquet`, `meta/stats.json` and
//!    `meta/info.json` atomically (temp file + rename), info.json last.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use arrow_schema::SchemaRef;
use collab_ingest::Episode;
use parquet::schema::types::ColumnPath;
use serde::{Deserialize, Serialize};

use crate::episodes::{self, CollabEpisode, EpisodeRecord};
use crate::error::{CurateError, Result};
use crate::features::{self, Features};
use crate::frames::{self, Placement};
use crate::info::{self, DatasetInfo, DATA_DIR, EPISODES_DIR, INFO_PATH, STATS_PATH, TASKS_PATH};
use crate::parquet_io::{self, ColumnOptions};
use crate::stats::{self, Stats};
use crate::{fsio, tasks};

/// Our small sidecar in `meta/` (LeRobot ignores it): the dataset's repo id.
pub const COLLAB_META_PATH: &str = "meta/collab.json";

/// What a new dataset is: its features, fps and robot type.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub fps: u32,
    pub robot_type: Option<String>,
    pub features: Features,
}

impl DatasetSpec {
    /// The spec of a dataset holding episodes like `ep` (standard + collaboration columns).
    pub fn for_episode(ep: &Episode) -> Result<Self> {
        Ok(DatasetSpec {
            fps: frames::episode_fps(ep)?,
            robot_type: (!ep.meta.robot_type.is_empty()).then(|| ep.meta.robot_type.clone()),
            features: Features::for_episode(&ep.meta),
        })
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CollabMeta {
    repo_id: String,
}

/// The new immutable files of an append, written but not yet visible in `meta/`.
#[derive(Debug, Clone)]
pub struct StagedAppend {
    /// New `data/` files, relative to the root, in order.
    pub data_files: Vec<String>,
    /// The new `meta/episodes/` file.
    pub episodes_file: String,
    /// The new episode rows (what `episodes_file` holds, minus stats).
    pub episodes: Vec<EpisodeRecord>,
    /// Each new episode's stats, in order.
    pub episode_stats: Vec<Stats>,
    /// The whole task table after this append (`tasks[i]` has task_index `i`).
    pub tasks: Vec<String>,
    /// The tasks this append adds.
    pub new_tasks: Vec<String>,
    /// Frames added.
    pub frames: u64,
    /// The dataset totals this was staged on; `refresh_meta` refuses another base.
    pub base_total_episodes: u64,
    pub base_total_frames: u64,
}

/// One appended episode.
#[derive(Debug, Clone, PartialEq)]
pub struct AppendedEpisode {
    pub episode_index: i64,
    pub uid: String,
    pub frames: u64,
    pub data_file: String,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
}

/// What an append did.
#[derive(Debug, Clone, PartialEq)]
pub struct AppendReport {
    pub episodes: Vec<AppendedEpisode>,
    pub data_files: Vec<String>,
    pub episodes_file: String,
    pub new_tasks: Vec<String>,
    pub frames: u64,
    pub total_episodes: u64,
    pub total_frames: u64,
}

/// A LeRobot v3.0 dataset on the local file system, open for appending.
#[derive(Debug)]
pub struct Dataset {
    root: PathBuf,
    repo_id: String,
    info: DatasetInfo,
    tasks: Vec<String>,
    stats: Option<Stats>,
    /// The next free (chunk, file) of `data/` and of `meta/episodes/`.
    next_data: (u64, u64),
    next_meta: (u64, u64),
}

/// `chunk-XXX/file-YYY.parquet` -> (XXX, YYY).
fn parse_chunk_file(rel: &str) -> Option<(u64, u64)> {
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

/// The (chunk, file) after the last file present under `dir` (counting orphans too, so a
/// new file never collides with one a crashed writer left).
fn next_free(root: &Path, dir: &str, chunks_size: u64) -> Result<(u64, u64)> {
    let last = episodes::nested_parquet_files(root, dir)?
        .iter()
        .filter_map(|f| parse_chunk_file(f))
        .max();
    Ok(match last {
        Some((c, f)) => info::next_chunk_file(c, f, chunks_size),
        None => (0, 0),
    })
}

fn data_column_options(features: &Features) -> Vec<(ColumnPath, ColumnOptions)> {
    let mut out = Vec::new();
    let off = ColumnOptions {
        no_dictionary: true,
        no_statistics: true,
    };
    for (k, f) in features.iter() {
        if f.is_image() {
            out.push((
                ColumnPath::new(vec![k.to_string(), "bytes".into()]),
                off.clone(),
            ));
            out.push((
                ColumnPath::new(vec![k.to_string(), "path".into()]),
                off.clone(),
            ));
        } else if f.shape.len() == 1 && f.shape[0] > 1 && f.dtype.starts_with("float") {
            out.push((
                ColumnPath::new(vec![k.to_string(), "list".into(), "element".into()]),
                ColumnOptions {
                    no_dictionary: true,
                    no_statistics: false,
                },
            ));
        } else if f.dtype.starts_with("float") {
            out.push((
                ColumnPath::new(vec![k.to_string()]),
                ColumnOptions {
                    no_dictionary: true,
                    no_statistics: false,
                },
            ));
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

/// Removes published files when a later step of the same phase fails.
struct Published<'a> {
    root: &'a Path,
    files: Vec<String>,
    keep: bool,
}

impl Drop for Published<'_> {
    fn drop(&mut self) {
        if !self.keep {
            for f in &self.files {
                let _ = std::fs::remove_file(self.root.join(f));
            }
        }
    }
}

impl Dataset {
    /// Creates an empty dataset at `root` (which must not exist or be an empty directory):
    /// writes `meta/info.json` as LeRobot's `LeRobotDatasetMetadata.create` does, and our
    /// `meta/collab.json`.
    pub fn create(root: impl AsRef<Path>, repo_id: &str, spec: &DatasetSpec) -> Result<Dataset> {
        let root = root.as_ref().to_path_buf();
        if root.exists() {
            let mut rd = std::fs::read_dir(&root).map_err(|e| CurateError::io(&root, "list", e))?;
            if rd.next().is_some() {
                return Err(CurateError::AlreadyExists {
                    path: root,
                    reason: "the directory is not empty".into(),
                });
            }
        }
        if spec.fps == 0 {
            return Err(CurateError::format(INFO_PATH, "fps", "must be positive"));
        }
        spec.features.data_schema()?;
        if let Some(k) = spec.features.keys().find(|k| k.contains('/')) {
            return Err(CurateError::format(
                INFO_PATH,
                format!("features.{k}"),
                "LeRobot feature names must not contain '/'",
            ));
        }
        for k in features::DEFAULT_FEATURE_KEYS {
            if !spec.features.contains(k) {
                return Err(CurateError::format(
                    INFO_PATH,
                    format!("features.{k}"),
                    "LeRobot requires this feature",
                ));
            }
        }
        std::fs::create_dir_all(root.join("meta"))
            .map_err(|e| CurateError::io(&root, "create directory", e))?;
        let info = DatasetInfo::new(spec.fps, spec.features.clone(), spec.robot_type.clone());
        fsio::write_new(
            &root,
            COLLAB_META_PATH,
            &fsio::to_json_pretty(&CollabMeta {
                repo_id: repo_id.to_string(),
            }),
        )?;
        info.store(&root)?;
        Ok(Dataset {
            root,
            repo_id: repo_id.to_string(),
            info,
            tasks: Vec::new(),
            stats: None,
            next_data: (0, 0),
            next_meta: (0, 0),
        })
    }

    /// Opens an existing LeRobot v3.0 dataset for appending.
    pub fn open(root: impl AsRef<Path>) -> Result<Dataset> {
        let root = root.as_ref().to_path_buf();
        let info = DatasetInfo::load(&root)?;
        if info.codebase_version != info::CODEBASE_VERSION {
            return Err(CurateError::format(
                INFO_PATH,
                "codebase_version",
                format!(
                    "is {}, only {} is supported",
                    info.codebase_version,
                    info::CODEBASE_VERSION
                ),
            ));
        }
        let repo_id = match std::fs::read(root.join(COLLAB_META_PATH)) {
            Ok(b) => {
                serde_json::from_slice::<CollabMeta>(&b)
                    .map_err(|source| CurateError::Json {
                        path: COLLAB_META_PATH.into(),
                        source,
                    })?
                    .repo_id
            }
            Err(_) => format!(
                "local/{}",
                root.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
        };
        let tasks = if root.join(TASKS_PATH).exists() {
            let t = tasks::load(&root)?;
            for (pos, (idx, _)) in t.rows.iter().enumerate() {
                if *idx != pos as i64 {
                    return Err(CurateError::format(
                        TASKS_PATH,
                        "task_index",
                        format!("row {pos} has task_index {idx}; rows must be sorted 0..n"),
                    ));
                }
            }
            t.by_position()
        } else {
            Vec::new()
        };
        let stats = match std::fs::read(root.join(STATS_PATH)) {
            Ok(b) => {
                let v: serde_json::Value =
                    serde_json::from_slice(&b).map_err(|source| CurateError::Json {
                        path: STATS_PATH.into(),
                        source,
                    })?;
                Some(Stats::from_json(&v, STATS_PATH)?)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(CurateError::io(root.join(STATS_PATH), "read", e)),
        };
        let next_data = next_free(&root, DATA_DIR, info.chunks_size)?;
        let next_meta = next_free(&root, EPISODES_DIR, info.chunks_size)?;
        Ok(Dataset {
            root,
            repo_id,
            info,
            tasks,
            stats,
            next_data,
            next_meta,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn repo_id(&self) -> &str {
        &self.repo_id
    }

    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    pub fn features(&self) -> &Features {
        &self.info.features
    }

    /// Task strings by task_index.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// The dataset's stats (meta/stats.json); None before the first append.
    pub fn stats(&self) -> Option<&Stats> {
        self.stats.as_ref()
    }

    /// Appends episodes: [`write_files`](Self::write_files), then
    /// [`refresh_meta`](Self::refresh_meta). On error nothing visible changes (an error in
    /// the middle of refreshing meta/ can leave tasks.parquet/stats.json ahead of info.json,
    /// which only adds unused tasks/stats; the new files are then orphans).
    pub fn append(&mut self, episodes: &[Episode]) -> Result<AppendReport> {
        let staged = self.write_files(episodes)?;
        self.refresh_meta(&staged)?;
        Ok(AppendReport {
            episodes: staged
                .episodes
                .iter()
                .zip(episodes)
                .map(|(r, e)| AppendedEpisode {
                    episode_index: r.episode_index,
                    uid: e.uid.clone(),
                    frames: r.length as u64,
                    data_file: self
                        .info
                        .data_file(r.data_chunk_index as u64, r.data_file_index as u64),
                    dataset_from_index: r.dataset_from_index,
                    dataset_to_index: r.dataset_to_index,
                })
                .collect(),
            data_files: staged.data_files.clone(),
            episodes_file: staged.episodes_file.clone(),
            new_tasks: staged.new_tasks.clone(),
            frames: staged.frames,
            total_episodes: self.info.total_episodes,
            total_frames: self.info.total_frames,
        })
    }

    /// Checks the episodes against the dataset (features, fps, internal consistency)
    /// without writing anything.
    pub fn check(&self, episodes: &[Episode]) -> Result<()> {
        if episodes.is_empty() {
            return Err(CurateError::episode(
                "<none>",
                "episodes",
                "nothing to append",
            ));
        }
        for ep in episodes {
            let f = Features::for_episode(&ep.meta);
            let mut diffs = self.info.features.differences(&f);
            let fps = frames::episode_fps(ep)?;
            if fps != self.info.fps {
                diffs.push(format!(
                    "fps {} (dataset) vs {fps} (episode)",
                    self.info.fps
                ));
            }
            if !diffs.is_empty() {
                return Err(CurateError::FeatureMismatch {
                    episode: ep.uid.clone(),
                    path: INFO_PATH.into(),
                    differences: diffs,
                });
            }
            frames::check_episode(ep)?;
        }
        Ok(())
    }

    /// Phase 1 of an append: writes the new immutable files (data files and one episodes
    /// file) and returns what `refresh_meta` needs. `meta/` is not touched. On error, the
    /// files this call published are removed again.
    pub fn write_files(&self, episodes: &[Episode]) -> Result<StagedAppend> {
        self.check(episodes)?;
        let features = &self.info.features;
        let fps = self.info.fps;

        // Tasks: existing ones keep their index; new ones are added in order of appearance.
        let mut tasks = self.tasks.clone();
        let mut new_tasks = Vec::new();
        let mut placements = Vec::with_capacity(episodes.len());
        let mut start = self.info.total_frames as i64;
        for (i, ep) in episodes.iter().enumerate() {
            let task = frames::episode_task(ep);
            let task_index = match tasks.iter().position(|t| *t == task) {
                Some(p) => p,
                None => {
                    tasks.push(task.clone());
                    new_tasks.push(task);
                    tasks.len() - 1
                }
            };
            placements.push(Placement {
                episode_index: (self.info.total_episodes + i as u64) as i64,
                start_index: start,
                task_index: task_index as i64,
                fps,
            });
            start += ep.len() as i64;
        }

        // Group episodes into data files of at most data_files_size_in_mb (never splitting
        // an episode).
        let limit = self.info.data_files_size_in_mb.saturating_mul(1024 * 1024);
        let mut groups: Vec<Vec<usize>> = Vec::new();
        let mut cur_bytes = 0u64;
        for (i, ep) in episodes.iter().enumerate() {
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

        let schema = features.data_schema()?;
        let kv = [("huggingface", features.hf_metadata_json())];
        let schema: SchemaRef = parquet_io::with_metadata(&schema, &kv);
        let col_opts = data_column_options(features);

        let mut published = Published {
            root: &self.root,
            files: Vec::new(),
            keep: false,
        };
        let mut records = Vec::with_capacity(episodes.len());
        let mut file_of = vec![(0u64, 0u64); episodes.len()];

        // Stats (mostly image decoding) run on worker threads, one episode at a time each,
        // while this thread encodes the data files. With fewer episodes than workers, each
        // episode's frames are decoded on several threads.
        let workers = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .max(1);
        let ep_workers = workers.min(episodes.len()).max(1);
        let decode_threads = (workers / ep_workers).max(1);
        let next = AtomicUsize::new(0);
        let episode_stats: Vec<Stats> = std::thread::scope(|s| -> Result<Vec<Stats>> {
            let jobs: Vec<_> = (0..ep_workers)
                .map(|_| {
                    s.spawn(|| {
                        let mut done = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            if i >= episodes.len() {
                                return done;
                            }
                            done.push((
                                i,
                                frames::episode_stats(
                                    features,
                                    &episodes[i],
                                    placements[i],
                                    decode_threads,
                                ),
                            ));
                        }
                    })
                })
                .collect();
            let stats_job = move || -> Result<Vec<Stats>> {
                let mut all: Vec<(usize, Result<Stats>)> = Vec::with_capacity(episodes.len());
                for j in jobs {
                    all.extend(j.join().expect("stats thread panicked"));
                }
                all.sort_by_key(|(i, _)| *i);
                all.into_iter().map(|(_, r)| r).collect()
            };
            let mut cursor = self.next_data;
            for g in &groups {
                let rel = self.info.data_file(cursor.0, cursor.1);
                let props = parquet_io::writer_properties(&kv, &col_opts);
                let batches = g.iter().map(|&i| {
                    frames::data_batch(features, schema.clone(), &episodes[i], placements[i])
                });
                let temp =
                    parquet_io::write_row_groups(&self.root, &rel, schema.clone(), props, batches)?;
                temp.publish_new()?;
                published.files.push(rel);
                for &i in g {
                    file_of[i] = cursor;
                }
                cursor = info::next_chunk_file(cursor.0, cursor.1, self.info.chunks_size);
            }
            stats_job()
        })?;

        let meta_rel = info::episodes_file(self.next_meta.0, self.next_meta.1);
        for (i, ep) in episodes.iter().enumerate() {
            let at = placements[i];
            records.push(EpisodeRecord {
                episode_index: at.episode_index,
                tasks: vec![tasks[at.task_index as usize].clone()],
                length: ep.len() as i64,
                data_chunk_index: file_of[i].0 as i64,
                data_file_index: file_of[i].1 as i64,
                dataset_from_index: at.start_index,
                dataset_to_index: at.start_index + ep.len() as i64,
                meta_chunk_index: self.next_meta.0 as i64,
                meta_file_index: self.next_meta.1 as i64,
                videos: Vec::new(),
                collab: Some(collab_of(ep)),
                file: meta_rel.clone(),
            });
        }
        let rows: Vec<(EpisodeRecord, Stats)> = records
            .iter()
            .cloned()
            .zip(episode_stats.iter().cloned())
            .collect();
        let batch = episodes::episodes_batch(features, &rows, &meta_rel)?;
        let props = parquet_io::writer_properties(&[], &[]);
        let temp = parquet_io::write_row_groups(
            &self.root,
            &meta_rel,
            batch.schema(),
            props,
            [Ok(batch)],
        )?;
        temp.publish_new()?;
        published.files.push(meta_rel.clone());

        published.keep = true;
        let data_files: Vec<String> = published.files[..published.files.len() - 1].to_vec();
        Ok(StagedAppend {
            data_files,
            episodes_file: meta_rel,
            episodes: records,
            episode_stats,
            tasks,
            new_tasks,
            frames: (start - self.info.total_frames as i64) as u64,
            base_total_episodes: self.info.total_episodes,
            base_total_frames: self.info.total_frames,
        })
    }

    /// Phase 2 of an append: makes staged files visible by replacing `meta/tasks.parquet`
    /// (when tasks were added or it is missing), `meta/stats.json` (previous stats
    /// with each new episode's folded in, as LeRobot's `aggregate_stats`) and, last,
    /// `meta/info.json` (totals, splits), each atomically.
    pub fn refresh_meta(&mut self, staged: &StagedAppend) -> Result<()> {
        if staged.base_total_episodes != self.info.total_episodes
            || staged.base_total_frames != self.info.total_frames
        {
            return Err(CurateError::format(
                INFO_PATH,
                "total_episodes",
                format!(
                    "the append was staged on {} episodes / {} frames, the dataset now has {} / {}",
                    staged.base_total_episodes,
                    staged.base_total_frames,
                    self.info.total_episodes,
                    self.info.total_frames
                ),
            ));
        }
        if !staged.new_tasks.is_empty() || !self.root.join(TASKS_PATH).exists() {
            tasks::store(&self.root, &staged.tasks)?;
        }
        // LeRobot folds each saved episode into the running stats
        // (`aggregate_stats([self.stats, episode_stats])`); folding in the same order gives
        // the same floating-point result.
        let mut new_stats = self.stats.clone();
        for ep in &staged.episode_stats {
            new_stats = Some(match new_stats {
                None => ep.clone(),
                Some(prev) => stats::aggregate(&[&prev, ep]),
            });
        }
        let new_stats = new_stats.unwrap_or_default();
        fsio::write_atomic(&self.root, STATS_PATH, &new_stats.to_json_bytes())?;

        let mut info = self.info.clone();
        info.total_episodes += staged.episodes.len() as u64;
        info.total_frames += staged.frames;
        info.total_tasks = staged.tasks.len() as u64;
        info.splits = [("train".to_string(), format!("0:{}", info.total_episodes))]
            .into_iter()
            .collect();
        info.store(&self.root)?;

        self.info = info;
        self.tasks = staged.tasks.clone();
        self.stats = Some(new_stats);
        if let Some(last) = staged.data_files.last().and_then(|f| parse_chunk_file(f)) {
            self.next_data = info::next_chunk_file(last.0, last.1, self.info.chunks_size);
        }
        if let Some(last) = parse_chunk_file(&staged.episodes_file) {
            self.next_meta = info::next_chunk_file(last.0, last.1, self.info.chunks_size);
        }
        Ok(())
    }
}

fn collab_of(ep: &Episode) -> CollabEpisode {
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
