//! Importing foreign MCAP recordings (ROS 2 bags first) through a declarative mapping
//! (docs/mapping.md).
//!
//! [`import_recording`] turns one file into a [`Recording`] of whole episodes, exactly as
//! [`crate::read_recording`] does for collab.v1, plus the [`ImportReport`] that says what it had
//! to align or drop. The pipeline treats both alike: exactly-once by content, quarantine with a
//! located reason, one commit per run.
//!
//! A run: read every record once (chunks CRC-checked); open a decoder for each mapped topic's
//! channel and check every mapped field against its schema; decode the mapped messages into
//! per-stream samples (numbers, frames, flags, texts), each at its `log_time` or `header.stamp`;
//! split the samples into episodes; on each episode lay the control clock (`fps`, from the
//! moment every required stream has a sample) and let the alignment rule pick one sample of
//! each stream per tick; a tick where some stream's pick is staler than its limit is dropped and
//! counted, never filled in.
//!
//! Identity: the recording uid is `ros2-` and the first 32 hex digits of the file's BLAKE3, the
//! episodes are `e0000`, `e0001`, … in file order, and each episode's content hash covers the
//! mapping's digest and every value it holds. So the same file imported again adds nothing,
//! and the same file under another mapping is refused as other content under the same uid.

mod align;
mod decode;
mod image;
pub mod mapping;
pub mod report;

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;

use crate::episode::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta};
use crate::error::{IngestError, Location};
use crate::reader::Recording;
use align::Ns;
use decode::{Codec, Decoded, FieldPath, Want};
use mapping::{ActorSource, Rule, Split, Stamp, SuccessSource, Text};
pub use mapping::{LoadedMapping, Mapping};
pub use report::ImportReport;
use report::{CameraAlignment, EpisodeSteps, StreamReport, TopicReport};

/// Reads `path` through the mapping.
pub fn import_recording(path: &Path, mapping: &LoadedMapping) -> Result<Recording, IngestError> {
    let meta = std::fs::metadata(path).map_err(|e| IngestError::io(path, e))?;
    if !meta.is_file() {
        return Err(IngestError::NotAFile {
            at: Box::new(Location::file(path)),
            what: if meta.is_dir() {
                "a directory".into()
            } else {
                "not a regular file".into()
            },
        });
    }
    // Each read thread keeps its buffer for the next file (a fresh one per file cost more in
    // page faults than the read itself), unless the file was a large one.
    thread_local! {
        static BUF: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    const KEEP: usize = 256 << 20;
    BUF.with(|buf| {
        let mut buf = buf.borrow_mut();
        buf.clear();
        let read = std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_to_end(&mut f, &mut buf))
            .map_err(|e| IngestError::io(path, e));
        let out = read.and_then(|_| import_recording_bytes(path, &buf, mapping));
        if buf.capacity() > KEEP {
            *buf = Vec::new();
        }
        out
    })
}

/// Reads a recording held in memory through the mapping; `label` names it in errors.
pub fn import_recording_bytes(
    label: &Path,
    bytes: &[u8],
    mapping: &LoadedMapping,
) -> Result<Recording, IngestError> {
    let at = || Location::file(label);
    if bytes.is_empty() {
        return Err(IngestError::EmptyFile { at: Box::new(at()) });
    }
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(IngestError::NotMcap {
            at: Box::new(at()),
            reason: "the file does not start with the MCAP magic".into(),
        });
    }
    let roles = Role::all(&mapping.mapping);
    let mut file = match read_file(label, bytes, &roles) {
        Ok(f) => f,
        // A file cut short may still be being written (a recorder running, an upload not
        // finished): nothing of it is imported and it stays where it is, reported as truncated.
        // Its complete part is not imported either: the file's uid is its content's hash, so
        // the finished file is another recording, which would hold the same steps again.
        Err(IngestError::Truncated { reason, .. }) => {
            return Ok(Recording {
                path: label.to_path_buf(),
                recording_uid: String::new(),
                metadata: BTreeMap::new(),
                episodes: Vec::new(),
                truncated: Some(crate::reader::Truncation {
                    episode_uid: None,
                    steps_read: 0,
                    file_len: bytes.len() as u64,
                    data_complete: false,
                    reason: format!("{reason}; nothing of a cut file is imported"),
                }),
                import: None,
            })
        }
        Err(e) => return Err(e),
    };
    let file_blake3 = blake3::hash(bytes).to_hex().to_string();
    let recording_uid = format!("ros2-{}", &file_blake3[..32]);
    let imported = Importer {
        label,
        lm: mapping,
        roles: &roles,
        file: &mut file,
    }
    .run(&recording_uid, &file_blake3)?;
    let metadata = BTreeMap::from([
        ("recording_uid".to_string(), recording_uid.clone()),
        ("mapping".to_string(), mapping.mapping.name.clone()),
        ("mapping_blake3".to_string(), mapping.digest.clone()),
        ("file_blake3".to_string(), file_blake3),
    ]);
    Ok(Recording {
        path: label.to_path_buf(),
        recording_uid,
        metadata,
        episodes: imported.episodes,
        truncated: None,
        import: Some(Box::new(imported.report)),
    })
}

// -------------------------------------------------------------------------------------------
// roles: what the mapping asks of each topic

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    State(usize),
    Action(usize),
    Camera(usize),
    Actor { expert_when: bool },
    Reward,
    Success,
    Marker,
    Task,
    Instruction,
}

/// One use of one topic.
#[derive(Debug, Clone)]
struct Role {
    name: String,
    kind: Kind,
    topic: String,
    schema: Option<String>,
    stamp: Stamp,
    /// Aligned to the clock (a tick needs a fresh sample), with this limit in seconds.
    staleness: Option<f64>,
    paths: Vec<String>,
    /// Pick elements of the one array field by position, or by name in `names_field`.
    index: Vec<usize>,
    names: Vec<String>,
    names_field: String,
    labels: Vec<String>,
}

impl Role {
    fn new(name: String, kind: Kind, topic: &str) -> Role {
        Role {
            name,
            kind,
            topic: topic.into(),
            schema: None,
            stamp: Stamp::LogTime,
            staleness: None,
            paths: Vec::new(),
            index: Vec::new(),
            names: Vec::new(),
            names_field: "name".into(),
            labels: Vec::new(),
        }
    }

    fn all(m: &Mapping) -> Vec<Role> {
        let limit = |s: Option<f64>| Some(s.unwrap_or(m.alignment.max_staleness_s));
        let mut out = Vec::new();
        for (group, streams) in [("state", &m.state), ("action", &m.action)] {
            for (i, s) in streams.iter().enumerate() {
                let kind = if group == "state" {
                    Kind::State(i)
                } else {
                    Kind::Action(i)
                };
                out.push(Role {
                    schema: s.schema.clone(),
                    stamp: s.stamp,
                    staleness: limit(s.max_staleness_s),
                    paths: s.paths().iter().map(|p| p.to_string()).collect(),
                    index: s.index.clone(),
                    names: s.names.clone(),
                    names_field: s.names_field.clone(),
                    labels: s.labels.clone(),
                    ..Role::new(format!("{group}[{i}]"), kind, &s.topic)
                });
            }
        }
        for (i, c) in m.cameras.iter().enumerate() {
            out.push(Role {
                schema: c.schema.clone(),
                stamp: c.stamp,
                staleness: limit(c.max_staleness_s),
                ..Role::new(format!("camera.{}", c.name), Kind::Camera(i), &c.topic)
            });
        }
        if let ActorSource::Topic {
            topic,
            field,
            expert_when,
            schema,
            stamp,
            max_staleness_s,
        } = &m.actor
        {
            out.push(Role {
                schema: schema.clone(),
                stamp: *stamp,
                staleness: limit(*max_staleness_s),
                paths: vec![field.clone()],
                ..Role::new(
                    "actor".into(),
                    Kind::Actor {
                        expert_when: *expert_when,
                    },
                    topic,
                )
            });
        }
        let success = match &m.success {
            Some(SuccessSource::Topic(s)) => Some(s),
            _ => None,
        };
        for (name, kind, scalar) in [
            ("reward", Kind::Reward, m.reward.as_ref()),
            ("success", Kind::Success, success),
        ] {
            if let Some(r) = scalar {
                out.push(Role {
                    schema: r.schema.clone(),
                    stamp: r.stamp,
                    staleness: limit(r.max_staleness_s),
                    paths: vec![r.field.clone()],
                    ..Role::new(name.into(), kind, &r.topic)
                });
            }
        }
        if let (Split::Marker, Some(t)) = (m.episodes.split, &m.episodes.marker_topic) {
            out.push(Role::new("episodes.marker_topic".into(), Kind::Marker, t));
        }
        for (name, kind, text) in [
            ("task", Kind::Task, Some(&m.task)),
            ("instruction", Kind::Instruction, m.instruction.as_ref()),
        ] {
            if let Some(Text::Topic { topic, field }) = text {
                out.push(Role {
                    paths: vec![field.clone()],
                    ..Role::new(name.into(), kind, topic)
                });
            }
        }
        out
    }

    fn want(&self) -> Want {
        match self.kind {
            Kind::State(_) | Kind::Action(_) | Kind::Reward => Want::Numbers,
            Kind::Actor { .. } | Kind::Success => Want::Flag,
            Kind::Task | Kind::Instruction => Want::Text,
            Kind::Camera(_) | Kind::Marker => Want::Numbers,
        }
    }
}

// -------------------------------------------------------------------------------------------
// reading: records -> per-role samples

/// One camera frame as sent.
#[derive(Debug, Clone)]
enum Frame {
    /// The message itself, decoded only if a step picks it (a 30 Hz camera read at 10 Hz
    /// never decodes or copies two frames in three).
    Pending(Vec<u8>),
    Raw {
        width: u32,
        height: u32,
        encoding: String,
        step: u32,
        data: Vec<u8>,
    },
    Compressed {
        format: String,
        data: Vec<u8>,
    },
}

/// A role's samples, in time order once read.
#[derive(Default)]
struct Samples {
    times: Vec<Ns>,
    /// Numbers per sample (`width` each): state, action, reward, flags as 0/1.
    width: usize,
    values: Vec<f64>,
    frames: Vec<Frame>,
    texts: Vec<String>,
    /// For a camera read lazily: its channel's decoder, and whether it is a raw image.
    pending: Option<(Arc<Codec>, bool)>,
}

/// A mapped role's compiled field access.
struct Access {
    paths: Vec<FieldPath>,
    names_path: Option<FieldPath>,
    /// Raw image (`sensor_msgs/Image`) or compressed (`format` + `data`).
    raw_image: bool,
    stamp: Option<(FieldPath, FieldPath)>,
}

/// A mapped channel: its decoder, and each role that reads it with its compiled access.
type Mapped = (Arc<Codec>, Vec<(usize, Access)>);

struct TopicStats {
    schema: String,
    encoding: String,
    times: Vec<Ns>,
}

struct FileData {
    samples: Vec<Samples>,
    topics: BTreeMap<String, TopicStats>,
    metadata: HashMap<String, BTreeMap<String, String>>,
    /// The file's first message `log_time`: reports count seconds from it.
    origin: Ns,
}

fn read_file(label: &Path, bytes: &[u8], roles: &[Role]) -> Result<FileData, IngestError> {
    let corrupt = |reason: String| IngestError::Corrupt {
        at: Box::new(Location::file(label)),
        reason,
    };
    let by_topic: HashMap<&str, Vec<usize>> =
        roles
            .iter()
            .enumerate()
            .fold(HashMap::new(), |mut m, (i, r)| {
                m.entry(r.topic.as_str()).or_default().push(i);
                m
            });
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels: HashMap<u16, (String, Option<Mapped>)> = HashMap::new();
    let mut samples: Vec<Samples> = roles.iter().map(|_| Samples::default()).collect();
    let mut topics: BTreeMap<String, TopicStats> = BTreeMap::new();
    let mut metadata = HashMap::new();
    let mut origin = Ns::MAX;
    let reader = mcap::read::ChunkFlattener::new_with_options(
        bytes,
        mcap::read::Options::ValidateChunkCrcs.into(),
    )
    .map_err(|e| corrupt(e.to_string()))?;
    let mut index_in_topic: HashMap<u16, u64> = HashMap::new();
    for record in reader {
        let record = record.map_err(|e| match e {
            mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc => {
                IngestError::Truncated {
                    at: Box::new(Location::file(label)),
                    reason: e.to_string(),
                }
            }
            e => corrupt(e.to_string()),
        })?;
        match record {
            Record::Schema { header, data } => {
                schemas.entry(header.id).or_insert((
                    header.name,
                    header.encoding,
                    data.into_owned(),
                ));
            }
            Record::Channel(c) => {
                if channels.contains_key(&c.id) {
                    continue;
                }
                let schema = schemas.get(&c.schema_id);
                let schema_name = schema.map(|s| s.0.clone()).unwrap_or_default();
                topics.entry(c.topic.clone()).or_insert(TopicStats {
                    schema: schema_name.clone(),
                    encoding: c.message_encoding.clone(),
                    times: Vec::new(),
                });
                let mapped = match by_topic.get(c.topic.as_str()) {
                    None => None,
                    Some(idx) => {
                        let at = |field: &str| {
                            Box::new(
                                Location::file(label)
                                    .with_channel(c.topic.clone())
                                    .with_field(field),
                            )
                        };
                        let codec = Codec::open(
                            &c.message_encoding,
                            schema.map(|(n, e, d)| (n.as_str(), e.as_str(), d.as_slice())),
                        )
                        .map_err(|reason| IngestError::FieldMismatch {
                            at: at(""),
                            schema: schema_name.clone(),
                            reason,
                        })?;
                        let mut accesses = Vec::new();
                        for &i in idx {
                            let role = &roles[i];
                            if let Some(want) = &role.schema {
                                if !same_type(want, &schema_name) {
                                    return Err(IngestError::FieldMismatch {
                                        at: at(""),
                                        schema: schema_name.clone(),
                                        reason: format!(
                                            "{} wants schema {want}, the topic has {schema_name}",
                                            role.name
                                        ),
                                    });
                                }
                            }
                            let access = compile(role, &codec).map_err(|(field, reason)| {
                                IngestError::FieldMismatch {
                                    at: at(&field),
                                    schema: schema_name.clone(),
                                    reason: format!("{}: {reason}", role.name),
                                }
                            })?;
                            accesses.push((i, access));
                        }
                        Some((Arc::new(codec), accesses))
                    }
                };
                channels.insert(c.id, (c.topic, mapped));
            }
            Record::Metadata(m) => {
                metadata.insert(m.name, m.metadata);
            }
            Record::Message { header, data } => {
                let Some((topic, mapped)) = channels.get(&header.channel_id) else {
                    return Err(corrupt(format!(
                        "a message on channel {} before its channel record",
                        header.channel_id
                    )));
                };
                let log_time = header.log_time as Ns;
                origin = origin.min(log_time);
                topics
                    .get_mut(topic)
                    .expect("added with the channel")
                    .times
                    .push(log_time);
                let n = index_in_topic.entry(header.channel_id).or_default();
                *n += 1;
                let Some((codec, accesses)) = mapped else {
                    continue;
                };
                let bad = |field: &str, reason: String| IngestError::BadMessage {
                    at: Box::new(
                        Location::file(label)
                            .with_channel(topic.clone())
                            .with_field(field),
                    ),
                    message: *n - 1,
                    reason,
                };
                let lazy = |i: usize| {
                    matches!(roles[i].kind, Kind::Camera(_)) && roles[i].stamp == Stamp::LogTime
                };
                if accesses.iter().any(|(i, _)| !lazy(*i)) {
                    let msg = codec.decode(&data).map_err(|r| bad("", r))?;
                    for (i, access) in accesses.iter().filter(|(i, _)| !lazy(*i)) {
                        extract(&roles[*i], access, &msg, log_time, &mut samples[*i]).map_err(
                            |(field, r)| bad(&field, format!("{}: {r}", roles[*i].name)),
                        )?;
                    }
                }
                let lazies: Vec<_> = accesses.iter().filter(|(i, _)| lazy(*i)).collect();
                // The message's bytes move into the last lazy role (a chunk's records are
                // owned already): no copy of a frame that may never be used.
                let mut data = Some(data);
                for (k, (i, access)) in lazies.iter().enumerate() {
                    let s = &mut samples[*i];
                    s.pending
                        .get_or_insert_with(|| (Arc::clone(codec), access.raw_image));
                    s.times.push(log_time);
                    let bytes = if k + 1 == lazies.len() {
                        data.take().expect("taken once").into_owned()
                    } else {
                        data.as_deref().expect("not taken yet").to_vec()
                    };
                    s.frames.push(Frame::Pending(bytes));
                }
            }
            _ => {}
        }
    }
    for (i, role) in roles.iter().enumerate() {
        let at = Box::new(Location::file(label).with_channel(role.topic.clone()));
        if !topics.contains_key(&role.topic) {
            return Err(IngestError::MissingTopic {
                at,
                role: role.name.clone(),
                reason: "the file has no such topic".into(),
            });
        }
        if samples[i].times.is_empty() {
            return Err(IngestError::MissingTopic {
                at,
                role: role.name.clone(),
                reason: "the topic has no messages".into(),
            });
        }
        sort_by_time(&mut samples[i]);
    }
    if origin == Ns::MAX {
        origin = 0;
    }
    Ok(FileData {
        samples,
        topics,
        metadata,
        origin,
    })
}

/// `pkg/msg/Type` and `pkg/Type` are one type.
fn same_type(a: &str, b: &str) -> bool {
    let norm = |s: &str| s.replace("/msg/", "/");
    norm(a) == norm(b)
}

fn compile(role: &Role, codec: &Codec) -> Result<Access, (String, String)> {
    let path = |p: &str| FieldPath::parse(p).map_err(|r| (p.to_string(), r));
    let check = |p: &FieldPath, want: Want| {
        codec
            .check(p, want)
            .map(|_| ())
            .map_err(|r| (p.text.clone(), r))
    };
    let stamp = match role.stamp {
        Stamp::LogTime => None,
        Stamp::Header => {
            let (s, n) = (path("header.stamp.sec")?, path("header.stamp.nanosec")?);
            check(&s, Want::Numbers)?;
            check(&n, Want::Numbers)?;
            Some((s, n))
        }
    };
    let mut access = Access {
        paths: Vec::new(),
        names_path: None,
        raw_image: false,
        stamp,
    };
    match role.kind {
        Kind::Camera(_) => {
            // sensor_msgs/Image has `encoding`, CompressedImage has `format`.
            let data = path("data")?;
            check(&data, Want::Bytes)?;
            access.raw_image = codec.check(&path("encoding")?, Want::Text).is_ok();
            if access.raw_image {
                for (f, w) in [
                    ("width", Want::Numbers),
                    ("height", Want::Numbers),
                    ("step", Want::Numbers),
                ] {
                    check(&path(f)?, w)?;
                }
            } else {
                check(&path("format")?, Want::Text).map_err(|(f, r)| {
                    (
                        f,
                        format!("{r}: a camera topic must be sensor_msgs/Image or sensor_msgs/CompressedImage"),
                    )
                })?;
            }
            access.paths.push(data);
        }
        Kind::Marker => {}
        _ => {
            for p in &role.paths {
                let p = path(p)?;
                check(&p, role.want())?;
                access.paths.push(p);
            }
            if !role.names.is_empty() {
                let p = path(&role.names_field)?;
                check(&p, Want::Strings)?;
                access.names_path = Some(p);
            }
        }
    }
    Ok(access)
}

fn extract(
    role: &Role,
    access: &Access,
    msg: &Decoded,
    log_time: Ns,
    out: &mut Samples,
) -> Result<(), (String, String)> {
    let t = match &access.stamp {
        None => log_time,
        Some((s, n)) => {
            let num = |p: &FieldPath| msg.numbers_one(p).map_err(|r| (p.text.clone(), r));
            // In integers: at Unix times float64 nanoseconds are 256 ns apart.
            num(s)? as Ns * 1_000_000_000 + num(n)? as Ns
        }
    };
    match role.kind {
        Kind::Camera(_) => {
            let frame = frame_of(msg, access.raw_image)?;
            out.frames.push(frame);
        }
        Kind::Marker => {}
        Kind::Task | Kind::Instruction => {
            let p = &access.paths[0];
            out.texts
                .push(msg.text(p).map_err(|r| (p.text.clone(), r))?);
        }
        _ => {
            let start = out.values.len();
            for p in &access.paths {
                msg.numbers(p, &mut out.values)
                    .map_err(|r| (p.text.clone(), r))?;
            }
            if let Some(np) = &access.names_path {
                let names = msg.strings(np).map_err(|r| (np.text.clone(), r))?;
                let all: Vec<f64> = out.values.drain(start..).collect();
                if all.len() != names.len() {
                    return Err((
                        access.paths[0].text.clone(),
                        format!(
                            "{} values but {} has {} names",
                            all.len(),
                            np.text,
                            names.len()
                        ),
                    ));
                }
                for want in &role.names {
                    let i = names.iter().position(|n| n == want).ok_or_else(|| {
                        (
                            np.text.clone(),
                            format!("no element named {want:?} (it has {})", names.join(", ")),
                        )
                    })?;
                    out.values.push(all[i]);
                }
            } else if !role.index.is_empty() {
                let all: Vec<f64> = out.values.drain(start..).collect();
                for &i in &role.index {
                    out.values.push(*all.get(i).ok_or_else(|| {
                        (
                            access.paths[0].text.clone(),
                            format!("index {i} past the end ({} values)", all.len()),
                        )
                    })?);
                }
            }
            let width = out.values.len() - start;
            if matches!(role.kind, Kind::Actor { .. } | Kind::Reward | Kind::Success) && width != 1
            {
                return Err((
                    access.paths[0].text.clone(),
                    format!("{width} values, {} takes one number", role.name),
                ));
            }
            if out.times.is_empty() {
                out.width = width;
            } else if width != out.width {
                return Err((
                    access
                        .paths
                        .first()
                        .map(|p| p.text.clone())
                        .unwrap_or_default(),
                    format!("{width} values, earlier messages had {}", out.width),
                ));
            }
            if let Some(i) = out.values[start..].iter().position(|v| !v.is_finite()) {
                return Err((
                    access
                        .paths
                        .first()
                        .map(|p| p.text.clone())
                        .unwrap_or_default(),
                    format!("value {i} is {}", out.values[start + i]),
                ));
            }
        }
    }
    out.times.push(t);
    Ok(())
}

/// A camera frame out of its decoded message (`raw`: a `sensor_msgs/Image`).
fn frame_of(msg: &Decoded, raw: bool) -> Result<Frame, (String, String)> {
    let field = |f: &str| FieldPath::parse(f).expect("a plain name");
    let text = |f: &str| msg.text(&field(f)).map_err(|r| (f.to_string(), r));
    let data = msg
        .bytes(&field("data"))
        .map_err(|r| ("data".to_string(), r))?
        .into_owned();
    Ok(if raw {
        let num = |f: &str| {
            msg.numbers_one(&field(f))
                .map(|v| v as u32)
                .map_err(|r| (f.to_string(), r))
        };
        Frame::Raw {
            width: num("width")?,
            height: num("height")?,
            step: num("step")?,
            encoding: text("encoding")?,
            data,
        }
    } else {
        Frame::Compressed {
            format: text("format")?,
            data,
        }
    })
}

/// Puts a role's samples in time order (header stamps need not arrive in order); stable, so
/// equal times keep file order.
fn sort_by_time(s: &mut Samples) {
    if s.times.windows(2).all(|w| w[0] <= w[1]) {
        return;
    }
    let mut order: Vec<usize> = (0..s.times.len()).collect();
    order.sort_by_key(|&i| s.times[i]);
    s.times = order.iter().map(|&i| s.times[i]).collect();
    if !s.values.is_empty() {
        let w = s.width;
        s.values = order
            .iter()
            .flat_map(|&i| s.values[i * w..(i + 1) * w].iter().copied())
            .collect();
    }
    if !s.frames.is_empty() {
        let mut frames: Vec<Option<Frame>> = std::mem::take(&mut s.frames)
            .into_iter()
            .map(Some)
            .collect();
        s.frames = order
            .iter()
            .map(|&i| frames[i].take().expect("each once"))
            .collect();
    }
    if !s.texts.is_empty() {
        s.texts = order.iter().map(|&i| s.texts[i].clone()).collect();
    }
}

// -------------------------------------------------------------------------------------------
// episodes: split, clock, align, build

struct Imported {
    episodes: Vec<Episode>,
    report: ImportReport,
}

struct Importer<'a> {
    label: &'a Path,
    lm: &'a LoadedMapping,
    roles: &'a [Role],
    file: &'a mut FileData,
}

/// Per aligned role, over the whole file: staleness seen and ticks made stale.
#[derive(Default, Clone)]
struct StreamTally {
    staleness_s: Vec<f64>,
    stale: u64,
}

#[derive(Default, Clone)]
struct CameraTally {
    offsets_s: Vec<f64>,
    in_span: u64,
    used: u64,
    repeating: u64,
    width: u32,
    height: u32,
    format: String,
    encoding: String,
}

impl Importer<'_> {
    fn m(&self) -> &Mapping {
        &self.lm.mapping
    }

    fn run(self, recording_uid: &str, file_blake3: &str) -> Result<Imported, IngestError> {
        let m = self.m();
        let aligned: Vec<usize> = (0..self.roles.len())
            .filter(|&i| self.roles[i].staleness.is_some())
            .collect();
        let segments = self.segments();
        let mut tallies = vec![StreamTally::default(); self.roles.len()];
        let mut cams = vec![CameraTally::default(); m.cameras.len()];
        let mut episodes = Vec::new();
        let mut steps_report = Vec::new();
        let mut dropped_by: BTreeMap<String, u64> = BTreeMap::new();
        let (mut all_ticks, mut all_kept) = (0u64, 0u64);
        let mut png_cache: HashMap<(usize, usize), (Vec<u8>, CameraSpec)> = HashMap::new();
        for (seg_index, (lo, hi)) in segments.iter().enumerate() {
            let uid = format!("e{seg_index:04}");
            // Each aligned role's samples within the episode.
            let ranges: Vec<(usize, usize)> = aligned
                .iter()
                .map(|&i| {
                    let t = &self.file.samples[i].times;
                    (t.partition_point(|x| x < lo), t.partition_point(|x| x < hi))
                })
                .collect();
            if ranges.iter().any(|(a, b)| a >= b) {
                steps_report.push(EpisodeSteps {
                    uid,
                    start_s: self.secs(*lo.max(&self.file.origin)),
                    ticks: 0,
                    steps: 0,
                    dropped: 0,
                    episodes: 0,
                });
                continue;
            }
            let t0 = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(a, _))| self.file.samples[i].times[a])
                .max()
                .expect("at least state and action");
            let last_any = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(_, b))| self.file.samples[i].times[b - 1])
                .max()
                .expect("non-empty");
            let end = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(_, b))| {
                    let last = self.file.samples[i].times[b - 1];
                    let lim = self.roles[i].staleness.expect("aligned");
                    if lim.is_finite() {
                        last.saturating_add((lim * 1e9) as Ns)
                    } else {
                        Ns::MAX
                    }
                })
                .min()
                .expect("non-empty")
                .min(last_any)
                .min(hi.saturating_sub(1));
            let ticks = align::ticks(t0, end, m.fps);
            let mut keep = vec![true; ticks.len()];
            let mut picks: HashMap<usize, Vec<usize>> = HashMap::new();
            for (&i, &(a, b)) in aligned.iter().zip(&ranges) {
                let times = &self.file.samples[i].times[a..b];
                let lim = self.roles[i].staleness.expect("aligned");
                let sel = align::select(times, &ticks, m.alignment.rule);
                let mut idx = Vec::with_capacity(ticks.len());
                for (k, p) in sel.into_iter().enumerate() {
                    match p {
                        Some((j, stale)) => {
                            let s = stale as f64 / 1e9;
                            tallies[i].staleness_s.push(s);
                            if s > lim {
                                tallies[i].stale += 1;
                                if keep[k] {
                                    keep[k] = false;
                                }
                                *dropped_by.entry(self.roles[i].name.clone()).or_default() += 1;
                            }
                            idx.push(a + j);
                        }
                        None => {
                            tallies[i].stale += 1;
                            keep[k] = false;
                            *dropped_by.entry(self.roles[i].name.clone()).or_default() += 1;
                            idx.push(usize::MAX);
                        }
                    }
                }
                picks.insert(i, idx);
            }
            let kept: Vec<usize> = (0..ticks.len()).filter(|&k| keep[k]).collect();
            all_ticks += ticks.len() as u64;
            all_kept += kept.len() as u64;
            steps_report.push(EpisodeSteps {
                uid: uid.clone(),
                start_s: self.secs(t0),
                ticks: ticks.len() as u64,
                steps: kept.len() as u64,
                dropped: (ticks.len() - kept.len()) as u64,
                episodes: 0,
            });
            // Runs of consecutive kept ticks: with `split_at_drops`, each its own episode, so
            // no frame's neighbours (history, action chunks) reach across a drop.
            let runs: Vec<&[usize]> = if m.episodes.split_at_drops {
                kept.chunk_by(|a, b| b - a == 1).collect()
            } else if kept.is_empty() {
                Vec::new()
            } else {
                vec![&kept[..]]
            };
            for (part, run) in runs.iter().enumerate() {
                let uid = match runs.len() {
                    1 => uid.clone(),
                    _ => format!("{uid}-{part}"),
                };
                let span = if part == 0 { (*lo, *hi) } else { (0, 0) };
                let ep = self.build(
                    recording_uid,
                    file_blake3,
                    &uid,
                    &ticks,
                    run,
                    &picks,
                    span,
                    &mut cams,
                    &mut png_cache,
                )?;
                episodes.push(ep);
            }
            if let Some(last) = steps_report.last_mut() {
                last.episodes = runs.len() as u64;
            }
        }
        if episodes.is_empty() {
            return Err(IngestError::NoSteps {
                at: Box::new(Location::file(self.label)),
                reason: format!(
                    "{} control tick(s), none with every required stream within its staleness limit ({})",
                    all_ticks,
                    if dropped_by.is_empty() {
                        "the streams never overlap".to_string()
                    } else {
                        dropped_by
                            .iter()
                            .map(|(k, v)| format!("{k}: {v} stale"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    }
                ),
            });
        }
        let report = self.report(
            file_blake3,
            &tallies,
            &cams,
            steps_report,
            all_ticks,
            all_kept,
            dropped_by,
            &segments,
        );
        Ok(Imported { episodes, report })
    }

    fn secs(&self, t: Ns) -> f64 {
        (t - self.file.origin) as f64 / 1e9
    }

    /// Episode spans `[lo, hi)` in ns.
    fn segments(&self) -> Vec<(Ns, Ns)> {
        let m = self.m();
        let times_of = |kind: Kind| {
            self.roles
                .iter()
                .position(|r| r.kind == kind)
                .map(|i| &self.file.samples[i].times)
        };
        match m.episodes.split {
            Split::File => vec![(Ns::MIN, Ns::MAX)],
            Split::Marker => {
                let marks = times_of(Kind::Marker).expect("a marker role");
                let mut marks = marks.clone();
                marks.dedup();
                marks
                    .iter()
                    .enumerate()
                    .map(|(i, &t)| (t, marks.get(i + 1).copied().unwrap_or(Ns::MAX)))
                    .collect()
            }
            Split::Gap => {
                let t = times_of(Kind::State(0)).expect("state[0]");
                let gap = (m.episodes.gap_s.expect("checked") * 1e9) as Ns;
                let mut out = Vec::new();
                let mut lo = Ns::MIN;
                for w in t.windows(2) {
                    if w[1] - w[0] > gap {
                        out.push((lo, w[0] + 1));
                        lo = w[1];
                    }
                }
                out.push((lo, Ns::MAX));
                out
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        &self,
        recording_uid: &str,
        file_blake3: &str,
        uid: &str,
        ticks: &[Ns],
        kept: &[usize],
        picks: &HashMap<usize, Vec<usize>>,
        span: (Ns, Ns),
        cams: &mut [CameraTally],
        png_cache: &mut HashMap<(usize, usize), (Vec<u8>, CameraSpec)>,
    ) -> Result<Episode, IngestError> {
        let m = self.m();
        let n = kept.len();
        // Times count from the episode's first step.
        let t0 = ticks[kept[0]];
        let mut states = Vec::new();
        let mut actions = Vec::new();
        let mut state_names = Vec::new();
        let (mut state_dim, mut action_dim) = (0, 0);
        for (i, role) in self.roles.iter().enumerate() {
            let is_state = matches!(role.kind, Kind::State(_));
            if !matches!(role.kind, Kind::State(_) | Kind::Action(_)) {
                continue;
            }
            let s = &self.file.samples[i];
            if is_state {
                state_dim += s.width;
                state_names.extend(self.labels(role, s.width)?);
            } else {
                action_dim += s.width;
            }
        }
        states.reserve(n * state_dim);
        actions.reserve(n * action_dim);
        for &k in kept {
            for (i, role) in self.roles.iter().enumerate() {
                let out = match role.kind {
                    Kind::State(_) => &mut states,
                    Kind::Action(_) => &mut actions,
                    _ => continue,
                };
                let s = &self.file.samples[i];
                let j = picks[&i][k];
                out.extend(
                    s.values[j * s.width..(j + 1) * s.width]
                        .iter()
                        .map(|&v| v as f32),
                );
            }
        }
        let flag_at = |kind: Kind, k: usize| -> Option<bool> {
            let i = self.roles.iter().position(|r| r.kind == kind)?;
            let s = &self.file.samples[i];
            Some(s.values[picks[&i][k] * s.width] != 0.0)
        };
        let actor_kind = self
            .roles
            .iter()
            .find_map(|r| matches!(r.kind, Kind::Actor { .. }).then_some(r.kind));
        let actors: Vec<Actor> = kept
            .iter()
            .map(|&k| match (actor_kind, &m.actor) {
                (Some(kind @ Kind::Actor { expert_when }), _) => {
                    if flag_at(kind, k) == Some(expert_when) {
                        Actor::Expert
                    } else {
                        Actor::Policy
                    }
                }
                (_, ActorSource::Constant(c)) if c == "policy" => Actor::Policy,
                _ => Actor::Expert,
            })
            .collect();
        let rewards: Vec<f32> = kept
            .iter()
            .map(|&k| {
                self.roles
                    .iter()
                    .position(|r| r.kind == Kind::Reward)
                    .map_or(0.0, |i| self.file.samples[i].values[picks[&i][k]] as f32)
            })
            .collect();
        let success: Vec<bool> = kept
            .iter()
            .map(|&k| match &m.success {
                Some(SuccessSource::Constant(b)) => *b,
                Some(SuccessSource::Topic(_)) => flag_at(Kind::Success, k).unwrap_or(false),
                None => false,
            })
            .collect();
        let timestamps: Vec<f64> = kept.iter().map(|&k| (ticks[k] - t0) as f64 / 1e9).collect();
        let mut cameras = BTreeMap::new();
        let mut specs = Vec::new();
        for (i, role) in self.roles.iter().enumerate() {
            let Kind::Camera(c) = role.kind else { continue };
            let name = m.cameras[c].name.clone();
            let s = &self.file.samples[i];
            let tally = &mut cams[c];
            tally.in_span += {
                let (lo, hi) = span;
                (s.times.partition_point(|x| *x < hi) - s.times.partition_point(|x| *x < lo)) as u64
            };
            let mut frames = Vec::with_capacity(n);
            let mut prev = usize::MAX;
            let mut spec: Option<CameraSpec> = None;
            for &k in kept {
                let j = picks[&i][k];
                tally.offsets_s.push((s.times[j] - ticks[k]) as f64 / 1e9);
                if j == prev {
                    tally.repeating += 1;
                } else {
                    tally.used += 1;
                }
                prev = j;
                let at = || {
                    Box::new(
                        Location::file(self.label)
                            .with_channel(role.topic.clone())
                            .with_field("data"),
                    )
                };
                let bad = |reason: String| IngestError::BadMessage {
                    at: at(),
                    message: j as u64,
                    reason: format!("{}: {reason}", role.name),
                };
                let (bytes, fspec) = match png_cache.get(&(i, j)) {
                    Some(hit) => hit.clone(),
                    None => {
                        let frame = match (&s.frames[j], &s.pending) {
                            (Frame::Pending(data), Some((codec, raw))) => {
                                let msg = codec.decode(data).map_err(bad)?;
                                Cow::Owned(
                                    frame_of(&msg, *raw)
                                        .map_err(|(f, r)| bad(format!("{f}: {r}")))?,
                                )
                            }
                            (f, _) => Cow::Borrowed(f),
                        };
                        let encoded = image::encode(&frame).map_err(bad)?;
                        let sp = image::frame_spec(&name, &frame, &encoded).map_err(bad)?;
                        if tally.encoding.is_empty() {
                            tally.encoding = image::source_encoding(&frame);
                        }
                        png_cache.insert((i, j), (encoded.clone(), sp.clone()));
                        (encoded, sp)
                    }
                };
                match &spec {
                    None => {
                        tally.width = fspec.width;
                        tally.height = fspec.height;
                        tally.format = match fspec.format {
                            crate::ImageFormat::Png => "png".into(),
                            crate::ImageFormat::Jpeg => "jpeg".into(),
                        };
                        spec = Some(fspec);
                    }
                    Some(first) if *first != fspec => {
                        return Err(IngestError::BadMessage {
                            at: at(),
                            message: j as u64,
                            reason: format!(
                                "{}: frame is {}x{} {:?}, the episode's first was {}x{} {:?}",
                                role.name,
                                fspec.width,
                                fspec.height,
                                fspec.format,
                                first.width,
                                first.height,
                                first.format
                            ),
                        })
                    }
                    _ => {}
                }
                frames.push(bytes);
            }
            let spec = spec.expect("at least one step");
            specs.push(spec.clone());
            cameras.insert(name, CameraFrames { spec, frames });
        }
        let task = self.text(&m.task, Kind::Task, "task", t0)?;
        let instruction = match &m.instruction {
            Some(t) => self.text(t, Kind::Instruction, "instruction", t0)?,
            None => task.clone(),
        };
        let meta = EpisodeMeta {
            task,
            instruction,
            fps: m.fps,
            robot_type: m.robot_type.clone(),
            source: m.source.clone(),
            policy: m.meta.policy.clone(),
            expert_kind: m.meta.expert_kind.clone(),
            operator_id: m.meta.operator_id.clone(),
            schedule: m.meta.schedule.clone(),
            state_dim,
            action_dim,
            cameras: specs,
            state_names,
            extra: serde_json::json!({
                // Content only (no file name): the same bytes under another name are the same
                // recording, and its name is in the commit's import report.
                "import": {
                    "file_blake3": file_blake3,
                    "mapping": m.name,
                    "mapping_blake3": self.lm.digest,
                    "start_s": self.secs(t0),
                }
            }),
            success: success.iter().any(|s| *s),
            end_reason: "import".into(),
        };
        let mut ep = Episode {
            recording_uid: recording_uid.into(),
            uid: uid.into(),
            content_hash: [0; 32],
            meta,
            timestamps,
            states,
            actions,
            expert_latency_s: vec![0.0; n],
            actors,
            rewards,
            success,
            cameras,
        };
        ep.content_hash = content_hash(file_blake3, uid, &ep);
        Ok(ep)
    }

    fn labels(&self, role: &Role, width: usize) -> Result<Vec<String>, IngestError> {
        let labels: Vec<String> = if !role.labels.is_empty() {
            role.labels.clone()
        } else if !role.names.is_empty() {
            role.names.clone()
        } else if !role.index.is_empty() {
            role.index
                .iter()
                .map(|i| format!("{}[{i}]", role.paths[0]))
                .collect()
        } else if role.paths.len() == 1 && width > 1 {
            (0..width)
                .map(|i| format!("{}[{i}]", role.paths[0]))
                .collect()
        } else if role.paths.len() == width {
            role.paths.clone()
        } else {
            (0..width).map(|i| format!("{}.{i}", role.name)).collect()
        };
        if labels.len() != width {
            return Err(IngestError::FieldMismatch {
                at: Box::new(
                    Location::file(self.label)
                        .with_channel(role.topic.clone())
                        .with_field("labels"),
                ),
                schema: self
                    .file
                    .topics
                    .get(&role.topic)
                    .map(|t| t.schema.clone())
                    .unwrap_or_default(),
                reason: format!("{}: {} labels for {width} values", role.name, labels.len()),
            });
        }
        Ok(labels)
    }

    fn text(&self, t: &Text, kind: Kind, key: &str, t0: Ns) -> Result<String, IngestError> {
        match t {
            Text::Constant(s) => Ok(s.clone()),
            Text::Topic { .. } => {
                let i = self
                    .roles
                    .iter()
                    .position(|r| r.kind == kind)
                    .expect("a text role");
                let s = &self.file.samples[i];
                let at = s.times.partition_point(|x| *x <= t0);
                Ok(s.texts[at.saturating_sub(1)].clone())
            }
            Text::Metadata { metadata, key: k } => self
                .file
                .metadata
                .get(metadata)
                .and_then(|md| md.get(k))
                .cloned()
                .ok_or_else(|| IngestError::MissingTopic {
                    at: Box::new(Location::file(self.label).with_field(key)),
                    role: key.into(),
                    reason: format!("no metadata record {metadata:?} with key {k:?}"),
                }),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn report(
        &self,
        file_blake3: &str,
        tallies: &[StreamTally],
        cams: &[CameraTally],
        episodes: Vec<EpisodeSteps>,
        ticks: u64,
        steps: u64,
        dropped_by: BTreeMap<String, u64>,
        _segments: &[(Ns, Ns)],
    ) -> ImportReport {
        let m = self.m();
        let mut roles_of: HashMap<&str, Vec<String>> = HashMap::new();
        for r in self.roles {
            roles_of.entry(&r.topic).or_default().push(r.name.clone());
        }
        let topics = self
            .file
            .topics
            .iter()
            .map(|(topic, st)| {
                topic_report(topic, st, roles_of.get(topic.as_str()), self.file.origin)
            })
            .collect();
        let streams = self
            .roles
            .iter()
            .zip(tallies)
            .filter(|(r, _)| r.staleness.is_some())
            .map(|(r, t)| {
                let mut s = t.staleness_s.clone();
                s.sort_by(f64::total_cmp);
                StreamReport {
                    role: r.name.clone(),
                    topic: r.topic.clone(),
                    max_staleness_s: r.staleness.expect("aligned"),
                    staleness_p50_s: align::percentile(&s, 0.5),
                    staleness_p95_s: align::percentile(&s, 0.95),
                    staleness_max_s: s.last().copied(),
                    stale_ticks: t.stale,
                }
            })
            .collect();
        let cameras = m
            .cameras
            .iter()
            .zip(cams)
            .map(|(c, t)| CameraAlignment {
                name: c.name.clone(),
                topic: c.topic.clone(),
                width: t.width,
                height: t.height,
                format: t.format.clone(),
                encoding: t.encoding.clone(),
                offset_mean_s: (!t.offsets_s.is_empty())
                    .then(|| t.offsets_s.iter().sum::<f64>() / t.offsets_s.len() as f64),
                offset_max_abs_s: t.offsets_s.iter().map(|o| o.abs()).max_by(f64::total_cmp),
                frames_in_span: t.in_span,
                frames_used: t.used,
                steps_repeating: t.repeating,
                frames_unused: t.in_span.saturating_sub(t.used),
            })
            .collect();
        ImportReport {
            file: self.label.display().to_string(),
            file_blake3: file_blake3.into(),
            mapping: m.name.clone(),
            mapping_blake3: self.lm.digest.clone(),
            fps: m.fps,
            rule: match m.alignment.rule {
                Rule::Previous => "previous".into(),
                Rule::Nearest => "nearest".into(),
            },
            max_staleness_s: m.alignment.max_staleness_s,
            topics,
            streams,
            cameras,
            episodes,
            ticks,
            steps,
            dropped: ticks - steps,
            dropped_by,
        }
    }
}

fn topic_report(
    topic: &str,
    st: &TopicStats,
    roles: Option<&Vec<String>>,
    origin: Ns,
) -> TopicReport {
    let mut t = st.times.clone();
    t.sort_unstable();
    let secs = |x: Ns| (x - origin) as f64 / 1e9;
    let mut intervals: Vec<Ns> = t.windows(2).map(|w| w[1] - w[0]).collect();
    intervals.sort_unstable();
    let median = intervals.get(intervals.len() / 2).copied();
    let gaps = median.map_or(0, |m| {
        intervals.iter().filter(|&&i| i > 2 * m).count() as u64
    });
    let span = match (t.first(), t.last()) {
        (Some(a), Some(b)) if b > a => Some((b - a) as f64 / 1e9),
        _ => None,
    };
    TopicReport {
        topic: topic.into(),
        schema: st.schema.clone(),
        message_encoding: st.encoding.clone(),
        roles: roles.cloned().unwrap_or_default(),
        messages: t.len() as u64,
        first_s: t.first().map(|&x| secs(x)),
        last_s: t.last().map(|&x| secs(x)),
        rate_hz: span.map(|s| (t.len() - 1) as f64 / s),
        gaps,
        max_interval_s: intervals.last().map(|&i| i as f64 / 1e9),
    }
}

/// BLAKE3 over the file, the episode's uid in it and every value it holds. Not the mapping
/// itself, nor `meta.extra` (provenance: the mapping's name and digest): a mapping edited
/// without changing what it makes of the file (a comment, a rename) imports the same content.
fn content_hash(file: &str, uid: &str, ep: &Episode) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    h.update(b"collab.import.v1\0");
    h.update(file.as_bytes());
    h.update(uid.as_bytes());
    let meta = EpisodeMeta {
        extra: serde_json::Value::Null,
        ..ep.meta.clone()
    };
    h.update(serde_json::to_string(&meta).unwrap_or_default().as_bytes());
    for t in &ep.timestamps {
        h.update(&t.to_le_bytes());
    }
    for v in ep.states.iter().chain(&ep.actions).chain(&ep.rewards) {
        h.update(&v.to_le_bytes());
    }
    h.update(&ep.actors.iter().map(|a| a.code() as u8).collect::<Vec<_>>());
    h.update(&ep.success.iter().map(|s| u8::from(*s)).collect::<Vec<_>>());
    for cam in ep.cameras.values() {
        for f in &cam.frames {
            h.update(&(f.len() as u64).to_le_bytes());
            h.update(f);
        }
    }
    *h.finalize().as_bytes()
}

/// Topics that are mapped (for callers that want to say which were ignored).
pub fn mapped_topics(m: &Mapping) -> HashSet<String> {
    Role::all(m).into_iter().map(|r| r.topic).collect()
}
