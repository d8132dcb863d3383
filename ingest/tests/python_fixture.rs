//! A recording written by Python's official `mcap` writer with mcap-protobuf-support
//! descriptors and Foxglove's CompressedImage (tests/fixtures/make_python_fixture.py).

use collab_ingest::{read_recording, read_recording_bytes, Actor, ImageFormat};
use std::path::Path;

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

#[test]
fn reads_the_python_recording() {
    check_python_recording("python-recorder.mcap");
}

/// The same recording with LZ4 chunks (the other compression MCAP defines) reads the same.
#[test]
fn reads_the_python_recording_with_lz4_chunks() {
    let bytes = std::fs::read(fixture("python-recorder-lz4.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(!summary.chunk_indexes.is_empty());
    assert!(summary.chunk_indexes.iter().all(|c| c.compression == "lz4"));
    check_python_recording("python-recorder-lz4.mcap");
    let lz4 = read_recording(&fixture("python-recorder-lz4.mcap")).unwrap();
    let zstd = read_recording(&fixture("python-recorder.mcap")).unwrap();
    assert!(
        lz4.episodes == zstd.episodes,
        "LZ4 and zstd files differ in content"
    );
    assert_eq!(lz4.metadata, zstd.metadata);
}

fn check_python_recording(name: &str) {
    let rec = read_recording(&fixture(name)).unwrap();
    assert_eq!(rec.recording_uid, "5f0c1b7e2d9a4c3e8b6a1d2f3e4c5b6a");
    assert_eq!(rec.metadata["recorder"], "collab-record 0.1.0");
    assert!(rec.truncated.is_none());
    let uids: Vec<&str> = rec.episodes.iter().map(|e| e.uid.as_str()).collect();
    assert_eq!(uids, ["ep-a", "ep-b"]);
    for (e, ep) in rec.episodes.iter().enumerate() {
        let steps = [3, 2][e];
        assert_eq!(ep.len(), steps);
        assert_eq!(ep.recording_uid, rec.recording_uid);
        let m = &ep.meta;
        assert_eq!(
            (m.task.as_str(), m.fps, m.state_dim, m.action_dim),
            ("reach-v3", 80.0, 3, 2)
        );
        assert_eq!(m.policy, "tiny-vla@2");
        assert_eq!(m.state_names, ["x", "y", "z"]);
        assert_eq!(m.extra, serde_json::json!({ "seed": e }));
        assert!(m.success);
        assert_eq!(m.end_reason, "success");
        assert_eq!(m.cameras.len(), 2);
        assert_eq!(m.cameras[1].name, "wrist");
        assert_eq!(
            (m.cameras[1].width, m.cameras[1].height, m.cameras[1].format),
            (16, 12, ImageFormat::Png)
        );
        for k in 0..steps {
            assert_eq!(
                &ep.states[k * 3..k * 3 + 3],
                &[k as f32 + 0.25, -1.5, 2.0 * e as f32]
            );
            assert_eq!(&ep.actions[k * 2..k * 2 + 2], &[0.5, -(k as f32) * 0.25]);
            assert_eq!(ep.timestamps[k], k as f64 / 80.0);
            assert_eq!(
                ep.actors[k],
                if k == 1 { Actor::Expert } else { Actor::Policy }
            );
            assert_eq!(ep.expert_latency_s[k], if k == 1 { 0.125 } else { 0.0 });
            assert_eq!(ep.rewards[k], k as f32);
            assert_eq!(ep.success[k], k == steps - 1);
            for (c, name) in ["main", "wrist"].iter().enumerate() {
                let want = std::fs::read(fixture(&format!("python-frame-{k}-{c}.png"))).unwrap();
                assert_eq!(
                    ep.cameras[*name].frames[k], want,
                    "episode {e} step {k} camera {name}"
                );
            }
        }
    }
    assert_ne!(rec.episodes[0].content_hash, rec.episodes[1].content_hash);
}

#[test]
fn cut_python_recording_keeps_complete_episodes() {
    let bytes = std::fs::read(fixture("python-recorder.mcap")).unwrap();
    let full = read_recording_bytes(Path::new("py.mcap"), &bytes).unwrap();
    let mut counts = std::collections::BTreeSet::new();
    for cut in 300..bytes.len() {
        match read_recording_bytes(Path::new("py.mcap"), &bytes[..cut]) {
            Ok(rec) => {
                assert!(rec.truncated.is_some());
                for (a, b) in rec.episodes.iter().zip(&full.episodes) {
                    assert_eq!(a, b);
                }
                counts.insert(rec.episodes.len());
            }
            Err(e) => assert_eq!(e.kind(), "truncated", "cut {cut}: {e}"),
        }
    }
    assert_eq!(counts.into_iter().collect::<Vec<_>>(), [0, 1, 2]);
}
