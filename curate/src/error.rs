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

    /// The object store (the commit log's storage) failed.
    #[error("{path}: {op}: {source}")]
    Store {
        path: String,
        op: &'static str,
        #[source]
        source: object_store::Error,
    },

    /// A remote dataset's URL, settings or objects are not what they must be.
    #[error("{url}: {reason}")]
    Remote { url: String, reason: String },

    /// A commit, checkpoint or the log as a whole is not what it must be.
    #[error("{path}: {reason}")]
    Log { path: String, reason: String },

    /// Another writer committed this version first; the staged append must be rebased.
    #[error("version {version} was committed by another writer first")]
    VersionConflict { version: u64 },

    /// Rebasing never caught up with other writers.
    #[error("gave up after {attempts} attempts to commit: other writers kept committing first")]
    TooManyRetries { attempts: u32 },

    /// A re-sent episode whose content differs from the committed one with the same identity.
    #[error(
        "episode `{episode_uid}` of recording `{recording_uid}` {committed} with content hash \
         {committed_hash}, this one has {new_hash}: same uid, different content"
    )]
    EpisodeConflict {
        recording_uid: String,
        episode_uid: String,
        /// Where the other one is ("was committed in version 3", "appears earlier in this append").
        committed: String,
        committed_hash: String,
        new_hash: String,
    },

    /// A version the log does not have.
    #[error("{path}: no version {version} (the newest is {head})")]
    NoSuchVersion {
        path: PathBuf,
        version: u64,
        head: String,
    },

    /// The dataset an append would extend is not consistent (a commit, a file HEAD names,
    /// meta/ or the live tree is missing, damaged or unexpected). Nothing was written.
    #[error("{path}: {reason}; nothing was written. Repair with: {repair}")]
    NeedsRepair {
        path: PathBuf,
        reason: String,
        /// The command that repairs it, e.g. `collab-data repair datasets/mt10`.
        repair: String,
    },

    /// The commit landed (the version exists and is durable) but making it visible failed;
    /// the next writer or `collab-data repair` finishes the job.
    #[error("version {version} is committed, but publishing it failed ({source}); run `collab-data repair` to finish")]
    PublishPending {
        version: u64,
        #[source]
        source: Box<CurateError>,
    },

    /// Another writer held the dataset's lock too long (stalled or stuck); nothing changed.
    #[error("{path}: another writer has held this lock for {waited_s:.1} s; nothing was changed (try again, or find the stalled writer)")]
    LockTimeout { path: PathBuf, waited_s: f64 },

    /// A fault injected for tests (see `versions::fault`): the operation stopped here as if
    /// the process had died, leaving whatever it had written.
    #[error("injected fault at `{point}`")]
    InjectedFault { point: &'static str },
}

impl CurateError {
    /// A stable machine-readable name for the variant (what Python exceptions and JSON
    /// reports carry as `kind`); a name never changes meaning.
    pub fn kind(&self) -> &'static str {
        use CurateError::*;
        match self {
            Io { .. } => "io",
            Parquet { .. } => "parquet",
            Arrow { .. } => "arrow",
            Json { .. } => "json",
            Format { .. } => "format",
            AlreadyExists { .. } => "already_exists",
            InvalidEpisode { .. } => "invalid_episode",
            FeatureMismatch { .. } => "feature_mismatch",
            NotFound { .. } => "not_found",
            Image { .. } => "image",
            Store { .. } => "store",
            Remote { .. } => "remote",
            Log { .. } => "log",
            VersionConflict { .. } => "version_conflict",
            TooManyRetries { .. } => "too_many_retries",
            EpisodeConflict { .. } => "episode_conflict",
            NoSuchVersion { .. } => "no_such_version",
            NeedsRepair { .. } => "needs_repair",
            PublishPending { .. } => "publish_pending",
            LockTimeout { .. } => "lock_timeout",
            InjectedFault { .. } => "injected_fault",
        }
    }

    /// The file the error is about (relative to the dataset root where there is one).
    pub fn file(&self) -> Option<String> {
        use CurateError::*;
        match self {
            Io { path, .. }
            | Parquet { path, .. }
            | Arrow { path, .. }
            | Json { path, .. }
            | Format { path, .. }
            | AlreadyExists { path, .. }
            | FeatureMismatch { path, .. }
            | NotFound { path, .. }
            | NoSuchVersion { path, .. }
            | NeedsRepair { path, .. }
            | LockTimeout { path, .. } => Some(path.display().to_string()),
            Store { path, .. } | Log { path, .. } => Some(path.clone()),
            Remote { url, .. } => Some(url.clone()),
            PublishPending { source, .. } => source.file(),
            _ => None,
        }
    }

    /// The episode (uid) the error is about.
    pub fn episode_uid(&self) -> Option<&str> {
        use CurateError::*;
        match self {
            InvalidEpisode { episode, .. } | FeatureMismatch { episode, .. } => Some(episode),
            EpisodeConflict { episode_uid, .. } => Some(episode_uid),
            _ => None,
        }
    }

    /// The field the error is about.
    pub fn field(&self) -> Option<&str> {
        use CurateError::*;
        match self {
            Format { field, .. } | InvalidEpisode { field, .. } | NotFound { field, .. } => {
                Some(field)
            }
            _ => None,
        }
    }

    /// Whether this is an injected fault (a simulated crash: callers must not clean up).
    pub fn is_injected_fault(&self) -> bool {
        matches!(self, CurateError::InjectedFault { .. })
    }

    pub(crate) fn log(path: impl Into<String>, reason: impl Into<String>) -> Self {
        CurateError::Log {
            path: path.into(),
            reason: reason.into(),
        }
    }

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
