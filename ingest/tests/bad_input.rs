//! Every kind of bad input gives its own error variant, and the message names the file and,
//! where they apply, the channel, the episode and the step.

mod common;

use collab_ingest::schema::{
    self, episode_event::Event, CompressedImage, EpisodeEvent, RecordingSchema,
};
use collab_ingest::{
    read_recording, read_recording_bytes, Actor, ImageFormat, IngestError, RecordingWriter,
    StepInput, WriterOptions,
};
use common::*;
use prost::Message;
use std::io::Cursor;

/// Reads `bytes`, expects error `kind`, and checks the message has every part of `parts`.
#[track_caller]
fn expect(bytes: &[u8], kind: &str, parts: &[&str]) -> IngestError {
    let err = read_recording_bytes(label(), bytes).expect_err("the recording should be rejected");
    let msg = err.to_string();
    assert_eq!(err.kind(), kind, "wrong kind for: {msg}");
    assert!(msg.starts_with("recordings/a.mcap"), "{msg}");
    for p in parts {
        assert!(msg.contains(p), "{msg:?} lacks {p:?}");
    }
    assert!(IngestError::KINDS.contains(&err.kind()));
    err
}

fn one_cam() -> collab_ingest::EpisodeMeta {
    meta(vec![camera("main", 8, 8, ImageFormat::Png)])
}

fn good_step<'a>(k: usize, s: &'a [f32], a: &'a [f32], images: &'a [&'a [u8]]) -> StepInput<'a> {
    StepInput {
        timestamp_s: k as f64 * 0.1,
        observation_state: s,
        action: a,
        actor: Actor::Policy,
        expert_kind: "",
        expert_latency_s: 0.0,
        reward: 0.0,
        success: false,
        images,
        log_time: None,
    }
}

/// The editable part of a step.
struct S {
    state: Vec<f32>,
    action: Vec<f32>,
    timestamp_s: f64,
    actor: Actor,
    expert_kind: &'static str,
    expert_latency_s: f32,
    reward: f32,
}

/// A recording of one good step followed by a second one changed by `edit`.
fn with_second_step(edit: impl FnOnce(&mut S)) -> (Vec<u8>, String) {
    let mut w = new_writer();
    let m = one_cam();
    let uid = w.start_episode(&m).unwrap();
    let img = png(8, 8, 0);
    let (s, a) = (state(0), action(0));
    w.step(&good_step(0, &s, &a, &[&img])).unwrap();
    let mut st = S {
        state: state(1),
        action: action(1),
        timestamp_s: 0.1,
        actor: Actor::Policy,
        expert_kind: "",
        expert_latency_s: 0.0,
        reward: 0.0,
    };
    edit(&mut st);
    let images: [&[u8]; 1] = [&img];
    w.step(&StepInput {
        timestamp_s: st.timestamp_s,
        observation_state: &st.state,
        action: &st.action,
        actor: st.actor,
        expert_kind: st.expert_kind,
        expert_latency_s: st.expert_latency_s,
        reward: st.reward,
        success: false,
        images: &images,
        log_time: None,
    })
    .unwrap();
    w.end_episode(true, "success").unwrap();
    (finish(w), uid)
}

fn end_event(uid: &str, steps: u32) -> EpisodeEvent {
    EpisodeEvent {
        episode_uid: uid.into(),
        event: Some(Event::End(schema::EpisodeEnd {
            success: false,
            steps,
            expert_steps: 0,
            reason: "aborted".into(),
        })),
    }
}

fn png_msg(data: Vec<u8>) -> CompressedImage {
    CompressedImage {
        data,
        format: "png".into(),
        frame_id: "main".into(),
        ..Default::default()
    }
}

// ---------------------------------------------------------------------------------------------
// file level

#[test]
fn empty_file_directory_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let err = read_recording(&empty).unwrap_err();
    assert_eq!(err.kind(), "empty_file");
    assert!(err.to_string().contains("empty.mcap: empty file"), "{err}");

    let err = read_recording(dir.path()).unwrap_err();
    assert_eq!(err.kind(), "not_a_file");
    assert!(err.to_string().contains("directory"), "{err}");

    let err = read_recording(&dir.path().join("nope.mcap")).unwrap_err();
    assert_eq!(err.kind(), "io");
    assert!(err.to_string().contains("nope.mcap"), "{err}");
}

#[test]
fn not_mcap() {
    expect(
        b"PK\x03\x04 this is a zip file, not mcap",
        "not_mcap",
        &["bad magic"],
    );
    expect(b"\x89PNG\r\n", "not_mcap", &["bad magic"]);
    expect(b"x", "not_mcap", &[]);
}

#[test]
fn cut_inside_the_magic_or_header_is_truncated() {
    let bytes = finish(new_writer());
    for cut in [3usize, 8, 12] {
        expect(&bytes[..cut], "truncated", &["metadata record"]);
    }
}

#[test]
fn corrupt_chunk_crc() {
    let mut w = new_writer();
    write_episode(&mut w, &meta(vec![]), 3);
    let mut bytes = finish(w);
    // Flip a byte inside the compressed chunk data: find the chunk opcode after the metadata.
    let rec = read_recording_bytes(label(), &bytes).unwrap();
    assert_eq!(rec.episodes.len(), 1);
    let mid = bytes.len() / 3;
    bytes[mid] ^= 0x55;
    let err = read_recording_bytes(label(), &bytes).unwrap_err();
    assert!(
        ["corrupt", "decode"].contains(&err.kind()),
        "{}: {err}",
        err.kind()
    );
}

#[test]
fn bytes_after_the_end_are_corrupt() {
    let mut bytes = finish(new_writer());
    bytes.extend_from_slice(b"junk");
    expect(&bytes, "corrupt", &["after end magic"]);
}

#[test]
fn wrong_profile() {
    let w = RecordingWriter::new(
        Cursor::new(Vec::new()),
        "mem",
        WriterOptions {
            profile: "ros2".into(),
            ..Default::default()
        },
    )
    .unwrap();
    expect(&finish(w), "unsupported_profile", &["\"ros2\""]);
}

#[test]
fn metadata_missing_bad_or_repeated() {
    let no_meta = WriterOptions {
        write_metadata: false,
        ..Default::default()
    };
    let w = RecordingWriter::new(Cursor::new(Vec::new()), "mem", no_meta.clone()).unwrap();
    expect(&finish(w), "bad_metadata", &["missing"]);

    let mut w = RecordingWriter::new(Cursor::new(Vec::new()), "mem", no_meta.clone()).unwrap();
    w.write_metadata(
        "collab",
        [
            ("schema_version".to_string(), "collab.v0".to_string()),
            ("recording_uid".into(), "r".into()),
        ]
        .into(),
    )
    .unwrap();
    expect(&finish(w), "bad_metadata", &["collab.v0"]);

    let mut w = RecordingWriter::new(Cursor::new(Vec::new()), "mem", no_meta).unwrap();
    w.write_metadata(
        "collab",
        [("schema_version".to_string(), "collab.v1".to_string())].into(),
    )
    .unwrap();
    expect(&finish(w), "bad_metadata", &["recording_uid"]);

    let mut w = new_writer();
    w.write_metadata(
        "collab",
        [
            ("schema_version".to_string(), "collab.v1".to_string()),
            ("recording_uid".into(), "r".into()),
        ]
        .into(),
    )
    .unwrap();
    expect(&finish(w), "bad_metadata", &["twice"]);
}

// ---------------------------------------------------------------------------------------------
// schemas

#[test]
fn unknown_schema_name() {
    let mut w = new_writer();
    w.add_channel(
        "/collab/step",
        "my.Step",
        "protobuf",
        RecordingSchema::Step.file_descriptor_set(),
        "protobuf",
    )
    .unwrap();
    expect(
        &finish(w),
        "unknown_schema",
        &["channel /collab/step", "\"my.Step\""],
    );

    let mut w = new_writer();
    w.add_channel("/camera/main", "", "", &[], "protobuf")
        .unwrap();
    expect(&finish(w), "unknown_schema", &["channel /camera/main"]);
}

#[test]
fn unsupported_encodings() {
    let mut w = new_writer();
    w.add_channel(
        "/collab/step",
        "collab.v1.Step",
        "jsonschema",
        b"{}",
        "json",
    )
    .unwrap();
    expect(
        &finish(w),
        "unsupported_encoding",
        &["channel /collab/step", "schema encoding \"jsonschema\""],
    );

    let mut w = new_writer();
    w.add_channel(
        "/camera/main",
        "foxglove.CompressedImage",
        "protobuf",
        RecordingSchema::CompressedImage.file_descriptor_set(),
        "cdr",
    )
    .unwrap();
    expect(
        &finish(w),
        "unsupported_encoding",
        &["channel /camera/main", "message encoding \"cdr\""],
    );
}

#[test]
fn descriptor_mismatch() {
    use prost_types::FileDescriptorSet;
    let mut set = FileDescriptorSet::decode(RecordingSchema::Step.file_descriptor_set()).unwrap();
    let step = set.file[0]
        .message_type
        .iter_mut()
        .find(|m| m.name() == "Step")
        .unwrap();
    step.field
        .iter_mut()
        .find(|f| f.name() == "action")
        .unwrap()
        .number = Some(15);
    let mut w = new_writer();
    w.add_channel(
        "/collab/step",
        "collab.v1.Step",
        "protobuf",
        &set.encode_to_vec(),
        "protobuf",
    )
    .unwrap();
    expect(
        &finish(w),
        "descriptor_mismatch",
        &["channel /collab/step", "action has number 15"],
    );

    // A step schema that is really the image descriptor set.
    let mut w = new_writer();
    w.add_channel(
        "/collab/episode",
        "collab.v1.EpisodeEvent",
        "protobuf",
        RecordingSchema::CompressedImage.file_descriptor_set(),
        "protobuf",
    )
    .unwrap();
    expect(
        &finish(w),
        "descriptor_mismatch",
        &[
            "channel /collab/episode",
            "no message collab.v1.EpisodeEvent",
        ],
    );
}

// ---------------------------------------------------------------------------------------------
// messages

#[test]
fn step_does_not_decode() {
    let mut w = new_writer();
    let uid = w.start_episode(&meta(vec![])).unwrap();
    w.write_raw("/collab/step", 100, &[0x0a, 0xff, 0x01])
        .unwrap();
    let err = expect(
        &finish(w),
        "decode",
        &[
            "channel /collab/step",
            &format!("episode {uid}"),
            "step 0",
            "Step does not decode",
        ],
    );
    assert_eq!(err.episode_uid(), Some(uid.as_str()));
    assert_eq!(err.step(), Some(0));
    assert_eq!(err.channel(), Some("/collab/step"));
}

#[test]
fn event_does_not_decode_or_is_empty() {
    let mut w = new_writer();
    w.write_raw("/collab/episode", 1, &[0xff]).unwrap();
    expect(
        &finish(w),
        "decode",
        &["channel /collab/episode", "EpisodeEvent"],
    );

    let mut w = new_writer();
    w.write_event(
        &EpisodeEvent {
            episode_uid: "e".into(),
            event: None,
        },
        1,
    )
    .unwrap();
    expect(
        &finish(w),
        "invalid_field",
        &[
            "channel /collab/episode",
            "episode e",
            "neither start nor end",
        ],
    );
}

#[test]
fn wrong_vector_length() {
    let (bytes, uid) = with_second_step(|s| s.state = vec![0.0; 3]);
    expect(
        &bytes,
        "wrong_length",
        &[
            "channel /collab/step",
            &format!("episode {uid}"),
            "step 1",
            "observation_state has length 3, expected 39",
        ],
    );
    let (bytes, _) = with_second_step(|s| s.action = vec![0.0; 5]);
    expect(
        &bytes,
        "wrong_length",
        &["step 1", "action has length 5, expected 4"],
    );
}

#[test]
fn non_finite_values() {
    let (bytes, uid) = with_second_step(|st| st.state[5] = f32::NAN);
    let err = expect(&bytes, "non_finite", &[]);
    assert_eq!(
        err.to_string(),
        format!("recordings/a.mcap: channel /collab/step, episode {uid}, step 1: observation_state[5] is NaN")
    );
    let (bytes, _) = with_second_step(|st| st.action[2] = f32::INFINITY);
    expect(&bytes, "non_finite", &["step 1", "action[2] is inf"]);
    let (bytes, _) = with_second_step(|st| st.reward = f32::NEG_INFINITY);
    expect(&bytes, "non_finite", &["step 1", "reward is -inf"]);
    let (bytes, _) = with_second_step(|st| st.timestamp_s = f64::NAN);
    expect(&bytes, "non_finite", &["step 1", "timestamp_s is NaN"]);
    let (bytes, _) = with_second_step(|st| {
        st.actor = Actor::Expert;
        st.expert_kind = "web";
        st.expert_latency_s = f32::NAN;
    });
    expect(&bytes, "non_finite", &["step 1", "expert_latency_s is NaN"]);
}

#[test]
fn invalid_fields() {
    let (bytes, _) = with_second_step(|st| st.actor = Actor::Expert);
    expect(
        &bytes,
        "invalid_field",
        &["step 1", "expert_kind", "empty on an expert step"],
    );
    let (bytes, _) = with_second_step(|st| {
        st.actor = Actor::Expert;
        st.expert_kind = "bci";
        st.expert_latency_s = -1.0;
    });
    expect(
        &bytes,
        "invalid_field",
        &["step 1", "expert_latency_s", "negative"],
    );

    let mut w = new_writer();
    let m = meta(vec![]);
    w.write_event(&start_event("e1", &m), 1).unwrap();
    let mut st = raw_step("e1", 0);
    st.actor = 0;
    w.write_step_message(&st, 2).unwrap();
    expect(
        &finish(w),
        "invalid_field",
        &["episode e1", "step 0", "ACTOR_UNSPECIFIED"],
    );
}

#[test]
fn timestamps_must_increase() {
    let (bytes, _) = with_second_step(|st| st.timestamp_s = 0.0);
    expect(
        &bytes,
        "timestamp_not_increasing",
        &["step 1", "timestamp_s 0 is not after"],
    );

    // log_time going back from one step to the next.
    let mut w = new_writer();
    let m = meta(vec![]);
    w.start_episode(&m).unwrap();
    let (s, a) = (state(0), action(0));
    let mut st = good_step(0, &s, &a, &[]);
    st.log_time = Some(1_000);
    w.step(&st).unwrap();
    let mut st = good_step(1, &s, &a, &[]);
    st.log_time = Some(1_000);
    w.step(&st).unwrap();
    w.end_episode(true, "success").unwrap();
    expect(
        &finish(w),
        "timestamp_not_increasing",
        &["step 1", "log_time 1000"],
    );
}

#[test]
fn step_index_gap() {
    let mut w = new_writer();
    let m = meta(vec![]);
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    w.write_step_message(&raw_step("e1", 2), 3).unwrap();
    expect(
        &finish(w),
        "step_index_gap",
        &["channel /collab/step", "episode e1", "step 2", "expected 1"],
    );
}

#[test]
fn step_outside_episode_and_uid_mismatch() {
    let mut w = new_writer();
    w.write_step_message(&raw_step("ghost", 0), 2).unwrap();
    expect(
        &finish(w),
        "outside_episode",
        &[
            "channel /collab/step",
            "episode ghost",
            "step 0",
            "step outside an episode",
        ],
    );

    let mut w = new_writer();
    let m = meta(vec![]);
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_step_message(&raw_step("e2", 0), 2).unwrap();
    expect(
        &finish(w),
        "episode_mismatch",
        &["episode e1", "step 0", "\"e2\""],
    );

    let mut w = new_writer();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 5)
        .unwrap();
    expect(
        &finish(w),
        "outside_episode",
        &["channel /camera/main", "camera frame outside an episode"],
    );

    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_event(&end_event("e9", 0), 2).unwrap();
    expect(
        &finish(w),
        "episode_mismatch",
        &["channel /collab/episode", "episode e9"],
    );
}

#[test]
fn missing_episode_start() {
    let mut w = new_writer();
    w.write_event(&end_event("e1", 0), 2).unwrap();
    expect(
        &finish(w),
        "missing_episode_start",
        &["channel /collab/episode", "episode e1"],
    );
}

#[test]
fn missing_episode_end() {
    // A complete file whose last episode never ended.
    let mut w = new_writer();
    write_episode(&mut w, &meta(vec![]), 2);
    let uid = w.start_episode(&meta(vec![])).unwrap();
    write_steps(&mut w, &meta(vec![]), 2);
    expect(
        &finish(w),
        "missing_episode_end",
        &[
            "channel /collab/episode",
            &format!("episode {uid}"),
            "never ended",
        ],
    );

    // A new start while one is open.
    let mut w = new_writer();
    let m = meta(vec![]);
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_event(&start_event("e2", &m), 2).unwrap();
    expect(
        &finish(w),
        "missing_episode_end",
        &["episode e1", "\"e2\" starts"],
    );
}

#[test]
fn end_counts_disagree() {
    let mut w = new_writer();
    let m = meta(vec![]);
    let uid = w.start_episode(&m).unwrap();
    write_steps(&mut w, &m, 4);
    w.end_episode_with_counts(true, "success", 5, 1).unwrap();
    expect(
        &finish(w),
        "end_count_mismatch",
        &[&format!("episode {uid}"), "steps = 5, but 4 were recorded"],
    );

    let mut w = new_writer();
    w.start_episode(&m).unwrap();
    write_steps(&mut w, &m, 4); // step 3 is the expert's
    w.end_episode_with_counts(true, "success", 4, 0).unwrap();
    expect(
        &finish(w),
        "end_count_mismatch",
        &["expert_steps = 0, but 1 were recorded"],
    );
}

#[test]
fn duplicate_episode_uid() {
    let mut w = new_writer();
    let m = meta(vec![]);
    w.start_episode_with_uid("abc", &m).unwrap();
    write_steps(&mut w, &m, 1);
    w.end_episode(true, "success").unwrap();
    w.start_episode_with_uid("abc", &m).unwrap();
    write_steps(&mut w, &m, 1);
    w.end_episode(true, "success").unwrap();
    expect(
        &finish(w),
        "duplicate_episode",
        &["channel /collab/episode", "episode abc"],
    );
}

#[test]
fn bad_episode_start() {
    type Edit = Box<dyn Fn(&mut collab_ingest::EpisodeMeta)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|m| m.state_dim = 0), "state_dim is 0"),
        (Box::new(|m| m.action_dim = 0), "action_dim is 0"),
        (Box::new(|m| m.cameras[0].width = 0), "width is 0"),
        (
            Box::new(|m| m.cameras[0].name = "a.b".into()),
            "camera name",
        ),
        (
            Box::new(|m| m.cameras.push(m.cameras[0].clone())),
            "listed twice",
        ),
        (
            Box::new(|m| m.state_names = vec!["x".into()]),
            "1 state_names for state_dim 39",
        ),
        (
            Box::new(|m| m.extra = serde_json::json!([1, 2])),
            "extra_json is not a JSON object",
        ),
    ];
    for (edit, text) in cases {
        let mut w = new_writer();
        let mut m = one_cam();
        edit(&mut m);
        w.start_episode_with_uid("e1", &m).unwrap();
        expect(
            &finish(w),
            "bad_episode_start",
            &["channel /collab/episode", "episode e1", text],
        );
    }
}

#[test]
fn unsupported_image_format() {
    let mut w = new_writer();
    let mut start = collab_ingest::writer::start_message(&one_cam());
    start.cameras[0].format = "bmp".into();
    w.write_event(
        &EpisodeEvent {
            episode_uid: "e1".into(),
            event: Some(Event::Start(start)),
        },
        1,
    )
    .unwrap();
    expect(
        &finish(w),
        "unsupported_image_format",
        &["episode e1", "\"bmp\""],
    );

    // A frame whose format differs from its camera's.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &one_cam()), 1).unwrap();
    let mut img = png_msg(png(8, 8, 0));
    img.format = "jpeg".into();
    w.write_image_message("main", &img, 2).unwrap();
    expect(
        &finish(w),
        "unsupported_image_format",
        &["channel /camera/main", "episode e1", "step 0", "\"jpeg\""],
    );
}

#[test]
fn image_does_not_decode() {
    let mut w = new_writer();
    let m = one_cam();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    let mut broken = png(8, 8, 1);
    let n = broken.len();
    broken.truncate(n - 20); // cut the IDAT/IEND
    w.write_image_message("main", &png_msg(broken), 3).unwrap();
    // A complete episode: whole-image decoding runs after the sequential pass, so a
    // recording's structural errors (like a missing end) are reported before it.
    w.write_step_message(&raw_step("e1", 1), 3).unwrap();
    w.write_event(&end_event("e1", 2), 4).unwrap();
    expect(
        &finish(w),
        "image_decode",
        &["channel /camera/main", "episode e1", "step 1"],
    );

    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(b"not a png at all".to_vec()), 2)
        .unwrap();
    expect(
        &finish(w),
        "image_decode",
        &["channel /camera/main", "step 0"],
    );

    // JPEG bytes that are garbage after the header.
    let mut m = meta(vec![camera("main", 8, 8, ImageFormat::Jpeg)]);
    m.extra = serde_json::json!({});
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    let mut j = image(8, 8, 0, ImageFormat::Jpeg);
    let len = j.len();
    j.truncate(len / 2);
    w.write_image_message(
        "main",
        &CompressedImage {
            data: j,
            format: "jpeg".into(),
            ..Default::default()
        },
        2,
    )
    .unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    w.write_event(&end_event("e1", 1), 3).unwrap();
    expect(
        &finish(w),
        "image_decode",
        &["channel /camera/main", "episode e1", "step 0"],
    );
}

#[test]
fn image_wrong_size() {
    let mut w = new_writer();
    let m = one_cam();
    let uid = w.start_episode(&m).unwrap();
    let (s, a) = (state(0), action(0));
    let img = png(16, 8, 0);
    w.step(&good_step(0, &s, &a, &[&img])).unwrap();
    w.end_episode(true, "success").unwrap();
    expect(
        &finish(w),
        "image_size",
        &[
            "channel /camera/main",
            &format!("episode {uid}"),
            "step 0",
            "16x8, camera spec says 8x8",
        ],
    );
}

#[test]
fn missing_camera_frame() {
    let mut w = new_writer();
    let m = one_cam();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    w.write_step_message(&raw_step("e1", 1), 3).unwrap(); // no frame
    w.write_event(&end_event("e1", 2), 4).unwrap();
    expect(
        &finish(w),
        "missing_camera_frame",
        &["channel /camera/main", "episode e1", "step 1", "\"main\""],
    );

    // The step before the next one lacks its frame.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 3)
        .unwrap();
    w.write_step_message(&raw_step("e1", 1), 3).unwrap();
    expect(&finish(w), "missing_camera_frame", &["step 0"]);
}

#[test]
fn image_with_no_step() {
    let m = one_cam();
    // A frame whose log_time matches no step.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_step_message(&raw_step("e1", 0), 3).unwrap();
    expect(
        &finish(w),
        "image_without_step",
        &["channel /camera/main", "episode e1", "step 0", "log_time 2"],
    );

    // A frame left over when the episode ends.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 1)), 5)
        .unwrap();
    w.write_event(&end_event("e1", 1), 6).unwrap();
    expect(
        &finish(w),
        "image_without_step",
        &["step 1", "log_time 5", "ends before"],
    );

    // Two frames at different log_times before one step: the first matches no step.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 1)), 3)
        .unwrap();
    expect(
        &finish(w),
        "image_without_step",
        &[
            "channel /camera/main",
            "step 0",
            "log_time 2",
            "another frame (log_time 3)",
        ],
    );

    // A camera the episode does not declare.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("side", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    expect(
        &finish(w),
        "image_without_step",
        &["channel /camera/side", "not in the episode's start"],
    );
}

#[test]
fn every_kind_is_distinct_and_stable() {
    // Kinds are stable names (quarantine reasons and callers match on them): none may go.
    let published = [
        "io",
        "empty_file",
        "not_a_file",
        "not_mcap",
        "corrupt",
        "truncated",
        "unsupported_profile",
        "bad_metadata",
        "unknown_schema",
        "unsupported_encoding",
        "descriptor_mismatch",
        "decode",
        "wrong_length",
        "non_finite",
        "invalid_field",
        "invalid_uid",
        "too_long",
        "timestamp_not_increasing",
        "step_index_gap",
        "outside_episode",
        "episode_mismatch",
        "missing_episode_start",
        "missing_episode_end",
        "end_count_mismatch",
        "success_mismatch",
        "empty_episode",
        "duplicate_episode",
        "bad_episode_start",
        "bad_fps",
        "unsupported_image_format",
        "image_decode",
        "image_size",
        "missing_camera_frame",
        "duplicate_camera_frame",
        "image_without_step",
        "incompatible_episode",
        "episode_conflict",
        "write",
    ];
    for k in published {
        assert!(IngestError::KINDS.contains(&k), "kind {k} is gone");
    }
    let mut kinds = IngestError::KINDS.to_vec();
    kinds.sort();
    kinds.dedup();
    assert_eq!(kinds.len(), IngestError::KINDS.len());
    for k in IngestError::KINDS {
        assert!(
            k.bytes().all(|b| b.is_ascii_lowercase() || b == b'_'),
            "{k}"
        );
    }
}

#[test]
fn dataset_stage_kinds_are_located_like_the_others() {
    let at = collab_ingest::Location::file("recordings/a.mcap")
        .with_channel("/collab/episode")
        .with_episode("e1");
    let e = IngestError::IncompatibleEpisode {
        at: Box::new(at.clone()),
        reason: "`observation.state` shape [7] (dataset) vs [39] (episode)".into(),
    };
    assert_eq!(e.kind(), "incompatible_episode");
    assert_eq!(e.episode_uid(), Some("e1"));
    assert_eq!(
        e.to_string(),
        "recordings/a.mcap: channel /collab/episode, episode e1: episode does not fit the \
         dataset: `observation.state` shape [7] (dataset) vs [39] (episode)"
    );
    let e = IngestError::EpisodeConflict {
        at: Box::new(at),
        reason: "same uid, different content".into(),
    };
    assert_eq!(e.kind(), "episode_conflict");
    assert!(e
        .to_string()
        .ends_with("episode conflicts with the dataset: same uid, different content"));
}

#[test]
fn write_api_misuse_is_an_error() {
    let mut w = new_writer();
    let err = w.end_episode(true, "x").unwrap_err();
    assert_eq!(err.kind(), "write");
    assert!(err.to_string().contains("mem.mcap"), "{err}");
    let (s, a) = (state(0), action(0));
    assert_eq!(
        w.step(&good_step(0, &s, &a, &[])).unwrap_err().kind(),
        "write"
    );
    let m = one_cam();
    let uid = w.start_episode(&m).unwrap();
    let err = w.step(&good_step(0, &s, &a, &[])).unwrap_err();
    assert!(
        err.to_string().contains(&uid) && err.to_string().contains("0 images for 1 cameras"),
        "{err}"
    );
    assert_eq!(w.start_episode(&m).unwrap_err().kind(), "write");
}

// ---------------------------------------------------------------------------------------------
// identifiers, lengths, episode rules (issue 7)

#[test]
fn episode_uids_outside_the_safe_alphabet_are_refused() {
    let m = one_cam();
    let long = "a".repeat(65);
    let cases: [(&str, &str); 7] = [
        ("../../etc/x", "has characters other than A-Z a-z 0-9 _ -"),
        ("a/b", "has characters other than A-Z a-z 0-9 _ -"),
        ("a.b", "has characters other than A-Z a-z 0-9 _ -"),
        ("ep 1", "has characters other than A-Z a-z 0-9 _ -"),
        ("ep\u{1b}[2J", "has characters other than A-Z a-z 0-9 _ -"),
        ("", "empty"),
        (&long, "65 bytes long (at most 64)"),
    ];
    for (uid, why) in cases {
        let mut w = new_writer();
        w.write_event(&start_event(uid, &m), 1).unwrap();
        let err = expect(
            &finish(w),
            "invalid_uid",
            &[
                "channel /collab/episode",
                &format!("episode_uid {uid:?} is not a valid uid: {why}"),
            ],
        );
        assert_eq!(err.episode_uid(), Some(uid));
        assert_eq!(err.channel(), Some("/collab/episode"));
        // The message carries no control character of the file's.
        assert!(!err.to_string().chars().any(char::is_control), "{err}");
    }
}

#[test]
fn recording_uids_outside_the_safe_alphabet_are_refused() {
    for uid in ["../../etc/x", "a/b", &"f".repeat(65)] {
        let w = RecordingWriter::new(
            Cursor::new(Vec::new()),
            "mem",
            WriterOptions {
                recording_uid: Some(uid.to_string()),
                ..Default::default()
            },
        )
        .unwrap();
        let err = expect(
            &finish(w),
            "invalid_uid",
            &[&format!(
                "recordings/a.mcap: recording_uid {uid:?} is not a valid uid"
            )],
        );
        assert_eq!(err.channel(), None);
    }
}

#[test]
fn uids_at_the_limits_are_accepted() {
    let m = one_cam();
    let longest = "Z".repeat(64);
    for uid in [
        collab_ingest::writer::new_uid().as_str(), // UUID4 hex, what recorders write
        "3f2a-b_C9",
        "x",
        &longest,
    ] {
        let mut w = RecordingWriter::new(
            Cursor::new(Vec::new()),
            "mem",
            WriterOptions {
                recording_uid: Some(uid.to_string()),
                ..Default::default()
            },
        )
        .unwrap();
        w.start_episode_with_uid(uid, &m).unwrap();
        write_steps(&mut w, &m, 1);
        w.end_episode(true, "success").unwrap();
        let rec = read_recording_bytes(label(), &finish(w)).unwrap();
        assert_eq!(rec.recording_uid, uid);
        assert_eq!(rec.episodes[0].uid, uid);
    }
}

#[test]
fn an_episode_without_steps_is_refused() {
    let mut w = new_writer();
    let m = one_cam();
    write_episode(&mut w, &m, 2);
    w.start_episode_with_uid("e-empty", &m).unwrap();
    w.end_episode(false, "aborted").unwrap();
    let err = expect(
        &finish(w),
        "empty_episode",
        &[
            "channel /collab/episode",
            "episode e-empty",
            "episode has no steps",
        ],
    );
    assert_eq!(err.step(), None);
}

#[test]
fn fps_must_be_a_positive_whole_number() {
    for (fps, shown) in [
        (0.0, "fps is 0,"),
        (-30.0, "fps is -30,"),
        (f64::NAN, "fps is NaN,"),
        (f64::INFINITY, "fps is inf,"),
        (29.97, "fps is 29.97,"),
        (0.5, "fps is 0.5,"),
        (10_001.0, "fps is 10001,"),
    ] {
        let mut w = new_writer();
        let mut m = one_cam();
        m.fps = fps;
        w.start_episode_with_uid("e1", &m).unwrap();
        expect(
            &finish(w),
            "bad_fps",
            &[
                "channel /collab/episode",
                "episode e1",
                shown,
                "must be a whole number in 1..=10000",
            ],
        );
    }
    for fps in [1.0, 30.0, 10_000.0] {
        let mut w = new_writer();
        let mut m = one_cam();
        m.fps = fps;
        write_episode(&mut w, &m, 1);
        let rec = read_recording_bytes(label(), &finish(w)).unwrap();
        assert_eq!(rec.episodes[0].meta.fps, fps);
    }
}

#[test]
fn episode_success_must_agree_with_the_steps() {
    // The end says success but no step succeeded.
    let mut w = new_writer();
    let m = one_cam();
    w.start_episode_with_uid("e1", &m).unwrap();
    let img = png(8, 8, 0);
    let (s, a) = (state(0), action(0));
    for k in 0..3 {
        w.step(&good_step(k, &s, &a, &[&img])).unwrap();
    }
    w.end_episode(true, "success").unwrap();
    let err = expect(
        &finish(w),
        "success_mismatch",
        &[
            "channel /collab/episode",
            "episode e1",
            "episode end says success = true, but none of its 3 steps has success = true",
        ],
    );
    assert_eq!(err.step(), None);

    // The end says failure but a step succeeded: located at that step.
    let mut w = new_writer();
    w.start_episode_with_uid("e2", &m).unwrap();
    for k in 0..3 {
        let images: [&[u8]; 1] = [&img];
        let mut st = good_step(k, &s, &a, &images);
        st.success = k == 1;
        w.step(&st).unwrap();
    }
    w.end_episode(false, "max_steps").unwrap();
    let err = expect(
        &finish(w),
        "success_mismatch",
        &[
            "channel /collab/episode",
            "episode e2, step 1",
            "episode end says success = false, but step 1 has success = true",
        ],
    );
    assert_eq!(err.step(), Some(1));

    // Success at some step, not the last (the flag may drop again): accepted as a success.
    let mut w = new_writer();
    w.start_episode_with_uid("e3", &m).unwrap();
    for k in 0..3 {
        let images: [&[u8]; 1] = [&img];
        let mut st = good_step(k, &s, &a, &images);
        st.success = k == 1;
        w.step(&st).unwrap();
    }
    w.end_episode(true, "max_steps").unwrap();
    let rec = read_recording_bytes(label(), &finish(w)).unwrap();
    assert!(rec.episodes[0].meta.success);
    assert_eq!(rec.episodes[0].success, [false, true, false]);
}

#[test]
fn strings_longer_than_their_limit_are_refused() {
    type Edit = Box<dyn Fn(&mut collab_ingest::EpisodeMeta)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|m| m.task = "t".repeat(257)),
            "task is 257 bytes long, at most 256",
        ),
        (
            Box::new(|m| m.instruction = "i".repeat(1 << 20)),
            "instruction is 1048576 bytes long, at most 4096",
        ),
        (
            Box::new(|m| m.robot_type = "r".repeat(300)),
            "robot_type is 300 bytes long, at most 256",
        ),
        (
            Box::new(|m| m.policy = "p".repeat(257)),
            "policy is 257 bytes long, at most 256",
        ),
        (
            Box::new(|m| m.operator_id = "o".repeat(257)),
            "operator_id is 257 bytes long, at most 256",
        ),
        (
            Box::new(|m| {
                m.state_names = (0..m.state_dim).map(|i| format!("s{i}")).collect();
                m.state_names[2] = "n".repeat(257);
            }),
            "state_names[2] is 257 bytes long, at most 256",
        ),
        (
            Box::new(|m| m.cameras[0].name = "c".repeat(65)),
            "cameras[0].name is 65 bytes long, at most 64",
        ),
        (
            Box::new(|m| m.extra = serde_json::json!({ "note": "x".repeat(70_000) })),
            "extra_json is 70011 bytes long, at most 65536",
        ),
    ];
    for (edit, text) in cases {
        let mut w = new_writer();
        let mut m = one_cam();
        edit(&mut m);
        w.start_episode_with_uid("e1", &m).unwrap();
        expect(
            &finish(w),
            "too_long",
            &["channel /collab/episode", "episode e1", text],
        );
    }

    // At the limit: accepted.
    let mut w = new_writer();
    let mut m = one_cam();
    m.task = "t".repeat(256);
    m.instruction = "é".repeat(2048); // 4096 bytes
    write_episode(&mut w, &m, 1);
    let rec = read_recording_bytes(label(), &finish(w)).unwrap();
    assert_eq!(rec.episodes[0].meta.instruction.len(), 4096);

    // A step's expert_kind and the end's reason.
    let (bytes, uid) = with_second_step(|st| {
        st.actor = Actor::Expert;
        st.expert_kind = Box::leak("k".repeat(257).into_boxed_str());
    });
    expect(
        &bytes,
        "too_long",
        &[
            "channel /collab/step",
            &format!("episode {uid}, step 1"),
            "expert_kind is 257 bytes long, at most 256",
        ],
    );
    let mut w = new_writer();
    w.start_episode_with_uid("e1", &m).unwrap();
    write_steps(&mut w, &m, 1);
    w.end_episode(true, &"r".repeat(1025)).unwrap();
    expect(
        &finish(w),
        "too_long",
        &[
            "channel /collab/episode",
            "episode e1",
            "reason is 1025 bytes long, at most 1024",
        ],
    );
}

#[test]
fn a_second_frame_of_one_camera_at_one_log_time_is_a_duplicate() {
    let m = one_cam();
    // Both frames before the step.
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 0)), 2)
        .unwrap();
    w.write_image_message("main", &png_msg(png(8, 8, 1)), 2)
        .unwrap();
    w.write_step_message(&raw_step("e1", 0), 2).unwrap();
    let err = expect(
        &finish(w),
        "duplicate_camera_frame",
        &[
            "channel /camera/main",
            "episode e1",
            "step 0",
            "duplicate frame for camera \"main\" at log_time 2",
        ],
    );
    assert_eq!(err.step(), Some(0));

    // One before and one after the step (step 1 of a good episode's second step).
    let mut w = new_writer();
    w.write_event(&start_event("e1", &m), 1).unwrap();
    for k in 0..2u32 {
        let t = 10 + u64::from(k);
        w.write_image_message("main", &png_msg(png(8, 8, k)), t)
            .unwrap();
        w.write_step_message(&raw_step("e1", k), t).unwrap();
    }
    w.write_image_message("main", &png_msg(png(8, 8, 9)), 11)
        .unwrap();
    expect(
        &finish(w),
        "duplicate_camera_frame",
        &[
            "channel /camera/main",
            "episode e1",
            "step 1",
            "duplicate frame for camera \"main\" at log_time 11",
        ],
    );
}

#[test]
fn lz4_chunks_are_read() {
    let m = meta(vec![camera("main", 8, 8, ImageFormat::Png)]);
    let write = |lz4: bool| {
        let mut w = RecordingWriter::new(
            Cursor::new(Vec::new()),
            "mem",
            WriterOptions {
                recording_uid: Some("rec-lz4".into()),
                created_at: Some("2026-12-01T10:00:00Z".into()),
                lz4,
                ..Default::default()
            },
        )
        .unwrap();
        for uid in ["e1", "e2"] {
            w.start_episode_with_uid(uid, &m).unwrap();
            write_steps(&mut w, &m, 4);
            w.end_episode(true, "success").unwrap();
        }
        finish(w)
    };
    let lz4 = write(true);
    // The chunks really are LZ4 (per mcap's own reader of the summary).
    let summary = mcap::Summary::read(&lz4).unwrap().unwrap();
    assert!(!summary.chunk_indexes.is_empty());
    for c in &summary.chunk_indexes {
        assert_eq!(c.compression, "lz4");
    }
    let rec = read_recording_bytes(label(), &lz4).unwrap();
    assert_eq!(rec.episodes.len(), 2);
    assert_eq!(rec.frames(), 8);
    // The same content as the zstd file (the hashes differ only by the wall-clock log_times).
    let zstd = read_recording_bytes(label(), &write(false)).unwrap();
    let strip = |mut e: collab_ingest::Episode| {
        e.content_hash = [0; 32];
        e
    };
    let (a, b): (Vec<_>, Vec<_>) = (
        rec.episodes.iter().cloned().map(strip).collect(),
        zstd.episodes.into_iter().map(strip).collect(),
    );
    assert!(a == b, "the LZ4 file reads differently from the zstd one");

    // A damaged LZ4 chunk is still caught (CRC), not decoded into garbage.
    let mut bad = lz4.clone();
    let c = summary
        .chunk_indexes
        .iter()
        .max_by_key(|c| c.chunk_length)
        .unwrap();
    let mid = (c.chunk_start_offset + c.chunk_length / 2) as usize;
    bad[mid] ^= 0x10;
    let err = read_recording_bytes(label(), &bad).unwrap_err();
    assert_eq!(err.kind(), "corrupt", "{err}");
}
