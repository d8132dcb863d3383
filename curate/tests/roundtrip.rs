//! Create, append twice (re-opening in between), read every value back.

mod common;

use collab_curate::{validate, CameraFrame, Dataset, DatasetReader, DatasetSpec};
use collab_ingest::{Actor, Episode};
use common::{episode, snapshot, EpisodeOpts};

fn opts(steps: usize, instruction: &str) -> EpisodeOpts {
    EpisodeOpts {
        steps,
        instruction: instruction.into(),
        ..Default::default()
    }
}

fn check_episode_frames(
    r: &DatasetReader,
    ep_index: i64,
    ep: &Episode,
    start: i64,
    task_index: i64,
) {
    let f = r.frames(ep_index).unwrap();
    let n = ep.len();
    assert_eq!(f.len(), n);
    assert_eq!(f.index, (start..start + n as i64).collect::<Vec<_>>());
    assert_eq!(f.frame_index, (0..n as i64).collect::<Vec<_>>());
    for (i, t) in f.timestamp.iter().enumerate() {
        assert_eq!(*t, (i as f64 / ep.meta.fps) as f32);
    }
    assert_eq!(f.task_index, vec![task_index; n]);
    let state = f.state.as_ref().unwrap();
    assert_eq!(state.dim, ep.meta.state_dim);
    assert_eq!(state.values, ep.states);
    let action = f.action.as_ref().unwrap();
    assert_eq!(action.dim, ep.meta.action_dim);
    assert_eq!(action.values, ep.actions);
    assert_eq!(f.reward.as_ref().unwrap(), &ep.rewards);
    assert_eq!(f.success.as_ref().unwrap(), &ep.success);
    let done: Vec<bool> = (0..n).map(|i| i + 1 == n).collect();
    assert_eq!(f.done.as_ref().unwrap(), &done);
    let actor: Vec<i64> = ep.actors.iter().map(|a| a.code()).collect();
    assert_eq!(f.actor.as_ref().unwrap(), &actor);
    let iv: Vec<bool> = ep.actors.iter().map(|a| *a == Actor::Expert).collect();
    assert_eq!(f.intervention.as_ref().unwrap(), &iv);
    assert_eq!(f.expert_latency_s.as_ref().unwrap(), &ep.expert_latency_s);
    for (name, cam) in &ep.cameras {
        for i in [0, n / 2, n - 1] {
            match r.camera_frame(ep_index, i as i64, name).unwrap() {
                CameraFrame::Encoded { bytes, format } => {
                    assert_eq!(
                        bytes, cam.frames[i],
                        "episode {ep_index} frame {i} camera {name}"
                    );
                    assert_eq!(format, Some(collab_ingest::ImageFormat::Png));
                }
                other => panic!("unexpected {other:?}"),
            }
            let png = r
                .camera_frame_png(ep_index, i as i64, &format!("observation.images.{name}"))
                .unwrap();
            assert_eq!(png, cam.frames[i]);
        }
    }
}

#[test]
fn create_append_twice_reopen_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let e0 = episode("ep-0", 1, &opts(12, "pick up the puck"));
    let e1 = episode("ep-1", 2, &opts(7, "open the drawer"));
    let e2 = episode("ep-2", 3, &opts(5, "pick up the puck"));
    let e3 = episode("ep-3", 4, &opts(9, "close the window"));

    let spec = DatasetSpec::for_episode(&e0).unwrap();
    let mut ds = Dataset::create(&root, "local/test", &spec).unwrap();
    assert_eq!(ds.info().total_episodes, 0);
    let rep = ds.append(&[e0.clone(), e1.clone()]).unwrap();
    assert_eq!(rep.frames, 19);
    assert_eq!(rep.data_files, vec!["data/chunk-000/file-000.parquet"]);
    assert_eq!(
        rep.episodes_file,
        "meta/episodes/chunk-000/file-000.parquet"
    );
    assert_eq!(rep.new_tasks, vec!["pick up the puck", "open the drawer"]);
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));

    let first = snapshot(&root);
    drop(ds);

    let mut ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.repo_id(), "local/test");
    assert_eq!(
        ds.tasks(),
        &[
            "pick up the puck".to_string(),
            "open the drawer".to_string()
        ]
    );
    let rep = ds.append(&[e2.clone(), e3.clone()]).unwrap();
    assert_eq!(rep.data_files, vec!["data/chunk-000/file-001.parquet"]);
    assert_eq!(
        rep.episodes_file,
        "meta/episodes/chunk-000/file-001.parquet"
    );
    assert_eq!(rep.new_tasks, vec!["close the window"]);
    assert_eq!(rep.total_episodes, 4);
    assert_eq!(rep.total_frames, 33);
    assert_eq!(rep.episodes[0].episode_index, 2);
    assert_eq!(rep.episodes[0].dataset_from_index, 19);
    assert_eq!(rep.episodes[1].dataset_to_index, 33);

    // Earlier immutable files are byte-identical.
    let second = snapshot(&root);
    for (path, bytes) in &first {
        let p = path.to_string_lossy();
        if p.starts_with("data/")
            || p.starts_with("meta/episodes/")
            || p.starts_with("_collab/log/0")
        {
            assert_eq!(second.get(path), Some(bytes), "{p} changed");
        }
    }
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));

    // Read everything back.
    let r = DatasetReader::open(&root).unwrap();
    let info = r.info();
    assert_eq!(info.codebase_version, "v3.0");
    assert_eq!(info.fps, 80);
    assert_eq!(info.total_episodes, 4);
    assert_eq!(info.total_frames, 33);
    assert_eq!(info.total_tasks, 3);
    assert_eq!(info.robot_type.as_deref(), Some("sawyer"));
    assert_eq!(info.splits.get("train").map(String::as_str), Some("0:4"));
    assert_eq!(
        r.tasks(),
        &["pick up the puck", "open the drawer", "close the window"]
    );
    let cams = r.cameras();
    assert_eq!(cams.len(), 1);
    assert_eq!(cams[0].key, "observation.images.main");
    assert_eq!(cams[0].shape, vec![24, 32, 3]);

    let eps = [(&e0, 0i64, 0i64), (&e1, 12, 1), (&e2, 19, 0), (&e3, 24, 2)];
    assert_eq!(r.episodes().unwrap().len(), 4);
    for (i, (ep, start, task)) in eps.iter().enumerate() {
        let rec = &r.episodes().unwrap()[i];
        assert_eq!(rec.episode_index, i as i64);
        assert_eq!(rec.length, ep.len() as i64);
        assert_eq!(rec.dataset_from_index, *start);
        assert_eq!(rec.dataset_to_index, start + ep.len() as i64);
        assert_eq!(rec.tasks, vec![r.tasks()[*task as usize].clone()]);
        assert_eq!(rec.data_file_index, (i / 2) as i64);
        assert_eq!(rec.meta_file_index, (i / 2) as i64);
        let c = rec.collab.as_ref().unwrap();
        assert_eq!(c.episode_uid, ep.uid);
        assert_eq!(c.recording_uid, ep.recording_uid);
        assert_eq!(c.content_hash, ep.content_hash_hex());
        assert_eq!(c.task_name, ep.meta.task);
        assert_eq!(c.source, ep.meta.source);
        assert_eq!(c.robot_type, ep.meta.robot_type);
        assert_eq!(c.policy, ep.meta.policy);
        assert_eq!(c.expert_kind, ep.meta.expert_kind);
        assert_eq!(c.operator_id, ep.meta.operator_id);
        assert_eq!(c.schedule, ep.meta.schedule);
        assert_eq!(c.success, ep.meta.success);
        assert_eq!(c.expert_steps, ep.expert_steps() as i64);
        assert_eq!(c.end_reason, ep.meta.end_reason);
        assert_eq!(
            serde_json::from_str::<serde_json::Value>(&c.extra_json).unwrap(),
            ep.meta.extra
        );
        check_episode_frames(&r, i as i64, ep, *start, *task);
    }

    // Stats: dataset-level counts and extrema over every frame; image stats per channel.
    let stats = r.stats().unwrap().unwrap();
    let st = stats.get("observation.state").unwrap();
    assert_eq!(st.count, 33);
    assert_eq!(st.shape, vec![39]);
    let all: Vec<&Episode> = vec![&e0, &e1, &e2, &e3];
    for d in 0..39 {
        let vals: Vec<f32> = all
            .iter()
            .flat_map(|e| (0..e.len()).map(move |i| e.states[i * 39 + d]))
            .collect();
        let min = vals.iter().cloned().fold(f32::INFINITY, f32::min) as f64;
        let max = vals.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        let mean = vals.iter().map(|v| *v as f64).sum::<f64>() / vals.len() as f64;
        assert_eq!(st.min[d], min);
        assert_eq!(st.max[d], max);
        assert!(
            (st.mean[d] - mean).abs() < 1e-6,
            "dim {d}: {} vs {mean}",
            st.mean[d]
        );
    }
    let idx = stats.get("index").unwrap();
    assert_eq!((idx.min[0], idx.max[0], idx.count), (0.0, 32.0, 33));
    let img = stats.get("observation.images.main").unwrap();
    assert_eq!(img.shape, vec![3, 1, 1]);
    assert_eq!(img.count, 33); // short episodes: every frame is sampled
    assert!(img
        .min
        .iter()
        .zip(&img.max)
        .all(|(a, b)| 0.0 <= *a && a <= b && *b <= 1.0));
    let iv = stats.get("intervention").unwrap();
    let experts: usize = all.iter().map(|e| e.expert_steps()).sum();
    assert!((iv.mean[0] - experts as f64 / 33.0).abs() < 1e-6);
    // Per-episode stats are readable and consistent with the aggregate.
    let s2 = r.episode_stats(2).unwrap();
    assert_eq!(s2.get("frame_index").unwrap().max, vec![4.0]);
    assert_eq!(s2.get("index").unwrap().min, vec![19.0]);
    assert_eq!(s2.get("episode_index").unwrap().mean, vec![2.0]);

    // info.json as LeRobot writes it.
    let raw: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("meta/info.json")).unwrap()).unwrap();
    let keys: Vec<&str> = raw["features"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    for k in [
        "observation.state",
        "action",
        "observation.images.main",
        "timestamp",
        "index",
        "actor",
        "intervention",
        "expert_latency_s",
        "next.reward",
        "next.done",
    ] {
        assert!(keys.contains(&k), "{k} missing from info.json");
    }
    assert_eq!(raw["features"]["observation.state"]["names"][0], "s0");
    assert_eq!(
        raw["features"]["observation.images.main"]["names"],
        serde_json::json!(["height", "width", "channels"])
    );
    assert_eq!(raw["video_path"], serde_json::Value::Null);
    assert_eq!(
        raw["data_path"],
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    );
}

#[test]
fn staged_append_is_invisible_until_committed_and_refreshed() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let e0 = episode("a", 1, &opts(6, "task a"));
    let mut ds =
        Dataset::create(&root, "local/s", &DatasetSpec::for_episode(&e0).unwrap()).unwrap();
    ds.append(std::slice::from_ref(&e0)).unwrap();
    let e1 = episode("b", 2, &opts(4, "task b"));
    let staged = ds.write_files(std::slice::from_ref(&e1)).unwrap();
    assert_eq!(staged.data_files, vec!["data/chunk-000/file-001.parquet"]);
    // Staged under _collab/staging, never where LeRobot looks.
    let store = ds.store().to_path_buf();
    assert!(!root.join(&staged.data_files[0]).exists());
    assert!(!root.join(&staged.episodes_file).exists());
    assert!(store
        .join(&staged.staging)
        .join(&staged.data_files[0])
        .is_file());
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(r.info().total_episodes, 1);
    assert_eq!(r.tasks(), &["task a"]);
    // A second staging on the same base is allowed (its own folder) but only one commits.
    let other = ds.write_files(std::slice::from_ref(&e1)).unwrap();
    assert_ne!(other.staging, staged.staging);
    assert_eq!(ds.commit(&staged).unwrap(), 2);
    assert!(matches!(
        ds.commit(&other),
        Err(collab_curate::CurateError::VersionConflict { version: 2 })
    ));
    ds.discard(&other);
    assert!(!store.join(&other.staging).exists());
    // Committed, not yet moved into place: the live path still shows version 1, while a
    // reader already reads version 2 (from staging) without writing anything.
    assert!(!root.join(&staged.data_files[0]).exists());
    let before = common::snapshot(&store);
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!((r.version(), r.info().total_episodes), (Some(2), 2));
    assert_eq!(r.frames(1).unwrap().len(), 4);
    assert_eq!(
        common::snapshot(&store),
        before,
        "a reader wrote to the dataset"
    );
    ds.refresh_meta().unwrap();
    assert!(root.join(&staged.data_files[0]).is_file());
    assert!(!store.join(&staged.staging).exists());
    let r = DatasetReader::open(&root).unwrap();
    assert_eq!(r.info().total_episodes, 2);
    assert_eq!(r.version(), Some(2));
    assert_eq!(r.tasks(), &["task a", "task b"]);
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
}

#[test]
fn large_appends_split_into_several_data_files() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let o = EpisodeOpts {
        steps: 40,
        cameras: vec![("main".into(), 64, 64)],
        ..Default::default()
    };
    let eps: Vec<Episode> = (0..3).map(|i| episode(&format!("e{i}"), i, &o)).collect();
    let spec = DatasetSpec::for_episode(&eps[0]).unwrap();
    // Lower the file size limit in info.json, as LeRobot's update_chunk_settings does, in a
    // root without a log (the first append adopts it with those settings).
    let tmpl = dir.path().join("template");
    drop(Dataset::create(&tmpl, "local/big", &spec).unwrap());
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmpl.join("meta/info.json")).unwrap()).unwrap();
    info["data_files_size_in_mb"] = serde_json::json!(1);
    std::fs::create_dir_all(root.join("meta")).unwrap();
    std::fs::write(
        root.join("meta/info.json"),
        serde_json::to_vec(&info).unwrap(),
    )
    .unwrap();
    let mut ds = Dataset::open(&root).unwrap();
    let per_episode: usize = eps[0].cameras["main"].frames.iter().map(Vec::len).sum();
    let rep = ds.append(&eps).unwrap();
    let per_file = (1024 * 1024) / per_episode;
    assert!(per_file >= 1);
    assert_eq!(
        rep.data_files.len(),
        3usize.div_ceil(per_file),
        "{} bytes per episode",
        per_episode
    );
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    let r = DatasetReader::open(&root).unwrap();
    for (i, e) in eps.iter().enumerate() {
        assert_eq!(r.frames(i as i64).unwrap().state.unwrap().values, e.states);
    }
}

#[test]
fn jpeg_cameras_and_several_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let o = EpisodeOpts {
        steps: 6,
        cameras: vec![("main".into(), 32, 24), ("wrist".into(), 16, 16)],
        ..Default::default()
    };
    let mut e = episode("j", 5, &o);
    let wrist = e.cameras.get_mut("wrist").unwrap();
    wrist.spec.format = collab_ingest::ImageFormat::Jpeg;
    wrist.frames = (0..6).map(|i| common::jpeg(16, 16, i)).collect();
    e.meta.cameras[1].format = collab_ingest::ImageFormat::Jpeg;
    let mut ds = Dataset::create(&root, "local/j", &DatasetSpec::for_episode(&e).unwrap()).unwrap();
    ds.append(std::slice::from_ref(&e)).unwrap();
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    let r = DatasetReader::open(&root).unwrap();
    let names: Vec<String> = r.cameras().into_iter().map(|c| c.name).collect();
    assert_eq!(names, vec!["main", "wrist"]);
    match r.camera_frame(0, 4, "wrist").unwrap() {
        CameraFrame::Encoded { bytes, format } => {
            assert_eq!(bytes, e.cameras["wrist"].frames[4]);
            assert_eq!(format, Some(collab_ingest::ImageFormat::Jpeg));
        }
        other => panic!("{other:?}"),
    }
    // The PNG of a JPEG frame is a re-encoding of its decoded pixels.
    let png = r.camera_frame_png(0, 4, "wrist").unwrap();
    let a = image::load_from_memory(&png).unwrap().to_rgb8();
    let b = image::load_from_memory(&e.cameras["wrist"].frames[4])
        .unwrap()
        .to_rgb8();
    assert_eq!(a, b);
    assert!(r.camera_frame(0, 6, "wrist").is_err());
    assert!(r
        .camera_frame(0, 0, "nope")
        .unwrap_err()
        .to_string()
        .contains("observation.images.main"));
    let st = r.stats().unwrap().unwrap();
    assert_eq!(
        st.get("observation.images.wrist").unwrap().shape,
        vec![3, 1, 1]
    );
}

#[test]
fn one_dimensional_state_and_action_are_scalar_columns_as_in_lerobot() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let o = EpisodeOpts {
        state_dim: 1,
        action_dim: 1,
        ..opts(5, "grip")
    };
    let e = episode("one", 1, &o);
    let mut ds =
        Dataset::create(&root, "local/one", &DatasetSpec::for_episode(&e).unwrap()).unwrap();
    ds.append(std::slice::from_ref(&e)).unwrap();
    assert!(validate(&root).is_empty(), "{:#?}", validate(&root));
    let r = DatasetReader::open(&root).unwrap();
    let f = r.frames(0).unwrap();
    let state = f.state.unwrap();
    assert_eq!(state.dim, 1);
    assert_eq!(state.values, e.states);
    assert_eq!(f.action.unwrap().values, e.actions);
}
