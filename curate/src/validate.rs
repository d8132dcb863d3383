//! Checking a dataset against every LeRobot v3.0 invariant we know of, plus ours.
//!
//! [`validate`] decodes every stored image (PNG/JPEG cell) in full, as LeRobot's loader
//! will: a flipped byte inside a PNG's compressed data fails its chunk checksum and is
//! reported with its episode, frame and camera. [`validate_with`] and
//! [`ImageCheck::Header`] check only each image's header (signature, size, pixel type),
//! which is faster and misses a damaged image body.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::path::Path;

use arrow_array::{Array, BooleanArray, RecordBatch};
use arrow_schema::DataType;

use crate::episodes::{self, f64_at, int_at, EpisodeRecord};
use crate::features::{self, Feature, Features};
use crate::frames::check_frame;
use crate::info::{DatasetInfo, CODEBASE_VERSION, DATA_DIR, INFO_PATH, STATS_PATH, TASKS_PATH};
use crate::parquet_io;
use crate::reader::{image_cell, sniff_format};
use crate::stats::{Stats, STAT_NAMES};
use crate::tasks;
use collab_ingest::ImageFormat;

/// LeRobot's default `tolerance_s` for timestamps.
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// One broken invariant.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Violation {
    /// The file, relative to the dataset root.
    pub file: String,
    /// The field (column, JSON key) concerned.
    pub field: String,
    pub reason: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: `{}`: {}", self.file, self.field, self.reason)
    }
}

struct Check {
    out: Vec<Violation>,
}

impl Check {
    fn bad(&mut self, file: &str, field: impl Into<String>, reason: impl Into<String>) {
        self.out.push(Violation {
            file: file.to_string(),
            field: field.into(),
            reason: reason.into(),
        });
    }
}

/// How much of each stored image `validate_with` checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageCheck {
    /// Decode every image in full: chunk checksums, compressed data, size and pixel type.
    /// What LeRobot does when it loads the frame.
    #[default]
    Decode,
    /// Only each image's header: signature, size, pixel type. A damaged image body passes.
    Header,
}

/// What `validate_with` checks beyond the metadata and columns (always checked in full).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ValidateOptions {
    pub images: ImageCheck,
    /// Threads decoding images (at least 1).
    pub threads: usize,
}

impl Default for ValidateOptions {
    fn default() -> Self {
        ValidateOptions {
            images: ImageCheck::Decode,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// At most this many bad images are listed per camera and row group (then one summary line).
const MAX_IMAGE_VIOLATIONS: usize = 5;

/// Checks the dataset at `root`, decoding every image. An empty list means it is valid.
pub fn validate(root: impl AsRef<Path>) -> Vec<Violation> {
    validate_with(root, &ValidateOptions::default())
}

/// Decodes one encoded PNG or JPEG frame in full; its width and height.
pub fn decode_image(bytes: &[u8]) -> Result<(u32, u32), String> {
    let fmt = match sniff_format(bytes) {
        Some(ImageFormat::Png) => image::ImageFormat::Png,
        Some(ImageFormat::Jpeg) => image::ImageFormat::Jpeg,
        None => return Err("not a PNG or JPEG file".into()),
    };
    let img = image::load_from_memory_with_format(bytes, fmt)
        .map_err(|e| format!("does not decode: {e}"))?;
    Ok((img.width(), img.height()))
}

/// Checks one stored frame against its camera's `width` x `height` 8-bit RGB spec: the
/// header always, the whole image with [`ImageCheck::Decode`].
pub fn check_image(bytes: &[u8], width: u32, height: u32, how: ImageCheck) -> Result<(), String> {
    let fmt = sniff_format(bytes).ok_or_else(|| "not a PNG or JPEG file".to_string())?;
    check_frame(bytes, width, height, fmt)?;
    if how == ImageCheck::Decode {
        decode_image(bytes)?;
    }
    Ok(())
}

/// Checks the dataset at `root`. An empty list means it is valid.
pub fn validate_with(root: impl AsRef<Path>, opts: &ValidateOptions) -> Vec<Violation> {
    let root = root.as_ref();
    let mut c = Check { out: Vec::new() };
    let info = match DatasetInfo::load(root) {
        Ok(i) => i,
        Err(e) => {
            c.bad(INFO_PATH, "<file>", e.to_string());
            return c.out;
        }
    };
    check_info(&mut c, &info);
    let tasks = check_tasks(&mut c, root, &info);
    let episodes = check_episodes(&mut c, root, &info, tasks.as_deref());
    check_data(&mut c, root, &info, tasks.as_deref(), &episodes, opts);
    check_stats(&mut c, root, &info);
    c.out
}

fn check_info(c: &mut Check, info: &DatasetInfo) {
    if info.codebase_version != CODEBASE_VERSION {
        c.bad(
            INFO_PATH,
            "codebase_version",
            format!(
                "is {:?}, expected {CODEBASE_VERSION:?}",
                info.codebase_version
            ),
        );
    }
    for k in features::DEFAULT_FEATURE_KEYS {
        match info.features.get(k) {
            None => c.bad(
                INFO_PATH,
                format!("features.{k}"),
                "missing (LeRobot requires it)",
            ),
            Some(f) => {
                let want = if k == features::TIMESTAMP {
                    "float32"
                } else {
                    "int64"
                };
                if f.dtype != want || f.shape != [1] {
                    c.bad(
                        INFO_PATH,
                        format!("features.{k}"),
                        format!("is {} {:?}, expected {want} [1]", f.dtype, f.shape),
                    );
                }
            }
        }
    }
    for (k, f) in info.features.iter() {
        if k.contains('/') {
            c.bad(
                INFO_PATH,
                format!("features.{k}"),
                "feature names must not contain '/' (LeRobot refuses them)",
            );
        }
        if f.is_image() && f.shape.len() != 3 {
            c.bad(
                INFO_PATH,
                format!("features.{k}.shape"),
                format!("{:?} is not [H, W, C]", f.shape),
            );
        }
        if !f.is_visual() && f.arrow_type().is_none() && f.dtype != "language" {
            c.bad(
                INFO_PATH,
                format!("features.{k}"),
                format!(
                    "dtype {} with shape {:?} is not supported",
                    f.dtype, f.shape
                ),
            );
        }
    }
    if !info.features.video_keys().is_empty() && info.video_path.is_none() {
        c.bad(
            INFO_PATH,
            "video_path",
            "null, but the dataset has video features",
        );
    }
    if info.total_episodes > 0 {
        let want = format!("0:{}", info.total_episodes);
        if info.splits.get("train") != Some(&want) {
            c.bad(
                INFO_PATH,
                "splits.train",
                format!("is {:?}, expected {want:?}", info.splits.get("train")),
            );
        }
    }
}

fn check_tasks(c: &mut Check, root: &Path, info: &DatasetInfo) -> Option<Vec<String>> {
    if !root.join(TASKS_PATH).exists() {
        if info.total_tasks > 0 || info.total_episodes > 0 {
            c.bad(TASKS_PATH, "<file>", "missing");
        }
        return None;
    }
    let t = match tasks::load(root) {
        Ok(t) => t,
        Err(e) => {
            c.bad(TASKS_PATH, "<file>", e.to_string());
            return None;
        }
    };
    match &t.pandas_index_columns {
        None => c.bad(
            TASKS_PATH,
            "pandas",
            "no pandas metadata: `task` would not be the DataFrame index",
        ),
        Some(cols) if cols != &["task".to_string()] => c.bad(
            TASKS_PATH,
            "pandas.index_columns",
            format!("is {cols:?}, expected [\"task\"]"),
        ),
        _ => {}
    }
    let mut seen = HashSet::new();
    for (pos, (idx, task)) in t.rows.iter().enumerate() {
        if *idx != pos as i64 {
            c.bad(
                TASKS_PATH,
                "task_index",
                format!("row {pos} has task_index {idx}: rows must be sorted by task_index, 0..n"),
            );
        }
        if !seen.insert(task.clone()) {
            c.bad(
                TASKS_PATH,
                "task",
                format!("row {pos}: task {task:?} appears twice"),
            );
        }
    }
    if t.rows.len() as u64 != info.total_tasks {
        c.bad(
            INFO_PATH,
            "total_tasks",
            format!(
                "is {}, tasks.parquet has {} rows",
                info.total_tasks,
                t.rows.len()
            ),
        );
    }
    Some(t.by_position())
}

fn is_hex_hash(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

fn check_episodes(
    c: &mut Check,
    root: &Path,
    info: &DatasetInfo,
    tasks: Option<&[String]>,
) -> Vec<EpisodeRecord> {
    let files = match episodes::episode_files(root) {
        Ok(f) => f,
        Err(e) => {
            c.bad("meta/episodes", "<dir>", e.to_string());
            return Vec::new();
        }
    };
    let mut all = Vec::new();
    for rel in &files {
        match parquet_io::read_metadata(root, rel) {
            Ok((_, schema)) => {
                for (k, f) in info.features.iter() {
                    if !f.has_stats() {
                        continue;
                    }
                    for s in STAT_NAMES {
                        let col = format!("stats/{k}/{s}");
                        if schema.index_of(&col).is_err() {
                            c.bad(rel, col, "per-episode stats column missing");
                        }
                    }
                }
                for v in info.features.video_keys() {
                    for s in [
                        "chunk_index",
                        "file_index",
                        "from_timestamp",
                        "to_timestamp",
                    ] {
                        let col = format!("videos/{v}/{s}");
                        if schema.index_of(&col).is_err() {
                            c.bad(rel, col, "column missing for a video feature");
                        }
                    }
                }
            }
            Err(e) => {
                c.bad(rel, "<file>", e.to_string());
                continue;
            }
        }
        match episodes::load_episodes_file(root, rel) {
            Ok(rows) => all.extend(rows),
            Err(e) => c.bad(rel, "<file>", e.to_string()),
        }
    }
    if all.len() as u64 != info.total_episodes {
        c.bad(
            INFO_PATH,
            "total_episodes",
            format!(
                "is {}, meta/episodes has {} rows",
                info.total_episodes,
                all.len()
            ),
        );
    }
    let mut expected_from = 0i64;
    let mut frames = 0i64;
    for (pos, e) in all.iter().enumerate() {
        let f = e.file.as_str();
        if e.episode_index != pos as i64 {
            c.bad(
                f,
                "episode_index",
                format!(
                    "row {pos} has episode_index {}: rows must be ordered 0..n",
                    e.episode_index
                ),
            );
        }
        if e.length <= 0 {
            c.bad(
                f,
                "length",
                format!("episode {}: length {}", e.episode_index, e.length),
            );
        }
        if e.dataset_from_index != expected_from {
            c.bad(
                f,
                "dataset_from_index",
                format!(
                    "episode {}: is {}, expected {expected_from} (previous dataset_to_index)",
                    e.episode_index, e.dataset_from_index
                ),
            );
        }
        if e.dataset_to_index - e.dataset_from_index != e.length {
            c.bad(
                f,
                "dataset_to_index",
                format!(
                    "episode {}: {} - {} != length {}",
                    e.episode_index, e.dataset_to_index, e.dataset_from_index, e.length
                ),
            );
        }
        expected_from = e.dataset_to_index;
        frames += e.length;
        let here = crate::info::episodes_file(
            e.meta_chunk_index.max(0) as u64,
            e.meta_file_index.max(0) as u64,
        );
        if here != f {
            c.bad(
                f,
                "meta/episodes/file_index",
                format!(
                    "episode {}: names {here}, but the row is in {f}",
                    e.episode_index
                ),
            );
        }
        let data = info.data_file(
            e.data_chunk_index.max(0) as u64,
            e.data_file_index.max(0) as u64,
        );
        if !root.join(&data).is_file() {
            c.bad(
                f,
                "data/file_index",
                format!(
                    "episode {}: data file {data} does not exist",
                    e.episode_index
                ),
            );
        }
        if let Some(tasks) = tasks {
            for t in &e.tasks {
                if !tasks.contains(t) {
                    c.bad(
                        f,
                        "tasks",
                        format!(
                            "episode {}: task {t:?} is not in tasks.parquet",
                            e.episode_index
                        ),
                    );
                }
            }
        }
        if e.tasks.is_empty() {
            c.bad(f, "tasks", format!("episode {}: no task", e.episode_index));
        }
        for v in &e.videos {
            match info.video_file(
                &v.key,
                v.chunk_index.max(0) as u64,
                v.file_index.max(0) as u64,
            ) {
                Some(p) if !root.join(&p).is_file() => c.bad(
                    f,
                    format!("videos/{}/file_index", v.key),
                    format!("episode {}: {p} does not exist", e.episode_index),
                ),
                _ => {}
            }
            if v.to_timestamp
                .partial_cmp(&v.from_timestamp)
                .is_none_or(|o| o.is_lt())
            {
                c.bad(
                    f,
                    format!("videos/{}/to_timestamp", v.key),
                    format!("episode {}: before from_timestamp", e.episode_index),
                );
            }
        }
        if let Some(col) = &e.collab {
            if !is_hex_hash(&col.content_hash) {
                c.bad(
                    f,
                    "collab/content_hash",
                    format!(
                        "episode {}: {:?} is not 64 lowercase hex digits",
                        e.episode_index, col.content_hash
                    ),
                );
            }
            if col.expert_steps < 0 || col.expert_steps > e.length {
                c.bad(
                    f,
                    "collab/expert_steps",
                    format!(
                        "episode {}: {} is not in 0..={}",
                        e.episode_index, col.expert_steps, e.length
                    ),
                );
            }
            if col.episode_uid.is_empty() {
                c.bad(
                    f,
                    "collab/episode_uid",
                    format!("episode {}: empty", e.episode_index),
                );
            }
            if !matches!(
                serde_json::from_str::<serde_json::Value>(&col.extra_json),
                Ok(serde_json::Value::Object(_))
            ) {
                c.bad(
                    f,
                    "collab/extra_json",
                    format!("episode {}: not a JSON object", e.episode_index),
                );
            }
        }
    }
    if frames as u64 != info.total_frames {
        c.bad(
            INFO_PATH,
            "total_frames",
            format!(
                "is {}, the episodes' lengths sum to {frames}",
                info.total_frames
            ),
        );
    }
    all
}

fn type_ok(f: &Feature, t: &DataType) -> Result<(), String> {
    let want_scalar = features::scalar_arrow_type(&f.dtype);
    let ok = if f.is_image() {
        match t {
            DataType::Struct(fields) => {
                let bytes = fields
                    .iter()
                    .find(|x| x.name() == "bytes")
                    .map(|x| x.data_type().clone());
                let path = fields
                    .iter()
                    .find(|x| x.name() == "path")
                    .map(|x| x.data_type().clone());
                matches!(
                    bytes,
                    Some(DataType::Binary | DataType::LargeBinary | DataType::BinaryView)
                ) && matches!(
                    path,
                    Some(DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View)
                )
            }
            _ => false,
        }
    } else {
        match (f.shape.as_slice(), t) {
            ([1], t) => Some(t) == want_scalar.as_ref(),
            ([n], DataType::FixedSizeList(child, len)) => {
                *len as usize == *n && Some(child.data_type()) == want_scalar.as_ref()
            }
            _ => false,
        }
    };
    if ok {
        Ok(())
    } else {
        let expected = f
            .arrow_type()
            .map(|t| t.to_string())
            .unwrap_or_else(|| "?".into());
        Err(format!(
            "has Arrow type {t}, the feature ({} {:?}) needs {expected}",
            f.dtype, f.shape
        ))
    }
}

/// What one episode's rows in `data/` looked like.
#[derive(Default)]
struct Seen {
    file: String,
    start: i64,
    rows: i64,
    expert: i64,
    contiguous: bool,
}

fn check_data(
    c: &mut Check,
    root: &Path,
    info: &DatasetInfo,
    tasks: Option<&[String]>,
    eps: &[EpisodeRecord],
    opts: &ValidateOptions,
) {
    let files = match episodes::nested_parquet_files(root, DATA_DIR) {
        Ok(f) => f,
        Err(e) => {
            c.bad(DATA_DIR, "<dir>", e.to_string());
            return;
        }
    };
    let features = &info.features;
    let referenced: HashSet<String> = eps
        .iter()
        .map(|e| {
            info.data_file(
                e.data_chunk_index.max(0) as u64,
                e.data_file_index.max(0) as u64,
            )
        })
        .collect();
    let by_index: HashMap<i64, &EpisodeRecord> = eps.iter().map(|e| (e.episode_index, e)).collect();
    let fps = info.fps as f64;
    let mut global = 0i64;
    let mut seen: BTreeMap<i64, Seen> = BTreeMap::new();
    let mut last_ep: Option<i64> = None;
    let image_keys: Vec<&str> = features.image_keys();
    for rel in &files {
        if !referenced.contains(rel) {
            c.bad(rel, "<file>", "not referenced by any episode (LeRobot loads every data/*/*.parquet, so its rows would shift `index`)");
        }
        let (md, schema) = match parquet_io::read_metadata(root, rel) {
            Ok(x) => x,
            Err(e) => {
                c.bad(rel, "<file>", e.to_string());
                continue;
            }
        };
        // Schema against features.
        for (k, f) in features.iter() {
            if f.is_video() || f.dtype == "language" {
                continue;
            }
            match schema.field_with_name(k) {
                Err(_) => c.bad(rel, k, "column missing (the feature is in info.json)"),
                Ok(field) => {
                    if let Err(reason) = type_ok(f, field.data_type()) {
                        c.bad(rel, k, reason);
                    }
                }
            }
        }
        for field in schema.fields() {
            if !features.contains(field.name()) {
                c.bad(
                    rel,
                    field.name(),
                    "column not declared in info.json features",
                );
            }
        }
        if !image_keys.is_empty() && !parquet_io::kv_metadata(&md).contains_key("huggingface") {
            c.bad(rel, "huggingface", "no HuggingFace features in the footer metadata: `datasets` would not see images as images");
        }
        // Row-level checks, one row group at a time.
        let scalar_cols: Vec<&str> = [
            features::INDEX,
            features::EPISODE_INDEX,
            features::FRAME_INDEX,
            features::TIMESTAMP,
            features::TASK_INDEX,
            features::ACTOR,
            features::INTERVENTION,
            features::EXPERT_LATENCY,
        ]
        .into_iter()
        .filter(|k| schema.index_of(k).is_ok())
        .collect();
        for rg in 0..md.num_row_groups() {
            let rg_start = global;
            let batches =
                match parquet_io::read_columns(root, rel, Some(&scalar_cols), Some(vec![rg])) {
                    Ok(b) => b,
                    Err(e) => {
                        c.bad(rel, "<file>", e.to_string());
                        break;
                    }
                };
            for b in &batches {
                check_rows(
                    c,
                    rel,
                    b,
                    &mut global,
                    &mut seen,
                    &mut last_ep,
                    &by_index,
                    tasks,
                    fps,
                );
            }
            if !image_keys.is_empty() {
                check_images(c, root, rel, rg, rg_start, features, &image_keys, opts);
            }
        }
    }
    if global as u64 != info.total_frames {
        c.bad(
            INFO_PATH,
            "total_frames",
            format!("is {}, data/ has {global} rows", info.total_frames),
        );
    }
    for e in eps {
        let f = e.file.as_str();
        match seen.get(&e.episode_index) {
            None => c.bad(
                f,
                "episode_index",
                format!("episode {}: no rows in data/", e.episode_index),
            ),
            Some(s) => {
                let want = info.data_file(
                    e.data_chunk_index.max(0) as u64,
                    e.data_file_index.max(0) as u64,
                );
                if s.file != want {
                    c.bad(
                        f,
                        "data/file_index",
                        format!(
                            "episode {}: rows are in {}, the row names {want}",
                            e.episode_index, s.file
                        ),
                    );
                }
                if !s.contiguous {
                    c.bad(
                        &s.file,
                        "episode_index",
                        format!("episode {}: rows are not contiguous", e.episode_index),
                    );
                }
                if s.start != e.dataset_from_index || s.rows != e.length {
                    c.bad(
                        f,
                        "dataset_from_index",
                        format!(
                            "episode {}: rows {}..{} in data/, the row says {}..{}",
                            e.episode_index,
                            s.start,
                            s.start + s.rows,
                            e.dataset_from_index,
                            e.dataset_to_index
                        ),
                    );
                }
                if let Some(col) = &e.collab {
                    if col.expert_steps != s.expert {
                        c.bad(
                            f,
                            "collab/expert_steps",
                            format!(
                                "episode {}: is {}, its frames have {} with actor == 1",
                                e.episode_index, col.expert_steps, s.expert
                            ),
                        );
                    }
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn check_rows(
    c: &mut Check,
    rel: &str,
    b: &RecordBatch,
    global: &mut i64,
    seen: &mut BTreeMap<i64, Seen>,
    last_ep: &mut Option<i64>,
    by_index: &HashMap<i64, &EpisodeRecord>,
    tasks: Option<&[String]>,
    fps: f64,
) {
    let col = |n: &str| b.column_by_name(n).cloned();
    let (Some(index), Some(ep), Some(fi), Some(ts), Some(ti)) = (
        col(features::INDEX),
        col(features::EPISODE_INDEX),
        col(features::FRAME_INDEX),
        col(features::TIMESTAMP),
        col(features::TASK_INDEX),
    ) else {
        return; // missing columns were reported by the schema check
    };
    let actor = col(features::ACTOR);
    let intervention = col(features::INTERVENTION);
    let intervention = intervention
        .as_ref()
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>());
    let latency = col(features::EXPERT_LATENCY);
    const MAX_PER_FIELD: usize = 5;
    let mut counts: HashMap<&'static str, usize> = HashMap::new();
    let mut report = |c: &mut Check, field: &'static str, reason: String| {
        let n = counts.entry(field).or_default();
        *n += 1;
        if *n <= MAX_PER_FIELD {
            c.bad(rel, field, reason);
        } else if *n == MAX_PER_FIELD + 1 {
            c.bad(
                rel,
                field,
                "(further violations of this field in this row group not listed)".to_string(),
            );
        }
    };
    for i in 0..b.num_rows() {
        let g = *global;
        *global += 1;
        let idx = int_at(index.as_ref(), i);
        if idx != Some(g) {
            report(
                c,
                features::INDEX,
                format!("row {g}: index is {idx:?}, expected the global row number {g}"),
            );
        }
        let Some(e) = int_at(ep.as_ref(), i) else {
            report(c, features::EPISODE_INDEX, format!("row {g}: null"));
            continue;
        };
        let s = seen.entry(e).or_insert_with(|| Seen {
            file: rel.to_string(),
            start: g,
            rows: 0,
            expert: 0,
            contiguous: true,
        });
        if *last_ep != Some(e) && s.rows > 0 {
            s.contiguous = false;
        }
        *last_ep = Some(e);
        let frame = s.rows;
        s.rows += 1;
        let f = int_at(fi.as_ref(), i);
        if f != Some(frame) {
            report(
                c,
                features::FRAME_INDEX,
                format!("row {g} (episode {e}): frame_index {f:?}, expected {frame}"),
            );
        }
        if let Some(t) = f64_at(ts.as_ref(), i) {
            let want = frame as f64 / fps;
            if (t - want)
                .abs()
                .partial_cmp(&TIMESTAMP_TOLERANCE_S)
                .is_none_or(|o| o.is_gt())
            {
                report(
                    c,
                    features::TIMESTAMP,
                    format!("row {g} (episode {e}): {t}, expected frame_index / fps = {want}"),
                );
            }
        } else {
            report(c, features::TIMESTAMP, format!("row {g}: null"));
        }
        match (int_at(ti.as_ref(), i), tasks) {
            (Some(t), Some(tasks)) if t >= 0 && (t as usize) < tasks.len() => {
                if let Some(rec) = by_index.get(&e) {
                    if !rec.tasks.contains(&tasks[t as usize]) {
                        report(
                            c,
                            features::TASK_INDEX,
                            format!("row {g} (episode {e}): task {:?} is not among the episode's tasks {:?}", tasks[t as usize], rec.tasks),
                        );
                    }
                }
            }
            (t, _) => report(
                c,
                features::TASK_INDEX,
                format!("row {g}: task_index {t:?} is not a row of tasks.parquet"),
            ),
        }
        if let Some(a) = &actor {
            let v = int_at(a.as_ref(), i);
            match v {
                Some(0) | Some(1) => {}
                _ => report(
                    c,
                    features::ACTOR,
                    format!("row {g}: {v:?} is not 0 (policy) or 1 (expert)"),
                ),
            }
            if v == Some(1) {
                s.expert += 1;
            }
            if let Some(iv) = intervention {
                let x = !iv.is_null(i) && iv.value(i);
                if iv.is_null(i) || x != (v == Some(1)) {
                    report(
                        c,
                        features::INTERVENTION,
                        format!("row {g}: intervention {x} but actor {v:?}"),
                    );
                }
            }
        }
        if let Some(l) = &latency {
            let v = f64_at(l.as_ref(), i);
            if !matches!(v, Some(x) if x.is_finite() && x >= 0.0) {
                report(
                    c,
                    features::EXPERT_LATENCY,
                    format!("row {g}: {v:?} is not a finite value >= 0"),
                );
            }
        }
    }
}

/// One stored image's place: global row, episode, frame.
struct Cell {
    row: i64,
    episode: Option<i64>,
    frame: Option<i64>,
}

impl fmt::Display for Cell {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let opt = |v: Option<i64>| v.map_or("?".to_string(), |x| x.to_string());
        write!(
            f,
            "episode {} frame {} (row {})",
            opt(self.episode),
            opt(self.frame),
            self.row
        )
    }
}

/// Checks every image of each camera in one row group (`rg_start`: the global row number of
/// its first row), decoding them on `opts.threads` threads.
#[allow(clippy::too_many_arguments)]
fn check_images(
    c: &mut Check,
    root: &Path,
    rel: &str,
    rg: usize,
    rg_start: i64,
    features: &Features,
    keys: &[&str],
    opts: &ValidateOptions,
) {
    for key in keys {
        let cols = [*key, features::EPISODE_INDEX, features::FRAME_INDEX];
        let batches = match parquet_io::read_columns(root, rel, Some(&cols), Some(vec![rg])) {
            Ok(b) => b,
            Err(e) => {
                c.bad(rel, *key, e.to_string());
                continue;
            }
        };
        let Some(f) = features.get(key) else { continue };
        let (h, w) = (
            f.shape.first().copied().unwrap_or(0) as u32,
            f.shape.get(1).copied().unwrap_or(0) as u32,
        );
        // Each cell's bytes (or why it has none), in row order.
        let mut cells: Vec<(Cell, std::result::Result<Vec<u8>, String>)> = Vec::new();
        let mut row = rg_start;
        for b in &batches {
            let Some(col) = b.column_by_name(key) else {
                continue;
            };
            let ep = b.column_by_name(features::EPISODE_INDEX);
            let fi = b.column_by_name(features::FRAME_INDEX);
            for i in 0..b.num_rows() {
                let cell = Cell {
                    row,
                    episode: ep.and_then(|a| int_at(a.as_ref(), i)),
                    frame: fi.and_then(|a| int_at(a.as_ref(), i)),
                };
                row += 1;
                let bytes = image_cell(col.as_ref(), i, root, rel, key).map_err(|e| e.to_string());
                cells.push((cell, bytes));
            }
        }
        let check = |bytes: &std::result::Result<Vec<u8>, String>| -> Option<String> {
            match bytes {
                Err(e) => Some(e.clone()),
                Ok(b) => check_image(b, w, h, opts.images).err(),
            }
        };
        let errors: Vec<Option<String>> = if opts.threads <= 1 || cells.len() < 32 {
            cells.iter().map(|(_, b)| check(b)).collect()
        } else {
            let per = cells.len().div_ceil(opts.threads);
            std::thread::scope(|s| {
                let jobs: Vec<_> = cells
                    .chunks(per)
                    .map(|part| {
                        let check = &check;
                        s.spawn(move || part.iter().map(|(_, b)| check(b)).collect::<Vec<_>>())
                    })
                    .collect();
                jobs.into_iter()
                    .flat_map(|j| j.join().expect("image checking thread panicked"))
                    .collect()
            })
        };
        let mut bad = 0;
        for ((cell, _), err) in cells.iter().zip(errors) {
            let Some(reason) = err else { continue };
            bad += 1;
            if bad <= MAX_IMAGE_VIOLATIONS {
                c.bad(rel, *key, format!("{cell}: image {reason}"));
            }
        }
        if bad > MAX_IMAGE_VIOLATIONS {
            c.bad(
                rel,
                *key,
                format!(
                    "row group {rg}: {} more bad images not listed ({bad} in all)",
                    bad - MAX_IMAGE_VIOLATIONS
                ),
            );
        }
    }
}

fn check_stats(c: &mut Check, root: &Path, info: &DatasetInfo) {
    let path = root.join(STATS_PATH);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(_) => {
            if info.total_episodes > 0 {
                c.bad(STATS_PATH, "<file>", "missing");
            }
            return;
        }
    };
    let v: serde_json::Value = match serde_json::from_slice(&bytes) {
        Ok(v) => v,
        Err(e) => {
            c.bad(STATS_PATH, "<file>", format!("invalid JSON: {e}"));
            return;
        }
    };
    let Some(obj) = v.as_object() else {
        c.bad(STATS_PATH, "<root>", "not an object");
        return;
    };
    for (k, f) in info.features.iter() {
        if !f.has_stats() {
            continue;
        }
        let Some(fs) = obj.get(k).and_then(|x| x.as_object()) else {
            c.bad(STATS_PATH, k, "no stats for this feature");
            continue;
        };
        for s in STAT_NAMES {
            if !fs.contains_key(s) {
                c.bad(STATS_PATH, format!("{k}.{s}"), "missing");
            }
        }
    }
    let stats = match Stats::from_json(&v, STATS_PATH) {
        Ok(s) => s,
        Err(e) => {
            c.bad(STATS_PATH, "<file>", e.to_string());
            return;
        }
    };
    for (k, s) in &stats.0 {
        let Some(f) = info.features.get(k) else {
            c.bad(
                STATS_PATH,
                k,
                "stats for a feature info.json does not declare",
            );
            continue;
        };
        let want = if f.is_visual() { 3 } else { f.numel() };
        if f.is_visual() {
            if !(s.shape == [3, 1, 1] || s.shape == [1, 1, 1]) {
                c.bad(
                    STATS_PATH,
                    format!("{k}.min"),
                    format!("shape {:?}, expected [3, 1, 1]", s.shape),
                );
            }
        } else if s.min.len() != want {
            c.bad(
                STATS_PATH,
                format!("{k}.min"),
                format!("{} values, the feature has {want}", s.min.len()),
            );
        }
        if s.min.iter().zip(&s.max).any(|(a, b)| a > b) {
            c.bad(STATS_PATH, format!("{k}.max"), "below min");
        }
        if !f.is_visual() && s.count != info.total_frames {
            c.bad(
                STATS_PATH,
                format!("{k}.count"),
                format!(
                    "is {}, the dataset has {} frames",
                    s.count, info.total_frames
                ),
            );
        }
    }
}
