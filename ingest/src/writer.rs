//! Writing collab.v1 recordings: the Rust mirror of the Python recorder, used by tests and to
//! generate benchmark data.
//!
//! [`RecordingWriter`] writes the header (profile `collab.v1`), the `collab` metadata record,
//! then episodes: zstd (or LZ4) chunks, closed after each episode's start event and at its end (and
//! whenever a chunk reaches `chunk_size`), so a killed writer loses at most the open episode.
//! The high-level API (`start_episode`, `step`, `end_episode`) fills in episode uids, step
//! indices, counts and log times, but does not validate values: write NaNs and the reader will
//! reject them. The `write_*` / `add_channel` methods are an escape hatch that writes anything,
//! for tests of malformed input.

use crate::episode::{Actor, EpisodeMeta, ImageFormat};
use crate::error::{IngestError, Location};
use crate::reader::hash_message;
use crate::schema::{self, episode_event, CompressedImage, EpisodeEvent, RecordingSchema, Step};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Options for [`RecordingWriter`].
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Default: a fresh UUID4 hex.
    pub recording_uid: Option<String>,
    /// `recorder` in the metadata record.
    pub recorder: String,
    /// `created_at` in the metadata record (RFC 3339). Default: now.
    pub created_at: Option<String>,
    /// MCAP header profile. Default `collab.v1`.
    pub profile: String,
    /// Target uncompressed chunk size. Default 4 MiB.
    pub chunk_size: u64,
    /// Compressed chunks (default) or uncompressed ones.
    pub compression: bool,
    /// Compress chunks with LZ4 instead of zstd (where `compression` is on). Default false.
    pub lz4: bool,
    /// Write the `collab` metadata record (default true; false for tests of its absence).
    pub write_metadata: bool,
    /// Extra entries for the `collab` metadata record (override the standard ones).
    pub extra_metadata: BTreeMap<String, String>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            recording_uid: None,
            recorder: format!("collab-ingest {}", env!("CARGO_PKG_VERSION")),
            created_at: None,
            profile: schema::PROFILE.into(),
            chunk_size: 4 << 20,
            compression: true,
            lz4: false,
            write_metadata: true,
            extra_metadata: BTreeMap::new(),
        }
    }
}

/// One control step for [`RecordingWriter::step`].
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'a> {
    pub timestamp_s: f64,
    pub observation_state: &'a [f32],
    pub action: &'a [f32],
    pub actor: Actor,
    /// Written where `actor` is `Expert`.
    pub expert_kind: &'a str,
    pub expert_latency_s: f32,
    pub reward: f32,
    pub success: bool,
    /// One encoded PNG/JPEG file per camera of the episode, in `meta.cameras` order.
    pub images: &'a [&'a [u8]],
    /// MCAP log_time of the step and its frames. Default: the wall clock, kept strictly
    /// increasing.
    pub log_time: Option<u64>,
}

/// What [`RecordingWriter::end_episode`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeWritten {
    pub uid: String,
    pub steps: u32,
    pub expert_steps: u32,
    /// The content hash the reader will compute for this episode.
    pub content_hash: [u8; 32],
}

struct OpenEpisode {
    uid: String,
    cameras: Vec<(String, ImageFormat)>,
    steps: u32,
    expert_steps: u32,
    hasher: blake3::Hasher,
}

/// Writes one recording session.
pub struct RecordingWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    label: PathBuf,
    recording_uid: String,
    schema_ids: HashMap<RecordingSchema, u16>,
    /// Topic -> channel id, for every channel added.
    channels: HashMap<String, u16>,
    open: Option<OpenEpisode>,
    last_log_time: u64,
    sequence: u32,
    buf: Vec<u8>,
}

impl RecordingWriter<BufWriter<File>> {
    /// Creates (truncates) the file at `path`.
    pub fn create(path: &Path, options: WriterOptions) -> Result<Self, IngestError> {
        let file = File::create(path).map_err(|e| IngestError::io(path, e))?;
        RecordingWriter::new(BufWriter::new(file), path, options)
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Starts a recording on `writer`; `label` names it in errors.
    pub fn new(
        writer: W,
        label: impl Into<PathBuf>,
        options: WriterOptions,
    ) -> Result<Self, IngestError> {
        let label = label.into();
        let mcap_options = mcap::WriteOptions::new()
            .profile(options.profile.clone())
            .library(options.recorder.clone())
            .compression(options.compression.then_some(if options.lz4 {
                mcap::Compression::Lz4
            } else {
                mcap::Compression::Zstd
            }))
            .chunk_size(Some(options.chunk_size))
            // Buffer each chunk and write it whole when it closes: a killed writer leaves
            // complete chunks only.
            .disable_seeking(true)
            .compression_threads(0);
        let mcap =
            mcap::Writer::with_options(writer, mcap_options).map_err(|e| write_err(&label, e))?;
        let recording_uid = options.recording_uid.clone().unwrap_or_else(new_uid);
        let mut w = RecordingWriter {
            mcap,
            label,
            recording_uid,
            schema_ids: HashMap::new(),
            channels: HashMap::new(),
            open: None,
            last_log_time: 0,
            sequence: 0,
            buf: Vec::new(),
        };
        if options.write_metadata {
            let mut metadata = BTreeMap::from([
                (
                    "schema_version".to_string(),
                    schema::SCHEMA_VERSION.to_string(),
                ),
                ("recording_uid".to_string(), w.recording_uid.clone()),
                ("recorder".to_string(), options.recorder.clone()),
                (
                    "created_at".to_string(),
                    options.created_at.clone().unwrap_or_else(now_rfc3339),
                ),
            ]);
            metadata.extend(options.extra_metadata.clone());
            w.write_metadata(schema::METADATA_NAME, metadata)?;
        }
        w.standard_channel(schema::TOPIC_EPISODE)?;
        w.standard_channel(schema::TOPIC_STEP)?;
        Ok(w)
    }

    pub fn recording_uid(&self) -> &str {
        &self.recording_uid
    }

    /// Uid of the open episode, if any.
    pub fn open_episode(&self) -> Option<&str> {
        self.open.as_ref().map(|o| o.uid.as_str())
    }

    fn err(&self, reason: impl Into<String>) -> IngestError {
        let mut at = Location::file(&self.label);
        if let Some(o) = &self.open {
            at = at.with_episode(o.uid.clone());
        }
        IngestError::Write {
            at: Box::new(at),
            reason: reason.into(),
        }
    }

    fn err_in(&self, open: &OpenEpisode, reason: impl Into<String>) -> IngestError {
        IngestError::Write {
            at: Box::new(
                Location::file(&self.label)
                    .with_episode(open.uid.clone())
                    .with_step(open.steps.into()),
            ),
            reason: reason.into(),
        }
    }

    /// Starts an episode with a fresh UUID4-hex uid and returns it. `meta.success` and
    /// `meta.end_reason` are ignored (they go into [`Self::end_episode`]).
    pub fn start_episode(&mut self, meta: &EpisodeMeta) -> Result<String, IngestError> {
        let uid = new_uid();
        self.start_episode_with_uid(&uid, meta)?;
        Ok(uid)
    }

    /// Starts an episode with the given uid (tests use it to write duplicates).
    pub fn start_episode_with_uid(
        &mut self,
        uid: &str,
        meta: &EpisodeMeta,
    ) -> Result<(), IngestError> {
        if let Some(o) = &self.open {
            return Err(self.err(format!(
                "start_episode({uid:?}) while episode {:?} is open",
                o.uid
            )));
        }
        for c in &meta.cameras {
            self.standard_channel(&schema::camera_topic(&c.name))?;
        }
        let event = EpisodeEvent {
            episode_uid: uid.to_string(),
            event: Some(episode_event::Event::Start(start_message(meta))),
        };
        let log_time = self.next_log_time();
        let mut hasher = blake3::Hasher::new();
        self.encode_and_write(schema::TOPIC_EPISODE, log_time, &event, Some(&mut hasher))?;
        self.open = Some(OpenEpisode {
            uid: uid.to_string(),
            cameras: meta
                .cameras
                .iter()
                .map(|c| (c.name.clone(), c.format))
                .collect(),
            steps: 0,
            expert_steps: 0,
            hasher,
        });
        // Close the chunk so that a cut file still names this episode.
        self.flush()
    }

    /// Writes one step: its camera frames, then the step, all at one log_time.
    pub fn step(&mut self, s: &StepInput<'_>) -> Result<(), IngestError> {
        let Some(open) = self.open.take() else {
            return Err(self.err("step() while no episode is open"));
        };
        let result = self.step_inner(&open, s);
        self.open = Some(open);
        let open = self.open.as_mut().unwrap();
        let hasher = result?;
        open.hasher = hasher;
        open.steps += 1;
        if s.actor == Actor::Expert {
            open.expert_steps += 1;
        }
        Ok(())
    }

    fn step_inner(
        &mut self,
        open: &OpenEpisode,
        s: &StepInput<'_>,
    ) -> Result<blake3::Hasher, IngestError> {
        if s.images.len() != open.cameras.len() {
            return Err(self.err_in(
                open,
                format!(
                    "step() got {} images for {} cameras",
                    s.images.len(),
                    open.cameras.len()
                ),
            ));
        }
        let log_time = match s.log_time {
            Some(t) => {
                self.last_log_time = self.last_log_time.max(t);
                t
            }
            None => self.next_log_time(),
        };
        let mut hasher = open.hasher.clone();
        for ((name, format), data) in open.cameras.iter().zip(s.images) {
            let image = CompressedImage {
                timestamp: Some(timestamp(log_time)),
                frame_id: name.clone(),
                data: data.to_vec(),
                format: match format {
                    ImageFormat::Png => "png".into(),
                    ImageFormat::Jpeg => "jpeg".into(),
                },
            };
            self.encode_and_write(
                &schema::camera_topic(name),
                log_time,
                &image,
                Some(&mut hasher),
            )?;
        }
        let step = Step {
            episode_uid: open.uid.clone(),
            step_index: open.steps,
            timestamp_s: s.timestamp_s,
            observation_state: s.observation_state.to_vec(),
            action: s.action.to_vec(),
            actor: match s.actor {
                Actor::Policy => schema::Actor::Policy,
                Actor::Expert => schema::Actor::Expert,
            } as i32,
            expert_kind: if s.actor == Actor::Expert {
                s.expert_kind.to_string()
            } else {
                String::new()
            },
            expert_latency_s: s.expert_latency_s,
            reward: s.reward,
            success: s.success,
        };
        self.encode_and_write(schema::TOPIC_STEP, log_time, &step, Some(&mut hasher))?;
        Ok(hasher)
    }

    /// Ends the open episode (writing the step counts) and closes its chunk.
    pub fn end_episode(
        &mut self,
        success: bool,
        reason: &str,
    ) -> Result<EpisodeWritten, IngestError> {
        let Some(open) = self.open.as_ref() else {
            return Err(self.err("end_episode() while no episode is open"));
        };
        let (steps, expert_steps) = (open.steps, open.expert_steps);
        self.end_episode_with_counts(success, reason, steps, expert_steps)
    }

    /// Ends the open episode claiming the given counts (tests write wrong ones).
    pub fn end_episode_with_counts(
        &mut self,
        success: bool,
        reason: &str,
        steps: u32,
        expert_steps: u32,
    ) -> Result<EpisodeWritten, IngestError> {
        let Some(mut open) = self.open.take() else {
            return Err(self.err("end_episode() while no episode is open"));
        };
        let event = EpisodeEvent {
            episode_uid: open.uid.clone(),
            event: Some(episode_event::Event::End(schema::EpisodeEnd {
                success,
                steps,
                expert_steps,
                reason: reason.to_string(),
            })),
        };
        let log_time = self.next_log_time();
        self.encode_and_write(
            schema::TOPIC_EPISODE,
            log_time,
            &event,
            Some(&mut open.hasher),
        )?;
        self.flush()?;
        Ok(EpisodeWritten {
            uid: open.uid,
            steps: open.steps,
            expert_steps: open.expert_steps,
            content_hash: *open.hasher.finalize().as_bytes(),
        })
    }

    /// Writes the summary and footer and returns the underlying writer (flushed).
    /// An episode still open stays without an end (the reader rejects such a file).
    pub fn finish(mut self) -> Result<W, IngestError> {
        self.mcap.finish().map_err(|e| write_err(&self.label, e))?;
        let mut w = self.mcap.into_inner();
        w.flush().map_err(|e| IngestError::io(&self.label, e))?;
        Ok(w)
    }

    /// Stops writing as a killed recorder would: the open chunk is dropped and no summary or
    /// footer is written. Returns the underlying writer (flushed as far as it got).
    pub fn abandon(self) -> W {
        let mut w = self.mcap.into_inner();
        let _ = w.flush();
        w
    }

    // -- escape hatch --------------------------------------------------------------------

    /// Closes the current chunk and flushes the underlying writer.
    pub fn flush(&mut self) -> Result<(), IngestError> {
        self.mcap.flush().map_err(|e| write_err(&self.label, e))
    }

    /// The next default log_time: the wall clock in ns, strictly after the last one used.
    pub fn next_log_time(&mut self) -> u64 {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        self.last_log_time = now.max(self.last_log_time + 1);
        self.last_log_time
    }

    /// Direct access to the MCAP writer.
    pub fn mcap(&mut self) -> &mut mcap::Writer<W> {
        &mut self.mcap
    }

    /// Writes a metadata record (closes the current chunk).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), IngestError> {
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: name.into(),
                metadata,
            })
            .map_err(|e| write_err(&self.label, e))
    }

    /// Adds a channel with any schema, returning its id. Replaces the channel used for `topic`
    /// by [`Self::write_raw`] and by the high-level API.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<u16, IngestError> {
        let label = &self.label;
        let schema_id = if schema_name.is_empty() && schema_encoding.is_empty() {
            0
        } else {
            self.mcap
                .add_schema(schema_name, schema_encoding, schema_data)
                .map_err(|e| write_err(label, e))?
        };
        let id = self
            .mcap
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| write_err(label, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// The channel for a collab.v1 topic (`/collab/episode`, `/collab/step`, `/camera/<name>`),
    /// added with the standard schema on first use.
    pub fn standard_channel(&mut self, topic: &str) -> Result<u16, IngestError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let Some(kind) = schema::TopicKind::of(topic) else {
            return Err(self.err(format!("{topic} is not a collab.v1 topic")));
        };
        let s = kind.schema();
        let schema_id = match self.schema_ids.get(&s) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap
                    .add_schema(s.name(), schema::ENCODING, s.file_descriptor_set())
                    .map_err(|e| write_err(&self.label, e))?;
                self.schema_ids.insert(s, id);
                id
            }
        };
        let id = self
            .mcap
            .add_channel(schema_id, topic, schema::ENCODING, &BTreeMap::new())
            .map_err(|e| write_err(&self.label, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes raw message bytes on `topic` (a channel added before, or a collab.v1 topic).
    /// Does not touch the episode state.
    pub fn write_raw(
        &mut self,
        topic: &str,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), IngestError> {
        let id = self.standard_channel(topic)?;
        self.write_to_channel(id, log_time, data)
    }

    /// Writes raw message bytes to a channel id.
    pub fn write_to_channel(
        &mut self,
        channel_id: u16,
        log_time: u64,
        data: &[u8],
    ) -> Result<(), IngestError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.last_log_time = self.last_log_time.max(log_time);
        self.mcap
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time,
                    publish_time: log_time,
                },
                data,
            )
            .map_err(|e| write_err(&self.label, e))
    }

    /// Writes any episode event on `/collab/episode` (no state tracking).
    pub fn write_event(&mut self, event: &EpisodeEvent, log_time: u64) -> Result<(), IngestError> {
        self.encode_and_write(schema::TOPIC_EPISODE, log_time, event, None)
    }

    /// Writes any step message on `/collab/step` (no state tracking).
    pub fn write_step_message(&mut self, step: &Step, log_time: u64) -> Result<(), IngestError> {
        self.encode_and_write(schema::TOPIC_STEP, log_time, step, None)
    }

    /// Writes any image message on `/camera/<camera>` (no state tracking).
    pub fn write_image_message(
        &mut self,
        camera: &str,
        image: &CompressedImage,
        log_time: u64,
    ) -> Result<(), IngestError> {
        self.encode_and_write(&schema::camera_topic(camera), log_time, image, None)
    }

    fn encode_and_write(
        &mut self,
        topic: &str,
        log_time: u64,
        msg: &impl prost::Message,
        hasher: Option<&mut blake3::Hasher>,
    ) -> Result<(), IngestError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        msg.encode(&mut buf).expect("a Vec grows as needed");
        if let Some(h) = hasher {
            hash_message(h, topic, log_time, &buf);
        }
        let result = self.write_raw(topic, log_time, &buf);
        self.buf = buf;
        result
    }
}

fn write_err(label: &Path, e: mcap::McapError) -> IngestError {
    IngestError::Write {
        at: Box::new(Location::file(label)),
        reason: e.to_string(),
    }
}

/// The `EpisodeStart` message for `meta`.
pub fn start_message(meta: &EpisodeMeta) -> schema::EpisodeStart {
    let extra_json = match &meta.extra {
        serde_json::Value::Object(m) if m.is_empty() => String::new(),
        serde_json::Value::Null => String::new(),
        v => v.to_string(),
    };
    schema::EpisodeStart {
        task: meta.task.clone(),
        instruction: meta.instruction.clone(),
        fps: meta.fps,
        robot_type: meta.robot_type.clone(),
        source: meta.source.clone(),
        policy: meta.policy.clone(),
        expert_kind: meta.expert_kind.clone(),
        operator_id: meta.operator_id.clone(),
        schedule: meta.schedule.clone(),
        state_dim: meta.state_dim as u32,
        action_dim: meta.action_dim as u32,
        cameras: meta
            .cameras
            .iter()
            .map(|c| schema::CameraSpec {
                name: c.name.clone(),
                width: c.width,
                height: c.height,
                format: match c.format {
                    ImageFormat::Png => "png".into(),
                    ImageFormat::Jpeg => "jpeg".into(),
                },
            })
            .collect(),
        state_names: meta.state_names.clone(),
        extra_json,
    }
}

fn timestamp(log_time: u64) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: (log_time / 1_000_000_000) as i64,
        nanos: (log_time % 1_000_000_000) as i32,
    }
}

/// A fresh random UUID (version 4) as 32 lowercase hex digits.
pub fn new_uid() -> String {
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let mut bytes = [0u8; 16];
    for (i, half) in bytes.chunks_mut(8).enumerate() {
        // RandomState is seeded from the OS's randomness.
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u64(n);
        h.write_u128(now);
        h.write_u32(std::process::id());
        h.write_usize(i);
        half.copy_from_slice(&h.finish().to_le_bytes());
    }
    bytes[6] = (bytes[6] & 0x0f) | 0x40;
    bytes[8] = (bytes[8] & 0x3f) | 0x80;
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Now, as RFC 3339 UTC with seconds (`2026-12-01T12:34:56Z`).
pub fn now_rfc3339() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    rfc3339(secs)
}

fn rfc3339(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_798_761_599), "2026-12-31T23:59:59Z");
    }

    #[test]
    fn uids_are_uuid4_hex_and_distinct() {
        let a = new_uid();
        let b = new_uid();
        assert_ne!(a, b);
        assert_eq!(a.len(), 32);
        assert!(a.bytes().all(|c| c.is_ascii_hexdigit()));
        assert_eq!(&a[12..13], "4");
    }
}
