//! Reads datasets written by LeRobot's own writer (`LeRobotDataset.create / add_frame /
//! save_episode / finalize`), validates them, and recomputes their per-episode stats.
//!
//! Needs such datasets, so it runs only when `COLLAB_LEROBOT_DATASETS` names them
//! (colon-separated directories); otherwise it passes without checking anything.

use collab_curate::stats::{feature_stats, ColumnData};
use collab_curate::{validate, CameraFrame, CameraStorage, DatasetReader};

#[test]
fn reads_and_validates_lerobot_written_datasets() {
    let Some(dirs) = std::env::var_os("COLLAB_LEROBOT_DATASETS") else {
        eprintln!("COLLAB_LEROBOT_DATASETS not set: skipped");
        return;
    };
    for dir in std::env::split_paths(&dirs) {
        let v = validate(&dir);
        assert!(v.is_empty(), "{}: {:#?}", dir.display(), v);
        let r = DatasetReader::open(&dir).unwrap();
        let info = r.info();
        assert_eq!(r.episodes().len() as u64, info.total_episodes);
        assert_eq!(r.tasks().len() as u64, info.total_tasks);
        let mut expected_index = 0i64;
        for rec in r.episodes() {
            assert!(
                rec.collab.is_none(),
                "LeRobot's writer has no collab/* columns"
            );
            let f = r.frames(rec.episode_index).unwrap();
            assert_eq!(f.len() as i64, rec.length);
            assert_eq!(
                f.index,
                (expected_index..expected_index + rec.length).collect::<Vec<_>>()
            );
            expected_index += rec.length;
            assert!(f.actor.is_none());
            let stored = r.episode_stats(rec.episode_index).unwrap();
            for (key, feat) in info.features.iter() {
                if !feat.has_stats() || feat.is_video() {
                    continue;
                }
                let col = r.feature_column(rec.episode_index, key);
                let frames: Vec<Vec<u8>>;
                let ts: Vec<f64>;
                let ints: Vec<i64>;
                let bools: Vec<bool>;
                let col = if feat.is_image() {
                    None
                } else {
                    Some(col.unwrap())
                };
                let data = match (feat.dtype.as_str(), &col) {
                    ("image", _) => {
                        frames = (0..rec.length)
                            .map(
                                |i| match r.camera_frame(rec.episode_index, i, key).unwrap() {
                                    CameraFrame::Encoded { bytes, .. } => bytes,
                                    other => panic!("{other:?}"),
                                },
                            )
                            .collect();
                        ColumnData::Images(&frames)
                    }
                    // LeRobot's buffer holds timestamps as float64 frame_index / fps.
                    _ if key == "timestamp" => {
                        ts = f
                            .frame_index
                            .iter()
                            .map(|i| *i as f64 / info.fps as f64)
                            .collect();
                        ColumnData::F64 {
                            values: &ts,
                            dim: 1,
                        }
                    }
                    ("int64", Some(c)) => {
                        ints = c.values.iter().map(|v| *v as i64).collect();
                        ColumnData::I64(&ints)
                    }
                    ("bool", Some(c)) => {
                        bools = c.values.iter().map(|v| *v != 0.0).collect();
                        ColumnData::Bool(&bools)
                    }
                    ("float32", Some(c)) => ColumnData::F32 {
                        values: &c.values,
                        dim: c.dim,
                    },
                    (d, _) => panic!("{key}: dtype {d} not covered"),
                };
                let ours = feature_stats(data, key).unwrap();
                let theirs = stored
                    .get(key)
                    .unwrap_or_else(|| panic!("{key}: no stored stats"));
                assert_eq!(ours.count, theirs.count, "{key} count");
                for s in [
                    "min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99",
                ] {
                    assert_eq!(
                        ours.stat(s),
                        theirs.stat(s),
                        "{}: episode {} {key}.{s}",
                        dir.display(),
                        rec.episode_index
                    );
                }
            }
            for cam in r.cameras() {
                match (
                    cam.storage,
                    r.camera_frame(rec.episode_index, rec.length - 1, &cam.name)
                        .unwrap(),
                ) {
                    (CameraStorage::Image, CameraFrame::Encoded { bytes, .. }) => {
                        let img = image::load_from_memory(&bytes).unwrap();
                        assert_eq!(
                            (img.height() as usize, img.width() as usize),
                            (cam.shape[0], cam.shape[1])
                        );
                        let png = r.camera_frame_png(rec.episode_index, 0, &cam.key).unwrap();
                        assert!(png.starts_with(b"\x89PNG"));
                    }
                    (CameraStorage::Video, CameraFrame::Video { path, timestamp_s }) => {
                        assert!(path.is_file(), "{}", path.display());
                        assert!(timestamp_s >= 0.0);
                        assert!(r.camera_frame_png(rec.episode_index, 0, &cam.key).is_err());
                    }
                    (s, f) => panic!("{s:?} camera gave {f:?}"),
                }
            }
        }
        eprintln!(
            "{}: ok ({} episodes, {} frames)",
            dir.display(),
            info.total_episodes,
            info.total_frames
        );
    }
}
