//! Job specs and status: what to run, and what a running job reports.

use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::PathBuf;
use std::time::Duration;

/// What a job does, for status pages and metrics.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    Train,
    Evaluate,
    Other,
}

/// One job: a command line run as a supervised process (`collab train ... --progress-json`,
/// `collab evaluate ...`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobSpec {
    /// Unique id (names the log files).
    pub id: String,
    pub kind: JobKind,
    pub program: PathBuf,
    pub args: Vec<String>,
    /// Extra environment variables.
    pub env: Vec<(String, String)>,
    pub cwd: Option<PathBuf>,
    /// One attempt's limit; the process group is killed when it passes.
    pub timeout: Option<Duration>,
    /// Attempts after the first failure.
    pub retries: u32,
    /// Wait before the first retry; doubled for each later one.
    pub backoff: Duration,
    /// Where `<id>.attempt-<k>.stdout.log` / `.stderr.log` are kept.
    pub log_dir: PathBuf,
}

/// Where a job is.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Running,
    /// Between attempts, waiting out the backoff.
    Retrying,
    Succeeded,
    Failed,
    TimedOut,
    Cancelled,
}

impl JobState {
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::TimedOut | JobState::Cancelled
        )
    }
}

/// What a job reports: state, attempt, the last progress line, the outcome.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobStatus {
    pub id: String,
    pub kind: JobKind,
    pub state: JobState,
    /// 1-based.
    pub attempt: u32,
    /// The newest `{"event": "progress", ...}` line the process printed (with `step`,
    /// `steps`, `loss`, ...), if any.
    pub progress: Option<Value>,
    /// The last JSON line of any event (`done`, `registered`, ...).
    pub last_event: Option<Value>,
    /// `step / steps` of the newest progress line, in [0, 1].
    pub fraction: Option<f64>,
    pub exit_code: Option<i32>,
    /// Why it failed (exit status, timeout, cancel, spawn error).
    pub error: Option<String>,
    pub stdout_log: PathBuf,
    pub stderr_log: PathBuf,
    pub elapsed_s: f64,
}
