//! Reading any LeRobot v3.0 dataset: ours, or one LeRobot's own writer made (which has no
//! `collab/*` columns and may store cameras as video).

use std::collections::HashMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use arrow_array::{Array, BinaryArray, BooleanArray, LargeBinaryArray, RecordBatch, StructArray};
use collab_ingest::ImageFormat;

use crate::dataset_ref::{DatasetRef, VersionSpec};
use crate::episodes::{self, f64_at, int_at, list_at, str_at, EpisodeRecord};
use crate::error::{CurateError, Result};
use crate::features::{self, Feature};
use crate::info::{DatasetInfo, INFO_PATH, TASKS_PATH};
use crate::layout::Layout;
use crate::parquet_io;
use crate::stats::Stats;
use crate::tasks;
use crate::versions::{self, FileKind, Snapshot};

/// How a camera is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraStorage {
    /// PNG/JPEG files inside the `data/` parquet (`struct<bytes, path>`).
    Image,
    /// MP4 files under `videos/` (not decoded here).
    Video,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// The feature key, e.g. `observation.images.main`.
    pub key: String,
    /// The short name (after the last `.`), e.g. `main`.
    pub name: String,
    pub storage: CameraStorage,
    /// `[H, W, C]` as info.json declares it (LeRobot may write `[C, H, W]` for some).
    pub shape: Vec<usize>,
}

/// A numeric per-frame vector column, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorColumn {
    pub dim: usize,
    pub values: Vec<f32>,
}

impl VectorColumn {
    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }
}

/// The non-visual frames of one episode, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeFrames {
    pub episode_index: i64,
    pub index: Vec<i64>,
    pub frame_index: Vec<i64>,
    pub timestamp: Vec<f32>,
    pub task_index: Vec<i64>,
    pub state: Option<VectorColumn>,
    pub action: Option<VectorColumn>,
    pub reward: Option<Vec<f32>>,
    pub done: Option<Vec<bool>>,
    pub success: Option<Vec<bool>>,
    /// Ours: 0 policy, 1 expert.
    pub actor: Option<Vec<i64>>,
    /// Ours and LeRobot's HIL recordings.
    pub intervention: Option<Vec<bool>>,
    /// Ours.
    pub expert_latency_s: Option<Vec<f32>>,
}

impl EpisodeFrames {
    pub fn len(&self) -> usize {
        self.frame_index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame_index.is_empty()
    }
}

/// One camera frame.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraFrame {
    /// The stored file, unchanged (`format` None when it is neither PNG nor JPEG).
    Encoded {
        bytes: Vec<u8>,
        format: Option<ImageFormat>,
    },
    /// The frame is in a video file at this timestamp (not decoded here).
    Video { path: PathBuf, timestamp_s: f64 },
}

/// Detects PNG/JPEG by signature.
pub fn sniff_format(bytes: &[u8]) -> Option<ImageFormat> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some(ImageFormat::Png)
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(ImageFormat::Jpeg)
    } else {
        None
    }
}

/// A version's stats as the log gives them: the newest stats it carries, and the appends
/// after it whose episodes are still to be folded in (`stats_fold`), folded when first asked
/// for (so opening a reader reads no episodes file's stats).
#[derive(Debug, Clone)]
struct LoggedStats {
    base: Option<Stats>,
    folds: Vec<versions::Commit>,
    /// The store the folds read their episodes files from.
    store: PathBuf,
    folded: std::sync::OnceLock<Option<Stats>>,
}

impl LoggedStats {
    fn done(stats: Option<Stats>, store: PathBuf) -> Self {
        let folded = std::sync::OnceLock::new();
        let _ = folded.set(stats.clone());
        LoggedStats {
            base: stats,
            folds: Vec::new(),
            store,
            folded,
        }
    }

    fn get(&self) -> Result<Option<Stats>> {
        if let Some(s) = self.folded.get() {
            return Ok(s.clone());
        }
        let mut s = self.base.clone();
        for c in &self.folds {
            s = versions::log::fold_commit_stats(&self.store, s, c)?;
        }
        Ok(self.folded.get_or_init(|| s).clone())
    }
}

/// Where a reader's episode rows come from.
#[derive(Debug, Clone)]
enum EpisodesFrom {
    /// `meta/episodes/` of a root without a log, as it is.
    Plain,
    /// The episodes files a snapshot names, in order, with their total size.
    Files(Vec<String>, u64),
}

/// A batch read from a data file and the rows of it that belong to one episode.
type RowsOf = (RecordBatch, Vec<usize>);

/// A read-only view of a LeRobot v3.0 dataset, at one version when it has a log.
#[derive(Debug, Clone)]
pub struct DatasetReader {
    root: PathBuf,
    info: DatasetInfo,
    tasks: Vec<String>,
    /// Where the episode rows are, decoded on first use (opening a version of 20,000
    /// episodes then costs its meta, not the rows: what the service's info reads need).
    episodes_from: EpisodesFrom,
    episodes: std::sync::OnceLock<Vec<EpisodeRecord>>,
    /// The version read (None: a root without a log, read from its meta/ as it is).
    version: Option<u64>,
    /// stats.json of that version, from the log (None: read meta/stats.json).
    logged_stats: Option<LoggedStats>,
    /// Committed files not yet in place: path -> the staging folder holding them.
    staged: HashMap<String, PathBuf>,
}

/// Numbers of a (fixed-size) list column, as f32, with the list length; a plain numeric
/// column (a shape-[1] feature) is a vector of length 1.
fn vector_column(col: &dyn Array, rows: &[usize], rel: &str, name: &str) -> Result<VectorColumn> {
    if col.data_type().is_numeric() {
        return Ok(VectorColumn {
            dim: 1,
            values: rows
                .iter()
                .map(|&i| f64_at(col, i).unwrap_or(f64::NAN) as f32)
                .collect(),
        });
    }
    let mut values = Vec::new();
    let mut dim = None;
    for &i in rows {
        let cell = list_at(col, i).ok_or_else(|| {
            CurateError::format(rel, name, format!("row {i}: null or not a list"))
        })?;
        match dim {
            None => dim = Some(cell.len()),
            Some(d) if d != cell.len() => {
                return Err(CurateError::format(
                    rel,
                    name,
                    format!("row {i}: {} values, earlier rows {d}", cell.len()),
                ))
            }
            _ => {}
        }
        for j in 0..cell.len() {
            values.push(f64_at(cell.as_ref(), j).unwrap_or(f64::NAN) as f32);
        }
    }
    Ok(VectorColumn {
        dim: dim.unwrap_or(0),
        values,
    })
}

fn scalar_f32(batch: &RecordBatch, name: &str, rows: &[usize]) -> Option<Vec<f32>> {
    let c = batch.column_by_name(name)?;
    Some(
        rows.iter()
            .map(|&i| f64_at(c.as_ref(), i).unwrap_or(f64::NAN) as f32)
            .collect(),
    )
}

fn scalar_i64(batch: &RecordBatch, name: &str, rows: &[usize]) -> Option<Vec<i64>> {
    let c = batch.column_by_name(name)?;
    Some(
        rows.iter()
            .map(|&i| int_at(c.as_ref(), i).unwrap_or(-1))
            .collect(),
    )
}

fn scalar_bool(batch: &RecordBatch, name: &str, rows: &[usize]) -> Option<Vec<bool>> {
    let c = batch.column_by_name(name)?;
    let b = c.as_any().downcast_ref::<BooleanArray>()?;
    Some(rows.iter().map(|&i| !b.is_null(i) && b.value(i)).collect())
}

/// The encoded bytes of an image struct cell (`bytes`, else the file `path` points to).
pub(crate) fn image_cell(
    col: &dyn Array,
    i: usize,
    root: &Path,
    rel: &str,
    name: &str,
) -> Result<Vec<u8>> {
    let s = col.as_any().downcast_ref::<StructArray>().ok_or_else(|| {
        CurateError::format(
            rel,
            name,
            format!("has type {}, expected struct<bytes, path>", col.data_type()),
        )
    })?;
    if s.is_null(i) {
        return Err(CurateError::format(
            rel,
            name,
            format!("row {i}: null image"),
        ));
    }
    if let Some(b) = s.column_by_name("bytes") {
        if let Some(bin) = b.as_any().downcast_ref::<BinaryArray>() {
            if !bin.is_null(i) {
                return Ok(bin.value(i).to_vec());
            }
        } else if let Some(bin) = b.as_any().downcast_ref::<LargeBinaryArray>() {
            if !bin.is_null(i) {
                return Ok(bin.value(i).to_vec());
            }
        }
    }
    let path = s
        .column_by_name("path")
        .and_then(|p| str_at(p.as_ref(), i))
        .ok_or_else(|| {
            CurateError::format(
                rel,
                name,
                format!("row {i}: image has neither bytes nor path"),
            )
        })?;
    let p = if Path::new(&path).is_absolute() {
        PathBuf::from(&path)
    } else {
        root.join(&path)
    };
    std::fs::read(&p).map_err(|e| CurateError::io(p, "read image", e))
}

impl DatasetReader {
    /// Opens the newest version. Reads only, whatever state the dataset is in: a dataset with
    /// a log is read as its log's HEAD says (files a crashed writer committed but did not move
    /// into place are read from its staging); one without is read from its `meta/` as it is
    /// (LeRobot's own datasets, for instance).
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        Self::open_at(path, None)
    }

    /// Opens one version of a dataset with a log (its files are all still there: data files
    /// are only ever added).
    pub fn open_version(path: impl AsRef<Path>, version: u64) -> Result<Self> {
        Self::open_at(path, Some(version))
    }

    /// Opens what a [`DatasetRef`] names.
    pub fn open_ref(r: &DatasetRef) -> Result<Self> {
        let layout = Layout::resolve(r.path())?;
        if !layout.versioned() {
            if r.version() != &VersionSpec::Head {
                return Err(CurateError::not_found(
                    &layout.live,
                    "_collab/log",
                    format!("{r}: the dataset has no log, so it has no version to pin"),
                ));
            }
            return Self::open_plain(layout.live);
        }
        let log = versions::open_log(&layout.store)?;
        let v = r.version().resolve(&log)?;
        // No episode list (the rows come from the episodes files) and no stats folded yet:
        // opening costs a checkpoint's meta and a few small commits, however long the log.
        let (snap, folds) = log.resolve(v, versions::log::Want::Light, true)?;
        let mut reader = Self::from_log(&log, layout.store.clone(), &snap)?;
        reader.logged_stats = Some(LoggedStats {
            base: snap.stats,
            folds,
            store: layout.store,
            folded: std::sync::OnceLock::new(),
        });
        Ok(reader)
    }

    fn open_at(path: impl AsRef<Path>, version: Option<u64>) -> Result<Self> {
        let spec = version.map_or(VersionSpec::Head, VersionSpec::Number);
        Self::open_ref(&DatasetRef::new(path.as_ref(), spec))
    }

    fn open_plain(root: PathBuf) -> Result<Self> {
        if !root.exists() {
            return Err(CurateError::not_found(&root, "dataset", "no dataset here"));
        }
        let info = DatasetInfo::load(&root)?;
        let tasks = if root.join(TASKS_PATH).exists() {
            tasks::load(&root)?.by_position()
        } else {
            Vec::new()
        };
        Ok(DatasetReader {
            root,
            info,
            tasks,
            episodes_from: EpisodesFrom::Plain,
            episodes: std::sync::OnceLock::new(),
            version: None,
            logged_stats: None,
            staged: HashMap::new(),
        })
    }

    /// The reader of a snapshot in the store at `root`: meta from the log, episode rows from
    /// its episodes files (from staging where a crashed writer left them there) when first
    /// asked for.
    fn from_log(log: &versions::Log, root: PathBuf, snap: &Snapshot) -> Result<Self> {
        let staged = versions::staged_files(log, &root, snap)?;
        let logged_stats = Some(LoggedStats::done(snap.stats.clone(), root.clone()));
        let files = snap
            .files_of(FileKind::Episodes)
            .map(|f| f.path.clone())
            .collect();
        let bytes = snap.files_of(FileKind::Episodes).map(|f| f.size).sum();
        Ok(DatasetReader {
            root,
            info: snap.info.clone(),
            tasks: snap.tasks.clone(),
            episodes_from: EpisodesFrom::Files(files, bytes),
            episodes: std::sync::OnceLock::new(),
            version: Some(snap.version),
            logged_stats,
            staged,
        })
    }

    /// Decodes the episode rows (see [`episodes`](Self::episodes)).
    fn load_episodes(&self) -> Result<Vec<EpisodeRecord>> {
        let (rels, bytes) = match &self.episodes_from {
            EpisodesFrom::Plain => return episodes::load_episodes(&self.root),
            EpisodesFrom::Files(rels, bytes) => (rels, *bytes),
        };
        let files: Vec<(&Path, &str)> = rels
            .iter()
            .map(|rel| (self.file_root(rel), rel.as_str()))
            .collect();
        // Large files (compactions merge the rows of thousands of episodes into a few)
        // decode on a few threads, in order.
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(files.len())
            .min(8);
        let loaded: Vec<Result<Vec<EpisodeRecord>>> = if threads < 2 || bytes < 4 << 20 {
            files
                .iter()
                .map(|(root, rel)| episodes::load_episodes_file(root, rel))
                .collect()
        } else {
            let mut out: Vec<Option<Result<Vec<EpisodeRecord>>>> =
                (0..files.len()).map(|_| None).collect();
            std::thread::scope(|s| {
                let jobs: Vec<_> = (0..threads)
                    .map(|w| {
                        let files = &files;
                        s.spawn(move || {
                            (w..files.len())
                                .step_by(threads)
                                .map(|i| (i, episodes::load_episodes_file(files[i].0, files[i].1)))
                                .collect::<Vec<_>>()
                        })
                    })
                    .collect();
                for j in jobs {
                    for (i, res) in j.join().expect("episodes thread panicked") {
                        out[i] = Some(res);
                    }
                }
            });
            out.into_iter()
                .map(|r| r.expect("every file loaded"))
                .collect()
        };
        let mut episodes = Vec::with_capacity(self.info.total_episodes as usize);
        for eps in loaded {
            episodes.extend(eps?);
        }
        Ok(episodes)
    }

    /// The reader of a snapshot whose files are all under `root`.
    pub fn from_snapshot(root: PathBuf, snap: &Snapshot) -> Result<Self> {
        let log = versions::open_log(&root)?;
        Self::from_log(&log, root, snap)
    }

    /// Where `rel` is: the store, or the staging folder of a commit not yet in place (until
    /// the next writer moves it into the store, which it may do while this reader is open).
    fn file_root(&self, rel: &str) -> &Path {
        match self.staged.get(rel) {
            Some(p) if p.join(rel).exists() => p,
            _ => &self.root,
        }
    }

    /// The version read (None for a root without a log).
    pub fn version(&self) -> Option<u64> {
        self.version
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// Task strings by position (= task_index in a valid dataset).
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// Episode rows in file order (= episode_index order in a valid dataset), decoded from
    /// the episodes files on the first call (a damaged file is named then).
    pub fn episodes(&self) -> Result<&[EpisodeRecord]> {
        if let Some(e) = self.episodes.get() {
            return Ok(e);
        }
        let loaded = self.load_episodes()?;
        Ok(self.episodes.get_or_init(|| loaded))
    }

    pub fn episode(&self, episode_index: i64) -> Result<&EpisodeRecord> {
        let episodes = self.episodes()?;
        episodes
            .iter()
            .find(|e| e.episode_index == episode_index)
            .ok_or_else(|| {
                CurateError::not_found(
                    "meta/episodes",
                    "episode_index",
                    format!(
                        "no episode {episode_index} (the dataset has {})",
                        episodes.len()
                    ),
                )
            })
    }

    /// meta/stats.json (of the version read), if present.
    pub fn stats(&self) -> Result<Option<Stats>> {
        if let Some(s) = &self.logged_stats {
            return s.get();
        }
        Stats::load(&self.root)
    }

    /// One episode's stats (`stats/*` columns of its episodes file).
    pub fn episode_stats(&self, episode_index: i64) -> Result<Stats> {
        let rec = self.episode(episode_index)?;
        episodes::load_episode_stats(self.file_root(&rec.file), &rec.file)?
            .into_iter()
            .find(|(e, _)| *e == episode_index)
            .map(|(_, s)| s)
            .ok_or_else(|| {
                CurateError::not_found(
                    &rec.file,
                    "episode_index",
                    format!("no stats row for episode {episode_index}"),
                )
            })
    }

    /// The camera (image and video) features.
    pub fn cameras(&self) -> Vec<CameraInfo> {
        self.info
            .features
            .iter()
            .filter(|(_, f)| f.is_visual())
            .map(|(k, f)| CameraInfo {
                key: k.to_string(),
                name: k.rsplit('.').next().unwrap_or(k).to_string(),
                storage: if f.is_video() {
                    CameraStorage::Video
                } else {
                    CameraStorage::Image
                },
                shape: f.shape.clone(),
            })
            .collect()
    }

    /// A camera by feature key (`observation.images.main`) or short name (`main`).
    pub fn camera(&self, camera: &str) -> Result<CameraInfo> {
        let cams = self.cameras();
        let key = features::camera_key(camera);
        cams.iter()
            .find(|c| c.key == camera)
            .or_else(|| cams.iter().find(|c| c.key == key))
            .or_else(|| cams.iter().find(|c| c.name == camera))
            .cloned()
            .ok_or_else(|| {
                CurateError::not_found(
                    INFO_PATH,
                    "features",
                    format!(
                        "no camera `{camera}`; cameras: {}",
                        cams.iter()
                            .map(|c| c.key.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })
    }

    fn data_file_of(&self, rec: &EpisodeRecord) -> String {
        self.info
            .data_file(rec.data_chunk_index as u64, rec.data_file_index as u64)
    }

    /// Reads `columns` of one episode's rows: the batches and, per batch, its row numbers.
    fn episode_rows(&self, rec: &EpisodeRecord, columns: &[&str]) -> Result<(String, Vec<RowsOf>)> {
        let rel = self.data_file_of(rec);
        let (md, _) = parquet_io::read_metadata(self.file_root(&rel), &rel)?;
        let rgs =
            parquet_io::row_groups_containing(&md, features::EPISODE_INDEX, rec.episode_index);
        let mut cols: Vec<&str> = columns.to_vec();
        if !cols.contains(&features::EPISODE_INDEX) {
            cols.push(features::EPISODE_INDEX);
        }
        let batches = parquet_io::read_columns(self.file_root(&rel), &rel, Some(&cols), Some(rgs))?;
        let mut out = Vec::new();
        for b in batches {
            let ep = b.column_by_name(features::EPISODE_INDEX).ok_or_else(|| {
                CurateError::format(&rel, features::EPISODE_INDEX, "column missing")
            })?;
            let rows: Vec<usize> = (0..b.num_rows())
                .filter(|&i| int_at(ep.as_ref(), i) == Some(rec.episode_index))
                .collect();
            if !rows.is_empty() {
                out.push((b, rows));
            }
        }
        Ok((rel, out))
    }

    /// The non-visual columns of one episode's frames.
    pub fn frames(&self, episode_index: i64) -> Result<EpisodeFrames> {
        let rec = self.episode(episode_index)?.clone();
        let wanted: Vec<&str> = self
            .info
            .features
            .iter()
            .filter(|(_, f)| !f.is_visual())
            .map(|(k, _)| k)
            .collect();
        let (rel, parts) = self.episode_rows(&rec, &wanted)?;
        let mut out = EpisodeFrames {
            episode_index,
            index: Vec::new(),
            frame_index: Vec::new(),
            timestamp: Vec::new(),
            task_index: Vec::new(),
            state: None,
            action: None,
            reward: None,
            done: None,
            success: None,
            actor: None,
            intervention: None,
            expert_latency_s: None,
        };
        fn ext<T: Clone>(dst: &mut Option<Vec<T>>, src: Option<Vec<T>>) {
            if let Some(s) = src {
                dst.get_or_insert_with(Vec::new).extend(s);
            }
        }
        fn ext_vec(dst: &mut Option<VectorColumn>, src: VectorColumn) {
            match dst {
                None => *dst = Some(src),
                Some(d) => d.values.extend(src.values),
            }
        }
        let need_i64 = |b: &RecordBatch, name: &str, rows: &[usize]| {
            scalar_i64(b, name, rows)
                .ok_or_else(|| CurateError::format(&rel, name, "column missing"))
        };
        for (b, rows) in &parts {
            out.index.extend(need_i64(b, features::INDEX, rows)?);
            out.frame_index
                .extend(need_i64(b, features::FRAME_INDEX, rows)?);
            out.task_index
                .extend(need_i64(b, features::TASK_INDEX, rows)?);
            out.timestamp.extend(
                scalar_f32(b, features::TIMESTAMP, rows).ok_or_else(|| {
                    CurateError::format(&rel, features::TIMESTAMP, "column missing")
                })?,
            );
            if let Some(c) = b.column_by_name(features::OBS_STATE) {
                ext_vec(
                    &mut out.state,
                    vector_column(c.as_ref(), rows, &rel, features::OBS_STATE)?,
                );
            }
            if let Some(c) = b.column_by_name(features::ACTION) {
                ext_vec(
                    &mut out.action,
                    vector_column(c.as_ref(), rows, &rel, features::ACTION)?,
                );
            }
            ext(&mut out.reward, scalar_f32(b, features::REWARD, rows));
            ext(&mut out.done, scalar_bool(b, features::DONE, rows));
            ext(&mut out.success, scalar_bool(b, features::SUCCESS, rows));
            ext(&mut out.actor, scalar_i64(b, features::ACTOR, rows));
            ext(
                &mut out.intervention,
                scalar_bool(b, features::INTERVENTION, rows),
            );
            ext(
                &mut out.expert_latency_s,
                scalar_f32(b, features::EXPERT_LATENCY, rows),
            );
        }
        Ok(out)
    }

    /// Any scalar or vector feature of one episode, as f32 rows (`dim` 1 for scalars).
    pub fn feature_column(&self, episode_index: i64, feature: &str) -> Result<VectorColumn> {
        let f: &Feature = self.info.features.get(feature).ok_or_else(|| {
            CurateError::not_found(INFO_PATH, "features", format!("no feature `{feature}`"))
        })?;
        if f.is_visual() {
            return Err(CurateError::not_found(
                INFO_PATH,
                feature,
                "is a camera; use camera_frame",
            ));
        }
        let rec = self.episode(episode_index)?.clone();
        let (rel, parts) = self.episode_rows(&rec, &[feature])?;
        let mut out = VectorColumn {
            dim: 1,
            values: Vec::new(),
        };
        for (b, rows) in &parts {
            let c = b
                .column_by_name(feature)
                .ok_or_else(|| CurateError::format(&rel, feature, "column missing"))?;
            if list_at(c.as_ref(), rows[0]).is_some() {
                let v = vector_column(c.as_ref(), rows, &rel, feature)?;
                out.dim = v.dim;
                out.values.extend(v.values);
            } else if let Some(bools) = c.as_any().downcast_ref::<BooleanArray>() {
                out.values
                    .extend(rows.iter().map(|&i| if bools.value(i) { 1.0 } else { 0.0 }));
            } else {
                out.values.extend(
                    rows.iter()
                        .map(|&i| f64_at(c.as_ref(), i).unwrap_or(f64::NAN) as f32),
                );
            }
        }
        Ok(out)
    }

    /// One camera frame by (episode, frame_index, camera): the stored file for image
    /// features, the video file and timestamp for video features.
    pub fn camera_frame(
        &self,
        episode_index: i64,
        frame_index: i64,
        camera: &str,
    ) -> Result<CameraFrame> {
        let cam = self.camera(camera)?;
        let rec = self.episode(episode_index)?.clone();
        if frame_index < 0 || frame_index >= rec.length {
            return Err(CurateError::not_found(
                &rec.file,
                "length",
                format!(
                    "episode {episode_index} has {} frames, no frame {frame_index}",
                    rec.length
                ),
            ));
        }
        if cam.storage == CameraStorage::Video {
            let span = rec
                .videos
                .iter()
                .find(|v| v.key == cam.key)
                .ok_or_else(|| {
                    CurateError::format(
                        &rec.file,
                        format!("videos/{}/chunk_index", cam.key),
                        "missing for this episode",
                    )
                })?;
            let rel = self
                .info
                .video_file(&cam.key, span.chunk_index as u64, span.file_index as u64)
                .ok_or_else(|| {
                    CurateError::format(
                        INFO_PATH,
                        "video_path",
                        "null, but the dataset has video features",
                    )
                })?;
            return Ok(CameraFrame::Video {
                path: self.root.join(rel),
                timestamp_s: span.from_timestamp + frame_index as f64 / self.info.fps as f64,
            });
        }
        let (rel, parts) = self.episode_rows(&rec, &[features::FRAME_INDEX, &cam.key])?;
        for (b, rows) in &parts {
            let fi = b.column_by_name(features::FRAME_INDEX).ok_or_else(|| {
                CurateError::format(&rel, features::FRAME_INDEX, "column missing")
            })?;
            let col = b
                .column_by_name(&cam.key)
                .ok_or_else(|| CurateError::format(&rel, &cam.key, "column missing"))?;
            for &i in rows {
                if int_at(fi.as_ref(), i) == Some(frame_index) {
                    let bytes = image_cell(col.as_ref(), i, &self.root, &rel, &cam.key)?;
                    let format = sniff_format(&bytes);
                    return Ok(CameraFrame::Encoded { bytes, format });
                }
            }
        }
        Err(CurateError::not_found(
            rel,
            features::FRAME_INDEX,
            format!("no row with episode_index {episode_index} and frame_index {frame_index}"),
        ))
    }

    /// One camera frame as a PNG file: stored PNGs unchanged, other images re-encoded.
    /// Video frames are not decoded here (error naming the video file).
    pub fn camera_frame_png(
        &self,
        episode_index: i64,
        frame_index: i64,
        camera: &str,
    ) -> Result<Vec<u8>> {
        match self.camera_frame(episode_index, frame_index, camera)? {
            CameraFrame::Encoded {
                bytes,
                format: Some(ImageFormat::Png),
            } => Ok(bytes),
            CameraFrame::Encoded { bytes, .. } => {
                let what = format!("episode {episode_index} frame {frame_index} {camera}");
                let img = image::load_from_memory(&bytes).map_err(|source| CurateError::Image {
                    what: what.clone(),
                    source,
                })?;
                let mut out = Vec::new();
                img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
                    .map_err(|source| CurateError::Image { what, source })?;
                Ok(out)
            }
            CameraFrame::Video { path, timestamp_s } => Err(CurateError::not_found(
                path,
                camera,
                format!("stored as video (frame at {timestamp_s:.3}s); decoding video frames is not supported"),
            )),
        }
    }
}
