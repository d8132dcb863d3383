//! The crate's one error type.
//!
//! Every error carries a [`Location`]: the file, and where they apply the channel (topic),
//! the episode uid and the step index. Its `Display` reads
//! `recordings/a.mcap: channel /collab/step, episode 3f2a…, step 17: observation_state[5] is NaN`.
//! [`IngestError::kind`] gives a stable machine-readable name for each variant (used for
//! quarantine reason files); those names never change meaning.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a recording an error was found.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Location {
    pub file: PathBuf,
    /// MCAP channel topic, e.g. `/collab/step`.
    pub channel: Option<String>,
    pub episode: Option<String>,
    pub step: Option<u64>,
    /// The field (an imported topic's mapped field, e.g. `position`).
    pub field: Option<String>,
}

impl Location {
    pub fn file(file: impl Into<PathBuf>) -> Self {
        Location {
            file: file.into(),
            ..Default::default()
        }
    }

    pub fn with_channel(mut self, channel: impl Into<String>) -> Self {
        self.channel = Some(channel.into());
        self
    }

    pub fn with_episode(mut self, episode: impl Into<String>) -> Self {
        self.episode = Some(episode.into());
        self
    }

    pub fn with_step(mut self, step: u64) -> Self {
        self.step = Some(step);
        self
    }

    /// Names the field; an empty name leaves it unset.
    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        let f = field.into();
        self.field = (!f.is_empty()).then_some(f);
        self
    }
}

/// Shows `s` as it is, or quoted with escapes where it has control characters: file names,
/// topics and uids come from outside, and an error message must not carry terminal escapes
/// or line breaks of a file's choosing.
struct Clean<'a>(&'a str);

impl fmt::Display for Clean<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.chars().any(char::is_control) {
            write!(f, "{:?}", self.0)
        } else {
            f.write_str(self.0)
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", Clean(&self.file.to_string_lossy()))?;
        let mut sep = ": ";
        if let Some(c) = &self.channel {
            write!(f, "{sep}channel {}", Clean(c))?;
            sep = ", ";
        }
        if let Some(e) = &self.episode {
            write!(f, "{sep}episode {}", Clean(e))?;
            sep = ", ";
        }
        if let Some(s) = &self.step {
            write!(f, "{sep}step {s}")?;
            sep = ", ";
        }
        if let Some(x) = &self.field {
            write!(f, "{sep}field {}", Clean(x))?;
        }
        Ok(())
    }
}

/// ` key K` where a mapping error names a key.
fn key_part(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!(" key {key}")
    }
}

/// Declares [`IngestError`] from one table, so the enum, [`IngestError::kind`],
/// [`IngestError::KINDS`] and [`IngestError::location`] cannot drift apart. Each row is
/// `"kind" => Variant { fields }` with the variant's attributes (its `#[error]` message) above;
/// every variant gets `at: Box<Location>` as its first field.
macro_rules! ingest_errors {
    ($(
        $(#[$attr:meta])*
        $kind:literal => $variant:ident { $( $(#[$fattr:meta])* $field:ident : $ty:ty ),* $(,)? }
    ),* $(,)?) => {
        /// Everything that can go wrong reading or writing a `collab.v1` recording.
        ///
        /// The location is boxed so that `Result<_, IngestError>` stays small.
        #[derive(Debug, thiserror::Error)]
        pub enum IngestError {
            $(
                $(#[$attr])*
                $variant { at: Box<Location>, $( $(#[$fattr])* $field: $ty ),* },
            )*
        }

        impl IngestError {
            /// A stable machine-readable name for the error's kind.
            pub fn kind(&self) -> &'static str {
                match self {
                    $( IngestError::$variant { .. } => $kind, )*
                }
            }

            /// Every kind [`Self::kind`] can return, in declaration order.
            pub const KINDS: &'static [&'static str] = &[$($kind),*];

            /// Where the error was found.
            pub fn location(&self) -> &Location {
                match self {
                    $( IngestError::$variant { at, .. } => at, )*
                }
            }
        }
    };
}

ingest_errors! {
    #[error("{at}: I/O error: {source}")]
    "io" => Io {
        #[source]
        source: std::io::Error,
    },
    #[error("{at}: empty file")]
    "empty_file" => EmptyFile {},
    #[error("{at}: not a regular file ({what})")]
    "not_a_file" => NotAFile { what: String },
    #[error("{at}: not an MCAP file: {reason}")]
    "not_mcap" => NotMcap { reason: String },
    /// MCAP structure is broken (bad CRC, unparsable record, unknown channel id, ...).
    #[error("{at}: corrupt MCAP: {reason}")]
    "corrupt" => Corrupt { reason: String },
    /// The file ends early (no valid footer). `at` names the episode open at the cut, if
    /// known, and the steps of it read before the cut.
    #[error("{at}: truncated: {reason}")]
    "truncated" => Truncated { reason: String },
    #[error("{at}: header profile is {profile:?}, expected \"collab.v1\"")]
    "unsupported_profile" => UnsupportedProfile { profile: String },
    /// The `collab` metadata record is missing, repeated or invalid.
    #[error("{at}: collab metadata record: {reason}")]
    "bad_metadata" => BadMetadata { reason: String },
    #[error("{at}: unknown schema {name:?} (expected {expected:?})")]
    "unknown_schema" => UnknownSchema { name: String, expected: String },
    /// `what` is `schema` or `message`.
    #[error("{at}: unsupported {what} encoding {encoding:?} (expected \"protobuf\")")]
    "unsupported_encoding" => UnsupportedEncoding { what: &'static str, encoding: String },
    /// The channel's FileDescriptorSet lacks the message, or its fields differ from collab.v1.
    #[error("{at}: schema {message} does not match collab.v1: {reason}")]
    "descriptor_mismatch" => DescriptorMismatch { message: String, reason: String },
    #[error("{at}: {message} does not decode: {reason}")]
    "decode" => Decode { message: &'static str, reason: String },
    #[error("{at}: {field} has length {len}, expected {expected}")]
    "wrong_length" => WrongLength { field: &'static str, len: usize, expected: usize },
    /// `field` includes the index for vectors, e.g. `observation_state[5]`.
    #[error("{at}: {field} is {value}")]
    "non_finite" => NonFinite { field: String, value: f64 },
    /// A field breaks its rule (actor unspecified, expert_kind empty for an expert step,
    /// negative latency, ...).
    #[error("{at}: {field}: {reason}")]
    "invalid_field" => InvalidField { field: &'static str, reason: String },
    /// An episode or recording uid outside the safe alphabet or length (uids become file
    /// and folder names later). `field` is `episode_uid` or `recording_uid`.
    #[error("{at}: {field} {uid:?} is not a valid uid: {reason}")]
    "invalid_uid" => InvalidUid { field: &'static str, uid: String, reason: String },
    /// A string field longer than its documented limit (`len` and `limit` in bytes).
    #[error("{at}: {field} is {len} bytes long, at most {limit} are allowed")]
    "too_long" => TooLong { field: String, len: usize, limit: usize },
    /// `what` is `timestamp_s` (within an episode) or `log_time` (within the session).
    #[error("{at}: {what} {got} is not after the previous step's {previous}")]
    "timestamp_not_increasing" => TimestampNotIncreasing {
        what: &'static str,
        previous: String,
        got: String,
    },
    #[error("{at}: step_index {got}, expected {expected}")]
    "step_index_gap" => StepIndexGap { expected: u64, got: u64 },
    /// A step or camera frame while no episode is open.
    #[error("{at}: {what} outside an episode")]
    "outside_episode" => OutsideEpisode { what: &'static str },
    /// A message names an episode uid other than the open episode's.
    #[error("{at}: message names episode {got:?}, but episode {open:?} is open")]
    "episode_mismatch" => EpisodeMismatch { open: String, got: String },
    #[error("{at}: episode end without a start")]
    "missing_episode_start" => MissingEpisodeStart {},
    #[error("{at}: episode has no end: {reason}")]
    "missing_episode_end" => MissingEpisodeEnd { reason: String },
    /// `field` is `steps` or `expert_steps`.
    #[error("{at}: episode end says {field} = {claimed}, but {recorded} were recorded")]
    "end_count_mismatch" => EndCountMismatch {
        field: &'static str,
        claimed: u64,
        recorded: u64,
    },
    /// `EpisodeEnd.success` is not "some step has `success = true`".
    #[error("{at}: episode end says success = {claimed}, but {reason}")]
    "success_mismatch" => SuccessMismatch { claimed: bool, reason: String },
    /// An episode that ends without a single step (a LeRobot episode cannot be empty).
    #[error("{at}: episode has no steps (an episode needs at least one)")]
    "empty_episode" => EmptyEpisode {},
    #[error("{at}: episode uid appears twice in the recording")]
    "duplicate_episode" => DuplicateEpisode {},
    /// Bad dims, camera specs, state_names or extra_json in an episode start.
    #[error("{at}: bad episode start: {reason}")]
    "bad_episode_start" => BadEpisodeStart { reason: String },
    /// The episode start's fps is not a whole number in 1..=[`crate::reader::MAX_FPS`].
    #[error("{at}: fps is {fps}, must be a whole number in 1..={max} (datasets store an integer fps)")]
    "bad_fps" => BadFps { fps: f64, max: u32 },
    #[error("{at}: unsupported image format {format:?}: {reason}")]
    "unsupported_image_format" => UnsupportedImageFormat { format: String, reason: String },
    #[error("{at}: image does not decode: {reason}")]
    "image_decode" => ImageDecode { reason: String },
    #[error(
        "{at}: image is {width}x{height}, camera spec says {expected_width}x{expected_height}"
    )]
    "image_size" => ImageSize {
        width: u32,
        height: u32,
        expected_width: u32,
        expected_height: u32,
    },
    #[error("{at}: no frame from camera {camera:?} for this step")]
    "missing_camera_frame" => MissingCameraFrame { camera: String },
    /// A second frame from one camera at one `log_time` (so for one step).
    #[error("{at}: duplicate frame for camera {camera:?} at log_time {log_time}: this step already has one")]
    "duplicate_camera_frame" => DuplicateCameraFrame { camera: String, log_time: u64 },
    /// A camera frame that binds to no step (no step with its log_time, or an undeclared
    /// camera).
    #[error("{at}: image at log_time {log_time} belongs to no step: {reason}")]
    "image_without_step" => ImageWithoutStep { log_time: u64, reason: String },
    /// An episode the reader accepts but the dataset it is appended to refuses (another
    /// state or action size, camera set, image shape or fps). Reported by the ingest
    /// pipeline, not by the reader; `at` names the recording and the episode.
    #[error("{at}: episode does not fit the dataset: {reason}")]
    "incompatible_episode" => IncompatibleEpisode { reason: String },
    /// An episode whose identity (recording uid, episode uid) the dataset already holds with
    /// different content. Reported by the ingest pipeline, not by the reader.
    #[error("{at}: episode conflicts with the dataset: {reason}")]
    "episode_conflict" => EpisodeConflict { reason: String },
    /// Misuse of [`crate::RecordingWriter`] or an MCAP write failure.
    #[error("{at}: write failed: {reason}")]
    "write" => Write { reason: String },
    /// The mapping file (docs/mapping.md) is malformed or inconsistent; `at` is the mapping
    /// file, `key` the setting.
    #[error("{at}: mapping{}: {reason}", key_part(.key))]
    "mapping" => Mapping { key: String, reason: String },
    /// A topic (or metadata key) the mapping needs is not in the file, or has no messages.
    #[error("{at}: {role} needs it: {reason}")]
    "missing_topic" => MissingTopic { role: String, reason: String },
    /// A mapped topic's schema lacks the field, holds another type there, or is another type.
    #[error("{at}: schema {schema}: {reason}")]
    "field_mismatch" => FieldMismatch { schema: String, reason: String },
    /// A message on a mapped topic does not decode, or its value does not fit the mapping.
    #[error("{at}: message {message}: {reason}")]
    "bad_message" => BadMessage { message: u64, reason: String },
    /// An import whose streams never give one step within the staleness limits.
    #[error("{at}: no steps: {reason}")]
    "no_steps" => NoSteps { reason: String },
}

impl IngestError {
    pub fn file(&self) -> &Path {
        &self.location().file
    }

    pub fn channel(&self) -> Option<&str> {
        self.location().channel.as_deref()
    }

    pub fn episode_uid(&self) -> Option<&str> {
        self.location().episode.as_deref()
    }

    pub fn step(&self) -> Option<u64> {
        self.location().step
    }

    pub(crate) fn io(file: &Path, source: std::io::Error) -> Self {
        IngestError::Io {
            at: Box::new(Location::file(file)),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_from_the_file_are_escaped_in_messages() {
        let at = Location::file("rec\n.mcap")
            .with_channel("/camera/x\u{1b}[2J")
            .with_episode("e1")
            .with_step(2);
        assert_eq!(
            at.to_string(),
            r#""rec\n.mcap": channel "/camera/x\u{1b}[2J", episode e1, step 2"#
        );
        let plain = Location::file("recordings/a.mcap").with_episode("3f2a");
        assert_eq!(plain.to_string(), "recordings/a.mcap: episode 3f2a");
    }
}
