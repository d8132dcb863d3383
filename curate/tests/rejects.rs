//! Appends that must be refused leave the dataset byte-identical.

mod common;

use collab_curate::{CurateError, Dataset, DatasetSpec};
use collab_ingest::Episode;
use common::{episode, png, snapshot, EpisodeOpts};

fn dataset(root: &std::path::Path) -> Dataset {
    let e0 = episode("base", 1, &EpisodeOpts::default());
    let mut ds = Dataset::create(root, "local/r", &DatasetSpec::for_episode(&e0).unwrap()).unwrap();
    ds.append(&[e0]).unwrap();
    ds
}

fn assert_refused(ds: &mut Dataset, eps: &[Episode], want: &str) -> CurateError {
    let before = snapshot(ds.root());
    let err = ds.append(eps).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains(want), "error {msg:?} should mention {want:?}");
    assert_eq!(
        snapshot(ds.root()),
        before,
        "dataset changed by a refused append ({msg})"
    );
    // The in-memory state did not move either: a good append still works afterwards.
    err
}

#[test]
fn feature_mismatches_are_refused_and_leave_the_dataset_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(&dir.path().join("ds"));

    let state = episode(
        "s",
        2,
        &EpisodeOpts {
            state_dim: 7,
            ..Default::default()
        },
    );
    let err = assert_refused(&mut ds, &[state], "observation.state");
    match err {
        CurateError::FeatureMismatch {
            episode,
            differences,
            ..
        } => {
            assert_eq!(episode, "s");
            assert!(
                differences
                    .iter()
                    .any(|d| d.contains("shape [39] (dataset) vs [7] (episode)")),
                "{differences:?}"
            );
        }
        other => panic!("expected FeatureMismatch, got {other:?}"),
    }

    let action = episode(
        "a",
        2,
        &EpisodeOpts {
            action_dim: 6,
            ..Default::default()
        },
    );
    assert_refused(
        &mut ds,
        &[action],
        "`action` shape [4] (dataset) vs [6] (episode)",
    );

    let cam_size = episode(
        "c",
        2,
        &EpisodeOpts {
            cameras: vec![("main".into(), 64, 64)],
            ..Default::default()
        },
    );
    assert_refused(&mut ds, &[cam_size], "observation.images.main");

    let extra_cam = episode(
        "x",
        2,
        &EpisodeOpts {
            cameras: vec![("main".into(), 32, 24), ("wrist".into(), 32, 24)],
            ..Default::default()
        },
    );
    assert_refused(
        &mut ds,
        &[extra_cam],
        "`observation.images.wrist` not in the dataset",
    );

    let no_cam = episode(
        "n",
        2,
        &EpisodeOpts {
            cameras: vec![],
            ..Default::default()
        },
    );
    assert_refused(
        &mut ds,
        &[no_cam],
        "`observation.images.main` missing from the episode",
    );

    let fps = episode(
        "f",
        2,
        &EpisodeOpts {
            fps: 30.0,
            ..Default::default()
        },
    );
    assert_refused(&mut ds, &[fps], "fps 80 (dataset) vs 30 (episode)");

    let mut names = episode("nm", 2, &EpisodeOpts::default());
    names.meta.state_names[0] = "hand_x".into();
    assert_refused(&mut ds, &[names], "names");

    // A good episode followed by a bad one: all or nothing.
    let good = episode("g", 3, &EpisodeOpts::default());
    let bad = episode(
        "b",
        4,
        &EpisodeOpts {
            state_dim: 3,
            ..Default::default()
        },
    );
    assert_refused(&mut ds, &[good.clone(), bad], "observation.state");

    // The dataset still accepts a matching episode afterwards.
    let rep = ds.append(&[good]).unwrap();
    assert_eq!(rep.episodes[0].episode_index, 1);
    assert!(collab_curate::validate(ds.root()).is_empty());
}

#[test]
fn inconsistent_episodes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset(&dir.path().join("ds"));

    let mut short_states = episode("s", 2, &EpisodeOpts::default());
    short_states.states.pop();
    assert_refused(
        &mut ds,
        &[short_states],
        "field `states`: has 389 values, expected 390",
    );

    let mut wrong_png = episode("p", 2, &EpisodeOpts::default());
    wrong_png.cameras.get_mut("main").unwrap().frames[3] = png(16, 16, 9);
    assert_refused(&mut ds, &[wrong_png], "cameras.main[3]");

    let mut not_png = episode("j", 2, &EpisodeOpts::default());
    not_png.cameras.get_mut("main").unwrap().frames[0] = common::jpeg(32, 24, 1);
    assert_refused(&mut ds, &[not_png], "not a PNG file");

    let mut few_frames = episode("ff", 2, &EpisodeOpts::default());
    few_frames.cameras.get_mut("main").unwrap().frames.pop();
    assert_refused(&mut ds, &[few_frames], "has 9 frames, expected 10");

    let mut latency = episode("l", 2, &EpisodeOpts::default());
    latency.expert_latency_s[2] = f32::NAN;
    assert_refused(&mut ds, &[latency], "expert_latency_s");

    let mut neg = episode("l2", 2, &EpisodeOpts::default());
    neg.expert_latency_s[2] = -0.5;
    assert_refused(&mut ds, &[neg], "-0.5 is not a finite value >= 0");

    let empty = episode(
        "e",
        2,
        &EpisodeOpts {
            steps: 0,
            ..Default::default()
        },
    );
    assert_refused(&mut ds, &[empty], "no steps");

    assert_refused(&mut ds, &[], "nothing to append");
}

#[test]
fn create_refuses_a_non_empty_directory() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("something"), b"x").unwrap();
    let e0 = episode("base", 1, &EpisodeOpts::default());
    let err = Dataset::create(
        dir.path(),
        "local/r",
        &DatasetSpec::for_episode(&e0).unwrap(),
    )
    .unwrap_err();
    assert!(matches!(err, CurateError::AlreadyExists { .. }), "{err:?}");
}

#[test]
fn fractional_fps_is_refused() {
    let e = episode(
        "f",
        1,
        &EpisodeOpts {
            fps: 12.5,
            ..Default::default()
        },
    );
    let err = DatasetSpec::for_episode(&e).unwrap_err();
    assert!(err.to_string().contains("meta.fps"), "{err}");
}

#[test]
fn a_dataset_from_before_the_recorded_time_column_still_accepts_new_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let e0 = episode("old", 3, &EpisodeOpts::default());
    let mut spec = DatasetSpec::for_episode(&e0).unwrap();
    spec.features
        .0
        .retain(|(k, _)| k != collab_curate::features::RECORDED_TIMESTAMP);
    let mut ds = Dataset::create(dir.path().join("ds"), "local/old", &spec).unwrap();
    let rep = ds.append(&[e0]).unwrap();
    assert_eq!(rep.episodes.len(), 1);
    assert!(!ds
        .info()
        .features
        .contains(collab_curate::features::RECORDED_TIMESTAMP));
    assert!(collab_curate::validate(ds.root()).is_empty());
    // Any other difference is still refused.
    let other = episode(
        "o",
        2,
        &EpisodeOpts {
            state_dim: 3,
            ..Default::default()
        },
    );
    assert_refused(&mut ds, &[other], "observation.state");
}
