//! The crate's one error type. Every message names the file (relative to the dataset root
//! where there is one), the field and the reason.

use std::path::PathBuf;

pub type Result<T, E = CurateError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum CurateError {
    #[error("{path}: {op}: {source}")]
    Io {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: std::io::Error,
    },

    #[error("{path}: parquet: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },

    #[error("{path}: arrow: {source}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow_schema::ArrowError,
    },

    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },

    /// A file's content does not have the shape LeRobot v3.0 requires.
    #[error("{path}: field `{field}`: {reason}")]
    Format {
        path: PathBuf,
        field: String,
        reason: String,
    },

    /// `Dataset::create` on a directory that already holds files.
    #[error("{path}: cannot create a dataset here: {reason}")]
    AlreadyExists { path: PathBuf, reason: String },

    /// An episode cannot be written: its data contradicts itself or the dataset.
    #[error("episode `{episode}`: field `{field}`: {reason}")]
    InvalidEpisode {
        episode: String,
        field: String,
        reason: String,
    },

    /// An episode's features differ from the dataset's. Nothing was written.
    #[error("episode `{episode}`: features differ from the dataset's ({path}): {}", differences.join("; "))]
    FeatureMismatch {
        episode: String,
        path: PathBuf,
        differences: Vec<String>,
    },

    /// A lookup (episode, frame, camera, feature) that the dataset does not have.
    #[error("{path}: field `{field}`: {reason}")]
    NotFound {
        path: PathBuf,
        field: String,
        reason: String,
    },

    /// An image that could not be decoded or encoded.
    #[error("{what}: image: {source}")]
    Image {
        what: String,
        #[source]
        source: image::ImageError,
    },
}

impl CurateError {
    pub(crate) fn io(path: impl Into<PathBuf>, op: &'static str, source: std::io::Error) -> Self {
        CurateError::Io {
            path: path.into(),
            op,
            source,
        }
    }

    pub(crate) fn format(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        CurateError::Format {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn not_found(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        CurateError::NotFound {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn episode(
        episode: impl Into<String>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        CurateError::InvalidEpisode {
            episode: episode.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}
