//! meta/episodes/chunk-XXX/file-XXX.parquet: one row per episode. LeRobot's columns
//! (`episode_index`, `tasks`, `length`, `data/*`, `dataset_from/to_index`, `videos/*`,
//! `stats/<feature>/<stat>`, `meta/episodes/*`) plus ours, `collab/*`.

use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, LargeListArray, LargeStringArray, ListArray, RecordBatch, StringArray,
    StringViewArray, UInt64Array,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema};

use crate::error::{CurateError, Result};
use crate::features::Features;
use crate::info::EPISODES_DIR;
use crate::parquet_io;
use crate::stats::{FeatureStats, Stats, QUANTILES, STAT_NAMES};

/// Where one video feature's frames of an episode are (`videos/<key>/...` columns).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSpan {
    pub key: String,
    pub chunk_index: i64,
    pub file_index: i64,
    pub from_timestamp: f64,
    pub to_timestamp: f64,
}

/// Our per-episode metadata (`collab/*` columns).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CollabEpisode {
    pub recording_uid: String,
    pub episode_uid: String,
    /// Hex BLAKE3 of the episode's recorded messages.
    pub content_hash: String,
    pub task_name: String,
    pub source: String,
    pub robot_type: String,
    pub policy: String,
    pub expert_kind: String,
    pub operator_id: String,
    pub schedule: String,
    pub success: bool,
    pub expert_steps: i64,
    pub end_reason: String,
    /// A JSON object.
    pub extra_json: String,
}

/// One row of the episodes metadata (stats are read separately: [`load_episode_stats`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    pub episode_index: i64,
    pub tasks: Vec<String>,
    pub length: i64,
    pub data_chunk_index: i64,
    pub data_file_index: i64,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
    pub meta_chunk_index: i64,
    pub meta_file_index: i64,
    pub videos: Vec<VideoSpan>,
    /// Present when the dataset has our `collab/*` columns.
    pub collab: Option<CollabEpisode>,
    /// The episodes file this row was read from (relative to the root).
    pub file: String,
}

pub const COLLAB_STRING_COLUMNS: [&str; 12] = [
    "collab/recording_uid",
    "collab/episode_uid",
    "collab/content_hash",
    "collab/task_name",
    "collab/source",
    "collab/robot_type",
    "collab/policy",
    "collab/expert_kind",
    "collab/operator_id",
    "collab/schedule",
    "collab/end_reason",
    "collab/extra_json",
];

fn collab_string(c: &CollabEpisode, col: &str) -> String {
    match col {
        "collab/recording_uid" => c.recording_uid.clone(),
        "collab/episode_uid" => c.episode_uid.clone(),
        "collab/content_hash" => c.content_hash.clone(),
        "collab/task_name" => c.task_name.clone(),
        "collab/source" => c.source.clone(),
        "collab/robot_type" => c.robot_type.clone(),
        "collab/policy" => c.policy.clone(),
        "collab/expert_kind" => c.expert_kind.clone(),
        "collab/operator_id" => c.operator_id.clone(),
        "collab/schedule" => c.schedule.clone(),
        "collab/end_reason" => c.end_reason.clone(),
        "collab/extra_json" => c.extra_json.clone(),
        _ => String::new(),
    }
}

fn set_collab_string(c: &mut CollabEpisode, col: &str, v: String) {
    match col {
        "collab/recording_uid" => c.recording_uid = v,
        "collab/episode_uid" => c.episode_uid = v,
        "collab/content_hash" => c.content_hash = v,
        "collab/task_name" => c.task_name = v,
        "collab/source" => c.source = v,
        "collab/robot_type" => c.robot_type = v,
        "collab/policy" => c.policy = v,
        "collab/expert_kind" => c.expert_kind = v,
        "collab/operator_id" => c.operator_id = v,
        "collab/schedule" => c.schedule = v,
        "collab/end_reason" => c.end_reason = v,
        "collab/extra_json" => c.extra_json = v,
        _ => {}
    }
}

fn element(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("element", dt, true))
}

/// `list<double>` nested to `shape` per row (`[3,1,1]` -> list<list<list<double>>>), as
/// pyarrow infers from `stats.tolist()`.
fn nested_f64(rows: &[Vec<f64>], shape: &[usize]) -> ArrayRef {
    let values: Vec<f64> = rows.iter().flatten().copied().collect();
    let mut arr: ArrayRef = Arc::new(Float64Array::from(values));
    let mut inner_count = rows.len() * shape.iter().product::<usize>();
    // Wrap from the innermost dimension outwards.
    for (level, dim) in shape.iter().enumerate().rev() {
        let lists = if level == 0 {
            rows.len()
        } else {
            inner_count / dim
        };
        let offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(*dim, lists));
        let field = element(arr.data_type().clone());
        arr = Arc::new(ListArray::new(field, offsets, arr, None));
        inner_count = lists;
    }
    arr
}

fn nested_type(depth: usize) -> DataType {
    let mut t = DataType::Float64;
    for _ in 0..depth {
        t = DataType::List(element(t));
    }
    t
}

/// The episodes-file schema for a dataset with these features.
pub fn episodes_schema(features: &Features, with_collab: bool) -> Schema {
    let i64f = |n: &str| Field::new(n, DataType::Int64, true);
    let mut fields = vec![
        i64f("episode_index"),
        Field::new("tasks", DataType::List(element(DataType::Utf8)), true),
        i64f("length"),
        i64f("data/chunk_index"),
        i64f("data/file_index"),
        i64f("dataset_from_index"),
        i64f("dataset_to_index"),
    ];
    for (k, f) in features.iter() {
        if !f.has_stats() {
            continue;
        }
        let depth = if f.is_visual() { 3 } else { 1 };
        for s in STAT_NAMES {
            let t = if s == "count" {
                DataType::List(element(DataType::Int64))
            } else {
                nested_type(depth)
            };
            fields.push(Field::new(format!("stats/{k}/{s}"), t, true));
        }
    }
    fields.push(i64f("meta/episodes/chunk_index"));
    fields.push(i64f("meta/episodes/file_index"));
    if with_collab {
        for c in COLLAB_STRING_COLUMNS {
            fields.push(Field::new(c, DataType::Utf8, true));
        }
        fields.push(Field::new("collab/success", DataType::Boolean, true));
        fields.push(i64f("collab/expert_steps"));
    }
    Schema::new(fields)
}

/// One episodes file's batch: the records (all with `collab`) and their stats.
pub fn episodes_batch(
    features: &Features,
    rows: &[(EpisodeRecord, Stats)],
    rel: &str,
) -> Result<RecordBatch> {
    let schema = Arc::new(episodes_schema(features, true));
    let ints = |f: &dyn Fn(&EpisodeRecord) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|(r, _)| f(r))))
    };
    let mut cols: Vec<ArrayRef> = vec![ints(&|r| r.episode_index)];
    let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(element(DataType::Utf8));
    for (r, _) in rows {
        for t in &r.tasks {
            tasks.values().append_value(t);
        }
        tasks.append(true);
    }
    cols.push(Arc::new(tasks.finish()));
    cols.push(ints(&|r| r.length));
    cols.push(ints(&|r| r.data_chunk_index));
    cols.push(ints(&|r| r.data_file_index));
    cols.push(ints(&|r| r.dataset_from_index));
    cols.push(ints(&|r| r.dataset_to_index));
    for (k, f) in features.iter() {
        if !f.has_stats() {
            continue;
        }
        let per_ep: Vec<&FeatureStats> = rows
            .iter()
            .map(|(r, s)| {
                s.get(k).ok_or_else(|| {
                    CurateError::format(
                        rel,
                        format!("stats/{k}"),
                        format!("episode {} has no stats for it", r.episode_index),
                    )
                })
            })
            .collect::<Result<_>>()?;
        let shape: Vec<usize> = if f.is_visual() {
            vec![3, 1, 1]
        } else {
            vec![f.numel().max(1)]
        };
        for s in STAT_NAMES {
            if s == "count" {
                let values: Vec<i64> = per_ep.iter().map(|p| p.count as i64).collect();
                let offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(1, values.len()));
                cols.push(Arc::new(ListArray::new(
                    element(DataType::Int64),
                    offsets,
                    Arc::new(Int64Array::from(values)),
                    None,
                )));
                continue;
            }
            let vals: Vec<Vec<f64>> = per_ep
                .iter()
                .map(|p| {
                    p.stat(s)
                        .unwrap_or_else(|| vec![f64::NAN; shape.iter().product()])
                })
                .collect();
            cols.push(nested_f64(&vals, &shape));
        }
    }
    cols.push(ints(&|r| r.meta_chunk_index));
    cols.push(ints(&|r| r.meta_file_index));
    let collab: Vec<CollabEpisode> = rows
        .iter()
        .map(|(r, _)| r.collab.clone().unwrap_or_default())
        .collect();
    for c in COLLAB_STRING_COLUMNS {
        cols.push(Arc::new(StringArray::from_iter_values(
            collab.iter().map(|e| collab_string(e, c)),
        )));
    }
    cols.push(Arc::new(BooleanArray::from(
        collab.iter().map(|e| e.success).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(Int64Array::from_iter_values(
        collab.iter().map(|e| e.expert_steps),
    )));
    RecordBatch::try_new(schema, cols).map_err(|source| CurateError::Arrow {
        path: rel.into(),
        source,
    })
}

/// The episodes metadata files, sorted (LeRobot's `sorted(glob("*/*.parquet"))`).
pub fn episode_files(root: &Path) -> Result<Vec<String>> {
    nested_parquet_files(root, EPISODES_DIR)
}

/// `dir/*/*.parquet` relative to `root`, sorted by path.
pub fn nested_parquet_files(root: &Path, dir: &str) -> Result<Vec<String>> {
    let base = root.join(dir);
    let mut out = Vec::new();
    let rd = match std::fs::read_dir(&base) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(CurateError::io(&base, "list", e)),
    };
    for chunk in rd {
        let chunk = chunk.map_err(|e| CurateError::io(&base, "list", e))?;
        if !chunk.path().is_dir() {
            continue;
        }
        let cname = chunk.file_name().to_string_lossy().into_owned();
        let rd2 = std::fs::read_dir(chunk.path())
            .map_err(|e| CurateError::io(chunk.path(), "list", e))?;
        for f in rd2 {
            let f = f.map_err(|e| CurateError::io(chunk.path(), "list", e))?;
            let fname = f.file_name().to_string_lossy().into_owned();
            if fname.ends_with(".parquet") && f.path().is_file() {
                out.push(format!("{dir}/{cname}/{fname}"));
            }
        }
    }
    out.sort();
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------------------

pub(crate) fn int_at(col: &dyn Array, i: usize) -> Option<i64> {
    if col.is_null(i) {
        return None;
    }
    let a = col.as_any();
    if let Some(x) = a.downcast_ref::<Int64Array>() {
        return Some(x.value(i));
    }
    if let Some(x) = a.downcast_ref::<Int32Array>() {
        return Some(x.value(i) as i64);
    }
    if let Some(x) = a.downcast_ref::<UInt64Array>() {
        return Some(x.value(i) as i64);
    }
    if let Some(x) = a.downcast_ref::<Float64Array>() {
        return Some(x.value(i) as i64);
    }
    None
}

pub(crate) fn f64_at(col: &dyn Array, i: usize) -> Option<f64> {
    if col.is_null(i) {
        return None;
    }
    let a = col.as_any();
    if let Some(x) = a.downcast_ref::<Float64Array>() {
        return Some(x.value(i));
    }
    if let Some(x) = a.downcast_ref::<Float32Array>() {
        return Some(x.value(i) as f64);
    }
    int_at(col, i).map(|v| v as f64)
}

pub(crate) fn str_at(col: &dyn Array, i: usize) -> Option<String> {
    if col.is_null(i) {
        return None;
    }
    let a = col.as_any();
    if let Some(x) = a.downcast_ref::<StringArray>() {
        return Some(x.value(i).to_string());
    }
    if let Some(x) = a.downcast_ref::<LargeStringArray>() {
        return Some(x.value(i).to_string());
    }
    if let Some(x) = a.downcast_ref::<StringViewArray>() {
        return Some(x.value(i).to_string());
    }
    None
}

/// The list cell at row `i` as an array (List, LargeList or FixedSizeList).
pub(crate) fn list_at(col: &dyn Array, i: usize) -> Option<ArrayRef> {
    if col.is_null(i) {
        return None;
    }
    let a = col.as_any();
    if let Some(x) = a.downcast_ref::<ListArray>() {
        return Some(x.value(i));
    }
    if let Some(x) = a.downcast_ref::<LargeListArray>() {
        return Some(x.value(i));
    }
    if let Some(x) = a.downcast_ref::<FixedSizeListArray>() {
        return Some(x.value(i));
    }
    None
}

/// A (nested) numeric list cell flattened, with its nesting shape.
pub(crate) fn nested_at(col: &dyn Array, i: usize) -> Option<(Vec<f64>, Vec<usize>)> {
    fn flatten_all(
        a: &dyn Array,
        out: &mut Vec<f64>,
        shape: &mut Vec<usize>,
        depth: usize,
    ) -> bool {
        match a.data_type() {
            DataType::List(_) | DataType::LargeList(_) | DataType::FixedSizeList(_, _) => {
                for j in 0..a.len() {
                    let Some(inner) = list_at(a, j) else {
                        return false;
                    };
                    if j == 0 && shape.len() == depth + 1 {
                        shape.push(inner.len());
                    }
                    if !flatten_all(inner.as_ref(), out, shape, depth + 1) {
                        return false;
                    }
                }
                true
            }
            _ => {
                for j in 0..a.len() {
                    match f64_at(a, j) {
                        Some(v) => out.push(v),
                        None => out.push(f64::NAN),
                    }
                }
                true
            }
        }
    }
    let cell = list_at(col, i)?;
    let mut out = Vec::new();
    let mut shape = vec![cell.len()];
    if !flatten_all(cell.as_ref(), &mut out, &mut shape, 0) {
        return None;
    }
    Some((out, shape))
}

fn strings_at(col: &dyn Array, i: usize) -> Option<Vec<String>> {
    let cell = list_at(col, i)?;
    (0..cell.len()).map(|j| str_at(cell.as_ref(), j)).collect()
}

fn batch_records(batch: &RecordBatch, rel: &str, out: &mut Vec<EpisodeRecord>) -> Result<()> {
    // Every column looked up once per batch, not once per row (a lookup scans the schema).
    let col = |name: &str| batch.column_by_name(name).map(|c| c.as_ref());
    let required = [
        "episode_index",
        "length",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
        "meta/episodes/chunk_index",
        "meta/episodes/file_index",
    ];
    let ints: Vec<(&str, Option<&dyn Array>)> = required.iter().map(|n| (*n, col(n))).collect();
    let int = |k: usize, i: usize| -> Result<i64> {
        let (name, c) = ints[k];
        let c = c.ok_or_else(|| CurateError::format(rel, name, "column missing"))?;
        int_at(c, i).ok_or_else(|| {
            CurateError::format(rel, name, format!("row {i}: null or not an integer"))
        })
    };
    let tasks_col = col("tasks");
    let schema = batch.schema();
    let video_keys: Vec<String> = schema
        .fields()
        .iter()
        .filter_map(|f| {
            let n = f.name();
            n.strip_prefix("videos/")
                .and_then(|r| r.strip_suffix("/chunk_index"))
                .map(str::to_string)
        })
        .collect();
    let video_cols: Vec<[Option<&dyn Array>; 4]> = video_keys
        .iter()
        .map(|k| {
            [
                "chunk_index",
                "file_index",
                "from_timestamp",
                "to_timestamp",
            ]
            .map(|s| col(&format!("videos/{k}/{s}")))
        })
        .collect();
    let has_collab = col("collab/episode_uid").is_some();
    let collab_strings: Vec<(&str, &dyn Array)> = COLLAB_STRING_COLUMNS
        .iter()
        .filter_map(|n| col(n).map(|c| (*n, c)))
        .collect();
    let success = col("collab/success").and_then(|c| c.as_any().downcast_ref::<BooleanArray>());
    let expert_steps = col("collab/expert_steps");
    for i in 0..batch.num_rows() {
        let tasks = tasks_col
            .ok_or_else(|| CurateError::format(rel, "tasks", "column missing"))
            .and_then(|c| {
                strings_at(c, i).ok_or_else(|| {
                    CurateError::format(rel, "tasks", format!("row {i}: not a list of strings"))
                })
            })?;
        let videos = video_keys
            .iter()
            .zip(&video_cols)
            .map(|(k, [chunk, file, from, to])| VideoSpan {
                key: k.clone(),
                chunk_index: chunk.and_then(|c| int_at(c, i)).unwrap_or(-1),
                file_index: file.and_then(|c| int_at(c, i)).unwrap_or(-1),
                from_timestamp: from.and_then(|c| f64_at(c, i)).unwrap_or(f64::NAN),
                to_timestamp: to.and_then(|c| f64_at(c, i)).unwrap_or(f64::NAN),
            })
            .collect();
        let collab = if has_collab {
            let mut c = CollabEpisode::default();
            for (name, column) in &collab_strings {
                set_collab_string(&mut c, name, str_at(*column, i).unwrap_or_default());
            }
            c.success = success.is_some_and(|b| !b.is_null(i) && b.value(i));
            c.expert_steps = expert_steps.and_then(|c| int_at(c, i)).unwrap_or(-1);
            Some(c)
        } else {
            None
        };
        out.push(EpisodeRecord {
            episode_index: int(0, i)?,
            tasks,
            length: int(1, i)?,
            data_chunk_index: int(2, i)?,
            data_file_index: int(3, i)?,
            dataset_from_index: int(4, i)?,
            dataset_to_index: int(5, i)?,
            meta_chunk_index: int(6, i)?,
            meta_file_index: int(7, i)?,
            videos,
            collab,
            file: rel.to_string(),
        });
    }
    Ok(())
}

/// The non-stats columns of one episodes file.
pub fn load_episodes_file(root: &Path, rel: &str) -> Result<Vec<EpisodeRecord>> {
    let batches = parquet_io::read_columns_where(root, rel, |name| !name.starts_with("stats/"))?;
    let mut out = Vec::new();
    for b in &batches {
        batch_records(b, rel, &mut out)?;
    }
    Ok(out)
}

/// Every episode row, in file order (sorted files, rows as stored).
pub fn load_episodes(root: &Path) -> Result<Vec<EpisodeRecord>> {
    let mut out = Vec::new();
    for rel in episode_files(root)? {
        out.extend(load_episodes_file(root, &rel)?);
    }
    Ok(out)
}

/// The per-episode stats (`stats/<feature>/<stat>` columns) of one episodes file, by row.
pub fn load_episode_stats(root: &Path, rel: &str) -> Result<Vec<(i64, Stats)>> {
    let batches = parquet_io::read_columns(root, rel, None, None)?;
    let mut out = Vec::new();
    for batch in &batches {
        let schema = batch.schema();
        let mut feats: Vec<String> = Vec::new();
        for f in schema.fields() {
            if let Some(rest) = f.name().strip_prefix("stats/") {
                if let Some((feat, _)) = rest.rsplit_once('/') {
                    if !feats.iter().any(|x| x == feat) {
                        feats.push(feat.to_string());
                    }
                }
            }
        }
        let ep = batch
            .column_by_name("episode_index")
            .ok_or_else(|| CurateError::format(rel, "episode_index", "column missing"))?;
        for i in 0..batch.num_rows() {
            let mut stats = Vec::new();
            for feat in &feats {
                let get = |s: &str| {
                    batch
                        .column_by_name(&format!("stats/{feat}/{s}"))
                        .and_then(|c| nested_at(c.as_ref(), i))
                };
                let field = |s: &str| format!("stats/{feat}/{s}");
                let need = |s: &str| {
                    get(s).ok_or_else(|| {
                        CurateError::format(
                            rel,
                            field(s),
                            format!("row {i}: missing or not numeric"),
                        )
                    })
                };
                let (min, shape) = need("min")?;
                let mut quantiles = Vec::new();
                for (q, _) in QUANTILES {
                    if let Some((v, _)) = get(q) {
                        quantiles.push((q.to_string(), v));
                    }
                }
                let count = need("count")?.0.first().copied().unwrap_or(0.0);
                stats.push((
                    feat.clone(),
                    FeatureStats {
                        shape,
                        min,
                        max: need("max")?.0,
                        mean: need("mean")?.0,
                        std: need("std")?.0,
                        count: count as u64,
                        quantiles,
                        float32: false,
                    },
                ));
            }
            out.push((int_at(ep.as_ref(), i).unwrap_or(-1), Stats(stats)));
        }
    }
    Ok(out)
}
