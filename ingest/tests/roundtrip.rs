//! write -> read gives back exactly what was written.

mod common;

use collab_ingest::{
    read_recording, read_recording_bytes, Actor, ImageFormat, RecordingWriter, StepInput,
    WriterOptions,
};
use common::*;
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::io::Cursor;

#[test]
fn round_trip_file_with_two_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session.mcap");
    let options = WriterOptions {
        recording_uid: Some("rec0123456789abcdef".into()),
        created_at: Some("2026-12-01T10:00:00Z".into()),
        extra_metadata: BTreeMap::from([("site".to_string(), "lab-2".to_string())]),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(&path, options).unwrap();
    let mut m = meta(vec![
        camera("main", 64, 64, ImageFormat::Png),
        camera("wrist", 32, 24, ImageFormat::Jpeg),
    ]);
    m.state_names = (0..STATE_DIM).map(|i| format!("s{i}")).collect();
    let mut written = vec![];
    let mut sent_images: Vec<Vec<Vec<Vec<u8>>>> = vec![]; // episode, camera, step
    for (e, steps) in [7usize, 1, 12].into_iter().enumerate() {
        let uid = w.start_episode(&m).unwrap();
        let mut per_cam = vec![vec![]; 2];
        for k in 0..steps {
            let a = png(64, 64, (e * 100 + k) as u32);
            let b = image(32, 24, k as u32, ImageFormat::Jpeg);
            per_cam[0].push(a.clone());
            per_cam[1].push(b.clone());
            let actor = actor(k);
            w.step(&StepInput {
                timestamp_s: k as f64 * 0.0125,
                observation_state: &state(k),
                action: &action(k),
                actor,
                expert_kind: "keyboard",
                expert_latency_s: if actor == Actor::Expert {
                    0.5 + k as f32
                } else {
                    0.0
                },
                reward: -(k as f32),
                success: k == 5,
                images: &[&a, &b],
                log_time: None,
            })
            .unwrap();
        }
        let end = w
            .end_episode(e != 1, if e == 1 { "aborted" } else { "success" })
            .unwrap();
        assert_eq!(end.uid, uid);
        written.push(end);
        sent_images.push(per_cam);
    }
    let rec_uid = w.recording_uid().to_string();
    w.finish().unwrap();

    let rec = read_recording(&path).unwrap();
    assert_eq!(rec.path, path);
    assert_eq!(rec.recording_uid, "rec0123456789abcdef");
    assert_eq!(rec_uid, rec.recording_uid);
    assert_eq!(rec.truncated, None);
    assert_eq!(rec.metadata["schema_version"], "collab.v1");
    assert_eq!(rec.metadata["created_at"], "2026-12-01T10:00:00Z");
    assert_eq!(rec.metadata["site"], "lab-2");
    assert!(rec.metadata["recorder"].starts_with("collab-ingest"));
    assert_eq!(rec.episodes.len(), 3);
    assert_eq!(rec.frames(), 20);
    for (e, ep) in rec.episodes.iter().enumerate() {
        let steps = written[e].steps as usize;
        assert_eq!(ep.uid, written[e].uid);
        assert_eq!(ep.recording_uid, rec.recording_uid);
        assert_eq!(ep.content_hash, written[e].content_hash, "episode {e}");
        assert_eq!(ep.len(), steps);
        assert_eq!(ep.expert_steps(), written[e].expert_steps as usize);
        let mut want_meta = m.clone();
        want_meta.success = e != 1;
        want_meta.end_reason = if e == 1 { "aborted" } else { "success" }.into();
        assert_eq!(ep.meta, want_meta);
        for k in 0..steps {
            assert_eq!(ep.timestamps[k], k as f64 * 0.0125);
            assert_eq!(
                &ep.states[k * STATE_DIM..(k + 1) * STATE_DIM],
                &state(k)[..]
            );
            assert_eq!(
                &ep.actions[k * ACTION_DIM..(k + 1) * ACTION_DIM],
                &action(k)[..]
            );
            assert_eq!(ep.actors[k], actor(k));
            let lat = if actor(k) == Actor::Expert {
                0.5 + k as f32
            } else {
                0.0
            };
            assert_eq!(ep.expert_latency_s[k], lat);
            assert_eq!(ep.rewards[k], -(k as f32));
            assert_eq!(ep.success[k], k == 5);
        }
        assert_eq!(ep.cameras.len(), 2);
        assert_eq!(ep.cameras["main"].spec, m.cameras[0]);
        assert_eq!(ep.cameras["main"].frames, sent_images[e][0]);
        assert_eq!(ep.cameras["wrist"].spec, m.cameras[1]);
        assert_eq!(ep.cameras["wrist"].frames, sent_images[e][1]);
    }
    // Different content, different hashes.
    assert_ne!(rec.episodes[0].content_hash, rec.episodes[2].content_hash);
    assert_eq!(rec.episodes[0].content_hash_hex().len(), 64);
}

#[test]
fn no_camera_episodes_and_uncompressed_chunks() {
    let mut w = RecordingWriter::new(
        Cursor::new(Vec::new()),
        "mem.mcap",
        WriterOptions {
            compression: false,
            ..Default::default()
        },
    )
    .unwrap();
    let mut m = meta(vec![]);
    m.extra = serde_json::json!({});
    let ep = write_episode(&mut w, &m, 5);
    let short = write_episode(&mut w, &m, 1);
    let bytes = finish(w);
    let rec = read_recording_bytes(label(), &bytes).unwrap();
    assert_eq!(rec.episodes.len(), 2);
    assert_eq!(rec.episodes[0].uid, ep.uid);
    assert_eq!(rec.episodes[0].len(), 5);
    assert!(rec.episodes[0].cameras.is_empty());
    assert_eq!(rec.episodes[0].meta.extra, serde_json::json!({}));
    assert_eq!(rec.episodes[1].uid, short.uid);
    assert_eq!(rec.episodes[1].len(), 1);
}

#[test]
fn content_hash_follows_the_spec() {
    // Recompute the hash from the raw MCAP messages with mcap's own reader.
    let mut w = new_writer();
    let m = meta(vec![camera("main", 8, 8, ImageFormat::Png)]);
    write_episode(&mut w, &m, 3);
    let bytes = finish(w);
    let rec = read_recording_bytes(label(), &bytes).unwrap();
    let mut h = blake3::Hasher::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        h.update(msg.channel.topic.as_bytes());
        h.update(&[0]);
        h.update(&msg.log_time.to_le_bytes());
        h.update(&msg.data);
    }
    assert_eq!(rec.episodes[0].content_hash, *h.finalize().as_bytes());
}

#[test]
fn images_may_follow_their_step_at_the_same_log_time() {
    use collab_ingest::schema::{self, CompressedImage, EpisodeEvent};
    let mut w = new_writer();
    let m = meta(vec![camera("main", 8, 8, ImageFormat::Png)]);
    let uid = "e1";
    w.write_event(&start_event(uid, &m), 10).unwrap();
    for k in 0..2u32 {
        let t = 100 + k as u64;
        w.write_step_message(&raw_step(uid, k), t).unwrap();
        w.write_image_message(
            "main",
            &CompressedImage {
                data: png(8, 8, k),
                format: "png".into(),
                ..Default::default()
            },
            t,
        )
        .unwrap();
    }
    w.write_event(
        &EpisodeEvent {
            episode_uid: uid.into(),
            event: Some(schema::episode_event::Event::End(schema::EpisodeEnd {
                success: false,
                steps: 2,
                expert_steps: 0,
                reason: "success".into(),
            })),
        },
        200,
    )
    .unwrap();
    let rec = read_recording_bytes(label(), &finish(w)).unwrap();
    assert_eq!(
        rec.episodes[0].cameras["main"].frames,
        vec![png(8, 8, 0), png(8, 8, 1)]
    );
}

#[test]
fn extra_topics_are_ignored() {
    let mut w = new_writer();
    let m = meta(vec![]);
    w.start_episode(&m).unwrap();
    let diag = w.add_channel("/diagnostics", "", "", &[], "json").unwrap();
    write_steps(&mut w, &m, 2);
    w.write_to_channel(diag, 5, b"{\"cpu\": 3}").unwrap();
    w.end_episode(true, "success").unwrap();
    let rec = read_recording_bytes(label(), &finish(w)).unwrap();
    assert_eq!(rec.episodes[0].len(), 2);
}

/// state, action, expert?, latency, reward, success
type ArbStep = (Vec<f32>, Vec<f32>, bool, f32, f32, bool);

fn arb_episode() -> impl Strategy<Value = (usize, usize, Vec<ArbStep>, u8)> {
    (1usize..12, 1usize..6, 0u8..3).prop_flat_map(|(sd, ad, cams)| {
        let step = (
            prop::collection::vec(-1e6f32..1e6, sd),
            prop::collection::vec(-1.0f32..1.0, ad),
            any::<bool>(),
            0.0f32..10.0,
            -5.0f32..5.0,
            any::<bool>(),
        );
        (
            Just(sd),
            Just(ad),
            prop::collection::vec(step, 1..20),
            Just(cams),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    #[test]
    fn random_episodes_round_trip(episodes in prop::collection::vec(arb_episode(), 1..4)) {
        let mut w = new_writer();
        let mut expect = vec![];
        for (e, (sd, ad, steps, cams)) in episodes.iter().enumerate() {
            let mut m = meta((0..*cams).map(|c| camera(&format!("cam{c}"), 4 + c as u32, 3, ImageFormat::Png)).collect());
            m.state_dim = *sd;
            m.action_dim = *ad;
            m.fps = 10.0 + e as f64;
            w.start_episode(&m).unwrap();
            for (k, (s, a, expert, lat, reward, success)) in steps.iter().enumerate() {
                let imgs: Vec<Vec<u8>> = m.cameras.iter().map(|c| png(c.width, c.height, k as u32 + e as u32)).collect();
                let refs: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
                w.step(&StepInput {
                    timestamp_s: k as f64 / m.fps,
                    observation_state: s,
                    action: a,
                    actor: if *expert { Actor::Expert } else { Actor::Policy },
                    expert_kind: "bci",
                    expert_latency_s: if *expert { *lat } else { 0.0 },
                    reward: *reward,
                    success: *success,
                    images: &refs,
                    log_time: None,
                }).unwrap();
            }
            // The episode succeeds exactly when one of its steps does.
            let success = steps.iter().any(|s| s.5);
            let end = w.end_episode(success, "max_steps").unwrap();
            expect.push((m, end));
        }
        let rec = read_recording_bytes(label(), &finish(w)).unwrap();
        prop_assert_eq!(rec.episodes.len(), episodes.len());
        for (ep, ((_, _, steps, _), (m, end))) in rec.episodes.iter().zip(episodes.iter().zip(&expect)) {
            prop_assert_eq!(&ep.uid, &end.uid);
            prop_assert_eq!(ep.content_hash, end.content_hash);
            prop_assert_eq!(ep.meta.fps, m.fps);
            prop_assert_eq!(ep.meta.success, steps.iter().any(|s| s.5));
            prop_assert_eq!(ep.len(), steps.len());
            let states: Vec<f32> = steps.iter().flat_map(|s| s.0.clone()).collect();
            let actions: Vec<f32> = steps.iter().flat_map(|s| s.1.clone()).collect();
            prop_assert_eq!(&ep.states, &states);
            prop_assert_eq!(&ep.actions, &actions);
            let actors: Vec<Actor> = steps.iter().map(|s| if s.2 { Actor::Expert } else { Actor::Policy }).collect();
            prop_assert_eq!(&ep.actors, &actors);
            let lats: Vec<f32> = steps.iter().map(|s| if s.2 { s.3 } else { 0.0 }).collect();
            prop_assert_eq!(&ep.expert_latency_s, &lats);
            let rewards: Vec<f32> = steps.iter().map(|s| s.4).collect();
            prop_assert_eq!(&ep.rewards, &rewards);
            let succ: Vec<bool> = steps.iter().map(|s| s.5).collect();
            prop_assert_eq!(&ep.success, &succ);
            for c in &m.cameras {
                prop_assert_eq!(ep.cameras[&c.name].frames.len(), steps.len());
            }
        }
    }
}
