//! Datasets written by LeRobot's own writer (`LeRobotDataset.create / add_frame /
//! save_episode / finalize`), made in this run with the project's venv
//! (`tests/fixtures/make_lerobot_datasets.py`): they validate, read back value for value and
//! pixel for pixel, and our stats of their frames equal the ones LeRobot stored (per episode
//! in meta/episodes, aggregated in meta/stats.json), bit for bit. And the frozen LeRobot
//! numbers `stats.rs` is tested against (`tests/fixtures/lerobot_stats.json`) are what
//! `tests/fixtures/regen_lerobot_stats.py` prints with the installed LeRobot.
//!
//! Needs `.venv` (`scripts/setup.sh` makes it); without it these tests fail, they do not skip.

use std::path::{Path, PathBuf};
use std::process::Command;

use collab_curate::stats::{aggregate, feature_stats, ColumnData, FeatureStats, STAT_NAMES};
use collab_curate::validate::{validate_with, ImageCheck, ValidateOptions};
use collab_curate::{validate, CameraFrame, CameraStorage, DatasetReader, Stats};
use serde_json::Value;

fn manifest_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The project's venv Python (`<workspace>/.venv/bin/python`); panics when it is missing.
fn venv_python() -> PathBuf {
    let py = manifest_dir().join("../.venv/bin/python");
    assert!(
        py.is_file(),
        "{} is missing: these tests run LeRobot 0.6.1 from the project's venv; \
         make it with scripts/setup.sh",
        py.display()
    );
    py
}

/// Runs a fixture script with the venv's Python, offline; its stdout.
fn run_script(script: &str, args: &[&Path], home: &Path) -> Vec<u8> {
    let path = manifest_dir().join("tests/fixtures").join(script);
    let out = Command::new(venv_python())
        .arg(&path)
        .args(args)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HOME", home.join("hf"))
        .env("MPLCONFIGDIR", home.join("mpl"))
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        out.status.success(),
        "{} failed ({}):\n{}",
        path.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// `image()` in make_lerobot_datasets.py.
fn pixel(e: usize, f: usize, y: usize, x: usize, c: usize) -> u8 {
    ((e * 37 + f * 11 + y * 5 + x * 3 + c * 50 + (x * y) % 7) % 256) as u8
}

fn f32s(v: &Value) -> Vec<f32> {
    fn go(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| go(x, out)),
            x => out.push(x.as_f64().unwrap() as f32),
        }
    }
    let mut out = Vec::new();
    go(v, &mut out);
    out
}

/// Decodes `bytes` and requires exactly `want` (w x h RGB8, row-major); names the first
/// differing value.
fn assert_pixels(bytes: &[u8], w: usize, h: usize, want: &[u8], what: &str) {
    let img = image::load_from_memory(bytes)
        .unwrap_or_else(|e| panic!("{what}: does not decode: {e}"))
        .to_rgb8();
    assert_eq!(
        (img.width() as usize, img.height() as usize),
        (w, h),
        "{what}: size"
    );
    let got = img.into_raw();
    if let Some(i) = (0..want.len()).find(|&i| got[i] != want[i]) {
        let (y, x, c) = (i / 3 / w, i / 3 % w, i % 3);
        panic!(
            "{what}: pixel (y {y}, x {x}, channel {c}) is {}, LeRobot was given {}",
            got[i], want[i]
        );
    }
}

fn assert_same_stats(ours: &FeatureStats, theirs: &FeatureStats, what: &str) {
    assert_eq!(ours.count, theirs.count, "{what}: count");
    for s in STAT_NAMES {
        assert_eq!(ours.stat(s), theirs.stat(s), "{what}: {s}");
    }
}

/// Our stats of one episode, from its frames as LeRobot's episode buffer held them.
fn our_episode_stats(r: &DatasetReader, episode: i64) -> Stats {
    let info = r.info();
    let rec = r.episode(episode).unwrap().clone();
    let f = r.frames(episode).unwrap();
    let mut out = Vec::new();
    for (key, feat) in info.features.iter() {
        if !feat.has_stats() {
            continue;
        }
        assert!(!feat.is_video(), "{key}: the fixtures have no videos");
        let frames: Vec<Vec<u8>>;
        let ts: Vec<f64>;
        let ints: Vec<i64>;
        let bools: Vec<bool>;
        let col;
        let data = if feat.is_image() {
            frames = (0..rec.length)
                .map(|i| match r.camera_frame(episode, i, key).unwrap() {
                    CameraFrame::Encoded { bytes, .. } => bytes,
                    other => panic!("{key}: {other:?}"),
                })
                .collect();
            ColumnData::Images(&frames)
        } else if key == "timestamp" {
            // LeRobot's buffer holds timestamps as float64 frame_index / fps.
            ts = f
                .frame_index
                .iter()
                .map(|i| *i as f64 / info.fps as f64)
                .collect();
            ColumnData::F64 {
                values: &ts,
                dim: 1,
            }
        } else {
            col = r.feature_column(episode, key).unwrap();
            match feat.dtype.as_str() {
                "int64" => {
                    ints = col.values.iter().map(|v| *v as i64).collect();
                    ColumnData::I64(&ints)
                }
                "bool" => {
                    bools = col.values.iter().map(|v| *v != 0.0).collect();
                    ColumnData::Bool(&bools)
                }
                "float32" => ColumnData::F32 {
                    values: &col.values,
                    dim: col.dim,
                },
                d => panic!("{key}: dtype {d} not covered"),
            }
        };
        out.push((key.to_string(), feature_stats(data, key).unwrap()));
    }
    Stats(out)
}

fn check_dataset(root: &Path, m: &Value) {
    let name = m["name"].as_str().unwrap();
    let v = validate(root);
    assert!(v.is_empty(), "{name}: {v:#?}");
    let shallow = ValidateOptions {
        images: ImageCheck::Header,
        ..Default::default()
    };
    let v = validate_with(root, &shallow);
    assert!(v.is_empty(), "{name} (headers only): {v:#?}");

    let r = DatasetReader::open(root).unwrap();
    let info = r.info();
    let episodes = m["episodes"].as_array().unwrap();
    assert_eq!(info.fps as u64, m["fps"].as_u64().unwrap());
    assert_eq!(
        r.episodes().unwrap().len(),
        episodes.len(),
        "{name}: episodes"
    );
    assert_eq!(info.total_episodes as usize, episodes.len());
    let frames_in: usize = episodes
        .iter()
        .map(|e| e["task"].as_array().unwrap().len())
        .sum();
    assert_eq!(info.total_frames as usize, frames_in);
    assert_eq!(r.tasks().len() as u64, info.total_tasks);

    let cameras = r.cameras();
    if m["images"].as_bool().unwrap() {
        assert_eq!(cameras.len(), 1, "{name}: {cameras:?}");
        assert_eq!(cameras[0].storage, CameraStorage::Image);
    } else {
        assert!(cameras.is_empty(), "{name}: {cameras:?}");
    }
    let (h, w) = (
        m["height"].as_u64().unwrap() as usize,
        m["width"].as_u64().unwrap() as usize,
    );

    let mut expected_index = 0i64;
    let mut ours_aggregated: Option<Stats> = None;
    for (e, want) in episodes.iter().enumerate() {
        let ei = e as i64;
        let rec = r.episode(ei).unwrap().clone();
        let tasks: Vec<String> = want["task"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_str().unwrap().to_string())
            .collect();
        let n = tasks.len();
        assert!(
            rec.collab.is_none(),
            "LeRobot's writer has no collab/* columns"
        );
        assert_eq!(rec.length as usize, n, "{name} episode {e}: length");
        let mut distinct = tasks.clone();
        distinct.sort();
        distinct.dedup();
        let mut rec_tasks = rec.tasks.clone();
        rec_tasks.sort();
        assert_eq!(rec_tasks, distinct, "{name} episode {e}: tasks");

        let f = r.frames(ei).unwrap();
        assert_eq!(f.len(), n);
        assert_eq!(
            f.index,
            (expected_index..expected_index + n as i64).collect::<Vec<_>>()
        );
        expected_index += n as i64;
        assert_eq!(f.frame_index, (0..n as i64).collect::<Vec<_>>());
        for (i, t) in f.timestamp.iter().enumerate() {
            assert_eq!(*t, (i as f64 / info.fps as f64) as f32, "timestamp {i}");
        }
        let got_tasks: Vec<&str> = f
            .task_index
            .iter()
            .map(|t| r.tasks()[*t as usize].as_str())
            .collect();
        assert_eq!(got_tasks, tasks, "{name} episode {e}: task per frame");
        let state = f.state.as_ref().expect("observation.state");
        assert_eq!(
            state.values,
            f32s(&want["state"]),
            "{name} episode {e}: state"
        );
        let action = f.action.as_ref().expect("action");
        assert_eq!(
            action.values,
            f32s(&want["action"]),
            "{name} episode {e}: action"
        );
        assert_eq!(f.reward.as_ref().unwrap(), &f32s(&want["reward"]));
        let done: Vec<bool> = want["done"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_bool().unwrap())
            .collect();
        assert_eq!(f.done.as_ref().unwrap(), &done);
        assert!(f.actor.is_none());

        // Every camera frame, decoded, is the frame LeRobot was given; the PNG export too.
        for cam in &cameras {
            for fi in 0..n {
                let want_px: Vec<u8> = (0..h)
                    .flat_map(|y| (0..w).flat_map(move |x| (0..3).map(move |c| (y, x, c))))
                    .map(|(y, x, c)| pixel(e, fi, y, x, c))
                    .collect();
                let stored = match r.camera_frame(ei, fi as i64, &cam.key).unwrap() {
                    CameraFrame::Encoded { bytes, .. } => bytes,
                    other => panic!("{other:?}"),
                };
                let what = format!("{name} episode {e} frame {fi}");
                assert_pixels(&stored, w, h, &want_px, &format!("{what}: stored"));
                let png = r.camera_frame_png(ei, fi as i64, &cam.name).unwrap();
                assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{what}: not a PNG");
                assert_pixels(&png, w, h, &want_px, &format!("{what}: exported PNG"));
            }
        }

        // Our stats of the frames = what LeRobot stored for the episode.
        let ours = our_episode_stats(&r, ei);
        let stored = r.episode_stats(ei).unwrap();
        for (key, s) in &ours.0 {
            let theirs = stored
                .get(key)
                .unwrap_or_else(|| panic!("{name} episode {e}: no stored stats for {key}"));
            assert_same_stats(s, theirs, &format!("{name} episode {e} {key}"));
        }
        assert_eq!(
            ours.keys().collect::<Vec<_>>().len(),
            stored.keys().count(),
            "{name} episode {e}: features with stats"
        );
        // LeRobotDatasetMetadata.save_episode folds each episode into the running stats.
        ours_aggregated = Some(match ours_aggregated {
            None => ours,
            Some(acc) => aggregate(&[&acc, &ours]),
        });
    }

    // ... and the fold of our per-episode stats = LeRobot's meta/stats.json.
    let theirs: Value =
        serde_json::from_slice(&std::fs::read(root.join("meta/stats.json")).unwrap()).unwrap();
    let theirs = Stats::from_json(&theirs, "meta/stats.json").unwrap();
    let ours = ours_aggregated.unwrap();
    let mut keys: Vec<&str> = ours.keys().collect();
    let mut their_keys: Vec<&str> = theirs.keys().collect();
    keys.sort();
    their_keys.sort();
    assert_eq!(keys, their_keys, "{name}: meta/stats.json features");
    for (key, s) in &ours.0 {
        assert_same_stats(
            s,
            theirs.get(key).unwrap(),
            &format!("{name} meta/stats.json {key}"),
        );
    }
    assert_eq!(
        r.stats().unwrap().as_ref(),
        Some(&theirs),
        "{name}: reader stats"
    );
    eprintln!(
        "{name}: ok ({} episodes, {} frames)",
        info.total_episodes, info.total_frames
    );
}

#[test]
fn lerobot_written_datasets_read_back_and_stats_match() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("datasets");
    run_script("make_lerobot_datasets.py", &[&out], tmp.path());
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let sets = manifest.as_array().unwrap();
    let names: Vec<&str> = sets.iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["with-images", "no-images"]);
    for m in sets {
        check_dataset(&out.join(m["name"].as_str().unwrap()), m);
    }
}

#[test]
fn frozen_lerobot_stats_match_the_installed_lerobot() {
    let tmp = tempfile::tempdir().unwrap();
    let printed = run_script("regen_lerobot_stats.py", &[], tmp.path());
    let fixture = manifest_dir().join("tests/fixtures/lerobot_stats.json");
    let frozen: Value = serde_json::from_slice(&std::fs::read(&fixture).unwrap()).unwrap();
    let now: Value = serde_json::from_slice(&printed).unwrap();
    assert!(
        now == frozen,
        "{} differs from what regen_lerobot_stats.py prints with the installed LeRobot \
         ({} vs frozen {}); regenerate it:\n  .venv/bin/python \
         curate/tests/fixtures/regen_lerobot_stats.py > curate/tests/fixtures/lerobot_stats.json",
        fixture.display(),
        now["lerobot"],
        frozen["lerobot"]
    );
}
