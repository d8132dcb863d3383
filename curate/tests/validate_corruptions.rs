//! `validate` finds each injected corruption, naming file and field.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, Float32Array, Int64Array, RecordBatch, StringArray,
    StructArray,
};
use collab_curate::{validate, Dataset, DatasetSpec, Violation};
use common::{copy_tree, episode, EpisodeOpts};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

const DATA0: &str = "data/chunk-000/file-000.parquet";
const EPS0: &str = "meta/episodes/chunk-000/file-000.parquet";

fn base(dir: &Path) -> PathBuf {
    let root = dir.join("base");
    let o = |steps, instr: &str| EpisodeOpts {
        steps,
        instruction: instr.into(),
        ..Default::default()
    };
    let e0 = episode("e0", 1, &o(8, "task a"));
    let mut ds =
        Dataset::create(&root, "local/v", &DatasetSpec::for_episode(&e0).unwrap()).unwrap();
    ds.append(&[e0, episode("e1", 2, &o(6, "task b"))]).unwrap();
    ds.append(&[episode("e2", 3, &o(5, "task a"))]).unwrap();
    root
}

/// Rewrites a parquet file through `f`, keeping (or, with `drop_kv`, dropping) its footer
/// key-value metadata.
fn rewrite(root: &Path, rel: &str, drop_kv: bool, f: impl FnOnce(RecordBatch) -> RecordBatch) {
    let path = root.join(rel);
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap()).unwrap();
    let kv: Vec<KeyValue> = b
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .cloned()
        .unwrap_or_default()
        .into_iter()
        .filter(|k| k.key != "ARROW:schema")
        .collect();
    let schema = b.schema().clone();
    let batches: Vec<RecordBatch> = b.build().unwrap().map(|x| x.unwrap()).collect();
    let batch = arrow_select::concat::concat_batches(&schema, &batches).unwrap();
    let batch = f(batch);
    let schema = if drop_kv {
        Arc::new(arrow_schema::Schema::new(batch.schema().fields().clone()))
    } else {
        batch.schema()
    };
    let batch = RecordBatch::try_new(schema.clone(), batch.columns().to_vec()).unwrap();
    let props = WriterProperties::builder()
        .set_key_value_metadata(if drop_kv { None } else { Some(kv) })
        .build();
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(&path).unwrap(), schema, Some(props)).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
}

fn replace(batch: RecordBatch, name: &str, col: ArrayRef) -> RecordBatch {
    let i = batch.schema().index_of(name).unwrap();
    let mut cols = batch.columns().to_vec();
    cols[i] = col;
    RecordBatch::try_new(batch.schema(), cols).unwrap()
}

fn i64s(batch: &RecordBatch, name: &str) -> Vec<i64> {
    let c = batch.column_by_name(name).unwrap();
    c.as_any()
        .downcast_ref::<Int64Array>()
        .unwrap()
        .values()
        .to_vec()
}

fn edit_i64(
    name: &'static str,
    f: impl Fn(&mut Vec<i64>),
) -> impl FnOnce(RecordBatch) -> RecordBatch {
    move |b| {
        let mut v = i64s(&b, name);
        f(&mut v);
        replace(b, name, Arc::new(Int64Array::from(v)))
    }
}

fn edit_json(root: &Path, rel: &str, f: impl FnOnce(&mut serde_json::Value)) {
    let p = root.join(rel);
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

fn expect(case: &str, v: &[Violation], file: &str, field: &str) {
    assert!(
        v.iter().any(|x| x.file == file && x.field == field),
        "{case}: expected a violation in {file} `{field}`, got:\n{}",
        v.iter()
            .map(|x| format!("  {x}"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[test]
fn validate_catches_injected_corruptions() {
    let dir = tempfile::tempdir().unwrap();
    let root = base(dir.path());
    let clean = validate(&root);
    assert!(clean.is_empty(), "{clean:#?}");

    type Corrupt = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, Corrupt, &str, &str)> = vec![
        (
            "total_frames",
            Box::new(|r| edit_json(r, "meta/info.json", |v| v["total_frames"] = 20.into())),
            "meta/info.json",
            "total_frames",
        ),
        (
            "total_episodes",
            Box::new(|r| edit_json(r, "meta/info.json", |v| v["total_episodes"] = 4.into())),
            "meta/info.json",
            "total_episodes",
        ),
        (
            "codebase_version",
            Box::new(|r| {
                edit_json(r, "meta/info.json", |v| {
                    v["codebase_version"] = "v2.1".into()
                })
            }),
            "meta/info.json",
            "codebase_version",
        ),
        (
            "feature dtype",
            Box::new(|r| {
                edit_json(r, "meta/info.json", |v| {
                    v["features"]["action"]["dtype"] = "float64".into()
                })
            }),
            DATA0,
            "action",
        ),
        (
            "undeclared column",
            Box::new(|r| {
                edit_json(r, "meta/info.json", |v| {
                    v["features"]
                        .as_object_mut()
                        .unwrap()
                        .remove("next.success");
                })
            }),
            DATA0,
            "next.success",
        ),
        (
            "tasks unsorted",
            Box::new(|r| {
                rewrite(r, "meta/tasks.parquet", false, |b| {
                    let idx = Int64Array::from(vec![1, 0]);
                    let t = StringArray::from(vec!["task b", "task a"]);
                    RecordBatch::try_new(b.schema(), vec![Arc::new(idx), Arc::new(t)]).unwrap()
                })
            }),
            "meta/tasks.parquet",
            "task_index",
        ),
        (
            "tasks without pandas metadata",
            Box::new(|r| rewrite(r, "meta/tasks.parquet", true, |b| b)),
            "meta/tasks.parquet",
            "pandas",
        ),
        (
            "actor out of range",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("actor", |v| v[3] = 2))),
            DATA0,
            "actor",
        ),
        (
            "intervention != actor",
            Box::new(|r| {
                rewrite(r, DATA0, false, |b| {
                    let v: Vec<bool> = i64s(&b, "actor")
                        .iter()
                        .enumerate()
                        .map(|(i, a)| (*a == 1) != (i == 0))
                        .collect();
                    replace(b, "intervention", Arc::new(BooleanArray::from(v)))
                })
            }),
            DATA0,
            "intervention",
        ),
        (
            "expert steps vs frames",
            Box::new(|r| {
                rewrite(r, DATA0, false, |b| {
                    let mut a = i64s(&b, "actor");
                    a[0] = 1;
                    let iv: Vec<bool> = a.iter().map(|x| *x == 1).collect();
                    let b = replace(b, "actor", Arc::new(Int64Array::from(a)));
                    replace(b, "intervention", Arc::new(BooleanArray::from(iv)))
                })
            }),
            EPS0,
            "collab/expert_steps",
        ),
        (
            "index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("index", |v| v[5] = 999))),
            DATA0,
            "index",
        ),
        (
            "frame_index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("frame_index", |v| v[2] = 7))),
            DATA0,
            "frame_index",
        ),
        (
            "episode rows interleaved",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("episode_index", |v| v[3] = 1))),
            DATA0,
            "episode_index",
        ),
        (
            "task_index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("task_index", |v| v[1] = 9))),
            DATA0,
            "task_index",
        ),
        (
            "task_index of another task",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("task_index", |v| v[1] = 1))),
            DATA0,
            "task_index",
        ),
        (
            "timestamp",
            Box::new(|r| {
                rewrite(r, DATA0, false, |b| {
                    let c = b
                        .column_by_name("timestamp")
                        .unwrap()
                        .as_any()
                        .downcast_ref::<Float32Array>()
                        .unwrap();
                    let mut v = c.values().to_vec();
                    v[4] += 0.5;
                    replace(b, "timestamp", Arc::new(Float32Array::from(v)))
                })
            }),
            DATA0,
            "timestamp",
        ),
        (
            "expert latency NaN",
            Box::new(|r| {
                rewrite(r, DATA0, false, |b| {
                    let c = b
                        .column_by_name("expert_latency_s")
                        .unwrap()
                        .as_any()
                        .downcast_ref::<Float32Array>()
                        .unwrap();
                    let mut v = c.values().to_vec();
                    v[1] = f32::NAN;
                    replace(b, "expert_latency_s", Arc::new(Float32Array::from(v)))
                })
            }),
            DATA0,
            "expert_latency_s",
        ),
        (
            "image bytes",
            Box::new(|r| {
                rewrite(r, DATA0, false, |b| {
                    let s = b
                        .column_by_name("observation.images.main")
                        .unwrap()
                        .as_any()
                        .downcast_ref::<StructArray>()
                        .unwrap()
                        .clone();
                    let (fields, mut cols, nulls) = s.into_parts();
                    let bytes = cols[0].as_any().downcast_ref::<BinaryArray>().unwrap();
                    let v: Vec<Vec<u8>> = (0..bytes.len())
                        .map(|i| {
                            if i == 2 {
                                b"garbage".to_vec()
                            } else {
                                bytes.value(i).to_vec()
                            }
                        })
                        .collect();
                    cols[0] = Arc::new(BinaryArray::from_iter_values(v));
                    replace(
                        b,
                        "observation.images.main",
                        Arc::new(StructArray::new(fields, cols, nulls)),
                    )
                })
            }),
            DATA0,
            "observation.images.main",
        ),
        (
            "no huggingface footer",
            Box::new(|r| rewrite(r, DATA0, true, |b| b)),
            DATA0,
            "huggingface",
        ),
        (
            "episodes out of order",
            Box::new(|r| {
                rewrite(r, EPS0, false, |b| {
                    let idx = arrow_array::UInt32Array::from(vec![1, 0]);
                    let cols = b
                        .columns()
                        .iter()
                        .map(|c| arrow_select::take::take(c.as_ref(), &idx, None).unwrap())
                        .collect();
                    RecordBatch::try_new(b.schema(), cols).unwrap()
                })
            }),
            EPS0,
            "episode_index",
        ),
        (
            "dataset_from_index",
            Box::new(|r| rewrite(r, EPS0, false, edit_i64("dataset_from_index", |v| v[1] = 7))),
            EPS0,
            "dataset_from_index",
        ),
        (
            "content hash",
            Box::new(|r| {
                rewrite(r, EPS0, false, |b| {
                    replace(
                        b,
                        "collab/content_hash",
                        Arc::new(StringArray::from(vec!["zz", "ab"])),
                    )
                })
            }),
            EPS0,
            "collab/content_hash",
        ),
        (
            "expert_steps",
            Box::new(|r| {
                rewrite(
                    r,
                    EPS0,
                    false,
                    edit_i64("collab/expert_steps", |v| v[0] += 1),
                )
            }),
            EPS0,
            "collab/expert_steps",
        ),
        (
            "missing episode stats column",
            Box::new(|r| {
                rewrite(r, EPS0, false, |b| {
                    let i = b.schema().index_of("stats/action/q50").unwrap();
                    let mut b = b;
                    b.remove_column(i);
                    b
                })
            }),
            EPS0,
            "stats/action/q50",
        ),
        (
            "stats key missing",
            Box::new(|r| {
                edit_json(r, "meta/stats.json", |v| {
                    v["action"].as_object_mut().unwrap().remove("q50");
                })
            }),
            "meta/stats.json",
            "action.q50",
        ),
        (
            "stats feature missing",
            Box::new(|r| {
                edit_json(r, "meta/stats.json", |v| {
                    v.as_object_mut().unwrap().remove("actor");
                })
            }),
            "meta/stats.json",
            "actor",
        ),
        (
            "stats count stale",
            Box::new(|r| {
                edit_json(r, "meta/stats.json", |v| {
                    v["index"]["count"] = serde_json::json!([3])
                })
            }),
            "meta/stats.json",
            "index.count",
        ),
        (
            "orphan data file",
            Box::new(|r| {
                std::fs::copy(r.join(DATA0), r.join("data/chunk-000/file-007.parquet")).unwrap();
            }),
            "data/chunk-000/file-007.parquet",
            "<file>",
        ),
        (
            "missing data file",
            Box::new(|r| std::fs::remove_file(r.join("data/chunk-000/file-001.parquet")).unwrap()),
            "meta/episodes/chunk-000/file-001.parquet",
            "data/file_index",
        ),
    ];
    let mut seen = HashMap::new();
    for (i, (name, corrupt, file, field)) in cases.iter().enumerate() {
        let copy = dir.path().join(format!("case-{i}"));
        copy_tree(&root, &copy);
        corrupt(&copy);
        let v = validate(&copy);
        expect(name, &v, file, field);
        for x in &v {
            assert!(
                !x.reason.is_empty() && !x.file.is_empty() && !x.field.is_empty(),
                "{name}: {x:?}"
            );
        }
        seen.insert(*name, v.len());
    }
    eprintln!("violations per case: {seen:?}");
}
