//! The pipeline's own logic against a dataset that fails on purpose (publish pending, needs
//! repair), and the bounded in-order reader.

use super::*;
use collab_ingest::{
    Actor, CameraSpec, EpisodeMeta, ImageFormat, RecordingWriter, StepInput, WriterOptions,
};
use std::sync::atomic::{AtomicUsize, Ordering};

fn png(w: u32, h: u32, seed: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 9 + seed) as u8, (y * 7) as u8, 90])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn meta(state_dim: usize) -> EpisodeMeta {
    EpisodeMeta {
        task: "reach-v3".into(),
        instruction: "reach the goal".into(),
        fps: 10.0,
        robot_type: "sawyer".into(),
        source: "test/pipeline".into(),
        policy: "tiny@1".into(),
        expert_kind: "scripted".into(),
        operator_id: String::new(),
        schedule: "fixed-interval:4".into(),
        state_dim,
        action_dim: 2,
        cameras: vec![CameraSpec {
            name: "main".into(),
            width: 8,
            height: 6,
            format: ImageFormat::Png,
        }],
        state_names: vec![],
        extra: serde_json::json!({}),
        success: false,
        end_reason: String::new(),
    }
}

/// A recording of `episodes` episodes of `steps` steps each.
fn write(path: &Path, rec_uid: &str, state_dim: usize, episodes: usize, steps: usize) {
    let opts = WriterOptions {
        recording_uid: Some(rec_uid.into()),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, opts).unwrap();
    let m = meta(state_dim);
    for e in 0..episodes {
        w.start_episode_with_uid(&format!("{rec_uid}-ep{e}"), &m)
            .unwrap();
        for k in 0..steps {
            let state: Vec<f32> = (0..state_dim).map(|i| (k * 10 + i) as f32).collect();
            let img = png(8, 6, (e * 31 + k) as u32);
            let images: [&[u8]; 1] = [&img];
            w.step(&StepInput {
                timestamp_s: k as f64 / 10.0,
                observation_state: &state,
                action: &[0.5, -0.5],
                actor: if k % 4 == 3 {
                    Actor::Expert
                } else {
                    Actor::Policy
                },
                expert_kind: if k % 4 == 3 { "scripted" } else { "" },
                expert_latency_s: 0.0,
                reward: 0.0,
                success: false,
                images: &images,
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(false, "timeout").unwrap();
    }
    w.finish().unwrap();
}

/// The real dataset, but the append fails after (or instead of) doing its work.
struct Failing {
    inner: DatasetSink,
    mode: &'static str,
}

impl Sink for Failing {
    fn check(&mut self, episodes: &[Episode]) -> Result<()> {
        self.inner.check(episodes)
    }

    fn append(
        &mut self,
        episodes: &[Episode],
        imports: &[serde_json::Value],
    ) -> Result<AppendReport> {
        match self.mode {
            "publish" => {
                let rep = self.inner.append(episodes, imports)?;
                Err(CurateError::PublishPending {
                    version: rep.version.unwrap(),
                    source: Box::new(CurateError::io(
                        "data/chunk-000",
                        "link",
                        std::io::Error::other("No space left on device"),
                    )),
                })
            }
            _ => Err(CurateError::NeedsRepair {
                path: "_collab/log/00000000000000000003.json".into(),
                reason: "HEAD names version 3 but its commit is missing".into(),
                repair: "collab-data repair ds".into(),
            }),
        }
    }

    fn totals(&self) -> (u64, u64) {
        self.inner.totals()
    }
}

fn run_failing(dir: &Path, mode: &'static str) -> (Report, PathBuf, Vec<Event>) {
    let ds = dir.join("ds");
    let inbox = dir.join("inbox");
    std::fs::create_dir(&inbox).unwrap();
    write(&inbox.join("a.mcap"), "rec-a", 4, 2, 3);
    write(&inbox.join("b.mcap"), "rec-b", 4, 1, 2);
    std::fs::write(inbox.join("c.mcap"), b"not mcap").unwrap();
    let req = Request {
        dataset: ds.clone(),
        inputs: Inputs::Paths(vec![inbox.clone()]),
        settings: Settings::default(),
    };
    let q = req.settings.quarantine.folder(&ds);
    let items = expand_inputs(std::slice::from_ref(&inbox), None)
        .unwrap()
        .into_iter()
        .map(|p| (p, None))
        .collect();
    let sink = Failing {
        inner: DatasetSink::open(&ds, &req.settings).unwrap(),
        mode,
    };
    let mut events = Vec::new();
    let mut obs = |e: &Event| events.push(e.clone());
    let report = run_with(&req, q, items, Ok(sink), &mut obs);
    (report, inbox, events)
}

#[test]
fn a_commit_that_lands_but_does_not_publish_is_reported_as_committed_and_pending() {
    let dir = tempfile::tempdir().unwrap();
    let (r, inbox, events) = run_failing(dir.path(), "publish");
    assert_eq!(r.exit_code(), 2);
    let f = r.failure.as_ref().unwrap();
    assert_eq!((f.kind.as_str(), f.version), ("publish_pending", Some(1)));
    assert!(
        f.message.contains("version 1 is committed") && f.message.contains("No space left"),
        "{}",
        f.message
    );
    assert_eq!(
        f.repair.as_deref(),
        Some(format!("collab-data repair {}", dir.path().join("ds").display()).as_str())
    );
    assert_eq!(
        r.version,
        Some(1),
        "the committed version is reported, not 'nothing happened'"
    );
    assert_eq!(r.commits.len(), 1);
    assert!(!r.commits[0].published && r.commits[0].version == 1 && r.commits[0].recordings == 2);
    let st: Vec<Status> = r.recordings.iter().map(|x| x.status).collect();
    assert_eq!(
        st,
        [
            Status::PublishPending,
            Status::PublishPending,
            Status::Rejected
        ]
    );
    assert!(r.recordings[..2].iter().all(|x| x.version == Some(1)));
    // The bad one is quarantined as usual; the committed ones stay where they were.
    assert!(
        inbox.join("a.mcap").exists()
            && inbox.join("b.mcap").exists()
            && !inbox.join("c.mcap").exists()
    );
    let serialized = serde_json::to_value(&r).unwrap();
    assert_eq!(serialized["failure"]["kind"], "publish_pending");
    assert_eq!(serialized["failure"]["version"], 1);
    assert_eq!(serialized["commits"][0]["published"], false);
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::Stopped { failure } if failure.kind == "publish_pending")));
}

#[test]
fn a_dataset_that_needs_repair_stops_the_run_and_quarantines_nothing_good() {
    let dir = tempfile::tempdir().unwrap();
    let (r, inbox, _) = run_failing(dir.path(), "repair");
    assert_eq!(r.exit_code(), 2);
    let f = r.failure.as_ref().unwrap();
    assert_eq!(f.kind, "needs_repair");
    assert_eq!(f.repair.as_deref(), Some("collab-data repair ds"));
    assert!(f.message.contains("its commit is missing"), "{}", f.message);
    assert_eq!((r.version, r.commits.len(), r.episodes_added), (None, 0, 0));
    let st: Vec<Status> = r.recordings.iter().map(|x| x.status).collect();
    assert_eq!(
        st,
        [Status::NotIngested, Status::NotIngested, Status::Rejected]
    );
    assert!(r.recordings[..2]
        .iter()
        .all(|x| x.quarantined.is_none() && x.error.is_none()));
    assert!(inbox.join("a.mcap").exists() && inbox.join("b.mcap").exists());
}

#[test]
fn a_dataset_that_cannot_be_opened_stops_the_run_before_anything_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    std::fs::create_dir(&ds).unwrap();
    std::fs::write(ds.join("notes.txt"), b"not a dataset").unwrap();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"junk").unwrap();
    let r = ingest(
        &ds,
        std::slice::from_ref(&bad),
        &Settings::default(),
        &mut Silent,
    )
    .unwrap();
    assert_eq!(r.exit_code(), 2);
    assert!(r.failure.is_some());
    assert_eq!(r.recordings[0].status, Status::NotIngested);
    assert!(
        bad.exists(),
        "nothing is quarantined when the run cannot proceed"
    );
}

#[test]
fn the_reader_delivers_in_order_with_a_small_read_ahead_and_stops_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for i in 0..12 {
        let p = dir.path().join(format!("{i:02}.mcap"));
        write(&p, &format!("rec-{i}"), 3, 1 + i % 3, 2 + i % 4);
        paths.push(p);
    }
    let sizes: Vec<u64> = paths
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().len())
        .collect();
    let reader = |i: usize| collab_ingest::read_recording(&paths[i]);
    for (threads, ahead) in [(1, u64::MAX), (4, 1), (8, 20_000)] {
        let (mut order, mut read) = (Vec::new(), 0);
        read::read_in_order(&sizes, reader, threads, ahead, |d| {
            match d {
                read::Delivery::Read { .. } => read += 1,
                read::Delivery::Ready { index, result } => {
                    assert_eq!(result.unwrap().recording_uid, format!("rec-{index}"));
                    order.push(index);
                }
            }
            ControlFlow::Continue(())
        });
        assert_eq!(
            order,
            (0..12).collect::<Vec<_>>(),
            "threads {threads}, read-ahead {ahead}"
        );
        assert_eq!(read, 12);
    }
    let ready = AtomicUsize::new(0);
    read::read_in_order(&sizes, reader, 4, 1, |d| match d {
        read::Delivery::Ready { index, .. } => {
            ready.fetch_add(1, Ordering::Relaxed);
            if index == 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        }
        _ => ControlFlow::Continue(()),
    });
    assert_eq!(ready.load(Ordering::Relaxed), 3);
}

#[test]
fn settings_and_reports_round_trip_through_json() {
    let s = Settings {
        batch_bytes: 1 << 20,
        quarantine: QuarantinePolicy::Folder("/q".into()),
        ..Settings::default()
    };
    let back: Settings = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back, s);
    let partial: Settings = serde_json::from_str(r#"{"batch_bytes": 5}"#).unwrap();
    assert_eq!(
        (partial.batch_bytes, partial.quarantine),
        (5, QuarantinePolicy::Dataset)
    );
    let dir = tempfile::tempdir().unwrap();
    let (r, _, _) = run_failing(dir.path(), "publish");
    let back: Report = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
    assert_eq!(back, r);
}
