//! The ingest pipeline through its public API: dataset-stage rejections are quarantined like
//! any other and the rest still ingests; large runs become several commits of whole
//! recordings; a retry reports added vs already present honestly; progress and cancellation.

use collab_curate::pipeline::{
    self, Event, Observer, QuarantinePolicy, Report, Selection, Settings, Stage, Status,
};
use collab_curate::DatasetReader;
use serde_json::Value;
use std::path::{Path, PathBuf};

#[path = "../../tests/support/recordings.rs"]
mod recordings;
use recordings::{write, write_bare_episode as write_raw_start, Spec};

/// A recording uid for a file name (uids are [A-Za-z0-9_-]).
fn uid_of(file: &str) -> String {
    format!("rec-{}", file.trim_end_matches(".mcap"))
}

fn settings() -> Settings {
    Settings {
        tool: "pipeline-test".into(),
        ..Settings::default()
    }
}

fn ingest(ds: &Path, inputs: &[PathBuf], s: &Settings) -> Report {
    pipeline::ingest(ds, inputs, s, &mut pipeline::Silent).unwrap()
}

/// (recording uid, episode uid) of every episode in the dataset, in episode order.
fn keys(ds: &Path) -> Vec<(String, String)> {
    let r = DatasetReader::open(ds).unwrap();
    r.episodes()
        .unwrap()
        .iter()
        .map(|e| {
            let c = e.collab.as_ref().unwrap();
            (c.recording_uid.clone(), c.episode_uid.clone())
        })
        .collect()
}

fn reason(q: &Path, name: &str) -> Value {
    serde_json::from_slice(&std::fs::read(q.join(format!("{name}.reason.json"))).unwrap()).unwrap()
}

fn row<'a>(r: &'a Report, file: &str) -> &'a pipeline::RecordingReport {
    r.recordings
        .iter()
        .find(|x| x.path.file_name().unwrap() == file)
        .unwrap()
}

#[test]
fn recordings_the_dataset_refuses_are_rejected_located_and_quarantined_and_the_others_ingest() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let first = dir.path().join("first.mcap");
    write(&first, "rec-first", &Spec::default());
    let r = ingest(&ds, std::slice::from_ref(&first), &settings());
    assert_eq!(
        (r.exit_code(), r.version, r.episodes_added),
        (0, Some(1), 2)
    );
    let before = keys(&ds);

    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    let d = Spec::default();
    // (file, what is different, the feature or field the error names, text it contains)
    let cases: Vec<(&str, Spec, &str, &str)> = vec![
        (
            "b-state.mcap",
            Spec {
                state_dim: 5,
                ..d.clone()
            },
            "observation.state",
            "`observation.state` shape [4] (dataset) vs [5] (episode)",
        ),
        (
            "c-action.mcap",
            Spec {
                action_dim: 3,
                ..d.clone()
            },
            "action",
            "`action` shape [2] (dataset) vs [3] (episode)",
        ),
        (
            "d-cameras.mcap",
            Spec {
                cameras: vec![("main", 16, 12), ("wrist", 16, 12)],
                ..d.clone()
            },
            "observation.images.wrist",
            "`observation.images.wrist` not in the dataset",
        ),
        (
            "e-shape.mcap",
            Spec {
                cameras: vec![("main", 6, 4)],
                ..d.clone()
            },
            "observation.images.main",
            "`observation.images.main` shape [12, 16, 3] (dataset) vs [4, 6, 3] (episode)",
        ),
        (
            "f-fps.mcap",
            Spec {
                fps: 20.0,
                ..d.clone()
            },
            "fps",
            "fps 10 (dataset) vs 20 (episode)",
        ),
    ];
    write(&inbox.join("a-good.mcap"), "rec-good", &d);
    for (file, spec, _, _) in &cases {
        write(&inbox.join(file), &uid_of(file), spec);
    }
    write(
        &inbox.join("g-good.mcap"),
        "rec-good-2",
        &Spec {
            episodes: 1,
            ..d.clone()
        },
    );
    // Refused by the reader itself: an episode with no steps, an fps that is not a whole number.
    write_raw_start(&inbox.join("h-zero-steps.mcap"), "rec-zero", 10.0, 0);
    write_raw_start(&inbox.join("i-fractional-fps.mcap"), "rec-frac", 7.5, 0);

    let r = ingest(&ds, std::slice::from_ref(&inbox), &settings());
    assert_eq!(r.exit_code(), 1, "{r:#?}");
    assert!(r.failure.is_none());
    assert_eq!(
        (r.version, r.commits.len(), r.episodes_added),
        (Some(2), 1, 3)
    );
    assert_eq!(row(&r, "a-good.mcap").status, Status::Ingested);
    assert_eq!(row(&r, "g-good.mcap").status, Status::Ingested);
    let q = pipeline::default_quarantine_dir(&ds);
    for (file, _, field, text) in &cases {
        let x = row(&r, file);
        let path = inbox.join(file);
        assert_eq!(
            (x.status, x.stage, x.episodes_added),
            (Status::Rejected, Some(Stage::Dataset), 0),
            "{file}"
        );
        assert_eq!(
            x.error_kind.as_deref(),
            Some("incompatible_episode"),
            "{file}"
        );
        assert_eq!(
            x.dataset_error_kind.as_deref(),
            Some("feature_mismatch"),
            "{file}"
        );
        let loc = x.location.as_ref().unwrap();
        let episode = format!("{}-ep0", uid_of(file));
        assert_eq!(loc.episode.as_deref(), Some(episode.as_str()), "{file}");
        assert_eq!(loc.channel.as_deref(), Some("/collab/episode"), "{file}");
        assert_eq!(loc.field.as_deref(), Some(*field), "{file}");
        let msg = x.error.as_deref().unwrap();
        let head = format!(
            "{}: channel /collab/episode, episode {episode}: episode does not fit the dataset",
            path.display()
        );
        assert!(
            msg.starts_with(&head) && msg.contains(text),
            "{file}: {msg}"
        );
        // Quarantined like a malformed recording, with the same located reason.
        assert_eq!(
            x.quarantined.as_deref(),
            Some(q.join(file).as_path()),
            "{file}"
        );
        assert!(!path.exists() && q.join(file).exists(), "{file}");
        let why = reason(&q, file);
        assert_eq!(why["kind"], "incompatible_episode", "{file}");
        assert_eq!(why["message"], msg, "{file}");
        assert_eq!(why["episode"], episode.as_str(), "{file}");
        assert_eq!(why["channel"], "/collab/episode", "{file}");
        assert_eq!(why["tool"], "pipeline-test", "{file}");
        assert_eq!(why["original_path"], path.to_str().unwrap(), "{file}");
    }
    for (file, kind, text) in [
        ("h-zero-steps.mcap", "empty_episode", "episode has no steps"),
        (
            "i-fractional-fps.mcap",
            "bad_fps",
            "fps is 7.5, must be a whole number",
        ),
    ] {
        let x = row(&r, file);
        assert_eq!(
            (x.status, x.stage, x.error_kind.as_deref()),
            (Status::Rejected, Some(Stage::Read), Some(kind)),
            "{file}"
        );
        let msg = x.error.as_deref().unwrap();
        assert!(
            msg.starts_with(&format!("{}: ", inbox.join(file).display())) && msg.contains(text),
            "{file}: {msg}"
        );
        assert!(
            x.location
                .as_ref()
                .unwrap()
                .episode
                .as_deref()
                .is_some_and(|e| e.ends_with("-ep0")),
            "{file}"
        );
        assert_eq!(reason(&q, file)["kind"], kind);
        assert_eq!(reason(&q, file)["message"], msg);
    }
    // The good ones are in, nothing else is.
    let mut want = before;
    want.extend(
        [
            ("rec-good", "rec-good-ep0"),
            ("rec-good", "rec-good-ep1"),
            ("rec-good-2", "rec-good-2-ep0"),
        ]
        .map(|(a, b)| (a.to_string(), b.to_string())),
    );
    assert_eq!(keys(&ds), want);
    assert!(
        collab_curate::validate(&ds).is_empty(),
        "{:?}",
        collab_curate::validate(&ds)
    );
    assert_eq!(
        std::fs::read_dir(&inbox).unwrap().count(),
        2,
        "only the two good recordings are left"
    );
}

#[test]
fn a_new_dataset_takes_the_first_accepted_recordings_spec_and_refuses_others() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("new");
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    std::fs::write(inbox.join("a-junk.mcap"), b"junk").unwrap();
    write(&inbox.join("b-good.mcap"), "rec-b", &Spec::default());
    write(
        &inbox.join("c-state.mcap"),
        "rec-c",
        &Spec {
            state_dim: 7,
            ..Spec::default()
        },
    );
    write(
        &inbox.join("d-good.mcap"),
        "rec-d",
        &Spec {
            episodes: 1,
            ..Spec::default()
        },
    );
    let s = Settings {
        repo_id: Some("test/new".into()),
        ..settings()
    };
    let r = ingest(&ds, std::slice::from_ref(&inbox), &s);
    assert_eq!(r.exit_code(), 1);
    let st: Vec<_> = r.recordings.iter().map(|x| x.status).collect();
    assert_eq!(
        st,
        [
            Status::Rejected,
            Status::Ingested,
            Status::Rejected,
            Status::Ingested
        ]
    );
    assert_eq!(r.recordings[0].stage, Some(Stage::Read));
    assert_eq!(r.recordings[2].stage, Some(Stage::Dataset));
    assert!(r.recordings[2]
        .error
        .as_deref()
        .unwrap()
        .contains("`observation.state` shape [4] (dataset) vs [7] (episode)"));
    assert_eq!(keys(&ds).len(), 3);
    assert_eq!(
        DatasetReader::open(&ds)
            .unwrap()
            .info()
            .features
            .get("observation.state")
            .unwrap()
            .shape,
        vec![4]
    );
    // Quarantined before the dataset existed: the quarantine moved into the new store with it,
    // and the report says where the files are now.
    let q = pipeline::default_quarantine_dir(&ds);
    for x in [&r.recordings[0], &r.recordings[2]] {
        let to = x.quarantined.as_deref().unwrap();
        assert!(to.starts_with(&q) && to.is_file(), "{}", to.display());
    }
    assert_eq!(r.quarantine.as_deref(), Some(q.as_path()));
}

#[test]
fn a_retry_that_creates_the_dataset_follows_the_quarantine_into_its_store() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    // Everything rejected: no dataset, only its quarantine.
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    for i in 0..4 {
        std::fs::write(inbox.join(format!("r{i}.mcap")), b"junk").unwrap();
    }
    assert_eq!(
        ingest(&ds, std::slice::from_ref(&inbox), &settings()).exit_code(),
        1
    );
    let before = pipeline::default_quarantine_dir(&ds);
    // Fixed in place, then retried in several commits: the first creates the dataset (and moves
    // its quarantine), the later ones read and release entries at their new place.
    for i in 0..4 {
        write(
            &before.join(format!("r{i}.mcap")),
            &format!("rec-{i}"),
            &Spec::default(),
        );
    }
    let one =
        pipeline::decoded_bytes(&collab_ingest::read_recording(&before.join("r0.mcap")).unwrap());
    let s = Settings {
        batch_bytes: one,
        read_threads: 1,
        ..settings()
    };
    let r = pipeline::retry(&ds, Selection::All, &s, &mut pipeline::Silent).unwrap();
    assert_eq!(r.exit_code(), 0, "{r:#?}");
    assert_eq!((r.commits.len(), r.episodes_added), (4, 8));
    assert!(r
        .recordings
        .iter()
        .all(|x| x.released && x.status == Status::Ingested));
    let q = pipeline::default_quarantine_dir(&ds);
    assert_eq!(r.quarantine.as_deref(), Some(q.as_path()));
    assert!(
        std::fs::read_dir(&q).map_or(0, |d| d.count()) == 0,
        "every entry released"
    );
    assert_eq!(keys(&ds).len(), 8);
}

#[test]
fn a_re_sent_uid_with_other_content_in_the_same_batch_rejects_the_later_recording_only() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    write(&inbox.join("a.mcap"), "rec-same", &Spec::default());
    write(
        &inbox.join("b.mcap"),
        "rec-same",
        &Spec {
            action_offset: 1.0,
            ..Spec::default()
        },
    );
    write(&inbox.join("c.mcap"), "rec-other", &Spec::default());
    let r = ingest(&ds, std::slice::from_ref(&inbox), &settings());
    assert_eq!(r.exit_code(), 1, "{r:#?}");
    let b = row(&r, "b.mcap");
    assert_eq!(
        (b.status, b.stage),
        (Status::Rejected, Some(Stage::Dataset))
    );
    assert_eq!(b.dataset_error_kind.as_deref(), Some("episode_conflict"));
    assert!(
        b.error
            .as_deref()
            .unwrap()
            .contains("same uid, different content"),
        "{:?}",
        b.error
    );
    assert_eq!(
        (row(&r, "a.mcap").status, row(&r, "c.mcap").status),
        (Status::Ingested, Status::Ingested)
    );
    assert_eq!((r.commits.len(), r.episodes_added), (1, 4));
    // Sent again later (a committed uid, other content): refused the same way.
    let again = dir.path().join("again.mcap");
    write(
        &again,
        "rec-same",
        &Spec {
            action_offset: 2.0,
            ..Spec::default()
        },
    );
    let r = ingest(&ds, std::slice::from_ref(&again), &settings());
    assert_eq!(
        (r.exit_code(), r.recordings[0].dataset_error_kind.as_deref()),
        (1, Some("episode_conflict"))
    );
    assert!(pipeline::default_quarantine_dir(&ds)
        .join("again.mcap")
        .exists());
}

#[test]
fn a_run_larger_than_the_batch_budget_becomes_several_commits_of_whole_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    let spec = Spec {
        episodes: 2,
        steps: 20,
        ..Spec::default()
    };
    for i in 0..7 {
        write(
            &inbox.join(format!("r{i}.mcap")),
            &format!("rec-{i}"),
            &spec,
        );
    }
    // Two recordings per commit: the budget is reached with the second.
    let one =
        pipeline::decoded_bytes(&collab_ingest::read_recording(&inbox.join("r0.mcap")).unwrap());
    let s = Settings {
        batch_bytes: 2 * one,
        quarantine: QuarantinePolicy::Off,
        ..settings()
    };
    let mut events = Vec::new();
    let r = pipeline::ingest(&ds, std::slice::from_ref(&inbox), &s, &mut |e: &Event| {
        events.push(e.clone())
    })
    .unwrap();
    assert_eq!(r.exit_code(), 0);
    let per_commit: Vec<usize> = r.commits.iter().map(|c| c.recordings).collect();
    assert_eq!(per_commit, [2, 2, 2, 1], "{:?}", r.commits);
    let versions: Vec<u64> = r.commits.iter().map(|c| c.version).collect();
    assert_eq!(versions, (1..=r.commits.len() as u64).collect::<Vec<_>>());
    assert_eq!(r.version, versions.last().copied());
    assert_eq!(
        r.attempts,
        r.commits.len() as u32,
        "no other writer: one attempt per commit"
    );
    assert_eq!(
        r.commits.iter().map(|c| c.episodes.unwrap()).sum::<usize>(),
        14
    );
    assert_eq!(
        r.commits.iter().map(|c| c.recordings).sum::<usize>(),
        7,
        "no recording is split across commits"
    );
    assert_eq!(
        (r.episodes_added, r.frames_added, r.total_episodes),
        (14, 280, 14)
    );
    // Every recording names the version holding it; versions only grow in input order.
    let held: Vec<u64> = r.recordings.iter().map(|x| x.version.unwrap()).collect();
    assert!(held.windows(2).all(|w| w[0] <= w[1]), "{held:?}");
    let log = collab_curate::versions::open_log(&ds).unwrap();
    for c in &r.commits {
        let commit = log.get(c.version).unwrap();
        assert_eq!(commit.episodes_added.len(), c.episodes.unwrap());
        let recs: std::collections::BTreeSet<_> = commit
            .episodes_added
            .iter()
            .map(|e| e.recording_uid.clone())
            .collect();
        assert_eq!(recs.len(), c.recordings);
    }
    // Progress: every byte read reported once, each commit announced.
    let bytes: u64 = events
        .iter()
        .filter_map(|e| {
            if let Event::Read { bytes, .. } = e {
                Some(*bytes)
            } else {
                None
            }
        })
        .sum();
    let total: u64 = (0..7)
        .map(|i| {
            std::fs::metadata(inbox.join(format!("r{i}.mcap")))
                .unwrap()
                .len()
        })
        .sum();
    assert_eq!(bytes, total);
    assert!(matches!(events[0], Event::Started { recordings: 7, bytes } if bytes == total));
    let committed = events
        .iter()
        .filter(|e| matches!(e, Event::Committed { commit: Some(_) }))
        .count();
    assert_eq!(committed, r.commits.len());
    assert_eq!(keys(&ds).len(), 14);
}

#[test]
fn a_retry_counts_episodes_already_present_as_skipped_not_added() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let good = dir.path().join("good.mcap");
    write(&good, "rec-good", &Spec::default());
    assert_eq!(
        ingest(&ds, std::slice::from_ref(&good), &settings()).exit_code(),
        0
    );
    // Three entries: a copy of what is already in the dataset, a new recording dropped in by
    // hand, one still bad.
    let q = pipeline::default_quarantine_dir(&ds);
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"junk").unwrap();
    assert_eq!(
        ingest(&ds, std::slice::from_ref(&bad), &settings()).exit_code(),
        1
    );
    std::fs::copy(&good, q.join("dup.mcap")).unwrap();
    write(
        &q.join("new.mcap"),
        "rec-new",
        &Spec {
            episodes: 1,
            ..Spec::default()
        },
    );

    let r = pipeline::retry(&ds, Selection::All, &settings(), &mut pipeline::Silent).unwrap();
    assert_eq!(r.exit_code(), 1, "one is still bad");
    let by = |n: &str| {
        r.recordings
            .iter()
            .find(|x| x.name.as_deref() == Some(n))
            .unwrap()
    };
    assert_eq!(
        (
            by("dup.mcap").status,
            by("dup.mcap").episodes,
            by("dup.mcap").episodes_added,
            by("dup.mcap").episodes_skipped
        ),
        (Status::AlreadyPresent, 2, 0, 2)
    );
    assert_eq!(
        (by("new.mcap").status, by("new.mcap").episodes_added),
        (Status::Ingested, 1)
    );
    assert_eq!(by("bad.mcap").status, Status::Rejected);
    assert_eq!(
        r.episodes_added, 1,
        "added counts what was added, not what was submitted"
    );
    assert_eq!(r.skipped.len(), 2);
    assert!(r
        .skipped
        .iter()
        .all(|s| s.path == q.join("dup.mcap") && s.recording_uid == "rec-good"));
    assert!(by("dup.mcap").released && by("new.mcap").released && !by("bad.mcap").released);
    assert!(
        !q.join("dup.mcap").exists() && !q.join("new.mcap").exists() && q.join("bad.mcap").exists()
    );
    assert_eq!(reason(&q, "bad.mcap")["checks"], 2);
    assert_eq!(r.total_episodes, 3);
    // Nothing left to add: a second retry of the bad one adds nothing and commits nothing.
    let r = pipeline::retry(
        &ds,
        Selection::Names(vec!["bad.mcap".into()]),
        &settings(),
        &mut pipeline::Silent,
    )
    .unwrap();
    assert_eq!((r.episodes_added, r.version, r.commits.len()), (0, None, 0));
    // Unknown names are refused before anything runs.
    let err = pipeline::retry(
        &ds,
        Selection::Names(vec!["nope.mcap".into()]),
        &settings(),
        &mut pipeline::Silent,
    )
    .unwrap_err();
    assert_eq!(err.kind(), "not_found");
}

#[test]
fn a_cancelled_run_commits_what_it_accepted_and_leaves_the_rest() {
    struct StopAfter(usize, usize);
    impl Observer for StopAfter {
        fn event(&mut self, e: &Event) {
            if matches!(e, Event::Recording { .. }) {
                self.1 += 1;
            }
        }
        fn cancelled(&self) -> bool {
            self.1 >= self.0
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let inbox = dir.path().join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    for f in ["a", "b", "d"] {
        write(
            &inbox.join(format!("{f}.mcap")),
            &format!("rec-{f}"),
            &Spec::default(),
        );
    }
    std::fs::write(inbox.join("c.mcap"), b"junk").unwrap();
    // The rejection of c.mcap is the first final status (accepted ones wait for their commit);
    // the run is cancelled before d is judged.
    let mut obs = StopAfter(1, 0);
    let r = pipeline::ingest(&ds, std::slice::from_ref(&inbox), &settings(), &mut obs).unwrap();
    assert_eq!(r.exit_code(), 2);
    assert_eq!(r.failure.as_ref().unwrap().kind, "cancelled");
    let st: Vec<_> = r.recordings.iter().map(|x| x.status).collect();
    assert_eq!(
        st,
        [
            Status::Ingested,
            Status::Ingested,
            Status::Rejected,
            Status::NotIngested
        ]
    );
    assert_eq!((r.version, r.episodes_added), (Some(1), 4));
    assert!(inbox.join("d.mcap").exists());
}
