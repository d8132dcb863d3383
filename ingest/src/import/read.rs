//! Reading a file once: records -> a decoder per mapped channel (fields checked against its
//! schema) -> per-role samples in time order, and every topic's message times for the report.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;

use super::align::Ns;
use super::decode::{Codec, Decoded, FieldPath, Want};
use super::mapping::Stamp;
use super::roles::{Kind, Role};
use crate::error::{IngestError, Location};

/// One camera frame as sent.
#[derive(Debug, Clone)]
pub(super) enum Frame {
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
pub(super) struct Samples {
    pub(super) times: Vec<Ns>,
    /// Numbers per sample (`width` each): state, action, reward, flags as 0/1.
    pub(super) width: usize,
    pub(super) values: Vec<f64>,
    pub(super) frames: Vec<Frame>,
    pub(super) texts: Vec<String>,
    /// For a camera read lazily: its channel's decoder, and whether it is a raw image.
    pub(super) pending: Option<(Arc<Codec>, bool)>,
}

/// A mapped role's compiled field access.
pub(super) struct Access {
    pub(super) paths: Vec<FieldPath>,
    pub(super) names_path: Option<FieldPath>,
    /// Raw image (`sensor_msgs/Image`) or compressed (`format` + `data`).
    pub(super) raw_image: bool,
    pub(super) stamp: Option<(FieldPath, FieldPath)>,
}

/// A mapped channel: its decoder, and each role that reads it with its compiled access.
pub(super) type Mapped = (Arc<Codec>, Vec<(usize, Access)>);

pub(super) struct TopicStats {
    pub(super) schema: String,
    pub(super) encoding: String,
    pub(super) times: Vec<Ns>,
}

pub(super) struct FileData {
    pub(super) samples: Vec<Samples>,
    pub(super) topics: BTreeMap<String, TopicStats>,
    pub(super) metadata: HashMap<String, BTreeMap<String, String>>,
    /// The file's first message `log_time`: reports count seconds from it.
    pub(super) origin: Ns,
}

pub(super) fn read_file(
    label: &Path,
    bytes: &[u8],
    roles: &[Role],
) -> Result<FileData, IngestError> {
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
            let first_path = || {
                access
                    .paths
                    .first()
                    .map(|p| p.text.clone())
                    .unwrap_or_default()
            };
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
                    first_path(),
                    format!("{width} values, earlier messages had {}", out.width),
                ));
            }
            if let Some(i) = out.values[start..].iter().position(|v| !v.is_finite()) {
                return Err((
                    first_path(),
                    format!("value {i} is {}", out.values[start + i]),
                ));
            }
        }
    }
    out.times.push(t);
    Ok(())
}

/// A camera frame out of its decoded message (`raw`: a `sensor_msgs/Image`).
pub(super) fn frame_of(msg: &Decoded, raw: bool) -> Result<Frame, (String, String)> {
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
