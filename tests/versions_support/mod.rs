//! Shared by the versions_* tests: small recordings written with the Rust recorder, the real
//! `collab-data` binary, and the checks every crash/concurrency test ends with.
#![allow(dead_code)]

use collab_curate::versions::{self, FileKind};
use collab_curate::{validate, DatasetReader};
use collab_ingest::{Actor, EpisodeMeta, RecordingWriter, StepInput, WriterOptions};
use std::collections::{BTreeSet, HashSet};
use std::path::Path;
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_collab-data");
const PNG: &[u8] = include_bytes!("../../ingest/tests/fixtures/python-frame-0-0.png"); // 16x12

fn meta(task: &str) -> EpisodeMeta {
    EpisodeMeta {
        task: task.into(),
        instruction: format!("do {task}"),
        source: "test/versions".into(),
        policy: "tiny@1".into(),
        success: true,
        ..EpisodeMeta::example(4, 2, 16, 12)
    }
}

/// Writes a recording `recording_uid` with one episode per `(uid, steps)`; returns the
/// identity keys (`recording_uid/episode_uid`) it holds.
pub fn write_recording(
    path: &Path,
    recording_uid: &str,
    episodes: &[(&str, usize)],
) -> Vec<String> {
    let opts = WriterOptions {
        recording_uid: Some(recording_uid.into()),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, opts).unwrap();
    for (n, (uid, steps)) in episodes.iter().enumerate() {
        w.start_episode_with_uid(uid, &meta(if n % 2 == 0 { "reach-v3" } else { "push-v3" }))
            .unwrap();
        for k in 0..*steps {
            let state: Vec<f32> = (0..4).map(|i| (k * 10 + i) as f32).collect();
            let actor = if k % 4 == 3 {
                Actor::Expert
            } else {
                Actor::Policy
            };
            let images: [&[u8]; 1] = [PNG];
            w.step(&StepInput {
                timestamp_s: k as f64 / 10.0,
                observation_state: &state,
                action: &[0.5, -0.5],
                actor,
                expert_kind: if actor == Actor::Expert {
                    "scripted"
                } else {
                    ""
                },
                expert_latency_s: if actor == Actor::Expert { 0.1 } else { 0.0 },
                reward: k as f32,
                success: k + 1 == *steps,
                images: &images,
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(true, "success").unwrap();
    }
    w.finish().unwrap();
    episodes
        .iter()
        .map(|(uid, _)| format!("{recording_uid}/{uid}"))
        .collect()
}

pub fn ingest_cmd(dataset: &Path, recordings: &[&Path]) -> Command {
    let mut c = Command::new(BIN);
    c.arg("ingest")
        .args(recordings)
        .arg("--dataset")
        .arg(dataset)
        .args(["--quiet", "--no-quarantine", "--json"]);
    c.env_remove("COLLAB_FAULT")
        .env_remove("COLLAB_CHECKPOINT_INTERVAL");
    c
}

pub fn run(mut c: Command) -> Output {
    c.output().unwrap()
}

pub fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// What a dataset holds, after it has been checked.
#[derive(Debug)]
pub struct Checked {
    pub head: u64,
    /// Identity keys at HEAD, in episode_index order.
    pub keys: Vec<String>,
}

/// The files LeRobot would load: `data/*/*.parquet` and `meta/episodes/*/*.parquet`.
pub fn lerobot_visible(root: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for dir in ["data", "meta/episodes"] {
        let Ok(chunks) = std::fs::read_dir(root.join(dir)) else {
            continue;
        };
        for c in chunks.flatten() {
            for f in std::fs::read_dir(c.path()).unwrap().flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                if name.ends_with(".parquet") {
                    out.insert(format!("{dir}/{}/{name}", c.file_name().to_string_lossy()));
                }
            }
        }
    }
    out
}

/// What the live path shows is exactly one version's files (whatever a crash left).
pub fn assert_one_version_visible(root: &Path) {
    let layout = collab_curate::Layout::resolve(root).unwrap();
    let Some(shown) = layout.live_version() else {
        return;
    };
    let snap = versions::open_log(root).unwrap().snapshot(shown).unwrap();
    let files: BTreeSet<String> = snap
        .files
        .iter()
        .filter(|f| f.kind != FileKind::Video)
        .map(|f| f.path.clone())
        .collect();
    assert_eq!(
        lerobot_visible(root),
        files,
        "the live path shows a mix of versions"
    );
}

/// Checks the dataset end to end: the live path shows one version; readers see HEAD without
/// writing; after `repair` (what the next writer does first) every version opens and is a
/// prefix of the next with every episode whole and once, HEAD passes `validate` and `verify`,
/// and LeRobot would see exactly HEAD's files.
pub fn check(root: &Path) -> Checked {
    assert_one_version_visible(root);
    let head_v = DatasetReader::open(root).unwrap().version();
    let rep = collab_curate::repair(root, &Default::default()).unwrap();
    assert!(
        rep.found.is_empty() && rep.unrepaired.is_empty(),
        "a crash is not damage: {rep:#?}"
    );
    let head_reader = DatasetReader::open(root).unwrap();
    assert_eq!(
        head_reader.version(),
        head_v,
        "repair changed what readers see"
    );
    let head = head_reader.version().expect("a versioned dataset");
    let log = versions::open_log(root).unwrap();
    let mut prev: Vec<String> = Vec::new();
    for v in 0..=head {
        let r = DatasetReader::open_version(root, v).unwrap();
        let keys: Vec<String> = r
            .episodes()
            .unwrap()
            .iter()
            .map(|e| {
                let c = e.collab.as_ref().unwrap();
                format!("{}/{}", c.recording_uid, c.episode_uid)
            })
            .collect();
        assert_eq!(
            keys.iter().collect::<HashSet<_>>().len(),
            keys.len(),
            "version {v}: an episode twice: {keys:?}"
        );
        assert_eq!(
            &keys[..prev.len()],
            &prev[..],
            "version {v} is not an extension of version {}",
            v.saturating_sub(1)
        );
        let mut frames = 0i64;
        for (i, e) in r.episodes().unwrap().iter().enumerate() {
            assert_eq!(
                e.episode_index, i as i64,
                "version {v}: episode_index is positional"
            );
            assert_eq!(e.dataset_from_index, frames);
            let f = r.frames(e.episode_index).unwrap();
            assert_eq!(
                f.len() as i64,
                e.length,
                "version {v}: episode {i} is partial"
            );
            assert_eq!(f.index, (frames..frames + e.length).collect::<Vec<_>>());
            frames += e.length;
        }
        assert_eq!(frames as u64, r.info().total_frames, "version {v}");
        assert_eq!(
            r.episodes().unwrap().len() as u64,
            r.info().total_episodes,
            "version {v}"
        );
        let c = log.get(v).unwrap();
        if v > 0 {
            assert_eq!(c.parent, Some(v - 1), "linear history");
        }
        prev = keys;
    }
    let violations = validate(root);
    assert!(violations.is_empty(), "{violations:#?}");
    let report = collab_curate::verify(root).unwrap();
    assert!(report.ok(), "{:#?}", report.problems);
    let snap = log.snapshot(head).unwrap();
    let committed: BTreeSet<String> = snap
        .files
        .iter()
        .filter(|f| f.kind != FileKind::Video)
        .map(|f| f.path.clone())
        .collect();
    assert_eq!(
        lerobot_visible(root),
        committed,
        "LeRobot would load exactly HEAD's files"
    );
    Checked { head, keys: prev }
}
