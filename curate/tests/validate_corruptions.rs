//! `validate` finds each injected corruption, naming file and field.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, Float32Array, Int64Array, RecordBatch, StringArray,
    StructArray,
};
use collab_curate::validate::{
    check_image, decode_image, validate_with, ImageCheck, ValidateOptions,
};
use collab_curate::{validate, CameraFrame, Dataset, DatasetReader, DatasetSpec, Violation};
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

const CAMERA: &str = "observation.images.main";

/// Rewrites `rel` with the image bytes of row `row` passed through `f` (the file read and
/// written again with arrow/parquet; every other value as it was).
fn edit_image(root: &Path, rel: &str, row: usize, f: impl FnOnce(&[u8]) -> Vec<u8>) {
    rewrite(root, rel, false, |b| {
        let s = b
            .column_by_name(CAMERA)
            .unwrap()
            .as_any()
            .downcast_ref::<StructArray>()
            .unwrap()
            .clone();
        let (fields, mut cols, nulls) = s.into_parts();
        let bytes = cols[0].as_any().downcast_ref::<BinaryArray>().unwrap();
        let mut v: Vec<Vec<u8>> = (0..bytes.len()).map(|i| bytes.value(i).to_vec()).collect();
        v[row] = f(&v[row]);
        cols[0] = Arc::new(BinaryArray::from_iter_values(v));
        replace(b, CAMERA, Arc::new(StructArray::new(fields, cols, nulls)))
    })
}

/// The byte range of the data of the first IDAT chunk of a PNG.
fn idat_data(png: &[u8]) -> std::ops::Range<usize> {
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
    let mut at = 8;
    while at + 8 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
        if &png[at + 4..at + 8] == b"IDAT" {
            return at + 8..at + 8 + len;
        }
        at += 12 + len;
    }
    panic!("no IDAT chunk");
}

/// The PNG with one bit flipped in the middle of its first IDAT chunk's data.
fn flip_idat_byte(png: &[u8]) -> Vec<u8> {
    let idat = idat_data(png);
    let mut out = png.to_vec();
    out[idat.start + idat.len() / 2] ^= 0x10;
    out
}

/// Requires a violation in `file`, `field` whose reason contains `reason`.
fn expect(case: &str, v: &[Violation], file: &str, field: &str, reason: &str) {
    assert!(
        v.iter()
            .any(|x| x.file == file && x.field == field && x.reason.contains(reason)),
        "{case}: expected a violation in {file} `{field}` saying {reason:?}, got:\n{}",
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
    let cases: Vec<(&str, Corrupt, &str, &str, &str)> = vec![
        (
            "total_frames",
            Box::new(|r| edit_json(r, "meta/info.json", |v| v["total_frames"] = 20.into())),
            "meta/info.json",
            "total_frames",
            "is 20, the episodes' lengths sum to 19",
        ),
        (
            "total_episodes",
            Box::new(|r| edit_json(r, "meta/info.json", |v| v["total_episodes"] = 4.into())),
            "meta/info.json",
            "total_episodes",
            "is 4, meta/episodes has 3 rows",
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
            "is \"v2.1\", expected \"v3.0\"",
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
            "the feature (float64 [4]) needs FixedSizeList(4 x Float64",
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
            "column not declared in info.json features",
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
            "row 0 has task_index 1: rows must be sorted by task_index",
        ),
        (
            "tasks without pandas metadata",
            Box::new(|r| rewrite(r, "meta/tasks.parquet", true, |b| b)),
            "meta/tasks.parquet",
            "pandas",
            "no pandas metadata",
        ),
        (
            "actor out of range",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("actor", |v| v[3] = 2))),
            DATA0,
            "actor",
            "row 3: Some(2) is not 0 (policy) or 1 (expert)",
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
            "row 0: intervention true but actor Some(0)",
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
            "episode 0: is 2, its frames have 3 with actor == 1",
        ),
        (
            "index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("index", |v| v[5] = 999))),
            DATA0,
            "index",
            "row 5: index is Some(999), expected the global row number 5",
        ),
        (
            "frame_index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("frame_index", |v| v[2] = 7))),
            DATA0,
            "frame_index",
            "row 2 (episode 0): frame_index Some(7), expected 2",
        ),
        (
            "episode rows interleaved",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("episode_index", |v| v[3] = 1))),
            DATA0,
            "episode_index",
            "episode 0: rows are not contiguous",
        ),
        (
            "task_index",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("task_index", |v| v[1] = 9))),
            DATA0,
            "task_index",
            "row 1: task_index Some(9) is not a row of tasks.parquet",
        ),
        (
            "task_index of another task",
            Box::new(|r| rewrite(r, DATA0, false, edit_i64("task_index", |v| v[1] = 1))),
            DATA0,
            "task_index",
            "row 1 (episode 0): task \"task b\" is not among the episode's tasks",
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
            "row 4 (episode 0): 0.55",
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
            "row 1: Some(NaN) is not a finite value >= 0",
        ),
        (
            "image bytes",
            Box::new(|r| edit_image(r, DATA0, 2, |_| b"garbage".to_vec())),
            DATA0,
            "observation.images.main",
            "episode 0 frame 2 (row 2): image not a PNG or JPEG file",
        ),
        (
            "image truncated",
            Box::new(|r| edit_image(r, DATA0, 10, |png| png[..png.len() / 2].to_vec())),
            DATA0,
            "observation.images.main",
            "episode 1 frame 2 (row 10): image does not decode",
        ),
        (
            "no huggingface footer",
            Box::new(|r| rewrite(r, DATA0, true, |b| b)),
            DATA0,
            "huggingface",
            "no HuggingFace features in the footer metadata",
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
            "row 0 has episode_index 1: rows must be ordered 0..n",
        ),
        (
            "dataset_from_index",
            Box::new(|r| rewrite(r, EPS0, false, edit_i64("dataset_from_index", |v| v[1] = 7))),
            EPS0,
            "dataset_from_index",
            "episode 1: is 7, expected 8 (previous dataset_to_index)",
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
            "episode 0: \"zz\" is not 64 lowercase hex digits",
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
            "episode 0: is 3, its frames have 2 with actor == 1",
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
            "per-episode stats column missing",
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
            "missing",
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
            "no stats for this feature",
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
            "is 3, the dataset has 19 frames",
        ),
        (
            "orphan data file",
            Box::new(|r| {
                std::fs::copy(r.join(DATA0), r.join("data/chunk-000/file-007.parquet")).unwrap();
            }),
            "data/chunk-000/file-007.parquet",
            "<file>",
            "not referenced by any episode",
        ),
        (
            "missing data file",
            Box::new(|r| std::fs::remove_file(r.join("data/chunk-000/file-001.parquet")).unwrap()),
            "meta/episodes/chunk-000/file-001.parquet",
            "data/file_index",
            "episode 2: data file data/chunk-000/file-001.parquet does not exist",
        ),
    ];
    let mut seen = HashMap::new();
    for (i, (name, corrupt, file, field, reason)) in cases.iter().enumerate() {
        let copy = dir.path().join(format!("case-{i}"));
        copy_tree(&root, &copy);
        corrupt(&copy);
        let v = validate(&copy);
        expect(name, &v, file, field, reason);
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

/// A flipped bit inside a PNG's compressed data (LeRobot cannot load the frame): the header
/// is intact, so only decoding finds it. `validate` (which decodes) names the episode, the
/// frame and the camera; the headers-only mode is documented to miss it.
#[test]
fn flipped_idat_byte_is_found_by_decoding() {
    let dir = tempfile::tempdir().unwrap();
    let root = base(dir.path());
    let bad = dir.path().join("bad");
    copy_tree(&root, &bad);
    // Row 10 of the first data file: episode 1 (rows 8..14), frame 2.
    let reader = DatasetReader::open(&root).unwrap();
    let original = match reader.camera_frame(1, 2, CAMERA).unwrap() {
        CameraFrame::Encoded { bytes, .. } => bytes,
        other => panic!("{other:?}"),
    };
    let cam = reader.camera(CAMERA).unwrap();
    let (h, w) = (cam.shape[0] as u32, cam.shape[1] as u32);
    let flipped = flip_idat_byte(&original);
    // What the old check saw: a fine header. What a decoder sees: a checksum failure.
    assert_eq!(check_image(&flipped, w, h, ImageCheck::Header), Ok(()));
    let err = decode_image(&flipped).unwrap_err();
    assert!(err.starts_with("does not decode: "), "{err}");
    assert!(err.to_lowercase().contains("crc"), "{err}");
    assert_eq!(decode_image(&original), Ok((w, h)));

    edit_image(&bad, DATA0, 10, |png| {
        assert_eq!(png, original.as_slice(), "row 10 is episode 1 frame 2");
        flipped.clone()
    });
    match DatasetReader::open(&bad)
        .unwrap()
        .camera_frame(1, 2, CAMERA)
        .unwrap()
    {
        CameraFrame::Encoded { bytes, .. } => assert_eq!(bytes, flipped),
        other => panic!("{other:?}"),
    }

    let v = validate(&bad);
    assert_eq!(v.len(), 1, "{v:#?}");
    assert_eq!((v[0].file.as_str(), v[0].field.as_str()), (DATA0, CAMERA));
    assert!(
        v[0].reason
            .starts_with("episode 1 frame 2 (row 10): image does not decode: "),
        "{}",
        v[0]
    );
    // Decoding on one thread reports the same.
    let one = ValidateOptions {
        threads: 1,
        ..Default::default()
    };
    assert_eq!(validate_with(&bad, &one), v);
    let shallow = ValidateOptions {
        images: ImageCheck::Header,
        ..Default::default()
    };
    assert_eq!(validate_with(&bad, &shallow), vec![]);
}
