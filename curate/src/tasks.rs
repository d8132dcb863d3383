//! meta/tasks.parquet: `task_index` -> task string, with pandas metadata making `task` the
//! DataFrame index (LeRobot reads it with `pd.read_parquet` and looks tasks up by
//! position, `tasks.iloc[task_index]`, so rows must be sorted by `task_index`).

use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, Int64Array, LargeStringArray, RecordBatch, StringArray, StringViewArray};
use arrow_schema::{DataType, Field, Schema};
use serde_json::json;

use crate::error::{CurateError, Result};
use crate::info::TASKS_PATH;
use crate::parquet_io;

/// The pandas metadata pyarrow writes for `DataFrame({"task_index": ...}, index=Index(tasks, name="task"))`.
pub fn pandas_metadata() -> String {
    json!({
        "index_columns": ["task"],
        "column_indexes": [{
            "name": null, "field_name": null, "pandas_type": "unicode",
            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}
        }],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "collab-curate", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.3.3"
    })
    .to_string()
}

fn schema() -> Schema {
    Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("task", DataType::Utf8, true),
    ])
}

/// meta/tasks.parquet's bytes; `tasks[i]` has task_index `i`.
pub fn to_bytes(tasks: &[String]) -> Result<Vec<u8>> {
    let kv = [("pandas", pandas_metadata())];
    let schema = parquet_io::with_metadata(&schema(), &kv);
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(StringArray::from_iter_values(tasks.iter())),
        ],
    )
    .map_err(|source| CurateError::Arrow {
        path: TASKS_PATH.into(),
        source,
    })?;
    let props = parquet_io::writer_properties(&kv, &[]);
    let perr = |source| CurateError::Parquet {
        path: TASKS_PATH.into(),
        source,
    };
    let mut w =
        parquet::arrow::ArrowWriter::try_new(Vec::new(), schema, Some(props)).map_err(perr)?;
    w.write(&batch).map_err(perr)?;
    w.into_inner().map_err(perr)
}

/// Replaces meta/tasks.parquet atomically; `tasks[i]` has task_index `i`.
pub fn store(root: &Path, tasks: &[String]) -> Result<()> {
    crate::fsio::write_atomic(root, TASKS_PATH, &to_bytes(tasks)?)
}

/// The rows of a tasks.parquet as stored: (task_index, task), in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTable {
    pub rows: Vec<(i64, String)>,
    /// pandas `index_columns` from the footer, if there is pandas metadata.
    pub pandas_index_columns: Option<Vec<String>>,
}

impl TaskTable {
    /// Task strings by position (what LeRobot's `tasks.iloc[i].name` returns).
    pub fn by_position(&self) -> Vec<String> {
        self.rows.iter().map(|(_, t)| t.clone()).collect()
    }
}

fn strings(col: &dyn Array) -> Option<Vec<String>> {
    if let Some(a) = col.as_any().downcast_ref::<StringArray>() {
        return Some(
            a.iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect(),
        );
    }
    if let Some(a) = col.as_any().downcast_ref::<LargeStringArray>() {
        return Some(
            a.iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect(),
        );
    }
    if let Some(a) = col.as_any().downcast_ref::<StringViewArray>() {
        return Some(
            a.iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect(),
        );
    }
    None
}

/// Reads meta/tasks.parquet. The task string column is the pandas index column (`task`,
/// or whatever `index_columns` names), else a column named `task`.
pub fn load(root: &Path) -> Result<TaskTable> {
    let (md, schema) = parquet_io::read_metadata(root, TASKS_PATH)?;
    let kv = parquet_io::kv_metadata(&md);
    let pandas_index_columns = kv.get("pandas").and_then(|p| {
        let v: serde_json::Value = serde_json::from_str(p).ok()?;
        let cols = v.get("index_columns")?.as_array()?;
        Some(
            cols.iter()
                .filter_map(|c| c.as_str().map(str::to_string))
                .collect::<Vec<_>>(),
        )
    });
    let task_col = pandas_index_columns
        .as_ref()
        .and_then(|c| c.first().cloned())
        .filter(|c| schema.index_of(c).is_ok())
        .unwrap_or_else(|| "task".to_string());
    let batches = parquet_io::read_columns(root, TASKS_PATH, None, None)?;
    let batch = parquet_io::concat(schema, &batches, TASKS_PATH)?;
    let col = batch
        .column_by_name(&task_col)
        .ok_or_else(|| CurateError::format(TASKS_PATH, &task_col, "task string column missing"))?;
    let names = strings(col.as_ref()).ok_or_else(|| {
        CurateError::format(
            TASKS_PATH,
            &task_col,
            format!("has type {}, expected string", col.data_type()),
        )
    })?;
    let idx = parquet_io::column::<Int64Array>(&batch, "task_index", TASKS_PATH)?;
    let rows = idx.iter().map(|v| v.unwrap_or(-1)).zip(names).collect();
    Ok(TaskTable {
        rows,
        pandas_index_columns,
    })
}
