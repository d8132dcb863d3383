//! A catalogue of malformed recordings, each run through the real `collab-data ingest` against
//! an existing dataset: each must be rejected with its own error kind and a message naming the
//! file (and the channel, episode and step where they apply), leave every dataset file
//! byte-identical, and end up in the quarantine with a correct reason file. Plus: a truncated
//! recording is ingested, not quarantined; `quarantine retry` takes back a fixed file.

use collab_ingest::schema::{
    self, episode_event::Event, CompressedImage, EpisodeEvent, RecordingSchema, Step,
};
use collab_ingest::{
    Actor, CameraSpec, EpisodeMeta, ImageFormat, RecordingWriter, StepInput, WriterOptions,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

// -------------------------------------------------------------------------------------------
// the binary and the dataset

fn collab_data(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_collab-data"));
    for a in args {
        cmd.arg(a);
    }
    cmd.output().expect("collab-data runs")
}

fn stdout_json(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

/// The dataset's quarantine folder (in its store once the dataset exists).
fn quarantine(ds: &Path) -> PathBuf {
    collab_curate::pipeline::default_quarantine_dir(ds)
}

/// Every file of the dataset, what LeRobot sees (the live path) and its store beside it, but
/// the quarantine folder, with its bytes (and every link with its target).
fn snapshot(ds: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, skip: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p == skip {
                continue;
            }
            let rel = root
                .file_name()
                .map(PathBuf::from)
                .unwrap()
                .join(p.strip_prefix(root).unwrap());
            let meta = p.symlink_metadata().unwrap();
            if meta.file_type().is_symlink() {
                out.insert(
                    rel,
                    std::fs::read_link(&p)
                        .unwrap()
                        .into_os_string()
                        .into_encoded_bytes(),
                );
            } else if meta.is_dir() {
                walk(root, &p, skip, out);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let skip = quarantine(ds);
    let mut out = BTreeMap::new();
    let live = ds.canonicalize().unwrap();
    walk(&live, &live, &skip, &mut out);
    let store = collab_curate::Layout::resolve(ds).unwrap().store;
    if store != ds {
        walk(&store, &store, &skip, &mut out);
    }
    out
}

/// A dataset holding two good episodes.
fn dataset(dir: &Path) -> PathBuf {
    let good = dir.join("good.mcap");
    let mut w = writer();
    episode(&mut w, "ep-good-0", 3);
    episode(&mut w, "ep-good-1", 2);
    std::fs::write(&good, done(w)).unwrap();
    let ds = dir.join("ds");
    let out = collab_data(&[&"ingest", &good, &"--dataset", &ds, &"--quiet"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    ds
}

// -------------------------------------------------------------------------------------------
// writing recordings

const PNG: &[u8] = include_bytes!("../ingest/tests/fixtures/python-frame-0-0.png"); // 16x12
const STATE: usize = 4;
const ACTION: usize = 2;

fn meta() -> EpisodeMeta {
    EpisodeMeta {
        task: "reach-v3".into(),
        instruction: "reach the goal".into(),
        fps: 10.0,
        robot_type: "sawyer".into(),
        source: "test/catalogue".into(),
        policy: "tiny@1".into(),
        expert_kind: "scripted".into(),
        operator_id: String::new(),
        schedule: "fixed-interval:4".into(),
        state_dim: STATE,
        action_dim: ACTION,
        cameras: vec![CameraSpec {
            name: "main".into(),
            width: 16,
            height: 12,
            format: ImageFormat::Png,
        }],
        state_names: vec![],
        extra: serde_json::json!({}),
        success: false,
        end_reason: String::new(),
    }
}

fn writer_with(options: WriterOptions) -> RecordingWriter<Cursor<Vec<u8>>> {
    RecordingWriter::new(Cursor::new(Vec::new()), "mem.mcap", options).unwrap()
}

fn writer() -> RecordingWriter<Cursor<Vec<u8>>> {
    writer_with(WriterOptions::default())
}

fn done(w: RecordingWriter<Cursor<Vec<u8>>>) -> Vec<u8> {
    w.finish().unwrap().into_inner()
}

/// What a step carries, owned, so a case can edit it before it is written.
struct S {
    timestamp_s: f64,
    state: Vec<f32>,
    action: Vec<f32>,
    image: Vec<u8>,
}

fn step(w: &mut RecordingWriter<Cursor<Vec<u8>>>, k: usize, edit: impl FnOnce(&mut S)) {
    let mut s = S {
        timestamp_s: k as f64 / 10.0,
        state: (0..STATE).map(|i| (k * 10 + i) as f32).collect(),
        action: vec![0.5; ACTION],
        image: PNG.to_vec(),
    };
    edit(&mut s);
    let images: [&[u8]; 1] = [&s.image];
    w.step(&StepInput {
        timestamp_s: s.timestamp_s,
        observation_state: &s.state,
        action: &s.action,
        actor: Actor::Policy,
        expert_kind: "",
        expert_latency_s: 0.0,
        reward: 0.0,
        success: false,
        images: &images,
        log_time: None,
    })
    .unwrap();
}

fn episode(w: &mut RecordingWriter<Cursor<Vec<u8>>>, uid: &str, steps: usize) {
    w.start_episode_with_uid(uid, &meta()).unwrap();
    for k in 0..steps {
        step(w, k, |_| {});
    }
    w.end_episode(false, "timeout").unwrap();
}

/// A good episode, then episode `uid` with `good` good steps, then one step changed by `edit`.
fn bad_step(uid: &str, good: usize, edit: impl FnOnce(&mut S)) -> Vec<u8> {
    let mut w = writer();
    episode(&mut w, "ep-ok", 2);
    w.start_episode_with_uid(uid, &meta()).unwrap();
    for k in 0..good {
        step(&mut w, k, |_| {});
    }
    step(&mut w, good, edit);
    w.end_episode(false, "timeout").unwrap();
    done(w)
}

/// A good episode, then `body` writes whatever it likes (escape hatch), then the file is closed.
fn raw(body: impl FnOnce(&mut RecordingWriter<Cursor<Vec<u8>>>)) -> Vec<u8> {
    let mut w = writer();
    episode(&mut w, "ep-ok", 2);
    body(&mut w);
    done(w)
}

fn start_event(uid: &str, m: &EpisodeMeta) -> EpisodeEvent {
    EpisodeEvent {
        episode_uid: uid.into(),
        event: Some(Event::Start(collab_ingest::writer::start_message(m))),
    }
}

fn end_event(uid: &str, steps: u32) -> EpisodeEvent {
    EpisodeEvent {
        episode_uid: uid.into(),
        event: Some(Event::End(schema::EpisodeEnd {
            success: false,
            steps,
            expert_steps: 0,
            reason: "x".into(),
        })),
    }
}

/// Writes an episode event at a fresh log_time.
fn event(w: &mut RecordingWriter<Cursor<Vec<u8>>>, ev: &EpisodeEvent) {
    let t = w.next_log_time();
    w.write_event(ev, t).unwrap();
}

/// Writes a step message (no frames) at a fresh log_time.
fn step_msg(w: &mut RecordingWriter<Cursor<Vec<u8>>>, st: &Step) {
    let t = w.next_log_time();
    w.write_step_message(st, t).unwrap();
}

fn raw_step(uid: &str, k: u32) -> Step {
    Step {
        episode_uid: uid.into(),
        step_index: k,
        timestamp_s: f64::from(k) / 10.0,
        observation_state: vec![0.0; STATE],
        action: vec![0.0; ACTION],
        actor: schema::Actor::Policy as i32,
        ..Default::default()
    }
}

fn image_msg(camera: &str, data: &[u8]) -> CompressedImage {
    CompressedImage {
        data: data.to_vec(),
        format: "png".into(),
        frame_id: camera.into(),
        ..Default::default()
    }
}

/// Writes step `k` of `uid` with its frame on `/camera/main`, both at one fresh log_time.
fn raw_step_with_frame(w: &mut RecordingWriter<Cursor<Vec<u8>>>, uid: &str, k: u32) {
    let t = w.next_log_time();
    w.write_image_message("main", &image_msg("main", PNG), t)
        .unwrap();
    w.write_step_message(&raw_step(uid, k), t).unwrap();
}

// MCAP records, read by hand (opcode, 8-byte length, body) so cases can damage them.
const OP_CHUNK: u8 = 0x06;
const OP_FOOTER: u8 = 0x02;

/// `(record offset, opcode, body offset, body length)` of every top-level record.
fn records(bytes: &[u8]) -> Vec<(usize, u8, usize, usize)> {
    let (mut out, mut pos) = (Vec::new(), 8);
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, op, pos + 9, len));
        if op == OP_FOOTER {
            break;
        }
        pos += 9 + len;
    }
    out
}

/// The largest chunk (the one holding an episode's steps and frames).
fn largest_chunk(bytes: &[u8]) -> (usize, usize, usize) {
    let (pos, _, body, len) = records(bytes)
        .into_iter()
        .filter(|r| r.1 == OP_CHUNK)
        .max_by_key(|r| r.3)
        .expect("a chunk");
    (pos, body, len)
}

fn good_recording(options: WriterOptions) -> Vec<u8> {
    let mut w = writer_with(options);
    episode(&mut w, "ep-a", 3);
    episode(&mut w, "ep-b", 3);
    done(w)
}

/// The step descriptor set with `action` declared `double` instead of `float`.
fn step_descriptor_with_double_action() -> Vec<u8> {
    let mut set = RecordingSchema::Step.file_descriptor_set().to_vec();
    let name = b"\x0a\x06action";
    let at = set
        .windows(name.len())
        .position(|w| w == name)
        .expect("the action field")
        + name.len();
    // In FieldDescriptorProto, `type` is field 5 (tag 0x28); TYPE_FLOAT = 2, TYPE_DOUBLE = 1.
    let ty = at
        + set[at..at + 12]
            .windows(2)
            .position(|w| w == [0x28, 0x02])
            .expect("type float");
    set[ty + 1] = 0x01;
    set
}

// -------------------------------------------------------------------------------------------
// the catalogue

enum Input {
    Bytes(Vec<u8>),
    Folder,
}

struct Case {
    name: &'static str,
    input: Input,
    kind: &'static str,
    /// Text the message must contain (after the file, which every message starts with).
    text: &'static str,
    channel: Option<&'static str>,
    episode: Option<&'static str>,
    step: Option<u64>,
}

fn case(name: &'static str, input: Vec<u8>, kind: &'static str, text: &'static str) -> Case {
    Case {
        name,
        input: Input::Bytes(input),
        kind,
        text,
        channel: None,
        episode: None,
        step: None,
    }
}

impl Case {
    fn at(mut self, channel: &'static str, episode: &'static str, step: Option<u64>) -> Self {
        self.channel = Some(channel);
        self.episode = (!episode.is_empty()).then_some(episode);
        self.step = step;
        self
    }
}

const STEP: &str = "/collab/step";
const EPISODE: &str = "/collab/episode";
const CAMERA: &str = "/camera/main";

fn catalogue() -> Vec<Case> {
    let good = good_recording(WriterOptions::default());
    vec![
        // -- the file
        case("empty", vec![], "empty_file", "empty file"),
        Case { input: Input::Folder, ..case("directory", vec![], "not_a_file", "not a regular file (a directory)") },
        case("not-mcap", b"PK\x03\x04 a zip file, not MCAP".repeat(8), "not_mcap", "not an MCAP file: bad magic"),
        case("truncated-header", good[..12].to_vec(), "truncated", "before the header and metadata record"),
        case("trailing-bytes", [good.as_slice(), b"junk"].concat(), "corrupt", "more bytes after end magic"),
        case(
            "bit-flipped-chunk",
            {
                let mut b = good_recording(WriterOptions { compression: false, ..Default::default() });
                let (_, body, len) = largest_chunk(&b);
                b[body + len / 2] ^= 0x10;
                b
            },
            "corrupt",
            "Chunk CRC failed",
        ),
        case(
            "bad-chunk-crc-field",
            {
                let mut b = good.clone();
                let (_, body, _) = largest_chunk(&b);
                b[body + 24] ^= 0xff; // uncompressed_crc follows start, end and size (3 x u64)
                b
            },
            "corrupt",
            "Chunk CRC failed",
        ),
        case(
            "oversized-record",
            {
                let mut b = good.clone();
                let (pos, _, _) = largest_chunk(&b);
                b[pos + 1..pos + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
                b
            },
            "corrupt",
            "length exceeds limit",
        ),
        case("wrong-profile", done(writer_with(WriterOptions { profile: "ros2".into(), ..Default::default() })), "unsupported_profile", "header profile is \"ros2\""),
        case(
            "no-metadata",
            {
                let mut w = writer_with(WriterOptions { write_metadata: false, ..Default::default() });
                episode(&mut w, "ep-a", 1);
                done(w)
            },
            "bad_metadata",
            "collab metadata record: missing",
        ),
        // -- channels and schemas
        case(
            "unknown-schema",
            bad_channel("collab.v0.Step", "protobuf", RecordingSchema::Step.file_descriptor_set(), "protobuf"),
            "unknown_schema",
            "unknown schema \"collab.v0.Step\" (expected \"collab.v1.Step\")",
        )
        .at(STEP, "ep-channel", Some(2)),
        case(
            "message-encoding",
            bad_channel("collab.v1.Step", "protobuf", RecordingSchema::Step.file_descriptor_set(), "json"),
            "unsupported_encoding",
            "unsupported message encoding \"json\"",
        )
        .at(STEP, "ep-channel", Some(2)),
        case(
            "descriptor-mismatch",
            bad_channel("collab.v1.Step", "protobuf", &step_descriptor_with_double_action(), "protobuf"),
            "descriptor_mismatch",
            "schema collab.v1.Step does not match collab.v1",
        )
        .at(STEP, "ep-channel", Some(2)),
        // -- steps
        case(
            "step-does-not-decode",
            raw(|w| {
                event(w, &start_event("ep-decode", &meta()));
                raw_step_with_frame(w, "ep-decode", 0);
                let t = w.next_log_time();
                w.write_raw(STEP, t, &[0x0a, 0xff, 0x01]).unwrap();
            }),
            "decode",
            "Step does not decode",
        )
        .at(STEP, "ep-decode", Some(1)),
        case("state-length", bad_step("ep-state", 2, |s| {
            s.state.pop();
        }), "wrong_length", "observation_state has length 3, expected 4")
            .at(STEP, "ep-state", Some(2)),
        case("action-length", bad_step("ep-action", 1, |s| s.action.push(1.0)), "wrong_length", "action has length 3, expected 2")
            .at(STEP, "ep-action", Some(1)),
        case("nan", bad_step("ep-nan", 2, |s| s.state[1] = f32::NAN), "non_finite", "observation_state[1] is NaN")
            .at(STEP, "ep-nan", Some(2)),
        case("inf", bad_step("ep-inf", 0, |s| s.action[0] = f32::INFINITY), "non_finite", "action[0] is inf")
            .at(STEP, "ep-inf", Some(0)),
        case(
            "timestamp-regression",
            bad_step("ep-time", 2, |s| s.timestamp_s = 0.05),
            "timestamp_not_increasing",
            "timestamp_s 0.05 is not after the previous step's 0.1",
        )
        .at(STEP, "ep-time", Some(2)),
        case(
            "step-index-gap",
            raw(|w| {
                event(w, &start_event("ep-gap", &meta()));
                raw_step_with_frame(w, "ep-gap", 0);
                raw_step_with_frame(w, "ep-gap", 2);
            }),
            "step_index_gap",
            "step_index 2, expected 1",
        )
        .at(STEP, "ep-gap", Some(2)),
        case(
            "unknown-actor",
            raw(|w| {
                event(w, &start_event("ep-actor", &meta()));
                let t = w.next_log_time();
                w.write_image_message("main", &image_msg("main", PNG), t).unwrap();
                w.write_step_message(&Step { actor: 7, ..raw_step("ep-actor", 0) }, t).unwrap();
            }),
            "invalid_field",
            "actor: unknown value 7",
        )
        .at(STEP, "ep-actor", Some(0)),
        // -- episodes
        case(
            "step-outside-episode",
            raw(|w| step_msg(w, &raw_step("ep-ghost", 0))),
            "outside_episode",
            "step outside an episode",
        )
        .at(STEP, "ep-ghost", Some(0)),
        case(
            "episode-mismatch",
            raw(|w| {
                event(w, &start_event("ep-one", &meta()));
                step_msg(w, &raw_step("ep-other", 0));
            }),
            "episode_mismatch",
            "message names episode \"ep-other\", but episode \"ep-one\" is open",
        )
        .at(STEP, "ep-one", Some(0)),
        case(
            "missing-episode-start",
            raw(|w| event(w, &end_event("ep-nostart", 0))),
            "missing_episode_start",
            "episode end without a start",
        )
        .at(EPISODE, "ep-nostart", None),
        case(
            "missing-episode-end",
            raw(|w| {
                w.start_episode_with_uid("ep-noend", &meta()).unwrap();
                step(w, 0, |_| {});
                step(w, 1, |_| {});
            }),
            "missing_episode_end",
            "the recording is complete but this episode never ended",
        )
        .at(EPISODE, "ep-noend", None),
        case(
            "end-counts",
            raw(|w| {
                w.start_episode_with_uid("ep-count", &meta()).unwrap();
                for k in 0..3 {
                    step(w, k, |_| {});
                }
                w.end_episode_with_counts(false, "timeout", 4, 0).unwrap();
            }),
            "end_count_mismatch",
            "episode end says steps = 4, but 3 were recorded",
        )
        .at(EPISODE, "ep-count", None),
        case(
            "duplicate-episode",
            raw(|w| {
                episode(w, "ep-dup", 2);
                w.start_episode_with_uid("ep-dup", &EpisodeMeta { instruction: "other".into(), ..meta() }).unwrap();
                step(w, 0, |s| s.action = vec![-1.0; ACTION]);
                w.end_episode(false, "x").unwrap();
            }),
            "duplicate_episode",
            "episode uid appears twice in the recording",
        )
        .at(EPISODE, "ep-dup", None),
        case(
            "absurd-dims",
            raw(|w| w.start_episode_with_uid("ep-huge", &EpisodeMeta { state_dim: 1 << 30, ..meta() }).unwrap()),
            "bad_episode_start",
            "state_dim is 1073741824, must be in 1..=65536",
        )
        .at(EPISODE, "ep-huge", None),
        case(
            "camera-path-traversal",
            raw(|w| {
                let mut m = meta();
                m.cameras[0].name = "../x".into();
                event(w, &start_event("ep-cam", &m));
            }),
            "bad_episode_start",
            "camera name \"../x\" has characters other than A-Z a-z 0-9 _ -",
        )
        .at(EPISODE, "ep-cam", None),
        case(
            "episode-uid-not-printable",
            raw(|w| event(w, &start_event("ep bad\u{1b}", &meta()))),
            "invalid_uid",
            "episode_uid \"ep bad\\u{1b}\" is not a valid uid: has characters other than A-Z a-z 0-9 _ -",
        )
        .at(EPISODE, "ep bad\u{1b}", None),
        case(
            "unsupported-image-format",
            raw(|w| {
                let mut start = collab_ingest::writer::start_message(&meta());
                start.cameras[0].format = "bmp".into();
                let ev = EpisodeEvent { episode_uid: "ep-bmp".into(), event: Some(Event::Start(start)) };
                event(w, &ev);
            }),
            "unsupported_image_format",
            "unsupported image format \"bmp\"",
        )
        .at(EPISODE, "ep-bmp", None),
        // -- camera frames
        case("image-decode", bad_step("ep-png", 1, |s| s.image.truncate(PNG.len() - 20)), "image_decode", "image does not decode")
            .at(CAMERA, "ep-png", Some(1)),
        case(
            "image-size",
            raw(|w| {
                let mut m = meta();
                (m.cameras[0].width, m.cameras[0].height) = (12, 16);
                w.start_episode_with_uid("ep-size", &m).unwrap();
                step(w, 0, |_| {});
            }),
            "image_size",
            "image is 16x12, camera spec says 12x16",
        )
        .at(CAMERA, "ep-size", Some(0)),
        case(
            "missing-camera-frame",
            raw(|w| {
                event(w, &start_event("ep-frame", &meta()));
                raw_step_with_frame(w, "ep-frame", 0);
                step_msg(w, &raw_step("ep-frame", 1));
                event(w, &end_event("ep-frame", 2));
            }),
            "missing_camera_frame",
            "no frame from camera \"main\" for this step",
        )
        .at(CAMERA, "ep-frame", Some(1)),
        case(
            "undeclared-camera",
            raw(|w| {
                event(w, &start_event("ep-side", &meta()));
                let t = w.next_log_time();
                w.write_image_message("side", &image_msg("side", PNG), t).unwrap();
            }),
            "image_without_step",
            "camera \"side\" is not in the episode's start event",
        )
        .at("/camera/side", "ep-side", Some(0)),
        case(
            "empty-episode",
            raw(|w| {
                event(w, &start_event("ep-empty", &meta()));
                event(w, &end_event("ep-empty", 0));
            }),
            "empty_episode",
            "episode has no steps",
        )
        .at(EPISODE, "ep-empty", None),
        case(
            "fractional-fps",
            raw(|w| event(w, &start_event("ep-fps", &EpisodeMeta { fps: 7.5, ..meta() }))),
            "bad_fps",
            "fps is 7.5, must be a whole number",
        )
        .at(EPISODE, "ep-fps", None),
        // -- well-formed, but not what the dataset holds (refused by the dataset, quarantined
        //    the same way)
        case(
            "dataset-state-size",
            raw(|w| episode_with(w, "ep-wide", &EpisodeMeta { state_dim: STATE + 1, ..meta() }, 2)),
            "incompatible_episode",
            "episode does not fit the dataset: `observation.state` shape [4] (dataset) vs [5] (episode) (meta/info.json)",
        )
        .at(EPISODE, "ep-wide", None),
        case(
            "dataset-action-size",
            raw(|w| episode_with(w, "ep-act", &EpisodeMeta { action_dim: 1, ..meta() }, 2)),
            "incompatible_episode",
            "`action` shape [2] (dataset) vs [1] (episode)",
        )
        .at(EPISODE, "ep-act", None),
        case(
            "dataset-camera-set",
            raw(|w| {
                let mut m = meta();
                m.cameras.push(CameraSpec { name: "wrist".into(), ..m.cameras[0].clone() });
                episode_with(w, "ep-wrist", &m, 2);
            }),
            "incompatible_episode",
            "`observation.images.wrist` not in the dataset",
        )
        .at(EPISODE, "ep-wrist", None),
        case(
            "dataset-fps",
            raw(|w| episode_with(w, "ep-20hz", &EpisodeMeta { fps: 20.0, ..meta() }, 2)),
            "incompatible_episode",
            "fps 10 (dataset) vs 20 (episode)",
        )
        .at(EPISODE, "ep-20hz", None),
    ]
}

/// A complete episode with metadata `m` (every camera shows the fixture frame).
fn episode_with(
    w: &mut RecordingWriter<Cursor<Vec<u8>>>,
    uid: &str,
    m: &EpisodeMeta,
    steps: usize,
) {
    w.start_episode_with_uid(uid, m).unwrap();
    for k in 0..steps {
        let state: Vec<f32> = (0..m.state_dim).map(|i| (k * 10 + i) as f32).collect();
        let images: Vec<&[u8]> = m.cameras.iter().map(|_| PNG).collect();
        w.step(&StepInput {
            timestamp_s: k as f64 / m.fps,
            observation_state: &state,
            action: &vec![0.5; m.action_dim],
            actor: Actor::Policy,
            expert_kind: "",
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

/// A good episode, then episode `ep-channel` whose third step arrives on a new `/collab/step`
/// channel with the given schema.
fn bad_channel(
    schema_name: &str,
    schema_encoding: &str,
    data: &[u8],
    message_encoding: &str,
) -> Vec<u8> {
    raw(|w| {
        w.start_episode_with_uid("ep-channel", &meta()).unwrap();
        step(w, 0, |_| {});
        step(w, 1, |_| {});
        let id = w
            .add_channel(STEP, schema_name, schema_encoding, data, message_encoding)
            .unwrap();
        let t = w.next_log_time();
        w.write_to_channel(id, t, b"").unwrap();
    })
}

#[test]
fn every_malformed_input_is_rejected_quarantined_and_leaves_the_dataset_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let incoming = dir.path().join("incoming");
    std::fs::create_dir(&incoming).unwrap();
    let cases = catalogue();
    assert!(cases.len() >= 20);
    let mut names: Vec<_> = cases.iter().map(|c| c.name).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), cases.len(), "case names are distinct");

    let failures: Vec<String> = cases
        .iter()
        .enumerate()
        .filter_map(|(i, c)| {
            check_case(&ds, &incoming, i, c)
                .err()
                .map(|e| format!("{}: {e}", c.name))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );

    // Every case is listed once, with its kind; the dataset is still valid with the quarantine in it.
    let ls = collab_data(&[&"quarantine", &"ls", &ds, &"--json"]);
    let listed = stdout_json(&ls);
    let listed = listed.as_array().unwrap();
    assert_eq!(listed.len(), cases.len());
    for c in &cases {
        let e = listed
            .iter()
            .find(|e| {
                e["name"]
                    .as_str()
                    .unwrap()
                    .ends_with(&format!("-{}.mcap", c.name))
            })
            .unwrap();
        assert_eq!(e["reason"]["kind"], c.kind);
        assert_eq!(e["present"], true);
    }
    let table = collab_data(&[&"quarantine", &"ls", &ds]);
    let table = String::from_utf8(table.stdout).unwrap();
    assert!(
        table.contains("07-bad-chunk-crc-field.mcap") && table.contains("Chunk CRC failed"),
        "{table}"
    );
    let validate = collab_data(&[&"validate", &ds]);
    assert!(
        validate.status.success(),
        "{}",
        String::from_utf8_lossy(&validate.stdout)
    );
}

/// Runs one case; `Err` says what was wrong.
fn check_case(ds: &Path, incoming: &Path, i: usize, c: &Case) -> Result<(), String> {
    let file_name = format!("{:02}-{}.mcap", i + 1, c.name);
    let path = incoming.join(&file_name);
    match &c.input {
        Input::Bytes(b) => std::fs::write(&path, b).unwrap(),
        Input::Folder => std::fs::create_dir(&path).unwrap(),
    }
    let before = snapshot(ds);
    let out = collab_data(&[&"ingest", &path, &"--dataset", &ds, &"--json", &"--quiet"]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    if out.status.code() != Some(1) {
        return Err(format!(
            "exit {:?}, expected 1; stderr: {stderr}",
            out.status.code()
        ));
    }
    let report = stdout_json(&out);
    let rec = &report["recordings"][0];
    let message = rec["error"].as_str().unwrap_or_default();
    eprintln!("{:02} {:<26} {message}", i + 1, c.name); // the catalogue, with --nocapture
    let mut want = vec![format!("{}: ", path.display()), c.text.to_string()];
    want.extend(c.channel.map(|x| format!("channel {x}")));
    // A uid with control characters is shown quoted and escaped (never raw on a terminal).
    want.extend(c.episode.map(|x| {
        if x.contains(char::is_control) {
            format!("episode {x:?}")
        } else {
            format!("episode {x}")
        }
    }));
    want.extend(c.step.map(|x| format!("step {x}")));
    for w in &want {
        if !message.contains(w.as_str()) {
            return Err(format!("message {message:?} lacks {w:?}"));
        }
    }
    if !message.starts_with(&want[0]) || rec["error_kind"] != c.kind || rec["status"] != "rejected"
    {
        return Err(format!("got {rec}, expected kind {}", c.kind));
    }
    if !stderr.contains(message) {
        return Err(format!("stderr does not print the error: {stderr}"));
    }
    if snapshot(ds) != before {
        return Err("the dataset changed".into());
    }
    // The recording moved, whole, into the quarantine, beside a correct reason file.
    let quarantined = quarantine(ds).join(&file_name);
    if rec["quarantined"].as_str() != Some(quarantined.to_str().unwrap()) {
        return Err(format!(
            "reported quarantined as {}, expected {}",
            rec["quarantined"],
            quarantined.display()
        ));
    }
    if path.symlink_metadata().is_ok() {
        return Err("the rejected recording is still where it was".into());
    }
    let (size, blake3) = match &c.input {
        Input::Bytes(b) => {
            if std::fs::read(&quarantined).ok().as_deref() != Some(b.as_slice()) {
                return Err("the quarantined file differs from the recording".into());
            }
            let (s, h) = collab_ingest::quarantine::file_digest(&quarantined).unwrap();
            (Value::from(s), Value::from(h))
        }
        Input::Folder => {
            if !quarantined.is_dir() {
                return Err("the folder is not in quarantine".into());
            }
            (Value::Null, Value::Null)
        }
    };
    let reason_path = quarantine(ds).join(format!("{file_name}.reason.json"));
    let reason: Value = serde_json::from_slice(
        &std::fs::read(&reason_path).map_err(|e| format!("reason file: {e}"))?,
    )
    .map_err(|e| format!("reason file: {e}"))?;
    let expect = [
        ("format", Value::from("collab.quarantine.v1")),
        ("name", Value::from(file_name.as_str())),
        ("original_path", Value::from(path.to_str().unwrap())),
        ("file_name", Value::from(file_name.as_str())),
        ("size", size),
        ("blake3", blake3),
        ("kind", Value::from(c.kind)),
        ("message", Value::from(message)),
        ("channel", c.channel.map_or(Value::Null, Value::from)),
        ("episode", c.episode.map_or(Value::Null, Value::from)),
        ("step", c.step.map_or(Value::Null, Value::from)),
        ("checks", Value::from(1)),
        (
            "tool",
            Value::from(concat!("collab-data ", env!("CARGO_PKG_VERSION"))),
        ),
    ];
    for (k, v) in expect {
        if reason[k] != v {
            return Err(format!("reason {k} is {}, expected {v}", reason[k]));
        }
    }
    if !message.ends_with(reason["detail"].as_str().unwrap_or("?"))
        || !reason["detail"].as_str().unwrap().contains(c.text)
    {
        return Err(format!(
            "reason detail {} is not the end of the message",
            reason["detail"]
        ));
    }
    let when = reason["quarantined_at"].as_str().unwrap_or_default();
    if when.len() != 20 || !when.ends_with('Z') || reason["checked_at"] != when {
        return Err(format!(
            "quarantined_at {when:?} / checked_at {} are not RFC 3339 UTC",
            reason["checked_at"]
        ));
    }
    Ok(())
}

// -------------------------------------------------------------------------------------------
// truncation, retry, naming, options

#[test]
fn a_truncated_recording_is_ingested_and_reported_not_quarantined() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let mut w = writer();
    episode(&mut w, "ep-kept-0", 2);
    episode(&mut w, "ep-kept-1", 2);
    w.start_episode_with_uid("ep-cut", &meta()).unwrap();
    step(&mut w, 0, |_| {});
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, w.abandon().into_inner()).unwrap();

    let out = collab_data(&[&"ingest", &cut, &"--dataset", &ds, &"--json", &"--quiet"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = stdout_json(&out);
    assert_eq!(report["recordings"][0]["status"], "truncated");
    assert_eq!(report["recordings"][0]["error_kind"], "truncated");
    assert!(report["recordings"][0]["quarantined"].is_null());
    assert_eq!(report["episodes_added"], 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("truncated") && stderr.contains("episode ep-cut"),
        "{stderr}"
    );
    assert!(cut.exists(), "a truncated recording stays where it is");
    assert!(!quarantine(&ds).exists());
}

#[test]
fn retry_ingests_a_fixed_recording_and_records_a_new_reason_for_a_still_bad_one() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let nan = dir.path().join("nan.mcap");
    let late = dir.path().join("late.mcap");
    std::fs::write(&nan, bad_step("ep-nan", 1, |s| s.state[0] = f32::NAN)).unwrap();
    std::fs::write(&late, bad_step("ep-late", 1, |s| s.timestamp_s = 0.0)).unwrap();
    let out = collab_data(&[&"ingest", &nan, &late, &"--dataset", &ds, &"--quiet"]);
    assert_eq!(out.status.code(), Some(1));
    let q = quarantine(&ds);

    // Fixed in place (as a re-exported recording would be); the other one is still bad.
    let mut w = writer();
    episode(&mut w, "ep-fixed", 4);
    std::fs::write(q.join("nan.mcap"), done(w)).unwrap();
    let shown = stdout_json(&collab_data(&[
        &"quarantine",
        &"show",
        &ds,
        &"nan.mcap",
        &"--json",
    ]));
    assert_eq!(
        shown["intact"], false,
        "show notices the file changed: {shown}"
    );

    let out = collab_data(&[
        &"quarantine",
        &"retry",
        &ds,
        &"--all",
        &"--json",
        &"--quiet",
    ]);
    assert_eq!(out.status.code(), Some(1), "one is still rejected");
    let report = stdout_json(&out);
    let rows = report["recordings"].as_array().unwrap();
    let row = |n: &str| rows.iter().find(|r| r["name"] == n).unwrap().clone();
    assert_eq!(row("nan.mcap")["status"], "ingested");
    assert_eq!(row("late.mcap")["status"], "rejected");
    assert_eq!(row("late.mcap")["error_kind"], "timestamp_not_increasing");
    assert_eq!(report["episodes_added"], 1);
    assert_eq!(report["total_episodes"], 3);
    assert!(!q.join("nan.mcap").exists() && !q.join("nan.mcap.reason.json").exists());

    let episodes = stdout_json(&collab_data(&[&"episodes", &ds, &"--json"]));
    assert_eq!(
        episodes.as_array().unwrap().last().unwrap()["episode_uid"],
        "ep-fixed"
    );
    let late_reason = stdout_json(&collab_data(&[
        &"quarantine",
        &"show",
        &ds,
        &"late.mcap",
        &"--json",
    ]));
    assert_eq!(late_reason["reason"]["checks"], 2);
    assert_eq!(late_reason["intact"], true);
    assert_eq!(
        late_reason["reason"]["original_path"],
        late.to_str().unwrap()
    );
    assert!(late_reason["reason"]["message"]
        .as_str()
        .unwrap()
        .starts_with(q.join("late.mcap").to_str().unwrap()));

    // Names that are not entries (or try to leave the folder) are refused before anything runs.
    for (bad, why) in [
        ("nope.mcap", "no quarantined recording named \"nope.mcap\""),
        ("../ds", "\"../ds\" is not a quarantine entry name"),
        (
            "gap.mcap.reason.json",
            "\"gap.mcap.reason.json\" is not a quarantine entry name",
        ),
    ] {
        let out = collab_data(&[&"quarantine", &"retry", &ds, &bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(why), "{bad}: {stderr}");
        assert!(out.stdout.is_empty(), "{bad}: nothing ran");
    }
    assert!(q.join("late.mcap").exists());
    let validate = collab_data(&[&"validate", &ds]);
    assert!(
        validate.status.success(),
        "{}",
        String::from_utf8_lossy(&validate.stdout)
    );
}

#[test]
fn an_earlier_quarantined_file_of_the_same_name_is_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let bad = dir.path().join("bad.mcap");
    let contents = [b"first".to_vec(), b"second".to_vec(), vec![]];
    let q = quarantine(&ds);
    let names = ["bad.mcap", "bad.1.mcap", "bad.2.mcap"];
    for ((bytes, kind), name) in contents
        .iter()
        .zip(["not_mcap", "not_mcap", "empty_file"])
        .zip(names)
    {
        std::fs::write(&bad, bytes).unwrap();
        let out = collab_data(&[&"ingest", &bad, &"--dataset", &ds, &"--quiet", &"--json"]);
        assert_eq!(out.status.code(), Some(1));
        let rec = &stdout_json(&out)["recordings"][0];
        assert_eq!(rec["error_kind"], kind, "{rec}");
        assert_eq!(rec["quarantined"], q.join(name).to_str().unwrap(), "{rec}");
    }
    for (name, bytes) in ["bad.mcap", "bad.1.mcap", "bad.2.mcap"]
        .iter()
        .zip(&contents)
    {
        assert_eq!(&std::fs::read(q.join(name)).unwrap(), bytes, "{name}");
    }
    let ls = String::from_utf8(collab_data(&[&"quarantine", &"ls", &ds]).stdout).unwrap();
    assert!(
        ls.contains("bad.2.mcap") && ls.contains("empty_file") && ls.contains("not_mcap"),
        "{ls}"
    );
}

#[test]
fn no_quarantine_leaves_the_file_and_quarantine_dir_chooses_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"not mcap").unwrap();
    let out = collab_data(&[
        &"ingest",
        &bad,
        &"--dataset",
        &ds,
        &"--no-quarantine",
        &"--json",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(bad.exists() && !quarantine(&ds).exists());
    let report = stdout_json(&out);
    assert!(report["quarantine"].is_null());
    let rec = &report["recordings"][0];
    assert_eq!(
        (rec["status"].as_str(), rec["error_kind"].as_str()),
        (Some("rejected"), Some("not_mcap")),
        "{rec}"
    );
    assert!(rec["error"]
        .as_str()
        .unwrap()
        .starts_with(&format!("{}: not an MCAP file", bad.display())));
    assert!(
        rec["quarantined"].is_null() && rec["quarantine_error"].is_null(),
        "{rec}"
    );

    // Elsewhere, on another file system where there is one (/dev/shm): copied, then removed.
    let shm = Path::new("/dev/shm");
    let elsewhere = if shm.is_dir() {
        tempfile::tempdir_in(shm).unwrap()
    } else {
        tempfile::tempdir().unwrap()
    };
    let out = collab_data(&[
        &"ingest",
        &bad,
        &"--dataset",
        &ds,
        &"--quarantine",
        &elsewhere.path(),
        &"--quiet",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(!bad.exists());
    assert_eq!(
        std::fs::read(elsewhere.path().join("bad.mcap")).unwrap(),
        b"not mcap"
    );
    assert!(elsewhere.path().join("bad.mcap.reason.json").exists());
    assert!(!quarantine(&ds).exists());
    let ls = stdout_json(&collab_data(&[
        &"quarantine",
        &"ls",
        &ds,
        &"--quarantine",
        &elsewhere.path(),
        &"--json",
    ]));
    assert_eq!(ls[0]["reason"]["kind"], "not_mcap");
}

#[test]
fn a_quarantine_made_before_the_dataset_does_not_stop_its_creation() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("new-ds");
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"").unwrap();
    let out = collab_data(&[&"ingest", &bad, &"--dataset", &ds, &"--quiet", &"--json"]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(
        stdout_json(&out)["recordings"][0]["error_kind"],
        "empty_file"
    );
    assert!(quarantine(&ds).join("bad.mcap").exists());

    let good = dir.path().join("good.mcap");
    let mut w = writer();
    episode(&mut w, "ep-0", 2);
    std::fs::write(&good, done(w)).unwrap();
    let out = collab_data(&[&"ingest", &good, &"--dataset", &ds, &"--json", &"--quiet"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout_json(&out)["total_episodes"], 1);
    // The quarantine moved into the new dataset's store with it, its reason intact.
    let ls = stdout_json(&collab_data(&[&"quarantine", &"ls", &ds, &"--json"]));
    assert_eq!(ls.as_array().unwrap().len(), 1);
    assert_eq!(
        (ls[0]["name"].as_str(), ls[0]["reason"]["kind"].as_str()),
        (Some("bad.mcap"), Some("empty_file"))
    );
    assert!(quarantine(&ds).join("bad.mcap.reason.json").exists());
    assert!(collab_data(&[&"validate", &ds]).status.success());
}

#[test]
fn quarantine_edges_devices_repeats_hand_ingest_and_folder_walks() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path());
    let q = quarantine(&ds);
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, bad_step("ep-nan", 0, |s| s.state[0] = f32::NAN)).unwrap();

    // Given twice: moved once, the second is reported; a device is never moved.
    let out = collab_data(&[
        &"ingest",
        &bad,
        &bad,
        &"/dev/null",
        &"--dataset",
        &ds,
        &"--json",
        &"--quiet",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let report = stdout_json(&out);
    let recs = report["recordings"].as_array().unwrap();
    assert_eq!(recs[0]["quarantined"], q.join("bad.mcap").to_str().unwrap());
    assert!(
        recs[1]["quarantine_error"]
            .as_str()
            .unwrap()
            .contains("given twice"),
        "{}",
        recs[1]
    );
    assert_eq!(recs[2]["error_kind"], "not_a_file");
    assert!(
        recs[2]["quarantine_error"]
            .as_str()
            .unwrap()
            .contains("left in place"),
        "{}",
        recs[2]
    );
    assert!(Path::new("/dev/null").exists());
    assert_eq!(
        stdout_json(&collab_data(&[&"quarantine", &"ls", &ds, &"--json"]))
            .as_array()
            .unwrap()
            .len(),
        1
    );

    // A folder holding the dataset: its _collab/ is not searched for recordings.
    let mut w = writer();
    episode(&mut w, "ep-walk", 2);
    std::fs::write(dir.path().join("walk.mcap"), done(w)).unwrap();
    let out = collab_data(&[
        &"ingest",
        &dir.path(),
        &"--dataset",
        &ds,
        &"--json",
        &"--quiet",
    ]);
    let report = stdout_json(&out);
    let read: Vec<&str> = report["recordings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["path"].as_str().unwrap())
        .collect();
    assert!(read.iter().all(|p| !p.contains("_collab")), "{read:?}");
    let shown = stdout_json(&collab_data(&[
        &"quarantine",
        &"show",
        &ds,
        &"bad.mcap",
        &"--json",
    ]));
    assert_eq!(shown["reason"]["checks"], 1);

    // Fixed in place and ingested by hand: it leaves the quarantine (a retry would double it).
    let mut w = writer();
    episode(&mut w, "ep-by-hand", 2);
    std::fs::write(q.join("bad.mcap"), done(w)).unwrap();
    let out = collab_data(&[
        &"ingest",
        &q.join("bad.mcap"),
        &"--dataset",
        &ds,
        &"--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!q.join("bad.mcap").exists() && !q.join("bad.mcap.reason.json").exists());
    // ... and a still-bad one ingested by hand only gets its reason updated, in place.
    std::fs::write(q.join("again.mcap"), b"junk").unwrap();
    let out = collab_data(&[
        &"ingest",
        &q.join("again.mcap"),
        &"--dataset",
        &ds,
        &"--quiet",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let shown = stdout_json(&collab_data(&[
        &"quarantine",
        &"show",
        &ds,
        &"again.mcap",
        &"--json",
    ]));
    assert_eq!(
        (shown["reason"]["kind"].as_str(), shown["present"].as_bool()),
        (Some("not_mcap"), Some(true))
    );
}
