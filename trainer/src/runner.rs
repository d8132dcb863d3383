//! `JobRunner`: how the scheduler starts jobs. `LocalRunner` runs them as local processes; a
//! cluster runner (Ray) implements the same two traits.

use crate::error::Result;
use crate::job::{JobSpec, JobStatus};

/// Starts jobs.
pub trait JobRunner: Send + Sync {
    /// Starts `spec` and returns at once; the job runs (and retries) in the background.
    fn start(&self, spec: JobSpec) -> Result<Box<dyn JobHandle>>;

    /// Stops whatever a previous service process left running of `spec` (it died without
    /// reaping its job). Returns whether something was stopped.
    fn stop_stale(&self, spec: &JobSpec) -> Result<bool>;
}

/// A started job.
pub trait JobHandle: Send + Sync {
    /// The job's status now.
    fn status(&self) -> JobStatus;
    /// Asks the job to stop (its process group is killed; no retry follows).
    fn cancel(&self);
    /// Blocks until the job has a final state, and returns it.
    fn wait(&self) -> JobStatus;
}
