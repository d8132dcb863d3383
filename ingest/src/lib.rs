//! `collab-ingest`: the episode model and the `collab.v1` MCAP recording format (read, write,
//! validate). See docs/recording-format.md.
//!
//! - [`read_recording`] reads and validates a recording into [`Episode`]s.
//! - [`RecordingWriter`] writes one (the Rust mirror of the Python recorder).
//! - [`IngestError`] is the one error type; [`IngestError::kind`] is its stable name.
//! - [`Quarantine`] keeps rejected recordings aside, each with a machine-readable [`Reason`].

pub mod episode;
pub mod error;
pub mod fsio;
pub mod import;
pub mod quarantine;
pub mod reader;
pub mod schema;
pub mod writer;

pub use episode::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta, ImageFormat};
pub use error::{IngestError, Location};
pub use import::{import_recording, import_recording_bytes, ImportReport, LoadedMapping, Mapping};
pub use quarantine::{Quarantine, QuarantineError, Reason};
pub use reader::{read_recording, read_recording_bytes, Recording, Truncation};
pub use writer::{EpisodeWritten, RecordingWriter, StepInput, WriterOptions};
