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
        }
        Ok(())
    }
}

/// Everything that can go wrong reading or writing a `collab.v1` recording.
///
/// The location is boxed so that `Result<_, IngestError>` stays small.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("{at}: I/O error: {source}")]
    Io {
        at: Box<Location>,
        #[source]
        source: std::io::Error,
    },
    #[error("{at}: empty file")]
    EmptyFile { at: Box<Location> },
    #[error("{at}: not a regular file ({what})")]
    NotAFile { at: Box<Location>, what: String },
    #[error("{at}: not an MCAP file: {reason}")]
    NotMcap { at: Box<Location>, reason: String },
    /// MCAP structure is broken (bad CRC, unparsable record, unknown channel id, ...).
    #[error("{at}: corrupt MCAP: {reason}")]
    Corrupt { at: Box<Location>, reason: String },
    /// The file ends early (no valid footer). `at` names the episode open at the cut, if
    /// known, and the steps of it read before the cut.
    #[error("{at}: truncated: {reason}")]
    Truncated { at: Box<Location>, reason: String },
    #[error("{at}: header profile is {profile:?}, expected \"collab.v1\"")]
    UnsupportedProfile { at: Box<Location>, profile: String },
    /// The `collab` metadata record is missing, repeated or invalid.
    #[error("{at}: collab metadata record: {reason}")]
    BadMetadata { at: Box<Location>, reason: String },
    #[error("{at}: unknown schema {name:?} (expected {expected:?})")]
    UnknownSchema {
        at: Box<Location>,
        name: String,
        expected: String,
    },
    /// `what` is `schema` or `message`.
    #[error("{at}: unsupported {what} encoding {encoding:?} (expected \"protobuf\")")]
    UnsupportedEncoding {
        at: Box<Location>,
        what: &'static str,
        encoding: String,
    },
    /// The channel's FileDescriptorSet lacks the message, or its fields differ from collab.v1.
    #[error("{at}: schema {message} does not match collab.v1: {reason}")]
    DescriptorMismatch {
        at: Box<Location>,
        message: String,
        reason: String,
    },
    #[error("{at}: {message} does not decode: {reason}")]
    Decode {
        at: Box<Location>,
        message: &'static str,
        reason: String,
    },
    #[error("{at}: {field} has length {len}, expected {expected}")]
    WrongLength {
        at: Box<Location>,
        field: &'static str,
        len: usize,
        expected: usize,
    },
    /// `field` includes the index for vectors, e.g. `observation_state[5]`.
    #[error("{at}: {field} is {value}")]
    NonFinite {
        at: Box<Location>,
        field: String,
        value: f64,
    },
    /// A field breaks its rule (actor unspecified, expert_kind empty for an expert step,
    /// negative latency, empty uid, ...).
    #[error("{at}: {field}: {reason}")]
    InvalidField {
        at: Box<Location>,
        field: &'static str,
        reason: String,
    },
    /// `what` is `timestamp_s` (within an episode) or `log_time` (within the session).
    #[error("{at}: {what} {got} is not after the previous step's {previous}")]
    TimestampNotIncreasing {
        at: Box<Location>,
        what: &'static str,
        previous: String,
        got: String,
    },
    #[error("{at}: step_index {got}, expected {expected}")]
    StepIndexGap {
        at: Box<Location>,
        expected: u64,
        got: u64,
    },
    /// A step or camera frame while no episode is open.
    #[error("{at}: {what} outside an episode")]
    OutsideEpisode {
        at: Box<Location>,
        what: &'static str,
    },
    /// A message names an episode uid other than the open episode's.
    #[error("{at}: message names episode {got:?}, but episode {open:?} is open")]
    EpisodeMismatch {
        at: Box<Location>,
        open: String,
        got: String,
    },
    #[error("{at}: episode end without a start")]
    MissingEpisodeStart { at: Box<Location> },
    #[error("{at}: episode has no end: {reason}")]
    MissingEpisodeEnd { at: Box<Location>, reason: String },
    /// `field` is `steps` or `expert_steps`.
    #[error("{at}: episode end says {field} = {claimed}, but {recorded} were recorded")]
    EndCountMismatch {
        at: Box<Location>,
        field: &'static str,
        claimed: u64,
        recorded: u64,
    },
    #[error("{at}: episode uid appears twice in the recording")]
    DuplicateEpisode { at: Box<Location> },
    /// Bad fps, dims, camera specs, state_names or extra_json in an episode start.
    #[error("{at}: bad episode start: {reason}")]
    BadEpisodeStart { at: Box<Location>, reason: String },
    #[error("{at}: unsupported image format {format:?}: {reason}")]
    UnsupportedImageFormat {
        at: Box<Location>,
        format: String,
        reason: String,
    },
    #[error("{at}: image does not decode: {reason}")]
    ImageDecode { at: Box<Location>, reason: String },
    #[error(
        "{at}: image is {width}x{height}, camera spec says {expected_width}x{expected_height}"
    )]
    ImageSize {
        at: Box<Location>,
        width: u32,
        height: u32,
        expected_width: u32,
        expected_height: u32,
    },
    #[error("{at}: no frame from camera {camera:?} for this step")]
    MissingCameraFrame { at: Box<Location>, camera: String },
    /// A camera frame that binds to no step (no step with its log_time, or a second frame).
    #[error("{at}: image at log_time {log_time} belongs to no step: {reason}")]
    ImageWithoutStep {
        at: Box<Location>,
        log_time: u64,
        reason: String,
    },
    /// Misuse of [`crate::RecordingWriter`] or an MCAP write failure.
    #[error("{at}: write failed: {reason}")]
    Write { at: Box<Location>, reason: String },
}

impl IngestError {
    /// A stable machine-readable name for the error's kind.
    pub fn kind(&self) -> &'static str {
        use IngestError::*;
        match self {
            Io { .. } => "io",
            EmptyFile { .. } => "empty_file",
            NotAFile { .. } => "not_a_file",
            NotMcap { .. } => "not_mcap",
            Corrupt { .. } => "corrupt",
            Truncated { .. } => "truncated",
            UnsupportedProfile { .. } => "unsupported_profile",
            BadMetadata { .. } => "bad_metadata",
            UnknownSchema { .. } => "unknown_schema",
            UnsupportedEncoding { .. } => "unsupported_encoding",
            DescriptorMismatch { .. } => "descriptor_mismatch",
            Decode { .. } => "decode",
            WrongLength { .. } => "wrong_length",
            NonFinite { .. } => "non_finite",
            InvalidField { .. } => "invalid_field",
            TimestampNotIncreasing { .. } => "timestamp_not_increasing",
            StepIndexGap { .. } => "step_index_gap",
            OutsideEpisode { .. } => "outside_episode",
            EpisodeMismatch { .. } => "episode_mismatch",
            MissingEpisodeStart { .. } => "missing_episode_start",
            MissingEpisodeEnd { .. } => "missing_episode_end",
            EndCountMismatch { .. } => "end_count_mismatch",
            DuplicateEpisode { .. } => "duplicate_episode",
            BadEpisodeStart { .. } => "bad_episode_start",
            UnsupportedImageFormat { .. } => "unsupported_image_format",
            ImageDecode { .. } => "image_decode",
            ImageSize { .. } => "image_size",
            MissingCameraFrame { .. } => "missing_camera_frame",
            ImageWithoutStep { .. } => "image_without_step",
            Write { .. } => "write",
        }
    }

    /// Every kind [`Self::kind`] can return.
    pub const KINDS: &'static [&'static str] = &[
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
        "timestamp_not_increasing",
        "step_index_gap",
        "outside_episode",
        "episode_mismatch",
        "missing_episode_start",
        "missing_episode_end",
        "end_count_mismatch",
        "duplicate_episode",
        "bad_episode_start",
        "unsupported_image_format",
        "image_decode",
        "image_size",
        "missing_camera_frame",
        "image_without_step",
        "write",
    ];

    /// Where the error was found.
    pub fn location(&self) -> &Location {
        use IngestError::*;
        match self {
            Io { at, .. }
            | EmptyFile { at }
            | NotAFile { at, .. }
            | NotMcap { at, .. }
            | Corrupt { at, .. }
            | Truncated { at, .. }
            | UnsupportedProfile { at, .. }
            | BadMetadata { at, .. }
            | UnknownSchema { at, .. }
            | UnsupportedEncoding { at, .. }
            | DescriptorMismatch { at, .. }
            | Decode { at, .. }
            | WrongLength { at, .. }
            | NonFinite { at, .. }
            | InvalidField { at, .. }
            | TimestampNotIncreasing { at, .. }
            | StepIndexGap { at, .. }
            | OutsideEpisode { at, .. }
            | EpisodeMismatch { at, .. }
            | MissingEpisodeStart { at }
            | MissingEpisodeEnd { at, .. }
            | EndCountMismatch { at, .. }
            | DuplicateEpisode { at }
            | BadEpisodeStart { at, .. }
            | UnsupportedImageFormat { at, .. }
            | ImageDecode { at, .. }
            | ImageSize { at, .. }
            | MissingCameraFrame { at, .. }
            | ImageWithoutStep { at, .. }
            | Write { at, .. } => at,
        }
    }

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
