//! The importer against files other writers make: CDR built byte by byte (both byte orders),
//! JSON channels, and a collab.v1 recording's own protobuf channels read through a mapping.
//! (tests/test_import_ros2.py does the same with the official ROS 2 writer, end to end.)

mod common;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;

use collab_ingest::{
    import_recording_bytes, read_recording_bytes, Actor, IngestError, LoadedMapping, Mapping,
    StepInput,
};
use re_cdr::{BigEndian, ByteOrder, CdrWriter, LittleEndian};

const SEP: &str =
    "================================================================================";

fn joint_state_schema() -> String {
    format!(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
         {SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    )
}

/// A sensor_msgs/JointState in CDR with the encapsulation header of `BO`.
fn joint_state<BO: ByteOrder + 'static>(stamp_ns: i64, names: &[&str], pos: &[f64]) -> Vec<u8> {
    let big = std::any::TypeId::of::<BO>() == std::any::TypeId::of::<BigEndian>();
    let mut body = Vec::new();
    {
        let mut w = CdrWriter::<BO>::new(&mut body);
        w.write_i32((stamp_ns / 1_000_000_000) as i32);
        w.write_u32((stamp_ns % 1_000_000_000) as u32);
        w.write_string("base");
        w.write_sequence_length(names.len());
        for n in names {
            w.write_string(n);
        }
        w.write_sequence_length(pos.len());
        for p in pos {
            w.write_f64(*p);
        }
        w.write_sequence_length(0);
        w.write_sequence_length(0);
    }
    let mut out = vec![0, if big { 0 } else { 1 }, 0, 0];
    out.extend(body);
    out
}

struct Mcap {
    w: mcap::Writer<Cursor<Vec<u8>>>,
    seq: u32,
}

impl Mcap {
    fn new() -> Mcap {
        Mcap {
            w: mcap::Writer::new(Cursor::new(Vec::new())).unwrap(),
            seq: 0,
        }
    }

    fn channel(&mut self, topic: &str, schema: Option<(&str, &str, &[u8])>, enc: &str) -> u16 {
        let sid = match schema {
            Some((name, senc, data)) => self.w.add_schema(name, senc, data).unwrap(),
            None => 0,
        };
        self.w
            .add_channel(sid, topic, enc, &BTreeMap::new())
            .unwrap()
    }

    fn write(&mut self, channel: u16, t_ns: u64, data: &[u8]) {
        self.seq += 1;
        let h = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.seq,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.w.write_to_known_channel(&h, data).unwrap();
    }

    fn finish(mut self) -> Vec<u8> {
        self.w.finish().unwrap();
        self.w.into_inner().into_inner()
    }
}

fn mapping(text: &str) -> LoadedMapping {
    LoadedMapping {
        mapping: Mapping::parse(Path::new("map.toml"), text).unwrap(),
        path: "map.toml".into(),
        digest: blake3::hash(text.as_bytes()).to_hex().to_string(),
    }
}

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000 * 1_000_000_000;

/// Joint states at 100 Hz (names in another order than the mapping's) and a JSON command at
/// 50 Hz, `secs` long.
fn cdr_and_json_file<BO: ByteOrder + 'static>(secs: u64, header_skew_ns: i64) -> Vec<u8> {
    let mut m = Mcap::new();
    let schema = joint_state_schema();
    let js = m.channel(
        "/joint_states",
        Some(("sensor_msgs/msg/JointState", "ros2msg", schema.as_bytes())),
        "cdr",
    );
    let cmd = m.channel("/cmd", None, "json");
    let other = m.channel("/rosout", None, "json");
    for k in 0..secs * 100 {
        let t = T0 + k * 10 * MS;
        let v = k as f64;
        let stamp = t as i64 + header_skew_ns;
        m.write(js, t, &joint_state::<BO>(stamp, &["b", "a"], &[v, v + 0.5]));
        if k % 2 == 0 {
            let c = serde_json::json!({"cmd": {"v": [k as f64 / 2.0, -1.0]}, "active": (k / 20) % 2 == 1});
            m.write(cmd, t + 3 * MS, c.to_string().as_bytes());
        }
        if k % 50 == 0 {
            m.write(other, t, br#"{"msg": "hello"}"#);
        }
    }
    m.finish()
}

const CDR_MAP: &str = r#"
fps = 10
task = "reach"
[[state]]
topic = "/joint_states"
schema = "sensor_msgs/JointState"
field = "position"
names = ["a", "b"]
[[action]]
topic = "/cmd"
field = "cmd.v"
[actor]
topic = "/cmd"
field = "active"
"#;

#[test]
fn ros2_cdr_in_both_byte_orders_and_json_align_to_the_control_clock() {
    for bytes in [
        cdr_and_json_file::<LittleEndian>(2, 0),
        cdr_and_json_file::<BigEndian>(2, 0),
    ] {
        let rec = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(CDR_MAP)).unwrap();
        let ep = &rec.episodes[0];
        // The clock starts at the command's first message (3 ms after the joints'), so
        // `previous` takes joint sample 10k (at 100k ms, 3 ms stale) and command k*5.
        let n = ep.len();
        assert!(n >= 19, "{n} steps");
        for k in 0..n {
            let j = (10 * k) as f32;
            assert_eq!(&ep.states[2 * k..2 * k + 2], &[j + 0.5, j], "step {k}");
            assert_eq!(&ep.actions[2 * k..2 * k + 2], &[(5 * k) as f32, -1.0]);
            let active = ((10 * k) / 20) % 2 == 1;
            assert_eq!(
                ep.actors[k],
                if active { Actor::Expert } else { Actor::Policy }
            );
        }
        assert_eq!(ep.meta.state_names, vec!["a", "b"]);
        let report = rec.import.unwrap();
        let streams: BTreeMap<_, _> = report
            .streams
            .iter()
            .map(|s| (s.role.as_str(), s))
            .collect();
        assert!((streams["state[0]"].staleness_max_s.unwrap() - 0.003).abs() < 1e-9);
        assert_eq!(streams["action[0]"].staleness_max_s, Some(0.0));
        let rosout = report.topics.iter().find(|t| t.topic == "/rosout").unwrap();
        assert!(
            rosout.roles.is_empty(),
            "an unrelated topic is listed, unused"
        );
        assert_eq!(report.dropped, 0);
    }
}

#[test]
fn header_stamps_place_samples_and_a_stale_stream_drops_ticks() {
    // Header stamps 40 ms behind log_time: with stamp = "header" the samples are placed 40 ms
    // earlier, so each tick takes a later message than by log_time (still 3 ms stale).
    let bytes = cdr_and_json_file::<LittleEndian>(1, -40_000_000);
    let text = CDR_MAP.replace(
        "names = [\"a\", \"b\"]",
        "names = [\"a\", \"b\"]\nstamp = \"header\"\nmax_staleness_s = 0.025",
    );
    let rec = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(&text)).unwrap();
    let ep = &rec.episodes[0];
    // The clock starts at the command (T0 + 3 ms); the newest joint stamp at or before tick
    // T0 + 3 ms + k*100 ms is message 10k + 4 (sent at T0 + 100k + 40 ms, stamped T0 + 100k).
    for k in 0..ep.len() {
        assert_eq!(ep.states[2 * k + 1], (10 * k + 4) as f32, "step {k}");
    }
    // A limit below the 3 ms staleness drops every tick: the file is refused, not filled in.
    let text = CDR_MAP.replace(
        "names = [\"a\", \"b\"]",
        "names = [\"a\", \"b\"]\nmax_staleness_s = 0.001",
    );
    let bytes = cdr_and_json_file::<LittleEndian>(1, 0);
    let err = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(&text)).unwrap_err();
    assert_eq!(err.kind(), "no_steps", "{err}");
    assert!(err.to_string().contains("state[0]"), "{err}");
}

#[test]
fn a_field_the_schema_lacks_or_a_type_that_differs_is_refused_naming_topic_and_field() {
    let bytes = cdr_and_json_file::<LittleEndian>(1, 0);
    let cases = [
        (
            CDR_MAP.replace("field = \"position\"", "field = \"positionz\""),
            "positionz",
            "has no field \"positionz\"",
        ),
        (
            CDR_MAP.replace(
                "schema = \"sensor_msgs/JointState\"",
                "schema = \"geometry_msgs/Twist\"",
            ),
            "",
            "wants schema geometry_msgs/Twist",
        ),
        (
            CDR_MAP
                .replace("field = \"position\"", "field = \"header.frame_id\"")
                .replace("names = [\"a\", \"b\"]\n", ""),
            "header.frame_id",
            "expected a number",
        ),
    ];
    for (text, field, says) in cases {
        let err = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(&text)).unwrap_err();
        assert!(matches!(err, IngestError::FieldMismatch { .. }), "{err}");
        let at = err.location();
        assert_eq!(at.channel.as_deref(), Some("/joint_states"));
        assert_eq!(at.field.as_deref().unwrap_or(""), field);
        assert!(err.to_string().contains(says), "{err}");
    }
    let text = CDR_MAP.replace("/cmd\"\nfield = \"cmd.v\"", "/missing\"\nfield = \"v\"");
    let err = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(&text)).unwrap_err();
    assert_eq!(err.kind(), "missing_topic");
    assert_eq!(err.location().channel.as_deref(), Some("/missing"));
}

#[test]
fn mapping_errors_name_the_key() {
    let bad = [
        ("fps = 2.5\ntask = \"t\"\n[[state]]\ntopic=\"/a\"\nfield=\"x\"\n[[action]]\ntopic=\"/a\"\nfield=\"x\"\n", "key fps"),
        ("fps = 10\ntask = \"t\"\n[[action]]\ntopic=\"/a\"\nfield=\"x\"\n", "state"),
        ("fps = 10\ntask = \"t\"\nstate_topic = 1\n", "line 3"),
        ("fps = 10\ntask = \"t\"\nactor = \"robot\"\n[[state]]\ntopic=\"/a\"\nfield=\"x\"\n[[action]]\ntopic=\"/a\"\nfield=\"x\"\n", "key actor"),
    ];
    for (text, says) in bad {
        let err = Mapping::parse(Path::new("m.toml"), text).unwrap_err();
        assert_eq!(err.kind(), "mapping");
        let msg = err.to_string();
        assert!(
            msg.starts_with("m.toml: mapping") && msg.contains(says),
            "{msg}"
        );
    }
}

#[test]
fn a_collab_v1_recordings_protobuf_channels_import_through_a_mapping() {
    let meta = common::meta(vec![common::camera(
        "main",
        8,
        6,
        collab_ingest::ImageFormat::Png,
    )]);
    let mut w = common::new_writer();
    w.start_episode(&meta).unwrap();
    let frames: Vec<Vec<u8>> = (0..12).map(|k| common::png(8, 6, k)).collect();
    for (k, frame) in frames.iter().enumerate() {
        w.step(&StepInput {
            timestamp_s: k as f64 * 0.1,
            observation_state: &common::state(k),
            action: &common::action(k),
            actor: common::actor(k),
            expert_kind: "scripted",
            expert_latency_s: 0.0,
            reward: 0.0,
            success: false,
            images: &[frame.as_slice()],
            log_time: Some(T0 + k as u64 * 100 * MS),
        })
        .unwrap();
    }
    w.end_episode(false, "timeout").unwrap();
    let bytes = common::finish(w);
    let text = r#"
fps = 10
task = "from-protobuf"
[alignment]
max_staleness_s = 0.0
[[state]]
topic = "/collab/step"
field = "observation_state"
[[action]]
topic = "/collab/step"
field = "action"
[[camera]]
name = "main"
topic = "/camera/main"
"#;
    let rec = import_recording_bytes(Path::new("a.mcap"), &bytes, &mapping(text)).unwrap();
    let own = read_recording_bytes(Path::new("a.mcap"), &bytes).unwrap();
    let (a, b) = (&rec.episodes[0], &own.episodes[0]);
    assert_eq!(a.len(), b.len());
    assert_eq!((&a.states, &a.actions), (&b.states, &b.actions));
    assert_eq!(
        a.cameras["main"].frames, frames,
        "frames passed through byte for byte"
    );
    assert_eq!(a.meta.task, "from-protobuf");
}

/// JSON joints at 20 Hz and commands at 10 Hz over `spans` (seconds from T0), with a marker
/// message at each span's start, a task topic, and a metadata record.
fn episodic_file(spans: &[(u64, u64)]) -> Vec<u8> {
    let mut m = Mcap::new();
    let joints = m.channel("/q", None, "json");
    let cmd = m.channel("/cmd", None, "json");
    let marker = m.channel("/episode", None, "json");
    let task = m.channel("/task", None, "json");
    m.w.write_metadata(&mcap::records::Metadata {
        name: "robot".into(),
        metadata: BTreeMap::from([("instruction".into(), "put the cube away".into())]),
    })
    .unwrap();
    for (i, &(a, b)) in spans.iter().enumerate() {
        let start = T0 + a * 1000 * MS;
        m.write(marker, start, b"{}");
        m.write(task, start, format!(r#"{{"data": "task-{i}"}}"#).as_bytes());
        for k in 0..(b - a) * 20 {
            let t = start + k * 50 * MS;
            m.write(joints, t, format!(r#"{{"q": [{i}, {k}]}}"#).as_bytes());
            if k % 2 == 0 {
                m.write(
                    cmd,
                    t,
                    format!(r#"{{"v": {k}, "done": {}}}"#, k + 2 >= (b - a) * 20).as_bytes(),
                );
            }
        }
    }
    m.finish()
}

const EPISODIC_MAP: &str = r#"
fps = 10
task = { topic = "/task" }
instruction = { metadata = "robot", key = "instruction" }
actor = "policy"
success = { topic = "/cmd", field = "done" }
[episodes]
split = "SPLIT"
[[state]]
topic = "/q"
field = "q"
labels = ["episode", "k"]
[[action]]
topic = "/cmd"
field = "v"
"#;

#[test]
fn episodes_split_at_markers_or_gaps_with_their_task_instruction_and_success() {
    let bytes = episodic_file(&[(0, 2), (5, 6), (9, 12)]);
    for split in [
        "marker\"\nmarker_topic = \"/episode",
        "gap\"\ngap_s = \"1.0",
    ] {
        let text = EPISODIC_MAP
            .replace("SPLIT", split)
            .replace("gap_s = \"1.0\"", "gap_s = 1.0");
        let rec = import_recording_bytes(Path::new("e.mcap"), &bytes, &mapping(&text)).unwrap();
        assert_eq!(rec.episodes.len(), 3, "{split}");
        for (i, (ep, secs)) in rec.episodes.iter().zip([2u64, 1, 3]).enumerate() {
            // 10 Hz over the span, ending at the last command (sent 100 ms before the end).
            assert_eq!(ep.len() as u64, secs * 10, "{split}: episode {i}");
            assert!(
                ep.states.chunks(2).all(|s| s[0] == i as f32),
                "no frame from another span"
            );
            assert_eq!(
                ep.states[1], 0.0,
                "each episode starts at its span's first sample"
            );
            assert_eq!(ep.meta.task, format!("task-{i}"));
            assert_eq!(ep.meta.instruction, "put the cube away");
            assert_eq!(ep.meta.state_names, vec!["episode", "k"]);
            assert!(ep.actors.iter().all(|a| *a == Actor::Policy));
            assert!(ep.meta.success && *ep.success.last().unwrap() && !ep.success[0]);
            assert_eq!(ep.uid, format!("e{i:04}"));
        }
    }
    let text = EPISODIC_MAP
        .replace("SPLIT", "file")
        .replace("key = \"instruction\"", "key = \"goal\"");
    let err = import_recording_bytes(Path::new("e.mcap"), &bytes, &mapping(&text)).unwrap_err();
    assert_eq!(err.kind(), "missing_topic", "{err}");
    assert!(
        err.to_string()
            .contains("no metadata record \"robot\" with key \"goal\""),
        "{err}"
    );
}

#[test]
fn a_file_cut_short_imports_nothing_and_a_flipped_byte_is_corrupt() {
    let bytes = cdr_and_json_file::<LittleEndian>(2, 0);
    let cut = &bytes[..bytes.len() / 2];
    let rec = import_recording_bytes(Path::new("a.mcap"), cut, &mapping(CDR_MAP)).unwrap();
    assert!(rec.episodes.is_empty() && rec.import.is_none());
    let t = rec.truncated.expect("reported as cut");
    assert_eq!(t.file_len, cut.len() as u64);
    assert!(t
        .to_error(Path::new("a.mcap"))
        .to_string()
        .contains("truncated"));
    // A byte flipped inside a chunk fails its CRC: the whole file is refused.
    let mut bad = bytes.clone();
    let at = bad.len() / 3;
    bad[at] ^= 0x40;
    let err = import_recording_bytes(Path::new("a.mcap"), &bad, &mapping(CDR_MAP)).unwrap_err();
    assert!(matches!(err.kind(), "corrupt" | "bad_message"), "{err}");
}

#[test]
fn split_at_drops_makes_each_run_of_kept_steps_its_own_episode() {
    // Joints at 20 Hz for 3 s; commands at 10 Hz, silent from 1.1 s to 1.5 s.
    let mut m = Mcap::new();
    let joints = m.channel("/q", None, "json");
    let cmd = m.channel("/cmd", None, "json");
    for k in 0..60u64 {
        m.write(
            joints,
            T0 + k * 50 * MS,
            format!(r#"{{"q": [0, {k}]}}"#).as_bytes(),
        );
        if k % 2 == 0 && !(22..=30).contains(&k) {
            m.write(
                cmd,
                T0 + k * 50 * MS,
                format!(r#"{{"v": {k}, "done": false}}"#).as_bytes(),
            );
        }
    }
    let bytes = m.finish();
    let base = EPISODIC_MAP
        .replace("task = { topic = \"/task\" }", "task = \"t\"")
        .replace(
            "instruction = { metadata = \"robot\", key = \"instruction\" }\n",
            "",
        )
        .replace("SPLIT", "file");
    // Ticks 12..=15 find the command at 1.0 s staler than 0.1 s: dropped either way.
    let one = import_recording_bytes(Path::new("s.mcap"), &bytes, &mapping(&base)).unwrap();
    assert_eq!(one.episodes.len(), 1);
    assert_eq!(one.episodes[0].len(), 26);
    let ts = &one.episodes[0].timestamps;
    assert!(
        (ts[12] - ts[11] - 0.5).abs() < 1e-9,
        "the drop shows in the recorded time"
    );
    let text = base.replace(
        "split = \"file\"",
        "split = \"file\"\nsplit_at_drops = true",
    );
    let two = import_recording_bytes(Path::new("s.mcap"), &bytes, &mapping(&text)).unwrap();
    let lens: Vec<usize> = two.episodes.iter().map(|e| e.len()).collect();
    assert_eq!(lens, vec![12, 14]);
    assert_eq!(two.episodes[1].uid, "e0000-1");
    assert_eq!(
        two.episodes[1].timestamps[0], 0.0,
        "each episode's time starts at its first step"
    );
    assert_eq!(
        two.episodes[1].states[1], 32.0,
        "tick 16 takes joint message 32"
    );
    let r = two.import.unwrap();
    assert_eq!((r.dropped, r.episodes[0].episodes), (4, 2));
}

#[test]
fn the_documented_example_mapping_parses_as_documented() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/mapping.md"))
        .unwrap();
    let start = doc
        .find("```toml\n")
        .expect("docs/mapping.md has a toml example")
        + 8;
    let text = &doc[start..start + doc[start..].find("```").unwrap()];
    let m = Mapping::parse(Path::new("docs/mapping.md"), text).unwrap();
    assert_eq!(
        (
            m.name.as_str(),
            m.fps,
            m.state.len(),
            m.action.len(),
            m.cameras.len()
        ),
        ("ur5-teleop", 10.0, 2, 1, 2)
    );
    assert!(
        matches!(&m.actor, collab_ingest::import::mapping::ActorSource::Topic(a) if a.topic == "/teleop/active" && a.max_staleness_s == Some(f64::INFINITY))
    );
    assert_eq!(
        m.success,
        Some(collab_ingest::import::mapping::SuccessSource::Constant(
            false
        ))
    );
    assert_eq!(m.meta.operator_id, "op-7");
    // A typo inside an inline table is an error, not a silently ignored key.
    let typo = text.replace("expert_when = true", "expert_whn = true");
    let err = Mapping::parse(Path::new("m.toml"), &typo).unwrap_err();
    assert!(
        err.to_string().contains("actor") || err.to_string().contains("topic"),
        "{err}"
    );
}
