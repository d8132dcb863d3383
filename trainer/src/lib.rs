//! collab-trainer: the flywheel's jobs and scheduler.
//!
//! Training and evaluation are the Python commands (`collab train`, `collab evaluate`) run as
//! supervised processes: a crash in torch or MuJoCo never takes the service down. This crate
//! holds the job model ([`JobSpec`], [`JobStatus`]), the [`JobRunner`] trait with the local
//! process runner ([`LocalRunner`]: process groups, timeout, cancel, retry with backoff, logs
//! kept, `--progress-json` lines parsed into status), the Ray runner ([`RayRunner`]: the same
//! supervision around a driver that runs the job as a Ray task), the expert-data [`buffer`]
//! counted from a dataset's commit log, and the per-model [`scheduler`] state machine. It
//! never writes the registry: the service does, with what the jobs produced.

pub mod buffer;
pub mod error;
pub mod job;
pub mod local;
pub mod ray;
pub mod runner;
pub mod scheduler;

pub use buffer::{expert_buffer, BufferFill};
pub use error::{Result, TrainerError};
pub use job::{JobKind, JobSpec, JobState, JobStatus};
pub use local::LocalRunner;
pub use ray::RayRunner;
pub use runner::{JobHandle, JobRunner};
pub use scheduler::{Phase, SchedulerState, Thresholds};
