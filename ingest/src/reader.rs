//! Reading and validating a collab.v1 recording (see docs/recording-format.md).
//!
//! The file is read once, front to back, with mcap's sans-io [`LinearReader`] (so a file cut
//! anywhere still yields everything before the cut). Chunks are CRC-checked before any of their
//! records are used. Every message is validated; the first problem is returned as an error, so
//! a recording is accepted whole or not at all, except that a truncated file (no valid end)
//! gives back its complete episodes and reports the cut one in [`Recording::truncated`].

use crate::episode::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta, ImageFormat};
use crate::error::{IngestError, Location};
use crate::schema::{
    self, check_descriptor_set, episode_event, CompressedImage, EpisodeEvent, RecordingSchema,
    Step, TopicKind,
};
use mcap::records::{op, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::McapError;
use prost::Message as _;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

/// A validated recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub path: PathBuf,
    /// From the `collab` metadata record.
    pub recording_uid: String,
    /// The whole `collab` metadata record (`schema_version`, `recording_uid`, `recorder`,
    /// `created_at`, and anything else the recorder put there).
    pub metadata: BTreeMap<String, String>,
    /// Complete episodes, in file order.
    pub episodes: Vec<Episode>,
    /// Set when the file ends early (recorder killed): `episodes` are the complete ones before
    /// the cut.
    pub truncated: Option<Truncation>,
    /// For a file imported through a mapping: what the import aligned and dropped.
    pub import: Option<Box<crate::import::ImportReport>>,
}

/// Where a truncated file was cut.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Truncation {
    /// The episode open at the cut, where its start event was read; `None` when the cut fell
    /// between episodes or before the open episode's start could be read.
    pub episode_uid: Option<String>,
    /// Steps of the open episode read before the cut.
    pub steps_read: u64,
    /// Length of the file, i.e. the byte offset of the cut.
    pub file_len: u64,
    /// True when the whole data section was read and only the summary section is cut.
    pub data_complete: bool,
    /// What the MCAP reader saw.
    pub reason: String,
}

impl Truncation {
    /// The cut as an error (kind `truncated`), naming the cut episode and its last step.
    pub fn to_error(&self, file: &Path) -> IngestError {
        let mut at = Location::file(file);
        if let Some(uid) = &self.episode_uid {
            at = at.with_episode(uid.clone());
            if self.steps_read > 0 {
                at = at.with_step(self.steps_read - 1);
            }
        }
        IngestError::Truncated {
            at: Box::new(at),
            reason: format!(
                "file ends at byte {} ({}){}",
                self.file_len,
                self.reason,
                match &self.episode_uid {
                    Some(_) => format!(
                        "; the open episode is lost after {} step(s)",
                        self.steps_read
                    ),
                    None => String::new(),
                }
            ),
        }
    }
}

impl Recording {
    /// This recording if it is complete, else the truncation as an error.
    pub fn into_complete(self) -> Result<Recording, IngestError> {
        match &self.truncated {
            Some(t) => Err(t.to_error(&self.path)),
            None => Ok(self),
        }
    }

    /// Steps over all episodes.
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }
}

/// Reads and validates the recording at `path`.
pub fn read_recording(path: &Path) -> Result<Recording, IngestError> {
    let io = |e| IngestError::io(path, e);
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        return Err(IngestError::NotAFile {
            at: Box::new(Location::file(path)),
            what: "a directory".into(),
        });
    }
    if !meta.is_file() {
        return Err(IngestError::NotAFile {
            at: Box::new(Location::file(path)),
            what: "not a regular file".into(),
        });
    }
    let file = std::fs::File::open(path).map_err(io)?;
    read_from(path, file, meta.len())
}

/// Reads and validates a recording held in memory; `label` names it in errors.
pub fn read_recording_bytes(label: &Path, bytes: &[u8]) -> Result<Recording, IngestError> {
    read_from(label, bytes, bytes.len() as u64)
}

/// Records longer than this are treated as corrupt (a message, or a chunk's uncompressed size).
pub const RECORD_LENGTH_LIMIT: usize = 512 << 20;
const READ_SIZE: usize = 1 << 20;

fn read_from(path: &Path, mut source: impl Read, len: u64) -> Result<Recording, IngestError> {
    let at = || Box::new(Location::file(path));
    if len == 0 {
        return Err(IngestError::EmptyFile { at: at() });
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut state = State::new(path, len);
    let mut read_so_far: u64 = 0;
    // The last bytes read: a file that still ends with the MCAP magic was not cut.
    let mut tail: Vec<u8> = Vec::with_capacity(2 * mcap::MAGIC.len());
    let end = loop {
        let Some(event) = reader.next_event() else {
            break End::Complete;
        };
        match event {
            Ok(LinearReadEvent::ReadRequest(_)) => {
                let buf = reader.insert(READ_SIZE);
                let n = loop {
                    match source.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => return Err(IngestError::io(path, e)),
                    }
                };
                if read_so_far == 0 && n > 0 {
                    state.check_magic(&buf[..n])?;
                }
                keep_tail(&mut tail, &buf[..n]);
                read_so_far += n as u64;
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => state.on_record(opcode, data)?,
            Err(e) => match e {
                McapError::UnexpectedEof if tail.ends_with(mcap::MAGIC) && read_so_far >= 16 => {
                    return Err(IngestError::Corrupt {
                        at: Box::new(state.loc(None)),
                        reason: "a record runs past the end of the file, but the file ends \
                                 with the MCAP end magic: a length field is corrupt"
                            .into(),
                    })
                }
                McapError::UnexpectedEof => break End::Truncated(e.to_string()),
                McapError::BadMagic if !state.header_seen => {
                    return Err(IngestError::NotMcap {
                        at: at(),
                        reason: "bad magic".into(),
                    })
                }
                e => {
                    return Err(IngestError::Corrupt {
                        at: Box::new(state.loc(None)),
                        reason: mcap_reason(&e),
                    })
                }
            },
        }
    };
    let recording = state.finish(end)?;
    check_images_decode(&recording)?;
    Ok(recording)
}

fn keep_tail(tail: &mut Vec<u8>, data: &[u8]) {
    let n = mcap::MAGIC.len();
    if data.len() >= n {
        tail.clear();
        tail.extend_from_slice(&data[data.len() - n..]);
    } else {
        tail.extend_from_slice(data);
        let excess = tail.len().saturating_sub(n);
        tail.drain(..excess);
    }
}

fn mcap_reason(e: &McapError) -> String {
    use std::error::Error;
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(inner) = src {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        src = inner.source();
    }
    s
}

enum End {
    Complete,
    Truncated(String),
}

/// What a channel is, as far as the reader cares.
struct ChannelInfo {
    record: mcap::records::Channel,
    kind: Option<TopicKind>,
}

struct SchemaInfo {
    name: String,
    encoding: String,
    data: Vec<u8>,
    /// Result of the descriptor check, per schema kind it was checked for.
    checked: Vec<(RecordingSchema, Result<(), String>)>,
}

/// An episode between its start and end events.
struct Open {
    uid: String,
    meta: EpisodeMeta,
    hasher: blake3::Hasher,
    timestamps: Vec<f64>,
    states: Vec<f32>,
    actions: Vec<f32>,
    actors: Vec<Actor>,
    latencies: Vec<f32>,
    rewards: Vec<f32>,
    success: Vec<bool>,
    /// Per camera (in `meta.cameras` order): one frame per step.
    frames: Vec<Vec<Vec<u8>>>,
    /// Per camera: a frame that arrived before its step.
    pending: Vec<Option<(u64, Vec<u8>)>>,
    /// Per camera: whether the last step has its frame.
    filled: Vec<bool>,
    steps: u64,
    expert_steps: u64,
    last_step_log_time: Option<u64>,
    last_timestamp: Option<f64>,
}

impl Open {
    fn hash(&mut self, topic: &str, log_time: u64, data: &[u8]) {
        hash_message(&mut self.hasher, topic, log_time, data);
    }
}

/// The content hash's per-message update (docs/recording-format.md, Identity).
pub(crate) fn hash_message(hasher: &mut blake3::Hasher, topic: &str, log_time: u64, data: &[u8]) {
    hasher.update(topic.as_bytes());
    hasher.update(&[0]);
    hasher.update(&log_time.to_le_bytes());
    hasher.update(data);
}

struct State<'p> {
    path: &'p Path,
    file_len: u64,
    header_seen: bool,
    data_end_seen: bool,
    metadata: Option<BTreeMap<String, String>>,
    schemas: HashMap<u16, SchemaInfo>,
    channels: HashMap<u16, ChannelInfo>,
    open: Option<Open>,
    done: Vec<Episode>,
    uids: HashSet<String>,
    last_step_log_time: Option<u64>,
    // reused decode buffers
    step: Step,
    image: CompressedImage,
}

impl<'p> State<'p> {
    fn new(path: &'p Path, file_len: u64) -> Self {
        State {
            path,
            file_len,
            header_seen: false,
            data_end_seen: false,
            metadata: None,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            open: None,
            done: Vec::new(),
            uids: HashSet::new(),
            last_step_log_time: None,
            step: Step::default(),
            image: CompressedImage::default(),
        }
    }

    /// Location with the channel and the open episode (if any).
    fn loc(&self, channel: Option<&str>) -> Location {
        let mut at = Location::file(self.path);
        if let Some(c) = channel {
            at = at.with_channel(c);
        }
        if let Some(o) = &self.open {
            at = at.with_episode(o.uid.clone());
        }
        at
    }

    /// Refuses the open episode (if any) at a point where it should have ended, saying why.
    fn no_open_episode(&self, reason: impl FnOnce() -> String) -> Result<(), IngestError> {
        match &self.open {
            None => Ok(()),
            Some(_) => Err(IngestError::MissingEpisodeEnd {
                at: Box::new(self.loc(Some(schema::TOPIC_EPISODE))),
                reason: reason(),
            }),
        }
    }

    fn check_magic(&self, head: &[u8]) -> Result<(), IngestError> {
        let n = head.len().min(mcap::MAGIC.len());
        if head[..n] != mcap::MAGIC[..n] {
            return Err(IngestError::NotMcap {
                at: Box::new(Location::file(self.path)),
                reason: "bad magic (the file does not start with the MCAP magic bytes)".into(),
            });
        }
        Ok(())
    }

    fn corrupt(&self, reason: impl Into<String>) -> IngestError {
        IngestError::Corrupt {
            at: Box::new(self.loc(None)),
            reason: reason.into(),
        }
    }

    fn on_record(&mut self, opcode: u8, data: &[u8]) -> Result<(), IngestError> {
        if !self.header_seen && opcode != op::HEADER {
            return Err(self.corrupt(format!(
                "first record has opcode {opcode:#04x}, expected a header"
            )));
        }
        match opcode {
            op::MESSAGE => {
                if data.len() < 22 {
                    return Err(self.corrupt("message record shorter than its header"));
                }
                let channel_id = u16::from_le_bytes([data[0], data[1]]);
                let log_time = u64::from_le_bytes(data[6..14].try_into().unwrap());
                self.on_message(channel_id, log_time, &data[22..])
            }
            op::HEADER | op::SCHEMA | op::CHANNEL | op::METADATA | op::DATA_END => {
                let record =
                    mcap::parse_record(opcode, data).map_err(|e| self.corrupt(mcap_reason(&e)))?;
                match record {
                    Record::Header(h) => {
                        if self.header_seen {
                            return Err(self.corrupt("second header record"));
                        }
                        self.header_seen = true;
                        if h.profile != schema::PROFILE {
                            return Err(IngestError::UnsupportedProfile {
                                at: Box::new(self.loc(None)),
                                profile: h.profile,
                            });
                        }
                        Ok(())
                    }
                    Record::Schema { header, data } => self.on_schema(header, &data),
                    Record::Channel(c) => self.on_channel(c),
                    Record::Metadata(m) => self.on_metadata(m),
                    Record::DataEnd(_) => {
                        self.data_end_seen = true;
                        Ok(())
                    }
                    _ => Ok(()),
                }
            }
            // Opcodes 0x00 and 0x10..=0x7f are not MCAP records (0x80.. are private ones).
            0x00 | 0x10..=0x7f => {
                Err(self.corrupt(format!("record with unknown opcode {opcode:#04x}")))
            }
            // Indexes, statistics, attachments, footer and private records carry nothing the
            // reader needs.
            _ => Ok(()),
        }
    }

    fn on_schema(
        &mut self,
        header: mcap::records::SchemaHeader,
        data: &[u8],
    ) -> Result<(), IngestError> {
        if header.id == 0 {
            return Err(self.corrupt("schema record with id 0"));
        }
        if let Some(known) = self.schemas.get(&header.id) {
            if known.name != header.name || known.encoding != header.encoding || known.data != data
            {
                return Err(self.corrupt(format!(
                    "schema id {} is defined twice with different content",
                    header.id
                )));
            }
            return Ok(());
        }
        self.schemas.insert(
            header.id,
            SchemaInfo {
                name: header.name,
                encoding: header.encoding,
                data: data.to_vec(),
                checked: Vec::new(),
            },
        );
        Ok(())
    }

    fn on_channel(&mut self, c: mcap::records::Channel) -> Result<(), IngestError> {
        if let Some(known) = self.channels.get(&c.id) {
            if known.record != c {
                return Err(self.corrupt(format!(
                    "channel id {} is defined twice with different content",
                    c.id
                )));
            }
            return Ok(());
        }
        let kind = TopicKind::of(&c.topic);
        if let Some(kind) = &kind {
            self.check_channel(&c, kind.schema())?;
        }
        self.channels.insert(c.id, ChannelInfo { record: c, kind });
        Ok(())
    }

    /// Schema name, encodings and descriptor of a channel on a collab.v1 topic.
    fn check_channel(
        &mut self,
        c: &mcap::records::Channel,
        want: RecordingSchema,
    ) -> Result<(), IngestError> {
        // A channel first seen mid-episode is reported at the step it arrives with.
        let at = || {
            let loc = self.loc(Some(&c.topic));
            Box::new(match &self.open {
                Some(o) => loc.with_step(o.steps),
                None => loc,
            })
        };
        if c.schema_id == 0 {
            return Err(IngestError::UnknownSchema {
                at: at(),
                name: String::new(),
                expected: want.name().into(),
            });
        }
        let Some(schema) = self.schemas.get(&c.schema_id) else {
            return Err(IngestError::Corrupt {
                at: at(),
                reason: format!("channel refers to unknown schema id {}", c.schema_id),
            });
        };
        if schema.name != want.name() {
            return Err(IngestError::UnknownSchema {
                at: at(),
                name: schema.name.clone(),
                expected: want.name().into(),
            });
        }
        if schema.encoding != schema::ENCODING {
            return Err(IngestError::UnsupportedEncoding {
                at: at(),
                what: "schema",
                encoding: schema.encoding.clone(),
            });
        }
        if c.message_encoding != schema::ENCODING {
            return Err(IngestError::UnsupportedEncoding {
                at: at(),
                what: "message",
                encoding: c.message_encoding.clone(),
            });
        }
        let result = match schema.checked.iter().find(|(k, _)| *k == want) {
            Some((_, r)) => r.clone(),
            None => check_descriptor_set(want, &schema.data),
        };
        let at = at();
        let schema = self.schemas.get_mut(&c.schema_id).unwrap();
        if !schema.checked.iter().any(|(k, _)| *k == want) {
            schema.checked.push((want, result.clone()));
        }
        result.map_err(|reason| IngestError::DescriptorMismatch {
            at,
            message: want.name().into(),
            reason,
        })
    }

    fn on_metadata(&mut self, m: mcap::records::Metadata) -> Result<(), IngestError> {
        if m.name != schema::METADATA_NAME {
            return Ok(());
        }
        let bad = |reason: String| IngestError::BadMetadata {
            at: Box::new(Location::file(self.path)),
            reason,
        };
        if self.metadata.is_some() {
            return Err(bad("appears twice".into()));
        }
        match m.metadata.get("schema_version") {
            Some(v) if v == schema::SCHEMA_VERSION => {}
            Some(v) => {
                return Err(bad(format!(
                    "schema_version is {v:?}, expected {:?}",
                    schema::SCHEMA_VERSION
                )))
            }
            None => return Err(bad("has no schema_version".into())),
        }
        match m.metadata.get("recording_uid") {
            Some(v) if !v.trim().is_empty() => {
                if let Err(reason) = check_uid(v) {
                    return Err(IngestError::InvalidUid {
                        at: Box::new(Location::file(self.path)),
                        field: "recording_uid",
                        uid: v.clone(),
                        reason,
                    });
                }
            }
            _ => return Err(bad("has no recording_uid".into())),
        }
        self.metadata = Some(m.metadata);
        Ok(())
    }

    fn on_message(
        &mut self,
        channel_id: u16,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), IngestError> {
        let Some(channel) = self.channels.get(&channel_id) else {
            return Err(self.corrupt(format!("message on unknown channel id {channel_id}")));
        };
        match &channel.kind {
            None => Ok(()),
            Some(TopicKind::Episode) => self.on_event(log_time, data),
            Some(TopicKind::Step) => self.on_step(log_time, data),
            Some(TopicKind::Camera(_)) => self.on_image(channel_id, log_time, data),
        }
    }

    // -- episode events ------------------------------------------------------------------

    fn on_event(&mut self, log_time: u64, data: &[u8]) -> Result<(), IngestError> {
        let topic = schema::TOPIC_EPISODE;
        let event = EpisodeEvent::decode(data).map_err(|e| IngestError::Decode {
            at: Box::new(self.loc(Some(topic))),
            message: "EpisodeEvent",
            reason: e.to_string(),
        })?;
        let at = || {
            Box::new(
                Location::file(self.path)
                    .with_channel(topic)
                    .with_episode(event.episode_uid.clone()),
            )
        };
        match event.event {
            None => Err(IngestError::InvalidField {
                at: at(),
                field: "event",
                reason: "episode event has neither start nor end".into(),
            }),
            Some(episode_event::Event::Start(start)) => {
                self.on_start(&event.episode_uid, start, log_time, data)
            }
            Some(episode_event::Event::End(end)) => {
                self.on_end(&event.episode_uid, end, log_time, data)
            }
        }
    }

    fn on_start(
        &mut self,
        uid: &str,
        start: schema::EpisodeStart,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), IngestError> {
        let topic = schema::TOPIC_EPISODE;
        self.no_open_episode(|| format!("episode {uid:?} starts before this one ended"))?;
        let at = || {
            Box::new(
                Location::file(self.path)
                    .with_channel(topic)
                    .with_episode(uid),
            )
        };
        if let Err(reason) = check_uid(uid) {
            return Err(IngestError::InvalidUid {
                at: at(),
                field: "episode_uid",
                uid: uid.to_string(),
                reason,
            });
        }
        if self.uids.contains(uid) {
            return Err(IngestError::DuplicateEpisode { at: at() });
        }
        let meta = episode_meta(start, &at)?;
        let n = meta.cameras.len();
        let mut open = Open {
            uid: uid.to_string(),
            meta,
            hasher: blake3::Hasher::new(),
            timestamps: Vec::new(),
            states: Vec::new(),
            actions: Vec::new(),
            actors: Vec::new(),
            latencies: Vec::new(),
            rewards: Vec::new(),
            success: Vec::new(),
            frames: vec![Vec::new(); n],
            pending: vec![None; n],
            filled: vec![false; n],
            steps: 0,
            expert_steps: 0,
            last_step_log_time: None,
            last_timestamp: None,
        };
        open.hash(topic, log_time, data);
        self.uids.insert(uid.to_string());
        self.open = Some(open);
        Ok(())
    }

    fn on_end(
        &mut self,
        uid: &str,
        end: schema::EpisodeEnd,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), IngestError> {
        let topic = schema::TOPIC_EPISODE;
        let path = self.path;
        let at = || Location::file(path).with_channel(topic).with_episode(uid);
        let Some(open) = self.open.as_mut() else {
            return Err(IngestError::MissingEpisodeStart { at: Box::new(at()) });
        };
        if open.uid != uid {
            return Err(IngestError::EpisodeMismatch {
                at: Box::new(at()),
                open: open.uid.clone(),
                got: uid.to_string(),
            });
        }
        check_last_step_frames(path, open)?;
        if let Some((c, lt)) = open
            .pending
            .iter()
            .enumerate()
            .find_map(|(c, p)| p.as_ref().map(|(lt, _)| (c, *lt)))
        {
            return Err(IngestError::ImageWithoutStep {
                at: Box::new(
                    Location::file(path)
                        .with_channel(schema::camera_topic(&open.meta.cameras[c].name))
                        .with_episode(uid)
                        .with_step(open.steps),
                ),
                log_time: lt,
                reason: "the episode ends before a step with its log_time".into(),
            });
        }
        for (field, claimed, recorded) in [
            ("steps", end.steps, open.steps),
            ("expert_steps", end.expert_steps, open.expert_steps),
        ] {
            if u64::from(claimed) != recorded {
                return Err(IngestError::EndCountMismatch {
                    at: Box::new(at()),
                    field,
                    claimed: claimed.into(),
                    recorded,
                });
            }
        }
        if open.steps == 0 {
            return Err(IngestError::EmptyEpisode { at: Box::new(at()) });
        }
        // The episode succeeded exactly when some step did (the episode column and the
        // per-frame `next.success` of a dataset must not contradict each other).
        match (end.success, open.success.iter().position(|s| *s)) {
            (true, None) => {
                return Err(IngestError::SuccessMismatch {
                    at: Box::new(at()),
                    claimed: true,
                    reason: format!("none of its {} steps has success = true", open.steps),
                })
            }
            (false, Some(k)) => {
                return Err(IngestError::SuccessMismatch {
                    at: Box::new(at().with_step(k as u64)),
                    claimed: false,
                    reason: format!(
                        "step {k} has success = true (an episode succeeds when any of its \
                         steps does)"
                    ),
                })
            }
            _ => {}
        }
        if end.reason.len() > MAX_REASON_LEN {
            return Err(IngestError::TooLong {
                at: Box::new(at()),
                field: "reason".into(),
                len: end.reason.len(),
                limit: MAX_REASON_LEN,
            });
        }
        open.hash(topic, log_time, data);
        let mut open = self.open.take().unwrap();
        open.meta.success = end.success;
        open.meta.end_reason = end.reason;
        let cameras = open
            .meta
            .cameras
            .iter()
            .cloned()
            .zip(open.frames)
            .map(|(spec, frames)| (spec.name.clone(), CameraFrames { spec, frames }))
            .collect();
        self.done.push(Episode {
            recording_uid: String::new(), // filled in at the end, from the metadata record
            uid: open.uid,
            content_hash: *open.hasher.finalize().as_bytes(),
            meta: open.meta,
            timestamps: open.timestamps,
            states: open.states,
            actions: open.actions,
            actors: open.actors,
            expert_latency_s: open.latencies,
            rewards: open.rewards,
            success: open.success,
            cameras,
        });
        Ok(())
    }

    // -- steps ---------------------------------------------------------------------------

    fn on_step(&mut self, log_time: u64, data: &[u8]) -> Result<(), IngestError> {
        let topic = schema::TOPIC_STEP;
        let path = self.path;
        self.step.clear();
        if let Err(e) = self.step.merge(data) {
            let mut at = self.loc(Some(topic));
            if let Some(o) = &self.open {
                at = at.with_step(o.steps);
            }
            return Err(IngestError::Decode {
                at: Box::new(at),
                message: "Step",
                reason: e.to_string(),
            });
        }
        let msg = &self.step;
        let Some(open) = self.open.as_mut() else {
            return Err(IngestError::OutsideEpisode {
                at: Box::new(
                    Location::file(path)
                        .with_channel(topic)
                        .with_episode(msg.episode_uid.clone())
                        .with_step(msg.step_index.into()),
                ),
                what: "step",
            });
        };
        let at = || {
            Box::new(
                Location::file(path)
                    .with_channel(topic)
                    .with_episode(open.uid.clone())
                    .with_step(msg.step_index.into()),
            )
        };
        if msg.episode_uid != open.uid {
            return Err(IngestError::EpisodeMismatch {
                at: at(),
                open: open.uid.clone(),
                got: msg.episode_uid.clone(),
            });
        }
        if u64::from(msg.step_index) != open.steps {
            return Err(IngestError::StepIndexGap {
                at: at(),
                expected: open.steps,
                got: msg.step_index.into(),
            });
        }
        if let Some(prev) = self.last_step_log_time {
            if log_time <= prev {
                return Err(IngestError::TimestampNotIncreasing {
                    at: at(),
                    what: "log_time",
                    previous: prev.to_string(),
                    got: log_time.to_string(),
                });
            }
        }
        if !msg.timestamp_s.is_finite() {
            return Err(IngestError::NonFinite {
                at: at(),
                field: "timestamp_s".into(),
                value: msg.timestamp_s,
            });
        }
        if let Some(prev) = open.last_timestamp {
            if msg.timestamp_s <= prev {
                return Err(IngestError::TimestampNotIncreasing {
                    at: at(),
                    what: "timestamp_s",
                    previous: prev.to_string(),
                    got: msg.timestamp_s.to_string(),
                });
            }
        }
        for (field, values, expected) in [
            (
                "observation_state",
                &msg.observation_state,
                open.meta.state_dim,
            ),
            ("action", &msg.action, open.meta.action_dim),
        ] {
            if values.len() != expected {
                return Err(IngestError::WrongLength {
                    at: at(),
                    field,
                    len: values.len(),
                    expected,
                });
            }
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(IngestError::NonFinite {
                    at: at(),
                    field: format!("{field}[{i}]"),
                    value: values[i].into(),
                });
            }
        }
        let actor = match schema::Actor::try_from(msg.actor) {
            Ok(schema::Actor::Policy) => Actor::Policy,
            Ok(schema::Actor::Expert) => Actor::Expert,
            Ok(schema::Actor::Unspecified) => {
                return Err(IngestError::InvalidField {
                    at: at(),
                    field: "actor",
                    reason: "ACTOR_UNSPECIFIED is not valid in a recording".into(),
                })
            }
            Err(_) => {
                return Err(IngestError::InvalidField {
                    at: at(),
                    field: "actor",
                    reason: format!("unknown value {}", msg.actor),
                })
            }
        };
        if actor == Actor::Expert && msg.expert_kind.is_empty() {
            return Err(IngestError::InvalidField {
                at: at(),
                field: "expert_kind",
                reason: "empty on an expert step".into(),
            });
        }
        if msg.expert_kind.len() > MAX_NAME_LEN {
            return Err(IngestError::TooLong {
                at: at(),
                field: "expert_kind".into(),
                len: msg.expert_kind.len(),
                limit: MAX_NAME_LEN,
            });
        }
        for (field, v) in [
            ("expert_latency_s", msg.expert_latency_s),
            ("reward", msg.reward),
        ] {
            if !v.is_finite() {
                return Err(IngestError::NonFinite {
                    at: at(),
                    field: field.into(),
                    value: v.into(),
                });
            }
        }
        if msg.expert_latency_s < 0.0 {
            return Err(IngestError::InvalidField {
                at: at(),
                field: "expert_latency_s",
                reason: format!("{} is negative", msg.expert_latency_s),
            });
        }
        // Camera frames: the previous step must have all of its frames by now; frames that
        // arrived before this step bind to it when their log_time equals the step's.
        check_last_step_frames(path, open)?;
        for c in 0..open.pending.len() {
            match open.pending[c].take() {
                Some((lt, bytes)) if lt == log_time => {
                    open.frames[c].push(bytes);
                    open.filled[c] = true;
                }
                Some((lt, _)) => {
                    return Err(IngestError::ImageWithoutStep {
                        at: Box::new(
                            Location::file(path)
                                .with_channel(schema::camera_topic(&open.meta.cameras[c].name))
                                .with_episode(open.uid.clone())
                                .with_step(open.steps),
                        ),
                        log_time: lt,
                        reason: format!("the next step has log_time {log_time}"),
                    })
                }
                None => open.filled[c] = false,
            }
        }
        open.timestamps.push(msg.timestamp_s);
        open.states.extend_from_slice(&msg.observation_state);
        open.actions.extend_from_slice(&msg.action);
        open.actors.push(actor);
        open.latencies.push(msg.expert_latency_s);
        open.rewards.push(msg.reward);
        open.success.push(msg.success);
        open.steps += 1;
        if actor == Actor::Expert {
            open.expert_steps += 1;
        }
        open.last_step_log_time = Some(log_time);
        open.last_timestamp = Some(msg.timestamp_s);
        open.hash(topic, log_time, data);
        self.last_step_log_time = Some(log_time);
        Ok(())
    }

    // -- camera frames -------------------------------------------------------------------

    fn on_image(&mut self, channel_id: u16, log_time: u64, data: &[u8]) -> Result<(), IngestError> {
        let path = self.path;
        let channel = &self.channels[&channel_id];
        let topic = channel.record.topic.as_str();
        let Some(TopicKind::Camera(name)) = &channel.kind else {
            unreachable!("on_image is only called for camera channels")
        };
        let Some(open) = self.open.as_mut() else {
            return Err(IngestError::OutsideEpisode {
                at: Box::new(Location::file(path).with_channel(topic)),
                what: "camera frame",
            });
        };
        // A frame with the last step's log_time binds to it; any other binds to the next step.
        let after = open.last_step_log_time == Some(log_time);
        let step = if after { open.steps - 1 } else { open.steps };
        let at = || {
            Box::new(
                Location::file(path)
                    .with_channel(topic)
                    .with_episode(open.uid.clone())
                    .with_step(step),
            )
        };
        let Some(c) = open.meta.cameras.iter().position(|s| &s.name == name) else {
            return Err(IngestError::ImageWithoutStep {
                at: at(),
                log_time,
                reason: format!("camera {name:?} is not in the episode's start event"),
            });
        };
        // A second frame at the same log_time as one this camera already has for the step.
        let duplicate = if after {
            open.filled[c]
        } else {
            matches!(&open.pending[c], Some((lt, _)) if *lt == log_time)
        };
        if duplicate {
            return Err(IngestError::DuplicateCameraFrame {
                at: at(),
                camera: name.clone(),
                log_time,
            });
        }
        self.image.clear();
        if let Err(e) = self.image.merge(data) {
            return Err(IngestError::Decode {
                at: at(),
                message: "CompressedImage",
                reason: e.to_string(),
            });
        }
        let spec = &open.meta.cameras[c];
        match ImageFormat::parse(&self.image.format) {
            Some(f) if f == spec.format => {}
            Some(_) | None => {
                return Err(IngestError::UnsupportedImageFormat {
                    at: at(),
                    format: self.image.format.clone(),
                    reason: format!(
                        "camera {:?} records {}",
                        spec.name,
                        format_name(spec.format)
                    ),
                })
            }
        }
        match image_size(spec.format, &self.image.data) {
            Ok((w, h)) if (w, h) == (spec.width, spec.height) => {}
            Ok((w, h)) => {
                return Err(IngestError::ImageSize {
                    at: at(),
                    width: w,
                    height: h,
                    expected_width: spec.width,
                    expected_height: spec.height,
                })
            }
            Err(reason) => return Err(IngestError::ImageDecode { at: at(), reason }),
        }
        if after {
            open.frames[c].push(std::mem::take(&mut self.image.data));
            open.filled[c] = true;
        } else {
            if let Some((lt, _)) = &open.pending[c] {
                return Err(IngestError::ImageWithoutStep {
                    at: at(),
                    log_time: *lt,
                    reason: format!("another frame (log_time {log_time}) arrived before its step"),
                });
            }
            open.pending[c] = Some((log_time, std::mem::take(&mut self.image.data)));
        }
        hash_message(&mut open.hasher, topic, log_time, data);
        Ok(())
    }

    // -- end of file ---------------------------------------------------------------------

    fn finish(mut self, end: End) -> Result<Recording, IngestError> {
        let truncated = match end {
            End::Complete => {
                self.no_open_episode(|| {
                    "the recording is complete but this episode never ended".into()
                })?;
                None
            }
            End::Truncated(reason) => {
                if !self.header_seen || self.metadata.is_none() {
                    return Err(IngestError::Truncated {
                        at: Box::new(self.loc(None)),
                        reason: format!(
                            "file ends at byte {} ({reason}) before the {} metadata record",
                            self.file_len,
                            if self.header_seen {
                                "collab"
                            } else {
                                "header and"
                            }
                        ),
                    });
                }
                if self.data_end_seen {
                    self.no_open_episode(|| {
                        "the data section ended but this episode never did".into()
                    })?;
                }
                Some(Truncation {
                    episode_uid: self.open.as_ref().map(|o| o.uid.clone()),
                    steps_read: self.open.as_ref().map_or(0, |o| o.steps),
                    file_len: self.file_len,
                    data_complete: self.data_end_seen,
                    reason,
                })
            }
        };
        let Some(metadata) = self.metadata.take() else {
            return Err(IngestError::BadMetadata {
                at: Box::new(Location::file(self.path)),
                reason: "missing (no metadata record named \"collab\")".into(),
            });
        };
        let recording_uid = metadata["recording_uid"].clone();
        for e in &mut self.done {
            e.recording_uid = recording_uid.clone();
        }
        Ok(Recording {
            path: self.path.to_path_buf(),
            recording_uid,
            metadata,
            episodes: self.done,
            truncated,
            import: None,
        })
    }
}

/// The last step of `open` must have a frame from every camera.
fn check_last_step_frames(path: &Path, open: &Open) -> Result<(), IngestError> {
    if open.steps == 0 {
        return Ok(());
    }
    if let Some(c) = open.filled.iter().position(|f| !f) {
        let camera = open.meta.cameras[c].name.clone();
        return Err(IngestError::MissingCameraFrame {
            at: Box::new(
                Location::file(path)
                    .with_channel(schema::camera_topic(&camera))
                    .with_episode(open.uid.clone())
                    .with_step(open.steps - 1),
            ),
            camera,
        });
    }
    Ok(())
}

fn format_name(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Png => "png",
        ImageFormat::Jpeg => "jpeg",
    }
}

/// Longest episode or recording uid, in bytes (a UUID4 in hex is 32).
pub const MAX_UID_LEN: usize = 64;
/// Longest `EpisodeStart.task`, in bytes.
pub const MAX_TASK_LEN: usize = 256;
/// Longest `EpisodeStart.instruction` (the dataset's task string), in bytes.
pub const MAX_INSTRUCTION_LEN: usize = 4096;
/// Longest of the other short strings: `robot_type`, `source`, `policy`, `expert_kind`,
/// `operator_id`, `schedule`, each of `state_names`, and `Step.expert_kind`, in bytes.
pub const MAX_NAME_LEN: usize = 256;
/// Longest camera name, in bytes.
pub const MAX_CAMERA_NAME_LEN: usize = 64;
/// Longest `EpisodeStart.extra_json`, in bytes.
pub const MAX_EXTRA_JSON_LEN: usize = 64 << 10;
/// Longest `EpisodeEnd.reason`, in bytes.
pub const MAX_REASON_LEN: usize = 1024;
/// Largest accepted fps (which must be a whole number, at least 1).
pub const MAX_FPS: u32 = 10_000;
/// Largest accepted vector dimension and image side.
pub const MAX_DIM: u32 = 1 << 16;
pub const MAX_IMAGE_SIDE: u32 = 1 << 14;

/// Whether `b` is in the safe alphabet of uids and camera names: `A-Z a-z 0-9 _ -`.
fn is_safe_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_' || b == b'-'
}

/// An episode or recording uid: 1..=[`MAX_UID_LEN`] bytes of `[A-Za-z0-9_-]` (uids become
/// file and folder names downstream, so `.`, `/` and the like are refused). A UUID4 in hex,
/// what the recorders write, passes.
pub fn check_uid(uid: &str) -> Result<(), String> {
    if uid.is_empty() {
        return Err("empty".into());
    }
    if uid.len() > MAX_UID_LEN {
        return Err(format!("{} bytes long (at most {MAX_UID_LEN})", uid.len()));
    }
    if !uid.bytes().all(is_safe_byte) {
        return Err("has characters other than A-Z a-z 0-9 _ -".into());
    }
    Ok(())
}

/// Camera names: `[A-Za-z0-9_-]+` (they become a topic suffix and a LeRobot feature key);
/// their length, at most [`MAX_CAMERA_NAME_LEN`], is checked with the other lengths.
pub fn check_camera_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("a camera has an empty name".into());
    }
    if !name.bytes().all(is_safe_byte) {
        return Err(format!(
            "camera name {name:?} has characters other than A-Z a-z 0-9 _ -"
        ));
    }
    Ok(())
}

/// Whether `fps` is what a dataset can store: a whole number in 1..=[`MAX_FPS`].
pub fn fps_is_valid(fps: f64) -> bool {
    fps.is_finite() && fps >= 1.0 && fps <= f64::from(MAX_FPS) && fps.fract() == 0.0
}

/// Checks an episode start; `at` locates errors at the start event.
fn episode_meta(
    s: schema::EpisodeStart,
    at: &dyn Fn() -> Box<Location>,
) -> Result<EpisodeMeta, IngestError> {
    let bad = |reason: String| Err(IngestError::BadEpisodeStart { at: at(), reason });
    let too_long = |field: String, len: usize, limit: usize| {
        Err(IngestError::TooLong {
            at: at(),
            field,
            len,
            limit,
        })
    };
    if !fps_is_valid(s.fps) {
        return Err(IngestError::BadFps {
            at: at(),
            fps: s.fps,
            max: MAX_FPS,
        });
    }
    for (field, value, limit) in [
        ("task", &s.task, MAX_TASK_LEN),
        ("instruction", &s.instruction, MAX_INSTRUCTION_LEN),
        ("robot_type", &s.robot_type, MAX_NAME_LEN),
        ("source", &s.source, MAX_NAME_LEN),
        ("policy", &s.policy, MAX_NAME_LEN),
        ("expert_kind", &s.expert_kind, MAX_NAME_LEN),
        ("operator_id", &s.operator_id, MAX_NAME_LEN),
        ("schedule", &s.schedule, MAX_NAME_LEN),
        ("extra_json", &s.extra_json, MAX_EXTRA_JSON_LEN),
    ] {
        if value.len() > limit {
            return too_long(field.into(), value.len(), limit);
        }
    }
    if let Some((i, n)) = s
        .state_names
        .iter()
        .enumerate()
        .find(|(_, n)| n.len() > MAX_NAME_LEN)
    {
        return too_long(format!("state_names[{i}]"), n.len(), MAX_NAME_LEN);
    }
    for (name, v) in [("state_dim", s.state_dim), ("action_dim", s.action_dim)] {
        if v == 0 || v > MAX_DIM {
            return bad(format!("{name} is {v}, must be in 1..={MAX_DIM}"));
        }
    }
    let mut cameras: Vec<CameraSpec> = Vec::with_capacity(s.cameras.len());
    for (i, c) in s.cameras.into_iter().enumerate() {
        if c.name.len() > MAX_CAMERA_NAME_LEN {
            return too_long(
                format!("cameras[{i}].name"),
                c.name.len(),
                MAX_CAMERA_NAME_LEN,
            );
        }
        if let Err(reason) = check_camera_name(&c.name) {
            return bad(reason);
        }
        if cameras.iter().any(|k| k.name == c.name) {
            return bad(format!("camera {:?} is listed twice", c.name));
        }
        for (side, v) in [("width", c.width), ("height", c.height)] {
            if v == 0 || v > MAX_IMAGE_SIDE {
                return bad(format!(
                    "camera {:?} {side} is {v}, must be in 1..={MAX_IMAGE_SIDE}",
                    c.name
                ));
            }
        }
        let Some(format) = ImageFormat::parse(&c.format) else {
            return Err(IngestError::UnsupportedImageFormat {
                at: at(),
                format: c.format,
                reason: format!("camera {:?}: only png and jpeg are supported", c.name),
            });
        };
        cameras.push(CameraSpec {
            name: c.name,
            width: c.width,
            height: c.height,
            format,
        });
    }
    if !s.state_names.is_empty() && s.state_names.len() != s.state_dim as usize {
        return bad(format!(
            "{} state_names for state_dim {}",
            s.state_names.len(),
            s.state_dim
        ));
    }
    let extra = if s.extra_json.trim().is_empty() {
        serde_json::Value::Object(Default::default())
    } else {
        match serde_json::from_str::<serde_json::Value>(&s.extra_json) {
            Ok(v @ serde_json::Value::Object(_)) => v,
            Ok(_) => return bad("extra_json is not a JSON object".into()),
            Err(e) => return bad(format!("extra_json is not JSON: {e}")),
        }
    };
    Ok(EpisodeMeta {
        task: s.task,
        instruction: s.instruction,
        fps: s.fps,
        robot_type: s.robot_type,
        source: s.source,
        policy: s.policy,
        expert_kind: s.expert_kind,
        operator_id: s.operator_id,
        schedule: s.schedule,
        state_dim: s.state_dim as usize,
        action_dim: s.action_dim as usize,
        cameras,
        state_names: s.state_names,
        extra,
        success: false,
        end_reason: String::new(),
    })
}

/// Reads an image's size from its header (cheap; the sequential pass does this for every
/// frame). Whether the whole image decodes is checked afterwards, in parallel:
/// [`check_images_decode`].
fn image_size(format: ImageFormat, bytes: &[u8]) -> Result<(u32, u32), String> {
    match format {
        ImageFormat::Png => {
            let reader = png::Decoder::new(std::io::Cursor::new(bytes))
                .read_info()
                .map_err(|e| e.to_string())?;
            Ok(reader.info().size())
        }
        ImageFormat::Jpeg => {
            use image::ImageDecoder;
            let decoder = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(bytes))
                .map_err(|e| e.to_string())?;
            Ok(decoder.dimensions())
        }
    }
}

/// Decodes the whole image into `pixels` (reused between calls) to prove it decodes.
fn decode_fully(format: ImageFormat, bytes: &[u8], pixels: &mut Vec<u8>) -> Result<(), String> {
    match format {
        ImageFormat::Png => {
            let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
                .read_info()
                .map_err(|e| e.to_string())?;
            let Some(len) = reader.output_buffer_size() else {
                let (w, h) = reader.info().size();
                return Err(format!("{w}x{h} does not fit in memory"));
            };
            pixels.resize(len, 0);
            reader.next_frame(pixels).map_err(|e| e.to_string())?;
            reader.finish().map_err(|e| e.to_string())
        }
        ImageFormat::Jpeg => {
            use image::ImageDecoder;
            let decoder = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(bytes))
                .map_err(|e| e.to_string())?;
            let len = usize::try_from(decoder.total_bytes()).map_err(|e| e.to_string())?;
            pixels.resize(len, 0);
            decoder.read_image(pixels).map_err(|e| e.to_string())
        }
    }
}

/// Proves every camera frame of the accepted episodes decodes. PNG decoding is most of a
/// read's cost, so it runs on all cores; the error reported is the first in file order, so
/// the result does not depend on scheduling.
fn check_images_decode(rec: &Recording) -> Result<(), IngestError> {
    use rayon::prelude::*;
    let jobs: Vec<(usize, &str, ImageFormat, usize, &[u8])> = rec
        .episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| {
            ep.cameras.values().flat_map(move |cam| {
                cam.frames.iter().enumerate().map(move |(k, bytes)| {
                    (
                        e,
                        cam.spec.name.as_str(),
                        cam.spec.format,
                        k,
                        bytes.as_slice(),
                    )
                })
            })
        })
        .collect();
    let first_failure = jobs
        .par_iter()
        .map_init(Vec::new, |pixels, &(e, cam, format, k, bytes)| {
            decode_fully(format, bytes, pixels)
                .err()
                .map(|reason| (e, k, cam, reason))
        })
        .flatten()
        .min_by(|a, b| (a.0, a.1, a.2).cmp(&(b.0, b.1, b.2)));
    match first_failure {
        None => Ok(()),
        Some((e, k, cam, reason)) => Err(IngestError::ImageDecode {
            at: Box::new(
                Location::file(&rec.path)
                    .with_channel(schema::camera_topic(cam))
                    .with_episode(rec.episodes[e].uid.clone())
                    .with_step(k as u64),
            ),
            reason,
        }),
    }
}
