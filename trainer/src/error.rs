//! `TrainerError`: what can go wrong starting, supervising or accounting for a job.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    #[error("job {job}: cannot start {program:?}: {source}")]
    Spawn {
        job: String,
        program: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("bad job spec {job:?}: {reason}")]
    BadSpec { job: String, reason: String },
    #[error("scheduler of {model}: {reason}")]
    Transition { model: String, reason: String },
    #[error(transparent)]
    Dataset(#[from] collab_curate::CurateError),
}

pub type Result<T> = std::result::Result<T, TrainerError>;

pub(crate) fn io_at(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> TrainerError {
    let path = path.into();
    move |source| TrainerError::Io { path, source }
}
