//! Compaction: the small files many appends leave (one data file and one episodes file per
//! commit) merged into larger ones, as a new version with the same frames and episodes.
//!
//! The files rewritten are a tail: every data and episodes file from one episode on (the
//! first episode of the trailing run of small files, moved down to a boundary both kinds of
//! file share), so the merged files, named after every file HEAD names, still sort in
//! episode order (LeRobot concatenates `data/*/*.parquet` in path order, and `index` must
//! be the global row number). Data files are copied row group by row group (one per
//! episode, as written); episodes rows are copied whole, with their four file-index columns
//! pointing at the new files. Nothing is decoded or recomputed, so the frames and the
//! per-episode stats are the same values.
//!
//! The new files are staged and committed exactly like an append's (put-if-absent, then
//! published from staging), so a crash anywhere leaves either the version before or the
//! compaction. The files it replaces stay in the store: older versions name them, and
//! `gc` removes them once the compaction is older than its grace period.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Int64Array, RecordBatch};
use arrow_schema::{Schema, SchemaRef};
use serde::Serialize;

use super::commit::{EpisodeEntry, FileEntry, FileKind};
use super::fault;
use super::snapshot::Snapshot;
use crate::episodes::int_at;
use crate::error::{CurateError, Result};
use crate::info::{self, DatasetInfo};
use crate::parquet_io;
use crate::stage::{file_digest, in_new_staging, parse_chunk_file, STAGING_DIR};

/// What to merge.
#[derive(Debug, Clone, PartialEq)]
pub struct CompactOptions {
    /// Merged data files hold up to this many bytes (default: info.json's
    /// `data_files_size_in_mb`). Files under half of it count as small.
    pub data_file_bytes: Option<u64>,
    /// The same for episodes files (default 16 MiB).
    pub episodes_file_bytes: Option<u64>,
    /// Compact only when at least this many files would be replaced (default 2).
    pub min_files: usize,
}

impl Default for CompactOptions {
    fn default() -> Self {
        CompactOptions {
            data_file_bytes: None,
            episodes_file_bytes: None,
            min_files: 2,
        }
    }
}

const DEFAULT_EPISODES_FILE_BYTES: u64 = 16 << 20;

/// What a compaction did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompactReport {
    /// The version committed (None: nothing worth merging).
    pub version: Option<u64>,
    /// The version it was built on.
    pub base_version: u64,
    pub data_files_removed: usize,
    pub data_files_added: usize,
    pub episodes_files_removed: usize,
    pub episodes_files_added: usize,
    /// Episodes whose rows were rewritten (their frames moved to a merged data file, or
    /// their episodes row to a merged episodes file).
    pub episodes_rewritten: usize,
    pub bytes_written: u64,
    /// Files named by the version before that it no longer names (kept for the versions
    /// before it, until `gc`).
    pub files_removed: Vec<String>,
    pub files_added: Vec<String>,
    /// Commit attempts (more than 1: an append committed first and the plan was redone).
    pub attempts: u32,
}

/// The staged files of a compaction, not yet committed.
#[derive(Debug, Clone)]
pub(crate) struct StagedCompaction {
    pub base_version: u64,
    pub txn: String,
    pub staging: String,
    pub files: Vec<FileEntry>,
    pub files_removed: Vec<String>,
    pub data_files_moved: BTreeMap<String, String>,
    pub episodes_rewritten: usize,
}

impl StagedCompaction {
    pub(crate) fn report(&self, version: Option<u64>, attempts: u32) -> CompactReport {
        let count = |k: FileKind| self.files.iter().filter(|f| f.kind == k).count();
        let removed = |prefix: &str| {
            self.files_removed
                .iter()
                .filter(|p| p.starts_with(prefix))
                .count()
        };
        CompactReport {
            version,
            base_version: self.base_version,
            data_files_removed: removed("data/"),
            data_files_added: count(FileKind::Data),
            episodes_files_removed: removed("meta/episodes/"),
            episodes_files_added: count(FileKind::Episodes),
            episodes_rewritten: self.episodes_rewritten,
            bytes_written: self.files.iter().map(|f| f.size).sum(),
            files_removed: self.files_removed.clone(),
            files_added: self.files.iter().map(|f| f.path.clone()).collect(),
            attempts,
        }
    }
}

/// An episodes file and the episodes it holds (first, last).
struct EpisodesFile {
    path: String,
    size: u64,
    first: i64,
    last: i64,
}

/// The episode range of one episodes file (its `episode_index` column).
fn episodes_range(root: &Path, rel: &str) -> Result<(i64, i64)> {
    let batches = parquet_io::read_columns(root, rel, Some(&["episode_index"]), None)?;
    let mut lo = i64::MAX;
    let mut hi = i64::MIN;
    for b in &batches {
        let c = b
            .column_by_name("episode_index")
            .ok_or_else(|| CurateError::format(rel, "episode_index", "column missing"))?;
        for i in 0..b.num_rows() {
            let v = int_at(c.as_ref(), i)
                .ok_or_else(|| CurateError::format(rel, "episode_index", "null"))?;
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return Err(CurateError::format(rel, "episode_index", "no rows"));
    }
    Ok((lo, hi))
}

/// The first episode of each data file, in file order, from the log.
fn data_starts(snap: &Snapshot) -> Vec<(String, i64)> {
    let mut out: Vec<(String, i64)> = Vec::new();
    for e in &snap.episodes {
        if out.last().is_none_or(|(f, _)| *f != e.data_file) {
            out.push((e.data_file.clone(), e.episode_index));
        }
    }
    out
}

/// The (chunk, file) after every name of `kind` HEAD names, skipping names taken on disk
/// (a retired file, or a stray one).
fn next_name(
    root: &Path,
    snap: &Snapshot,
    kind: FileKind,
    name: &dyn Fn(u64, u64) -> String,
    taken: &HashSet<String>,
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
    while root.join(name(at.0, at.1)).exists() || taken.contains(&name(at.0, at.1)) {
        at = info::next_chunk_file(at.0, at.1, cs);
    }
    at
}

/// Where `rel` is: in the store, or still in the staging of the commit that added it.
type Staged = HashMap<String, std::path::PathBuf>;

fn at<'a>(root: &'a Path, staged: &'a Staged, rel: &str) -> &'a Path {
    staged.get(rel).map_or(root, |p| p.as_path())
}

/// Footer key-values of a file (without the Arrow schema, which the writer adds again).
fn footer_kv(md: &parquet::file::metadata::ParquetMetaData) -> Vec<(String, String)> {
    let mut kv: Vec<(String, String)> = parquet_io::kv_metadata(md)
        .into_iter()
        .filter(|(k, _)| k != "ARROW:schema")
        .collect();
    kv.sort();
    kv
}

fn same_fields(a: &Schema, b: &Schema) -> bool {
    a.fields() == b.fields()
}

/// Plans and stages a compaction of `snap` (the store at `root`); None when fewer than
/// `opts.min_files` files would be replaced.
pub(crate) fn stage(
    root: &Path,
    staged_files: &Staged,
    snap: &Snapshot,
    opts: &CompactOptions,
) -> Result<Option<StagedCompaction>> {
    in_new_staging(root, |txn| stage_files(root, staged_files, snap, opts, txn))
}

fn stage_files(
    root: &Path,
    staged_files: &Staged,
    snap: &Snapshot,
    opts: &CompactOptions,
    txn: &str,
) -> Result<Option<StagedCompaction>> {
    let info: &DatasetInfo = &snap.info;
    if snap.episodes.is_empty() {
        return Ok(None);
    }
    let data_target = opts
        .data_file_bytes
        .unwrap_or(info.data_files_size_in_mb.saturating_mul(1 << 20))
        .max(1);
    let ep_target = opts
        .episodes_file_bytes
        .unwrap_or(DEFAULT_EPISODES_FILE_BYTES)
        .max(1);
    let size_of: HashMap<&str, u64> = snap
        .files
        .iter()
        .map(|f| (f.path.as_str(), f.size))
        .collect();

    // The trailing run of small data files, and where it starts.
    let starts = data_starts(snap);
    let mut cut = snap.episodes.len() as i64;
    for (f, first) in starts.iter().rev() {
        if size_of.get(f.as_str()).copied().unwrap_or(0) * 2 >= data_target {
            break;
        }
        cut = *first;
    }
    // The same for episodes files, read from their end until one is large or starts at or
    // before the cut (its range decides the boundary).
    let ep_files: Vec<&FileEntry> = snap.files_of(FileKind::Episodes).collect();
    let mut tail: Vec<EpisodesFile> = Vec::new();
    let mut ep_cut = snap.episodes.len() as i64;
    for f in ep_files.iter().rev() {
        let (first, last) = episodes_range(at(root, staged_files, &f.path), &f.path)?;
        let small = f.size * 2 < ep_target;
        tail.push(EpisodesFile {
            path: f.path.clone(),
            size: f.size,
            first,
            last,
        });
        if !small {
            break;
        }
        ep_cut = first;
    }
    // A boundary of both kinds of file at or below both cuts.
    let data_bounds: HashSet<i64> = starts.iter().map(|(_, s)| *s).collect();
    let mut c = cut.min(ep_cut);
    loop {
        while c > 0 && !data_bounds.contains(&c) {
            c -= 1;
        }
        // The episodes file holding episode c (read further back when needed).
        while tail.last().is_none_or(|t| t.first > c) && tail.len() < ep_files.len() {
            let f = ep_files[ep_files.len() - 1 - tail.len()];
            let (first, last) = episodes_range(at(root, staged_files, &f.path), &f.path)?;
            tail.push(EpisodesFile {
                path: f.path.clone(),
                size: f.size,
                first,
                last,
            });
        }
        match tail.iter().find(|t| t.first <= c && c <= t.last) {
            Some(h) if h.first < c => c = h.first,
            _ => break,
        }
    }
    let cut = c;
    if cut >= snap.episodes.len() as i64 {
        return Ok(None);
    }
    let old_data: Vec<&(String, i64)> = starts.iter().filter(|(_, s)| *s >= cut).collect();
    let mut old_eps: Vec<&EpisodesFile> = tail.iter().filter(|t| t.first >= cut).collect();
    old_eps.sort_by_key(|t| t.first);
    if old_data.len() + old_eps.len() < opts.min_files.max(1)
        || (old_data.len() <= 1 && old_eps.len() <= 1)
    {
        return Ok(None);
    }

    let staging = format!("{STAGING_DIR}/{txn}");
    let staging_root = root.join(&staging);
    let mut out = StagedCompaction {
        base_version: snap.version,
        txn: txn.to_string(),
        staging: staging.clone(),
        files: Vec::new(),
        files_removed: Vec::new(),
        data_files_moved: BTreeMap::new(),
        episodes_rewritten: 0,
    };

    // Data files: consecutive old files grouped up to the target, copied row group by row
    // group.
    let mut groups: Vec<Vec<&str>> = Vec::new();
    let mut bytes = 0u64;
    for (f, _) in &old_data {
        let b = size_of.get(f.as_str()).copied().unwrap_or(0);
        match groups.last_mut() {
            Some(g) if bytes + b <= data_target => {
                g.push(f.as_str());
                bytes += b;
            }
            _ => {
                groups.push(vec![f.as_str()]);
                bytes = b;
            }
        }
    }
    let mut taken: HashSet<String> = HashSet::new();
    // New location of each episode's frames: episode -> (chunk, file).
    let mut data_at: HashMap<String, (u64, u64)> = HashMap::new();
    let data_name = |c, f| info.data_file(c, f);
    for g in &groups {
        let (c, f) = next_name(root, snap, FileKind::Data, &data_name, &taken);
        let rel = info.data_file(c, f);
        taken.insert(rel.clone());
        let (md0, schema0) = parquet_io::read_metadata(at(root, staged_files, g[0]), g[0])?;
        let kv = footer_kv(&md0);
        let kv_ref: Vec<(&str, String)> = kv.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
        let schema: SchemaRef = parquet_io::with_metadata(&schema0, &kv_ref);
        let col_opts = crate::stage::data_column_options(&info.features);
        let props = parquet_io::writer_properties(&kv_ref, &col_opts);
        let mut batches: Vec<Result<RecordBatch>> = Vec::new();
        for old in g {
            let root_of = at(root, staged_files, old);
            let (md, sch) = parquet_io::read_metadata(root_of, old)?;
            if !same_fields(&sch, &schema0) {
                return Err(CurateError::format(
                    *old,
                    "<schema>",
                    format!(
                        "differs from {}'s; files of other schemas are not merged",
                        g[0]
                    ),
                ));
            }
            for rg in 0..md.num_row_groups() {
                let parts = parquet_io::read_columns(root_of, old, None, Some(vec![rg]))?;
                let b = parquet_io::concat(sch.clone(), &parts, old)?;
                let b = RecordBatch::try_new(schema.clone(), b.columns().to_vec()).map_err(
                    |source| CurateError::Arrow {
                        path: (*old).into(),
                        source,
                    },
                )?;
                batches.push(Ok(b));
            }
            out.data_files_moved.insert(old.to_string(), rel.clone());
            out.files_removed.push(old.to_string());
            data_at.insert(old.to_string(), (c, f));
        }
        parquet_io::write_row_groups(&staging_root, &rel, schema, props, batches)?.publish_new()?;
        if out.files.is_empty() {
            fault::point("stage")?;
        }
        let (size, blake3) = file_digest(&staging_root.join(&rel))?;
        out.files.push(FileEntry {
            path: rel,
            kind: FileKind::Data,
            size,
            blake3,
        });
    }

    // Episodes rows: every old file's rows, the file-index columns pointing at the new files.
    let by_index: HashMap<i64, &EpisodeEntry> =
        snap.episodes.iter().map(|e| (e.episode_index, e)).collect();
    let mut rows: Vec<RecordBatch> = Vec::new();
    let mut schema0: Option<SchemaRef> = None;
    let mut kv: Vec<(String, String)> = Vec::new();
    let mut old_bytes = 0u64;
    for t in &old_eps {
        let root_of = at(root, staged_files, &t.path);
        let (md, sch) = parquet_io::read_metadata(root_of, &t.path)?;
        match &schema0 {
            None => {
                schema0 = Some(sch.clone());
                kv = footer_kv(&md);
            }
            Some(s) if !same_fields(s, &sch) => {
                return Err(CurateError::format(
                    &t.path,
                    "<schema>",
                    "differs from the other episodes files'; files of other schemas are not merged",
                ))
            }
            _ => {}
        }
        for b in parquet_io::read_columns(root_of, &t.path, None, None)? {
            rows.push(b);
        }
        old_bytes += t.size;
        out.files_removed.push(t.path.clone());
    }
    let schema0 = schema0.expect("at least one episodes file");
    let all = parquet_io::concat(schema0.clone(), &rows, &old_eps[0].path)?;
    let n = all.num_rows();
    out.episodes_rewritten = n;
    let per_row = (old_bytes / n.max(1) as u64).max(1);
    let rows_per_file = ((ep_target / per_row) as usize).max(1);
    let ep_col = all
        .column_by_name("episode_index")
        .ok_or_else(|| CurateError::format(&old_eps[0].path, "episode_index", "column missing"))?
        .clone();
    let kv_ref: Vec<(&str, String)> = kv.iter().map(|(k, v)| (k.as_str(), v.clone())).collect();
    let ep_name = |c, f| info::episodes_file(c, f);
    let mut start = 0usize;
    while start < n {
        let len = rows_per_file.min(n - start);
        let (mc, mf) = next_name(root, snap, FileKind::Episodes, &ep_name, &taken);
        let rel = info::episodes_file(mc, mf);
        taken.insert(rel.clone());
        let part = all.slice(start, len);
        let mut cols: Vec<ArrayRef> = part.columns().to_vec();
        let mut set = |name: &str, values: Vec<i64>| -> Result<()> {
            let i = schema0
                .index_of(name)
                .map_err(|_| CurateError::format(&rel, name, "column missing"))?;
            if schema0.field(i).data_type() != &arrow_schema::DataType::Int64 {
                return Err(CurateError::format(&rel, name, "not int64"));
            }
            cols[i] = Arc::new(Int64Array::from(values));
            Ok(())
        };
        let mut dc = Vec::with_capacity(len);
        let mut df = Vec::with_capacity(len);
        for r in 0..len {
            let e = int_at(ep_col.as_ref(), start + r)
                .and_then(|i| by_index.get(&i))
                .ok_or_else(|| {
                    CurateError::format(&rel, "episode_index", "a row the log does not have")
                })?;
            let (c, f) = match data_at.get(&e.data_file) {
                Some(at) => *at,
                None => parse_chunk_file(&e.data_file).ok_or_else(|| {
                    CurateError::format(&e.data_file, "<path>", "not a chunk-XXX/file-YYY name")
                })?,
            };
            dc.push(c as i64);
            df.push(f as i64);
        }
        set("data/chunk_index", dc)?;
        set("data/file_index", df)?;
        set("meta/episodes/chunk_index", vec![mc as i64; len])?;
        set("meta/episodes/file_index", vec![mf as i64; len])?;
        let batch =
            RecordBatch::try_new(schema0.clone(), cols).map_err(|source| CurateError::Arrow {
                path: rel.clone().into(),
                source,
            })?;
        let props = parquet_io::writer_properties(&kv_ref, &[]);
        parquet_io::write_row_groups(&staging_root, &rel, schema0.clone(), props, [Ok(batch)])?
            .publish_new()?;
        if out.files.is_empty() {
            fault::point("stage")?;
        }
        let (size, blake3) = file_digest(&staging_root.join(&rel))?;
        out.files.push(FileEntry {
            path: rel,
            kind: FileKind::Episodes,
            size,
            blake3,
        });
        start += len;
    }
    Ok(Some(out))
}

/// Compacts the dataset at `path` (see [`Dataset::compact`](crate::Dataset::compact)).
pub fn compact(
    path: impl AsRef<Path>,
    store: &crate::StoreOptions,
    opts: &CompactOptions,
) -> Result<CompactReport> {
    crate::Dataset::open_with(path, store)?.compact(opts)
}
