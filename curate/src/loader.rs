//! The training data path: frames of any committed version (read straight from the log, no
//! checkout), selected by episode and actor, with history windows and action chunks padded as
//! LeRobot pads `delta_timestamps`, images decoded in parallel into contiguous batches.
//!
//! Padding matches LeRobot 0.6.1 (`DatasetReader._get_query_indices`): a window offset `d`
//! of the frame with global index `i` in the episode `[from, to)` reads the frame
//! `clamp(i + d, from, to - 1)` and is flagged as padding when `i + d` falls outside.
//!
//! Reads only (a [`DatasetReader`] underneath). Each episode's vectors and encoded image bytes
//! are read on first use and kept; images are decoded per batch.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use collab_ingest::ImageFormat;

use crate::dataset_ref::DatasetRef;
use crate::episodes::{int_at, EpisodeRecord};
use crate::error::{CurateError, Result};
use crate::features;
use crate::parquet_io;
use crate::reader::{self, CameraInfo, CameraStorage, DatasetReader, EpisodeFrames};
use crate::select::EpisodeFilter;
use crate::versions;

/// Actor codes of the `actor` column.
pub const ACTOR_POLICY: i64 = 0;
pub const ACTOR_EXPERT: i64 = 1;

/// Which frames a loader yields as samples: episodes the filter keeps (and, when set, only
/// the listed episode indices), then frames of those whose `actor` is `actor`. Windows still
/// read neighbouring frames of any actor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Selection {
    pub filter: EpisodeFilter,
    pub episodes: Option<Vec<i64>>,
    pub actor: Option<i64>,
}

impl Selection {
    fn describe(&self) -> String {
        let mut parts = Vec::new();
        let f = &self.filter;
        if let Some(t) = &f.task {
            parts.push(format!("task={t}"));
        }
        if let Some(s) = &f.source {
            parts.push(format!("source={s}"));
        }
        if let Some(s) = f.success {
            parts.push(format!("success={s}"));
        }
        if let Some(o) = &f.operator {
            parts.push(format!("operator={o}"));
        }
        if let Some(m) = f.min_expert_share {
            parts.push(format!("min_expert_share={m}"));
        }
        if let Some(m) = f.max_expert_share {
            parts.push(format!("max_expert_share={m}"));
        }
        if let Some(e) = &self.episodes {
            parts.push(format!("episodes={e:?}"));
        }
        if let Some(a) = self.actor {
            parts.push(format!(
                "actor={}",
                match a {
                    ACTOR_POLICY => "policy".to_string(),
                    ACTOR_EXPERT => "expert".to_string(),
                    n => n.to_string(),
                }
            ));
        }
        if parts.is_empty() {
            "(everything)".into()
        } else {
            parts.join(", ")
        }
    }
}

/// Frame offsets read around each sample (LeRobot's `delta_indices`, in frames).
#[derive(Debug, Clone, PartialEq)]
pub struct Windows {
    /// Offsets of the observation (state and images). None: the sample's own frame only, with
    /// no time axis in the batch (LeRobot without `delta_timestamps` for them).
    pub observation: Option<Vec<i64>>,
    /// Offsets of the action chunk (always a time axis): `[0, 1, .., n-1]` for a chunk of n.
    pub action: Vec<i64>,
}

impl Default for Windows {
    fn default() -> Self {
        Windows::new(0, 1)
    }
}

impl Windows {
    /// `history` past frames plus the current one (`[-history, .., 0]`; no time axis when 0)
    /// and an action chunk of `chunk` steps (`[0, .., chunk-1]`).
    pub fn new(history: usize, chunk: usize) -> Windows {
        Windows {
            observation: (history > 0).then(|| (-(history as i64)..=0).collect()),
            action: (0..chunk.max(1) as i64).collect(),
        }
    }
}

/// Options of [`Loader::open`].
#[derive(Debug, Clone, Default)]
pub struct LoaderOptions {
    pub selection: Selection,
    pub windows: Windows,
    /// Camera feature keys or short names; None: every image camera. Empty: no images.
    pub cameras: Option<Vec<String>>,
    /// Decoding threads; 0: all cores.
    pub threads: usize,
}

/// One batch, every buffer contiguous and row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub len: usize,
    /// Observation window length; None when there is no time axis.
    pub obs_steps: Option<usize>,
    pub chunk: usize,
    pub index: Vec<i64>,
    pub episode_index: Vec<i64>,
    pub frame_index: Vec<i64>,
    pub task_index: Vec<i64>,
    /// -1 where the dataset has no `actor` column.
    pub actor: Vec<i64>,
    pub timestamp: Vec<f32>,
    /// `[len, (obs_steps,) state_dim]`.
    pub state: Option<Vec<f32>>,
    pub state_dim: usize,
    /// `[len, chunk, action_dim]`.
    pub action: Option<Vec<f32>>,
    pub action_dim: usize,
    /// `[len, chunk]`.
    pub action_is_pad: Vec<bool>,
    /// `[len, obs_steps]` when there is a time axis.
    pub obs_is_pad: Option<Vec<bool>>,
    /// Per camera (feature key): `[len, (obs_steps,) H, W, 3]` uint8.
    pub images: Vec<(String, Vec<u8>)>,
    /// `[H, W]` of each camera, in `images` order.
    pub image_hw: Vec<(usize, usize)>,
}

struct EpisodeCache {
    rec: EpisodeRecord,
    frames: OnceLock<Arc<EpisodeFrames>>,
    /// Per camera (loader order), per frame: the stored PNG/JPEG bytes.
    images: OnceLock<Arc<Vec<Vec<Vec<u8>>>>>,
}

/// Random access to the frames of one dataset version.
pub struct Loader {
    reader: DatasetReader,
    name: String,
    cameras: Vec<CameraInfo>,
    episodes: Vec<EpisodeCache>,
    /// Global `index` of every selected frame, ascending.
    selected: Vec<i64>,
    /// `actor` of every selected frame (-1 without the column).
    selected_actor: Vec<i64>,
    windows: Windows,
    threads: usize,
    state_dim: usize,
    action_dim: usize,
    total_frames: i64,
    /// Committed files a crashed writer left in its staging folder: path -> folder.
    staged: std::collections::HashMap<String, PathBuf>,
}

fn vector_dim(reader: &DatasetReader, key: &str) -> usize {
    reader
        .info()
        .features
        .get(key)
        .map_or(0, |f| f.shape.iter().product::<usize>().max(1))
}

impl Loader {
    /// Opens the version `r` names and selects its frames. Errors: the version does not
    /// exist (`no_such_version`), a camera is unknown or stored as video, or nothing matches
    /// the selection (`not_found`, field `select`, naming the selection).
    pub fn open(r: &DatasetRef, opts: LoaderOptions) -> Result<Loader> {
        let reader = DatasetReader::open_ref(r)?;
        let name = r.to_string();
        let all_cams: Vec<CameraInfo> = reader.cameras();
        let cameras = match &opts.cameras {
            None => all_cams
                .iter()
                .filter(|c| c.storage == CameraStorage::Image)
                .cloned()
                .collect(),
            Some(list) => list
                .iter()
                .map(|c| reader.camera(c))
                .collect::<Result<Vec<_>>>()?,
        };
        for c in &cameras {
            if c.storage == CameraStorage::Video {
                return Err(CurateError::not_found(
                    &name,
                    &c.key,
                    "is stored as video; the loader decodes image features only",
                ));
            }
            if c.shape.len() != 3 || c.shape[2] != 3 {
                return Err(CurateError::format(
                    &name,
                    &c.key,
                    format!("shape {:?}, expected [H, W, 3]", c.shape),
                ));
            }
        }
        if let Some(a) = opts.selection.actor {
            if !reader.info().features.contains(features::ACTOR) {
                return Err(CurateError::not_found(
                    &name,
                    "select",
                    format!("actor={a}: the dataset has no `actor` column"),
                ));
            }
        }
        let staged = match reader.version() {
            Some(v)
                if reader
                    .episodes()?
                    .iter()
                    .any(|e| !reader.root().join(data_file_of(&reader, e)).exists()) =>
            {
                let log = versions::open_log(reader.root())?;
                let snap = log.snapshot_light(v)?;
                versions::staged_files(&log, reader.root(), &snap)?
            }
            _ => Default::default(),
        };
        let episodes: Vec<EpisodeCache> = reader
            .episodes()?
            .iter()
            .map(|rec| EpisodeCache {
                rec: rec.clone(),
                frames: OnceLock::new(),
                images: OnceLock::new(),
            })
            .collect();
        let total_frames = episodes
            .iter()
            .map(|e| e.rec.dataset_to_index)
            .max()
            .unwrap_or(0);
        let threads = if opts.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            opts.threads
        };
        let mut loader = Loader {
            state_dim: vector_dim(&reader, features::OBS_STATE),
            action_dim: vector_dim(&reader, features::ACTION),
            reader,
            name,
            cameras,
            episodes,
            selected: Vec::new(),
            selected_actor: Vec::new(),
            windows: opts.windows,
            threads,
            total_frames,
            staged,
        };
        let sel = &opts.selection;
        if let Some(list) = &sel.episodes {
            for e in list {
                loader.reader.episode(*e)?;
            }
        }
        let kept: Vec<usize> = (0..loader.episodes.len())
            .filter(|&p| {
                let rec = &loader.episodes[p].rec;
                sel.filter.keeps(rec)
                    && sel
                        .episodes
                        .as_ref()
                        .is_none_or(|l| l.contains(&rec.episode_index))
            })
            .collect();
        let has_actor = loader.reader.info().features.contains(features::ACTOR);
        let frames = loader.load_frames(&kept, has_actor || sel.actor.is_some())?;
        for (p, fr) in kept.iter().zip(frames) {
            let rec = &loader.episodes[*p].rec;
            for k in 0..rec.length {
                let actor = fr
                    .as_ref()
                    .and_then(|f| f.actor.as_ref())
                    .map_or(-1, |a| a[k as usize]);
                if sel.actor.is_none_or(|want| want == actor) {
                    loader.selected.push(rec.dataset_from_index + k);
                    loader.selected_actor.push(actor);
                }
            }
        }
        if loader.selected.is_empty() {
            return Err(CurateError::not_found(
                &loader.name,
                "select",
                format!(
                    "no frame matches the selection {} ({} episodes, {} frames in this version; {} episodes pass the episode filter)",
                    sel.describe(),
                    loader.episodes.len(),
                    loader.total_frames,
                    kept.len()
                ),
            ));
        }
        Ok(loader)
    }

    /// The frames of episodes at positions `eps` (read in parallel), when `needed`.
    fn load_frames(&self, eps: &[usize], needed: bool) -> Result<Vec<Option<Arc<EpisodeFrames>>>> {
        if !needed {
            return Ok(vec![None; eps.len()]);
        }
        self.parallel_load(eps, |p| self.frames_of(p))?;
        eps.iter().map(|&p| self.frames_of(p).map(Some)).collect()
    }

    /// Runs `load` for each episode position on the loader's threads, first error wins.
    fn parallel_load<T: Send>(
        &self,
        eps: &[usize],
        load: impl Fn(usize) -> Result<T> + Sync,
    ) -> Result<()> {
        let todo: Vec<usize> = eps.to_vec();
        if todo.len() <= 1 || self.threads <= 1 {
            for p in todo {
                load(p)?;
            }
            return Ok(());
        }
        let n = self.threads.min(todo.len());
        let per = todo.len().div_ceil(n);
        std::thread::scope(|s| {
            let handles: Vec<_> = todo
                .chunks(per)
                .map(|part| {
                    let load = &load;
                    s.spawn(move || -> Result<()> {
                        for &p in part {
                            load(p)?;
                        }
                        Ok(())
                    })
                })
                .collect();
            handles
                .into_iter()
                .try_for_each(|h| h.join().expect("loader thread panicked"))
        })
    }

    fn file_root(&self, rel: &str) -> &Path {
        self.staged
            .get(rel)
            .map_or(self.reader.root(), |p| p.as_path())
    }

    fn frames_of(&self, p: usize) -> Result<Arc<EpisodeFrames>> {
        let ep = &self.episodes[p];
        if let Some(f) = ep.frames.get() {
            return Ok(f.clone());
        }
        let f = self.reader.frames(ep.rec.episode_index)?;
        if f.len() as i64 != ep.rec.length {
            return Err(CurateError::format(
                &ep.rec.file,
                "length",
                format!(
                    "episode {} has {} rows in its data file, length says {}",
                    ep.rec.episode_index,
                    f.len(),
                    ep.rec.length
                ),
            ));
        }
        let _ = ep.frames.set(Arc::new(f));
        Ok(ep.frames.get().expect("set above").clone())
    }

    fn images_of(&self, p: usize) -> Result<Arc<Vec<Vec<Vec<u8>>>>> {
        let ep = &self.episodes[p];
        if let Some(f) = ep.images.get() {
            return Ok(f.clone());
        }
        let rec = &ep.rec;
        let rel = data_file_of(&self.reader, rec);
        let root = self.file_root(&rel);
        let (md, _) = parquet_io::read_metadata(root, &rel)?;
        let rgs =
            parquet_io::row_groups_containing(&md, features::EPISODE_INDEX, rec.episode_index);
        let mut cols: Vec<&str> = vec![features::EPISODE_INDEX, features::FRAME_INDEX];
        cols.extend(self.cameras.iter().map(|c| c.key.as_str()));
        let batches = parquet_io::read_columns(root, &rel, Some(&cols), Some(rgs))?;
        let len = rec.length as usize;
        let mut out: Vec<Vec<Option<Vec<u8>>>> = vec![vec![None; len]; self.cameras.len()];
        for b in &batches {
            let col = |name: &str| {
                b.column_by_name(name)
                    .ok_or_else(|| CurateError::format(&rel, name, "column missing"))
            };
            let epc = col(features::EPISODE_INDEX)?;
            let fic = col(features::FRAME_INDEX)?;
            let cam_cols = self
                .cameras
                .iter()
                .map(|c| col(&c.key))
                .collect::<Result<Vec<_>>>()?;
            for i in 0..b.num_rows() {
                if int_at(epc.as_ref(), i) != Some(rec.episode_index) {
                    continue;
                }
                let fi = int_at(fic.as_ref(), i).unwrap_or(-1);
                if fi < 0 || fi as usize >= len {
                    return Err(CurateError::format(
                        &rel,
                        features::FRAME_INDEX,
                        format!(
                            "episode {}: frame_index {fi} outside 0..{len}",
                            rec.episode_index
                        ),
                    ));
                }
                for (ci, (c, cc)) in self.cameras.iter().zip(&cam_cols).enumerate() {
                    let bytes =
                        reader::image_cell(cc.as_ref(), i, self.reader.root(), &rel, &c.key)?;
                    out[ci][fi as usize] = Some(bytes);
                }
            }
        }
        let mut done = Vec::with_capacity(out.len());
        for (c, frames) in self.cameras.iter().zip(out) {
            let mut v = Vec::with_capacity(len);
            for (k, f) in frames.into_iter().enumerate() {
                v.push(f.ok_or_else(|| {
                    CurateError::format(
                        &rel,
                        &c.key,
                        format!("episode {}: no image for frame {k}", rec.episode_index),
                    )
                })?);
            }
            done.push(v);
        }
        let _ = ep.images.set(Arc::new(done));
        Ok(ep.images.get().expect("set above").clone())
    }

    /// The dataset reference as given (`DIR@N`).
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn reader(&self) -> &DatasetReader {
        &self.reader
    }

    /// The version read (None for a root without a log).
    pub fn version(&self) -> Option<u64> {
        self.reader.version()
    }

    pub fn cameras(&self) -> &[CameraInfo] {
        &self.cameras
    }

    pub fn windows(&self) -> &Windows {
        &self.windows
    }

    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Frames in the version (selected or not).
    pub fn total_frames(&self) -> i64 {
        self.total_frames
    }

    /// Number of selected frames.
    pub fn len(&self) -> usize {
        self.selected.len()
    }

    pub fn is_empty(&self) -> bool {
        self.selected.is_empty()
    }

    /// Global `index` of every selected frame, ascending.
    pub fn indices(&self) -> &[i64] {
        &self.selected
    }

    /// `actor` of every selected frame, aligned with [`Loader::indices`] (-1 without the
    /// column).
    pub fn actors(&self) -> &[i64] {
        &self.selected_actor
    }

    /// Position of the episode holding global index `i`.
    fn episode_of(&self, i: i64) -> Result<usize> {
        let p = self
            .episodes
            .partition_point(|e| e.rec.dataset_to_index <= i);
        match self.episodes.get(p) {
            Some(e) if e.rec.dataset_from_index <= i && i >= 0 => Ok(p),
            _ => Err(CurateError::not_found(
                &self.name,
                features::INDEX,
                format!(
                    "no frame with index {i} (this version has {} frames, 0..{})",
                    self.total_frames, self.total_frames
                ),
            )),
        }
    }

    /// The frames with these global `index` values (any frame of the version, selected or
    /// not), windows applied, images decoded.
    pub fn batch(&self, indices: &[i64]) -> Result<Batch> {
        let n = indices.len();
        let w = &self.windows;
        let obs_offsets: Vec<i64> = w.observation.clone().unwrap_or_else(|| vec![0]);
        let t = obs_offsets.len();
        let chunk = w.action.len();
        let pos: Vec<usize> = indices
            .iter()
            .map(|&i| self.episode_of(i))
            .collect::<Result<_>>()?;
        let mut distinct = pos.clone();
        distinct.sort_unstable();
        distinct.dedup();
        let need_images = !self.cameras.is_empty();
        self.parallel_load(&distinct, |p| {
            self.frames_of(p)?;
            if need_images {
                self.images_of(p)?;
            }
            Ok(())
        })?;
        let frames: Vec<Arc<EpisodeFrames>> = pos
            .iter()
            .map(|&p| self.frames_of(p))
            .collect::<Result<_>>()?;
        let mut b = Batch {
            len: n,
            obs_steps: w.observation.as_ref().map(|o| o.len()),
            chunk,
            state_dim: self.state_dim,
            action_dim: self.action_dim,
            ..Default::default()
        };
        // (episode position, row) of every observation and action read, and the padding.
        let mut obs_rows = Vec::with_capacity(n * t);
        let mut obs_pad = Vec::with_capacity(n * t);
        let mut act_rows = Vec::with_capacity(n * chunk);
        for (k, &i) in indices.iter().enumerate() {
            let rec = &self.episodes[pos[k]].rec;
            let (from, to) = (rec.dataset_from_index, rec.dataset_to_index);
            let at = |d: i64| ((i + d).clamp(from, to - 1) - from) as usize;
            let pad = |d: i64| i + d < from || i + d >= to;
            for &d in &obs_offsets {
                obs_rows.push(at(d));
                obs_pad.push(pad(d));
            }
            for &d in &w.action {
                act_rows.push(at(d));
                b.action_is_pad.push(pad(d));
            }
            let f = &frames[k];
            let r = (i - from) as usize;
            b.index.push(f.index[r]);
            b.episode_index.push(f.episode_index);
            b.frame_index.push(f.frame_index[r]);
            b.task_index.push(f.task_index[r]);
            b.timestamp.push(f.timestamp[r]);
            b.actor.push(f.actor.as_ref().map_or(-1, |a| a[r]));
        }
        if b.obs_steps.is_some() {
            b.obs_is_pad = Some(obs_pad);
        }
        if self.state_dim > 0 {
            let mut v = Vec::with_capacity(n * t * self.state_dim);
            for k in 0..n {
                let col = frames[k].state.as_ref().ok_or_else(|| {
                    CurateError::format(&self.name, features::OBS_STATE, "column missing")
                })?;
                for &r in &obs_rows[k * t..(k + 1) * t] {
                    v.extend_from_slice(col.row(r));
                }
            }
            b.state = Some(v);
        }
        if self.action_dim > 0 {
            let mut v = Vec::with_capacity(n * chunk * self.action_dim);
            for k in 0..n {
                let col = frames[k].action.as_ref().ok_or_else(|| {
                    CurateError::format(&self.name, features::ACTION, "column missing")
                })?;
                for &r in &act_rows[k * chunk..(k + 1) * chunk] {
                    v.extend_from_slice(col.row(r));
                }
            }
            b.action = Some(v);
        }
        if need_images {
            let imgs: Vec<Arc<Vec<Vec<Vec<u8>>>>> = pos
                .iter()
                .map(|&p| self.images_of(p))
                .collect::<Result<_>>()?;
            // Each distinct (episode, row) is decoded once: windows overlap, padding repeats
            // a frame, and weighted sampling draws frames more than once.
            let mut first: std::collections::HashMap<(usize, usize), usize> =
                std::collections::HashMap::with_capacity(n * t);
            let mut jobs: Vec<(usize, usize)> = Vec::with_capacity(n * t);
            let slot_job: Vec<usize> = (0..n * t)
                .map(|j| {
                    let key = (pos[j / t], obs_rows[j]);
                    *first.entry(key).or_insert_with(|| {
                        jobs.push((j / t, obs_rows[j]));
                        jobs.len() - 1
                    })
                })
                .collect();
            for (ci, cam) in self.cameras.iter().enumerate() {
                let (h, wd) = (cam.shape[0], cam.shape[1]);
                let slot = h * wd * 3;
                let mut buf = vec![0u8; jobs.len() * slot];
                self.decode_all(&jobs, &imgs, ci, cam, &b.episode_index, &mut buf)?;
                if jobs.len() < n * t {
                    let mut full = vec![0u8; n * t * slot];
                    for (dst, &u) in full.chunks_mut(slot).zip(&slot_job) {
                        dst.copy_from_slice(&buf[u * slot..(u + 1) * slot]);
                    }
                    buf = full;
                }
                b.images.push((cam.key.clone(), buf));
                b.image_hw.push((h, wd));
            }
        }
        Ok(b)
    }

    /// Decodes `jobs` (sample, row) of camera `ci` into `buf`, one `H*W*3` slot each, on the
    /// loader's threads.
    fn decode_all(
        &self,
        jobs: &[(usize, usize)],
        imgs: &[Arc<Vec<Vec<Vec<u8>>>>],
        ci: usize,
        cam: &CameraInfo,
        eps: &[i64],
        buf: &mut [u8],
    ) -> Result<()> {
        let slot = cam.shape[0] * cam.shape[1] * 3;
        if jobs.is_empty() || slot == 0 {
            return Ok(());
        }
        let run = |part: &[(usize, usize)], out: &mut [u8]| -> Result<()> {
            for (&(k, r), dst) in part.iter().zip(out.chunks_mut(slot)) {
                decode_into(&imgs[k][ci][r], cam, eps[k], r, dst)?;
            }
            Ok(())
        };
        let threads = self.threads.min(jobs.len().div_ceil(4)).max(1);
        if threads == 1 {
            return run(jobs, buf);
        }
        let per = jobs.len().div_ceil(threads);
        std::thread::scope(|s| {
            let handles: Vec<_> = jobs
                .chunks(per)
                .zip(buf.chunks_mut(per * slot))
                .map(|(part, out)| {
                    let run = &run;
                    s.spawn(move || run(part, out))
                })
                .collect();
            handles
                .into_iter()
                .try_for_each(|h| h.join().expect("decode thread panicked"))
        })
    }
}

fn data_file_of(reader: &DatasetReader, rec: &EpisodeRecord) -> String {
    reader
        .info()
        .data_file(rec.data_chunk_index as u64, rec.data_file_index as u64)
}

/// Decodes one stored PNG/JPEG into `dst` (`H*W*3` RGB bytes), checking its size.
fn decode_into(
    bytes: &[u8],
    cam: &CameraInfo,
    episode: i64,
    frame: usize,
    dst: &mut [u8],
) -> Result<()> {
    let what = || format!("episode {episode} frame {frame} {}", cam.key);
    let fmt = match reader::sniff_format(bytes) {
        Some(ImageFormat::Png) => image::ImageFormat::Png,
        Some(ImageFormat::Jpeg) => image::ImageFormat::Jpeg,
        None => {
            return Err(CurateError::format(
                what(),
                &cam.key,
                "neither PNG nor JPEG",
            ))
        }
    };
    let img_err = |source| CurateError::Image {
        what: what(),
        source,
    };
    let (h, w) = (cam.shape[0] as u32, cam.shape[1] as u32);
    let mut r = image::ImageReader::new(std::io::Cursor::new(bytes));
    r.set_format(fmt);
    let dec = r.into_decoder().map_err(img_err)?;
    use image::ImageDecoder;
    let (dw, dh) = dec.dimensions();
    if (dw, dh) != (w, h) {
        return Err(CurateError::format(
            what(),
            &cam.key,
            format!("image is {dw}x{dh}, the feature declares {w}x{h}"),
        ));
    }
    if dec.color_type() == image::ColorType::Rgb8 {
        dec.read_image(dst).map_err(img_err)?;
    } else {
        let img = image::DynamicImage::from_decoder(dec).map_err(img_err)?;
        dst.copy_from_slice(img.to_rgb8().as_raw());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset_ref::VersionSpec;
    use crate::writer::{Dataset, DatasetSpec};
    use collab_ingest::{Actor, Episode, EpisodeMeta, RecordingWriter, StepInput, WriterOptions};
    use std::io::Cursor;

    fn pixel(ep: u8, k: usize, x: u32, y: u32) -> [u8; 3] {
        [x as u8 * 9 + ep, y as u8 * 7, k as u8]
    }

    fn png(ep: u8, k: usize) -> Vec<u8> {
        let img = image::RgbImage::from_fn(4, 3, |x, y| image::Rgb(pixel(ep, k, x, y)));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    /// An episode of `n` steps: state `[ep, k]`, action `[k, -k]`, every third step the
    /// expert's.
    fn episode(ep: u8, n: usize, success: bool) -> Episode {
        let meta = EpisodeMeta {
            schedule: "fixed".into(),
            success,
            ..EpisodeMeta::example(2, 2, 4, 3)
        };
        let mut w = RecordingWriter::new(
            Cursor::new(Vec::new()),
            "rec.mcap",
            WriterOptions::default(),
        )
        .unwrap();
        w.start_episode(&meta).unwrap();
        for k in 0..n {
            let img = png(ep, k);
            let expert = k % 3 == 2;
            w.step(&StepInput {
                timestamp_s: k as f64 / 10.0,
                observation_state: &[ep as f32, k as f32],
                action: &[k as f32, -(k as f32)],
                actor: if expert { Actor::Expert } else { Actor::Policy },
                expert_kind: if expert { "scripted" } else { "" },
                expert_latency_s: 0.0,
                reward: 0.0,
                success: success && k + 1 == n,
                images: &[&img],
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(success, "max_steps").unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let rec =
            collab_ingest::read_recording_bytes(std::path::Path::new("rec.mcap"), &bytes).unwrap();
        rec.episodes.into_iter().next().unwrap()
    }

    /// Version 1: episodes 0 (5 frames, success) and 1 (4 frames); version 2 adds episode 2.
    fn dataset() -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("ds");
        let e0 = episode(0, 5, true);
        let mut ds =
            Dataset::create(&root, "t/loader", &DatasetSpec::for_episode(&e0).unwrap()).unwrap();
        ds.append(&[e0, episode(1, 4, false)]).unwrap();
        ds.append(&[episode(2, 3, false)]).unwrap();
        (dir, root)
    }

    fn open(root: &Path, v: VersionSpec, opts: LoaderOptions) -> Result<Loader> {
        Loader::open(&DatasetRef::new(root, v), opts)
    }

    #[test]
    fn windows_new_gives_lerobot_style_offsets() {
        let w = Windows::new(2, 4);
        assert_eq!(w.observation, Some(vec![-2, -1, 0]));
        assert_eq!(w.action, vec![0, 1, 2, 3]);
        let w0 = Windows::new(0, 0);
        assert_eq!(w0.observation, None);
        assert_eq!(w0.action, vec![0]);
    }

    #[test]
    fn selection_describes_what_is_set() {
        let s = Selection {
            filter: EpisodeFilter {
                success: Some(false),
                ..Default::default()
            },
            episodes: None,
            actor: Some(ACTOR_EXPERT),
        };
        assert_eq!(s.describe(), "success=false, actor=expert");
        assert_eq!(Selection::default().describe(), "(everything)");
    }

    #[test]
    fn windows_clamp_to_the_episode_and_flag_padding_and_images_decode() {
        let (_d, root) = dataset();
        let l = open(
            &root,
            VersionSpec::Head,
            LoaderOptions {
                windows: Windows::new(2, 3),
                threads: 3,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(l.len(), 12);
        assert_eq!(l.indices(), (0..12).collect::<Vec<_>>().as_slice());
        // Index 5 is episode 1's first frame; index 3 is episode 0's fourth of five.
        let b = l.batch(&[5, 3]).unwrap();
        assert_eq!(b.episode_index, [1, 0]);
        assert_eq!(b.frame_index, [0, 3]);
        assert_eq!(b.obs_steps, Some(3));
        assert_eq!(
            b.obs_is_pad.as_deref(),
            Some(&[true, true, false, false, false, false][..])
        );
        let st = b.state.as_ref().unwrap();
        assert_eq!(&st[..6], &[1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
        assert_eq!(&st[6..], &[0.0, 1.0, 0.0, 2.0, 0.0, 3.0]);
        assert_eq!(b.action_is_pad, [false, false, false, false, false, true]);
        let a = b.action.as_ref().unwrap();
        assert_eq!(&a[6..], &[3.0, -3.0, 4.0, -4.0, 4.0, -4.0]);
        assert_eq!(b.images.len(), 1);
        let (key, px) = &b.images[0];
        assert_eq!(key, "observation.images.main");
        assert_eq!(px.len(), 2 * 3 * 3 * 4 * 3);
        let slot = 3 * 4 * 3;
        // Sample 1 (episode 0, frame 3), window step 0 reads frame 1: pixel (x=2, y=1).
        let at = |s: usize, step: usize, x: usize, y: usize| {
            let o = (s * 3 + step) * slot + (y * 4 + x) * 3;
            [px[o], px[o + 1], px[o + 2]]
        };
        assert_eq!(at(1, 0, 2, 1), pixel(0, 1, 2, 1));
        assert_eq!(at(1, 2, 3, 2), pixel(0, 3, 3, 2));
        assert_eq!(at(0, 0, 1, 0), pixel(1, 0, 1, 0));
        // Repeats and overlapping windows (decoded once) give the same pixels.
        let r = l.batch(&[3, 4, 3, 5]).unwrap();
        let rp = &r.images[0].1;
        let img = |buf: &[u8], s: usize, k: usize| {
            buf[(s * 3 + k) * slot..(s * 3 + k + 1) * slot].to_vec()
        };
        for k in 0..3 {
            assert_eq!(img(rp, 0, k), img(px, 1, k));
            assert_eq!(img(rp, 2, k), img(px, 1, k));
            assert_eq!(img(rp, 3, k), img(px, 0, k));
        }
        assert_eq!(img(rp, 1, 0), img(px, 1, 1));
        assert_eq!(img(rp, 1, 1), img(px, 1, 2));
        assert_ne!(img(rp, 1, 2), img(px, 1, 2));
        assert!(l.batch(&[12]).is_err());
        assert!(l.batch(&[-1]).is_err());
    }

    #[test]
    fn selection_by_actor_episode_and_success_and_pinned_versions() {
        let (_d, root) = dataset();
        let sel = |s: Selection| LoaderOptions {
            selection: s,
            cameras: Some(vec![]),
            ..Default::default()
        };
        let expert = open(
            &root,
            VersionSpec::Head,
            sel(Selection {
                actor: Some(ACTOR_EXPERT),
                ..Default::default()
            }),
        )
        .unwrap();
        // Frames 2 of each episode, and 5 of episode 0... every third step.
        assert_eq!(expert.indices(), &[2, 7, 11]);
        assert!(expert.actors().iter().all(|&a| a == ACTOR_EXPERT));
        let b = expert.batch(expert.indices()).unwrap();
        assert_eq!(b.actor, [1, 1, 1]);
        assert!(b.images.is_empty());
        let failed = open(
            &root,
            VersionSpec::Head,
            sel(Selection {
                filter: EpisodeFilter {
                    success: Some(false),
                    ..Default::default()
                },
                ..Default::default()
            }),
        )
        .unwrap();
        assert_eq!(failed.len(), 7);
        let v1 = open(&root, VersionSpec::Number(1), sel(Selection::default())).unwrap();
        assert_eq!((v1.len(), v1.version()), (9, Some(1)));
        assert!(v1.batch(&[9]).is_err(), "episode 2 is not in version 1");
        let e = open(&root, VersionSpec::Number(7), sel(Selection::default()))
            .err()
            .unwrap();
        assert_eq!(e.kind(), "no_such_version");
        let e = open(
            &root,
            VersionSpec::Number(1),
            sel(Selection {
                episodes: Some(vec![0]),
                filter: EpisodeFilter {
                    success: Some(false),
                    ..Default::default()
                },
                ..Default::default()
            }),
        )
        .err()
        .unwrap();
        assert_eq!((e.kind(), e.field()), ("not_found", Some("select")));
        assert!(e.to_string().contains("success=false, episodes=[0]"), "{e}");
        let e = open(
            &root,
            VersionSpec::Head,
            sel(Selection {
                episodes: Some(vec![9]),
                ..Default::default()
            }),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("no episode 9"), "{e}");
    }
}
