//! Parquet reading and writing helpers (arrow-rs), with the footer metadata pyarrow and
//! HuggingFace `datasets` look for.

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, RecordBatch};
use arrow_schema::{Schema, SchemaRef};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::Compression;
use parquet::file::metadata::{KeyValue, ParquetMetaData};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use crate::error::{CurateError, Result};
use crate::fsio::TempFile;

/// How one column is encoded.
#[derive(Debug, Clone, Default)]
pub(crate) struct ColumnOptions {
    pub no_dictionary: bool,
    pub no_statistics: bool,
}

/// Writer settings: snappy (LeRobot's), footer key-value metadata, per-column options.
pub(crate) fn writer_properties(
    kv: &[(&str, String)],
    columns: &[(ColumnPath, ColumnOptions)],
) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_key_value_metadata(Some(
            kv.iter()
                .map(|(k, v)| KeyValue::new(k.to_string(), v.clone()))
                .collect(),
        ));
    for (path, o) in columns {
        if o.no_dictionary {
            b = b.set_column_dictionary_enabled(path.clone(), false);
        }
        if o.no_statistics {
            b = b.set_column_statistics_enabled(path.clone(), EnabledStatistics::None);
        }
    }
    b.build()
}

/// The schema with the footer key-values also as Arrow schema metadata (so `ARROW:schema`
/// carries them too, as pyarrow's files do).
pub(crate) fn with_metadata(schema: &Schema, kv: &[(&str, String)]) -> SchemaRef {
    let md: HashMap<String, String> = kv.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    Arc::new(Schema::new_with_metadata(schema.fields().clone(), md))
}

/// Writes `groups` (one row group each) to a temporary file under `root/rel`. The caller
/// publishes it.
pub(crate) fn write_row_groups(
    root: &Path,
    rel: &str,
    schema: SchemaRef,
    props: WriterProperties,
    groups: impl IntoIterator<Item = Result<RecordBatch>>,
) -> Result<TempFile> {
    let (temp, file) = TempFile::new(root, rel)?;
    let perr = |source| CurateError::Parquet {
        path: rel.into(),
        source,
    };
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(perr)?;
    for batch in groups {
        let batch = batch?;
        w.write(&batch).map_err(perr)?;
        w.flush().map_err(perr)?;
    }
    let file = w.into_inner().map_err(perr)?;
    file.sync_all()
        .map_err(|e| CurateError::io(&temp.temp, "sync", e))?;
    Ok(temp)
}

pub(crate) fn open_builder(
    root: &Path,
    rel: &str,
) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let path = root.join(rel);
    let f = File::open(&path).map_err(|e| CurateError::io(&path, "open", e))?;
    ParquetRecordBatchReaderBuilder::try_new(f).map_err(|source| CurateError::Parquet {
        path: rel.into(),
        source,
    })
}

/// The file's metadata and Arrow schema, without reading data.
pub(crate) fn read_metadata(root: &Path, rel: &str) -> Result<(Arc<ParquetMetaData>, SchemaRef)> {
    let b = open_builder(root, rel)?;
    Ok((b.metadata().clone(), b.schema().clone()))
}

/// Reads the named top-level columns (all when `columns` is None) of the given row groups
/// (all when None) into one batch per row group read.
pub(crate) fn read_columns(
    root: &Path,
    rel: &str,
    columns: Option<&[&str]>,
    row_groups: Option<Vec<usize>>,
) -> Result<Vec<RecordBatch>> {
    let mut b = open_builder(root, rel)?;
    if let Some(cols) = columns {
        let mask = roots_where(&b, |name| cols.contains(&name));
        b = b.with_projection(mask);
    }
    if let Some(rg) = row_groups {
        b = b.with_row_groups(rg);
    }
    read_batches(b, rel)
}

/// Reads the top-level columns whose names pass `keep` (one open of the file).
pub(crate) fn read_columns_where(
    root: &Path,
    rel: &str,
    keep: impl Fn(&str) -> bool,
) -> Result<Vec<RecordBatch>> {
    let b = open_builder(root, rel)?;
    let mask = roots_where(&b, keep);
    read_batches(b.with_projection(mask), rel)
}

/// The projection onto the top-level columns whose names pass `keep`.
fn roots_where(
    b: &ParquetRecordBatchReaderBuilder<File>,
    keep: impl Fn(&str) -> bool,
) -> ProjectionMask {
    let idx: Vec<usize> = b
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| keep(f.name()))
        .map(|(i, _)| i)
        .collect();
    ProjectionMask::roots(b.parquet_schema(), idx)
}

/// Runs the configured reader to the end, errors naming `rel`.
fn read_batches(b: ParquetRecordBatchReaderBuilder<File>, rel: &str) -> Result<Vec<RecordBatch>> {
    let reader = b
        .with_batch_size(64 * 1024)
        .build()
        .map_err(|source| CurateError::Parquet {
            path: rel.into(),
            source,
        })?;
    reader
        .map(|batch| {
            batch.map_err(|source| CurateError::Arrow {
                path: rel.into(),
                source,
            })
        })
        .collect()
}

/// Concatenates batches of one schema.
pub(crate) fn concat(schema: SchemaRef, batches: &[RecordBatch], rel: &str) -> Result<RecordBatch> {
    if batches.is_empty() {
        return Ok(RecordBatch::new_empty(schema));
    }
    arrow_select::concat::concat_batches(&batches[0].schema(), batches).map_err(|source| {
        CurateError::Arrow {
            path: rel.into(),
            source,
        }
    })
}

/// A column by name, downcast, or a Format error naming file and field.
pub(crate) fn column<'a, T: Array + 'static>(
    batch: &'a RecordBatch,
    name: &str,
    rel: &str,
) -> Result<&'a T> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| CurateError::format(rel, name, "column missing"))?;
    col.as_any().downcast_ref::<T>().ok_or_else(|| {
        CurateError::format(
            rel,
            name,
            format!(
                "has Arrow type {}, expected {}",
                col.data_type(),
                std::any::type_name::<T>()
                    .rsplit("::")
                    .next()
                    .unwrap_or("?")
            ),
        )
    })
}

/// The row groups whose `column` statistics may contain `value` (all, when stats are absent).
pub(crate) fn row_groups_containing(md: &ParquetMetaData, column: &str, value: i64) -> Vec<usize> {
    let schema = md.file_metadata().schema_descr();
    let col = (0..schema.num_columns()).find(|i| schema.column(*i).path().string() == column);
    (0..md.num_row_groups())
        .filter(|rg| {
            let Some(c) = col else { return true };
            match md.row_group(*rg).column(c).statistics() {
                Some(parquet::file::statistics::Statistics::Int64(s)) => {
                    match (s.min_opt(), s.max_opt()) {
                        (Some(lo), Some(hi)) => *lo <= value && value <= *hi,
                        _ => true,
                    }
                }
                _ => true,
            }
        })
        .collect()
}

/// The footer key-value metadata as a map.
pub(crate) fn kv_metadata(md: &ParquetMetaData) -> HashMap<String, String> {
    md.file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .filter_map(|k| k.value.clone().map(|v| (k.key.clone(), v)))
                .collect()
        })
        .unwrap_or_default()
}
