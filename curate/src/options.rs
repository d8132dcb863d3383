//! Settings of a dataset handle. Callers (the CLI, the service, tests) pass them in; the
//! library reads no environment variables.

use std::time::Duration;

use crate::versions::log::CHECKPOINT_INTERVAL;

#[derive(Debug, Clone, PartialEq)]
pub struct StoreOptions {
    /// A checkpoint every this many versions (0: none; the benchmark compares).
    pub checkpoint_interval: u64,
    /// How long a writer waits for another that is publishing before giving up with
    /// `lock_timeout` (a stalled writer must not hold the others forever).
    pub lock_timeout: Duration,
    /// Set for a writer of a remote dataset's mirror (`crate::remote`): commits are won on the
    /// remote first and published there after the mirror.
    pub upstream: Option<crate::remote::Upstream>,
}

impl StoreOptions {
    /// These options for the mirror alone (pulls, and readers of it).
    pub fn without_upstream(&self) -> StoreOptions {
        StoreOptions {
            upstream: None,
            ..self.clone()
        }
    }
}

impl Default for StoreOptions {
    fn default() -> Self {
        StoreOptions {
            checkpoint_interval: CHECKPOINT_INTERVAL,
            lock_timeout: Duration::from_secs(60),
            upstream: None,
        }
    }
}
