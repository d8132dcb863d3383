//! `RegistryError`: every way a registry call fails, each naming what is wrong.

use std::path::PathBuf;

/// Errors of the registry crate. Messages name the model, version, alias, file or rule at
/// fault and, where there is one, the command that fixes it.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error(
        "no registry at {0} (`collab-data registry register NAME --checkpoint DIR` creates one)"
    )]
    NoRegistry(PathBuf),
    #[error("{path}: the registry database has schema version {found}, newer than this build's {supported}: use a newer collab (the database was not changed)")]
    SchemaTooNew {
        path: PathBuf,
        found: i64,
        supported: i64,
    },
    #[error("{path}: migrating the registry database failed: {reason}")]
    Migration { path: PathBuf, reason: String },
    #[error("unknown model {0:?} (`collab-data registry ls` lists them)")]
    UnknownModel(String),
    #[error("model {model:?} has no version {version} (it has {count})")]
    UnknownVersion {
        model: String,
        version: i64,
        count: i64,
    },
    #[error("model {model:?} has no alias {alias:?}{}", known_aliases(.known))]
    UnknownAlias {
        model: String,
        alias: String,
        known: Vec<String>,
    },
    #[error("no decision {0} (`collab-data registry history NAME` names them)")]
    UnknownDecision(i64),
    #[error("{0:?}: expected NAME, NAME@VERSION (a number), NAME@ALIAS or NAME@latest")]
    BadRef(String),
    #[error("{what} {value:?}: {reason}")]
    BadName {
        what: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("{path}: not a checkpoint: {reason}")]
    BadCheckpoint { path: PathBuf, reason: String },
    #[error("{path}: artifact {sha256} is damaged: {reason} (the registry's copy no longer matches what was registered; restore it from the checkpoint or a backup)")]
    ArtifactCorrupt {
        path: PathBuf,
        sha256: String,
        reason: String,
    },
    /// The remote copy of an artifact (`s3://.../artifacts/<sha256>/...`) cannot be used:
    /// missing, or not the bytes that were registered. Nothing was written locally.
    #[error("{object}: the remote copy of artifact {sha256} is refused: {reason} (nothing was written to the registry folder; register the checkpoint again where it is, or restore the object)")]
    RemoteArtifact {
        object: String,
        sha256: String,
        reason: String,
    },
    #[error("{path}: not an evaluation: {reason}")]
    BadEvaluation { path: String, reason: String },
    #[error("{path}:{line}: {reason}")]
    BadRules {
        path: String,
        line: usize,
        reason: String,
    },
    #[error("{model}: {reason}")]
    Rollback { model: String, reason: String },
    #[error("the gate refused to decide: {0}")]
    GateRefused(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    /// A PostgreSQL call failed; `target` is `postgres://user@host:port/db` (never the
    /// password). The message already holds the client's own cause, so `error` is not
    /// chained as a source (`{:#}` would print it twice).
    #[error("{target}: {error}")]
    Postgres {
        target: String,
        error: postgres::Error,
    },
    #[error("{context}: {source}")]
    Json {
        context: String,
        #[source]
        source: serde_json::Error,
    },
    #[error(transparent)]
    Dataset(#[from] collab_curate::CurateError),
}

impl RegistryError {
    /// A stable name for the kind of error (what the pyo3 layer and the service map on).
    pub fn kind(&self) -> &'static str {
        use RegistryError::*;
        match self {
            NoRegistry(_) => "no_registry",
            SchemaTooNew { .. } => "schema_too_new",
            Migration { .. } => "migration",
            UnknownModel(_) => "unknown_model",
            UnknownVersion { .. } => "unknown_version",
            UnknownAlias { .. } => "unknown_alias",
            UnknownDecision(_) => "unknown_decision",
            BadRef(_) => "bad_ref",
            BadName { .. } => "bad_name",
            BadCheckpoint { .. } => "bad_checkpoint",
            ArtifactCorrupt { .. } => "artifact_corrupt",
            RemoteArtifact { .. } => "remote_artifact",
            BadEvaluation { .. } => "bad_evaluation",
            BadRules { .. } => "bad_rules",
            Rollback { .. } => "rollback",
            GateRefused(_) => "gate_refused",
            Io { .. } => "io",
            Sqlite { .. } => "sqlite",
            Postgres { .. } => "postgres",
            Json { .. } => "json",
            Dataset(_) => "dataset",
        }
    }
}

fn known_aliases(known: &[String]) -> String {
    if known.is_empty() {
        " (it has none)".into()
    } else {
        format!(" (it has: {})", known.join(", "))
    }
}

pub type Result<T> = std::result::Result<T, RegistryError>;

/// `io::Error` -> `RegistryError::Io` naming the path.
pub(crate) fn io_at(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> RegistryError {
    let path = path.into();
    move |source| RegistryError::Io { path, source }
}
