//! The per-frame columns of `data/` files, built from an [`Episode`], and the checks an
//! episode must pass before any of it is written.

use std::io::Cursor;
use std::sync::Arc;

use arrow_array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_buffer::{Buffer, OffsetBuffer};
use arrow_schema::{DataType, SchemaRef};
use collab_ingest::{Actor, Episode, ImageFormat};

use crate::error::{CurateError, Result};
use crate::features::{self, image_struct_fields, Features};
use crate::stats::{self, ColumnData, Stats};

/// The dataset's fps for an episode: LeRobot's info.json holds an integer.
pub fn episode_fps(ep: &Episode) -> Result<u32> {
    let fps = ep.meta.fps;
    if !(fps.is_finite()
        && fps >= 1.0
        && (fps - fps.round()).abs() < 1e-9
        && fps <= u32::MAX as f64)
    {
        return Err(CurateError::episode(
            &ep.uid,
            "meta.fps",
            format!("{fps} is not a positive whole number (LeRobot's info.json `fps` is an int)"),
        ));
    }
    Ok(fps.round() as u32)
}

/// The task string of an episode: its instruction, else its task name.
pub fn episode_task(ep: &Episode) -> String {
    if ep.meta.instruction.trim().is_empty() {
        ep.meta.task.clone()
    } else {
        ep.meta.instruction.clone()
    }
}

/// Checks that an episode is internally consistent and its frames are what its meta says
/// (reads each image's header, not its pixels).
pub fn check_episode(ep: &Episode) -> Result<()> {
    let n = ep.len();
    let bad = |field: &str, reason: String| Err(CurateError::episode(&ep.uid, field, reason));
    if n == 0 {
        return bad("actors", "the episode has no steps".into());
    }
    let m = &ep.meta;
    let checks: [(&str, usize, usize); 6] = [
        ("timestamps", ep.timestamps.len(), n),
        ("states", ep.states.len(), n * m.state_dim),
        ("actions", ep.actions.len(), n * m.action_dim),
        ("expert_latency_s", ep.expert_latency_s.len(), n),
        ("rewards", ep.rewards.len(), n),
        ("success", ep.success.len(), n),
    ];
    for (field, got, want) in checks {
        if got != want {
            return bad(
                field,
                format!("has {got} values, expected {want} ({n} steps)"),
            );
        }
    }
    if m.state_dim == 0 {
        return bad("meta.state_dim", "must be at least 1".into());
    }
    if m.action_dim == 0 {
        return bad("meta.action_dim", "must be at least 1".into());
    }
    episode_fps(ep)?;
    if let Some(i) = ep.timestamps.iter().position(|t| !t.is_finite()) {
        return bad(
            "timestamps",
            format!("step {i}: {} is not finite", ep.timestamps[i]),
        );
    }
    for (i, l) in ep.expert_latency_s.iter().enumerate() {
        if !l.is_finite() || *l < 0.0 {
            return bad(
                "expert_latency_s",
                format!("step {i}: {l} is not a finite value >= 0"),
            );
        }
    }
    if ep.cameras.len() != m.cameras.len() {
        return bad(
            "cameras",
            format!(
                "{} camera streams, meta.cameras lists {}",
                ep.cameras.len(),
                m.cameras.len()
            ),
        );
    }
    for spec in &m.cameras {
        let field = format!("cameras.{}", spec.name);
        let Some(cam) = ep.cameras.get(&spec.name) else {
            return bad(&field, "listed in meta.cameras but has no frames".into());
        };
        if cam.frames.len() != n {
            return bad(
                &field,
                format!("has {} frames, expected {n}", cam.frames.len()),
            );
        }
        for (i, bytes) in cam.frames.iter().enumerate() {
            check_frame(bytes, spec.width, spec.height, spec.format)
                .map_err(|reason| CurateError::episode(&ep.uid, format!("{field}[{i}]"), reason))?;
        }
    }
    Ok(())
}

/// A frame must be a PNG/JPEG of the declared size with 8-bit RGB pixels (what the
/// `image` feature's shape `[H, W, 3]` promises LeRobot).
pub fn check_frame(
    bytes: &[u8],
    width: u32,
    height: u32,
    format: ImageFormat,
) -> std::result::Result<(), String> {
    let is_png = bytes.starts_with(b"\x89PNG\r\n\x1a\n");
    let is_jpeg = bytes.starts_with(&[0xFF, 0xD8, 0xFF]);
    match format {
        ImageFormat::Png if !is_png => return Err("not a PNG file (bad signature)".into()),
        ImageFormat::Jpeg if !is_jpeg => return Err("not a JPEG file (bad signature)".into()),
        _ => {}
    }
    let fmt = if is_png {
        image::ImageFormat::Png
    } else {
        image::ImageFormat::Jpeg
    };
    let reader = image::ImageReader::with_format(Cursor::new(bytes), fmt);
    let dec = reader
        .into_decoder()
        .map_err(|e| format!("unreadable header: {e}"))?;
    use image::ImageDecoder;
    let (w, h) = dec.dimensions();
    if (w, h) != (width, height) {
        return Err(format!("is {w}x{h}, the camera spec says {width}x{height}"));
    }
    if dec.color_type() != image::ColorType::Rgb8 {
        return Err(format!(
            "has pixel type {:?}, expected 8-bit RGB",
            dec.color_type()
        ));
    }
    Ok(())
}

/// A vector column: `fixed_size_list<float>[dim]`, or a plain float column for `dim` 1 (LeRobot
/// stores shape-[1] features as scalars).
fn f32_list(values: &[f32], dim: usize) -> ArrayRef {
    if dim == 1 {
        return Arc::new(Float32Array::from(values.to_vec()));
    }
    let field = Arc::new(arrow_schema::Field::new("element", DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        field,
        dim as i32,
        Arc::new(Float32Array::from(values.to_vec())),
        None,
    ))
}

fn image_column(frames: &[Vec<u8>], format: ImageFormat) -> ArrayRef {
    let total: usize = frames.iter().map(Vec::len).sum();
    let mut data = Vec::with_capacity(total);
    for f in frames {
        data.extend_from_slice(f);
    }
    let offsets = OffsetBuffer::<i32>::from_lengths(frames.iter().map(Vec::len));
    let bytes = BinaryArray::new(offsets, Buffer::from_vec(data), None);
    let ext = match format {
        ImageFormat::Png => "png",
        ImageFormat::Jpeg => "jpg",
    };
    // HF's embed_storage keeps the file's base name; ours names the frame.
    let paths =
        StringArray::from_iter_values((0..frames.len()).map(|i| format!("frame-{i:06}.{ext}")));
    Arc::new(StructArray::new(
        image_struct_fields(),
        vec![Arc::new(bytes) as ArrayRef, Arc::new(paths)],
        None,
    ))
}

/// Where an episode goes: its positional index, first global row and task.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Placement {
    pub episode_index: i64,
    pub start_index: i64,
    pub task_index: i64,
    pub fps: u32,
}

/// The `data/` rows of one episode, one column per (non-video) feature, in schema order.
pub(crate) fn data_batch(
    features: &Features,
    schema: SchemaRef,
    ep: &Episode,
    at: Placement,
) -> Result<RecordBatch> {
    let n = ep.len();
    let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
    for field in schema.fields() {
        let key = field.name().as_str();
        let col: ArrayRef = match key {
            features::OBS_STATE => f32_list(&ep.states, ep.meta.state_dim),
            features::ACTION => f32_list(&ep.actions, ep.meta.action_dim),
            features::REWARD => Arc::new(Float32Array::from(ep.rewards.clone())),
            features::DONE => Arc::new(BooleanArray::from_iter((0..n).map(|i| Some(i + 1 == n)))),
            features::SUCCESS => Arc::new(BooleanArray::from(ep.success.clone())),
            features::ACTOR => Arc::new(Int64Array::from_iter_values(
                ep.actors.iter().map(|a| a.code()),
            )),
            features::INTERVENTION => Arc::new(BooleanArray::from_iter(
                ep.actors.iter().map(|a| Some(*a == Actor::Expert)),
            )),
            features::EXPERT_LATENCY => Arc::new(Float32Array::from(ep.expert_latency_s.clone())),
            features::RECORDED_TIMESTAMP => Arc::new(Float64Array::from(ep.timestamps.clone())),
            features::TIMESTAMP => Arc::new(Float32Array::from_iter_values(
                (0..n).map(|i| (i as f64 / at.fps as f64) as f32),
            )),
            features::FRAME_INDEX => Arc::new(Int64Array::from_iter_values(0..n as i64)),
            features::EPISODE_INDEX => Arc::new(Int64Array::from_iter_values(std::iter::repeat_n(
                at.episode_index,
                n,
            ))),
            features::INDEX => Arc::new(Int64Array::from_iter_values(
                at.start_index..at.start_index + n as i64,
            )),
            features::TASK_INDEX => Arc::new(Int64Array::from_iter_values(std::iter::repeat_n(
                at.task_index,
                n,
            ))),
            k => {
                let cam = k
                    .strip_prefix(features::IMAGE_PREFIX)
                    .and_then(|c| ep.cameras.get(c));
                match (cam, features.get(k)) {
                    (Some(cam), Some(f)) if f.is_image() => {
                        image_column(&cam.frames, cam.spec.format)
                    }
                    _ => {
                        return Err(CurateError::episode(
                            &ep.uid,
                            k,
                            "the dataset has this feature but the episode has no data for it",
                        ))
                    }
                }
            }
        };
        cols.push(col);
    }
    RecordBatch::try_new(schema, cols)
        .map_err(|e| CurateError::episode(&ep.uid, "<columns>", e.to_string()))
}

/// One episode's stats of every feature, as LeRobot's `compute_episode_stats` computes them
/// from its episode buffer (timestamps there are float64 `frame_index / fps`).
/// `threads` is how many threads may decode image frames.
pub(crate) fn episode_stats(
    features: &Features,
    ep: &Episode,
    at: Placement,
    threads: usize,
) -> Result<Stats> {
    let n = ep.len();
    let done: Vec<bool> = (0..n).map(|i| i + 1 == n).collect();
    let actor: Vec<i64> = ep.actors.iter().map(|a| a.code()).collect();
    let intervention: Vec<bool> = ep.actors.iter().map(|a| *a == Actor::Expert).collect();
    let ts: Vec<f64> = (0..n).map(|i| i as f64 / at.fps as f64).collect();
    let frame_index: Vec<i64> = (0..n as i64).collect();
    let episode_index = vec![at.episode_index; n];
    let index: Vec<i64> = (at.start_index..at.start_index + n as i64).collect();
    let task_index = vec![at.task_index; n];
    let mut out = Vec::new();
    for (key, f) in features.iter() {
        if !f.has_stats() {
            continue;
        }
        let data = match key {
            features::OBS_STATE => ColumnData::F32 {
                values: &ep.states,
                dim: ep.meta.state_dim,
            },
            features::ACTION => ColumnData::F32 {
                values: &ep.actions,
                dim: ep.meta.action_dim,
            },
            features::REWARD => ColumnData::F32 {
                values: &ep.rewards,
                dim: 1,
            },
            features::DONE => ColumnData::Bool(&done),
            features::SUCCESS => ColumnData::Bool(&ep.success),
            features::ACTOR => ColumnData::I64(&actor),
            features::INTERVENTION => ColumnData::Bool(&intervention),
            features::EXPERT_LATENCY => ColumnData::F32 {
                values: &ep.expert_latency_s,
                dim: 1,
            },
            features::RECORDED_TIMESTAMP => ColumnData::F64 {
                values: &ep.timestamps,
                dim: 1,
            },
            features::TIMESTAMP => ColumnData::F64 {
                values: &ts,
                dim: 1,
            },
            features::FRAME_INDEX => ColumnData::I64(&frame_index),
            features::EPISODE_INDEX => ColumnData::I64(&episode_index),
            features::INDEX => ColumnData::I64(&index),
            features::TASK_INDEX => ColumnData::I64(&task_index),
            k => match k
                .strip_prefix(features::IMAGE_PREFIX)
                .and_then(|c| ep.cameras.get(c))
            {
                Some(cam) => {
                    let what = format!("episode `{}` {key}", ep.uid);
                    out.push((
                        key.to_string(),
                        stats::image_stats_threads(&cam.frames, &what, threads)?,
                    ));
                    continue;
                }
                None => {
                    return Err(CurateError::episode(
                        &ep.uid,
                        k,
                        "no data for this feature's stats",
                    ));
                }
            },
        };
        out.push((
            key.to_string(),
            stats::feature_stats(data, &format!("episode `{}` {key}", ep.uid))?,
        ));
    }
    Ok(Stats(out))
}

/// The stats of the features whose values depend on where an episode lands
/// (`episode_index`, `index`, `task_index`): what changes when a staged append is rebased.
pub(crate) fn placement_stats(
    features: &Features,
    ep: &Episode,
    at: Placement,
) -> Result<Vec<(String, stats::FeatureStats)>> {
    let n = ep.len();
    let episode_index = vec![at.episode_index; n];
    let index: Vec<i64> = (at.start_index..at.start_index + n as i64).collect();
    let task_index = vec![at.task_index; n];
    let mut out = Vec::new();
    for (key, data) in [
        (features::EPISODE_INDEX, &episode_index),
        (features::INDEX, &index),
        (features::TASK_INDEX, &task_index),
    ] {
        if features.get(key).is_some_and(|f| f.has_stats()) {
            out.push((
                key.to_string(),
                stats::feature_stats(
                    ColumnData::I64(data),
                    &format!("episode `{}` {key}", ep.uid),
                )?,
            ));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::writer::{Dataset, DatasetSpec};
    use collab_ingest::{EpisodeMeta, RecordingWriter, StepInput, WriterOptions};

    fn png(seed: u8) -> Vec<u8> {
        let img = image::RgbImage::from_fn(4, 3, |x, y| image::Rgb([x as u8 * 9, y as u8, seed]));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    /// A recording of one episode whose steps carry the given recorded times (with jitter,
    /// as a real robot's would), read back by the ingest reader.
    fn recorded_episode(times: &[f64]) -> Episode {
        let meta = EpisodeMeta {
            expert_kind: String::new(),
            schedule: "policy-only".into(),
            ..EpisodeMeta::example(2, 2, 4, 3)
        };
        let mut w = RecordingWriter::new(
            Cursor::new(Vec::new()),
            "rec.mcap",
            WriterOptions::default(),
        )
        .unwrap();
        w.start_episode(&meta).unwrap();
        for (k, t) in times.iter().enumerate() {
            let img = png(k as u8);
            w.step(&StepInput {
                timestamp_s: *t,
                observation_state: &[k as f32, 1.0],
                action: &[0.5, -0.5],
                actor: Actor::Policy,
                expert_kind: "",
                expert_latency_s: 0.0,
                reward: 0.0,
                success: false,
                images: &[&img],
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(false, "max_steps").unwrap();
        let bytes = w.finish().unwrap().into_inner();
        let rec =
            collab_ingest::read_recording_bytes(std::path::Path::new("rec.mcap"), &bytes).unwrap();
        rec.episodes.into_iter().next().unwrap()
    }

    #[test]
    fn the_recorded_step_time_survives_next_to_lerobots_timestamp() {
        // Jittered times, and one far from 0 (seconds of a long session), kept to the bit.
        let times = [
            0.0,
            0.1031,
            0.19875,
            0.30000000000000004,
            1234.5678901234567,
        ];
        let ep = recorded_episode(&times);
        assert_eq!(ep.timestamps, times);
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("ds");
        let spec = DatasetSpec::for_episode(&ep).unwrap();
        let f = spec.features.get(features::RECORDED_TIMESTAMP).unwrap();
        assert_eq!(
            (f.dtype.as_str(), f.shape.as_slice()),
            ("float64", &[1][..])
        );
        let mut ds = Dataset::create(&root, "local/t", &spec).unwrap();
        ds.append(std::slice::from_ref(&ep)).unwrap();

        let batches = crate::parquet_io::read_columns(
            &root,
            "data/chunk-000/file-000.parquet",
            Some(&[features::RECORDED_TIMESTAMP, features::TIMESTAMP]),
            None,
        )
        .unwrap();
        let mut recorded = Vec::new();
        let mut lerobot = Vec::new();
        for b in &batches {
            let r = b.column_by_name(features::RECORDED_TIMESTAMP).unwrap();
            let r = r.as_any().downcast_ref::<Float64Array>().unwrap();
            recorded.extend(r.values().iter().copied());
            let t = b.column_by_name(features::TIMESTAMP).unwrap();
            let t = t.as_any().downcast_ref::<Float32Array>().unwrap();
            lerobot.extend(t.values().iter().copied());
        }
        assert_eq!(
            recorded, times,
            "recorded_timestamp_s is the recorded time, exactly"
        );
        let want: Vec<f32> = (0..times.len()).map(|i| (i as f64 / 10.0) as f32).collect();
        assert_eq!(lerobot, want, "timestamp stays frame_index / fps");

        // info.json declares it, the stats cover it, and the dataset is valid.
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(root.join("meta/info.json")).unwrap()).unwrap();
        assert_eq!(
            info["features"][features::RECORDED_TIMESTAMP]["dtype"],
            "float64"
        );
        let stats: serde_json::Value =
            serde_json::from_slice(&std::fs::read(root.join("meta/stats.json")).unwrap()).unwrap();
        assert_eq!(
            stats[features::RECORDED_TIMESTAMP]["max"],
            serde_json::json!([1234.5678901234567])
        );
        let violations = crate::validate(&root);
        assert!(violations.is_empty(), "{violations:?}");
    }

    #[test]
    fn non_finite_recorded_times_are_refused() {
        let mut ep = recorded_episode(&[0.0, 0.1]);
        ep.timestamps[1] = f64::NAN;
        let err = check_episode(&ep).unwrap_err();
        assert!(err.to_string().contains("timestamps"), "{err}");
        assert!(
            err.to_string().contains("step 1: NaN is not finite"),
            "{err}"
        );
    }
}
