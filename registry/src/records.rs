//! The registry's records, as callers see them (storage-independent value types).

use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;

/// A registered model: a name, its versions and aliases.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Model {
    pub name: String,
    pub created_at: String,
    pub created_by: String,
    /// Versions registered so far (numbered 1..=versions).
    pub versions: i64,
    /// Alias -> version number.
    pub aliases: BTreeMap<String, i64>,
}

/// The dataset version a checkpoint was trained on, as its lineage recorded it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DatasetPin {
    /// The dataset folder (the path LeRobot opens).
    pub dir: String,
    pub version: Option<u64>,
    /// sha256 of that version's commit-log entry.
    pub commit_sha256: Option<String>,
}

impl DatasetPin {
    /// `DIR@VERSION` (or `DIR` when the version is unknown).
    pub fn display(&self) -> String {
        match self.version {
            Some(v) => format!("{}@{v}", self.dir),
            None => self.dir.clone(),
        }
    }
}

/// One file of an artifact.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct ArtifactFile {
    /// Path inside the artifact folder (`model.safetensors`).
    pub path: String,
    pub size: u64,
    pub sha256: String,
    /// Modification time (ns since the epoch) when the registry sealed its copy: a file whose
    /// size and mtime still match is not hashed again on resolve.
    pub mtime_ns: i128,
}

/// A content-addressed checkpoint copy: `sha256` is the hash of its manifest (every file's
/// path, size and sha256, sorted by path).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct Artifact {
    pub sha256: String,
    pub size: u64,
    pub files: Vec<ArtifactFile>,
}

/// What `register` records about a new version.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NewVersion {
    pub artifact: Artifact,
    /// `file://` URI of the artifact folder in the registry.
    pub uri: String,
    /// sha256 of `model.safetensors` (what `collab evaluate` records as `model_sha256`).
    pub weights_sha256: String,
    /// The policy kind (`vla-flow`, ...).
    pub policy: String,
    /// The version whose weights the checkpoint was fine-tuned from (`--init`), if registered.
    pub parent: Option<VersionKey>,
    pub dataset: Option<DatasetPin>,
    pub training_config: Value,
    pub metrics: Value,
    /// The checkpoint's whole `lineage.json`.
    pub lineage: Value,
    pub created_by: String,
}

/// A model version by name and number.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct VersionKey {
    pub model: String,
    pub version: i64,
}

impl std::fmt::Display for VersionKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.model, self.version)
    }
}

/// A registered checkpoint version.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Version {
    pub model: String,
    pub version: i64,
    pub artifact_sha256: String,
    pub uri: String,
    pub size: u64,
    pub weights_sha256: String,
    pub policy: String,
    pub parent: Option<VersionKey>,
    pub dataset: Option<DatasetPin>,
    pub training_config: Value,
    pub metrics: Value,
    pub created_at: String,
    pub created_by: String,
    /// Aliases pointing at this version now.
    pub aliases: Vec<String>,
}

impl Version {
    pub fn key(&self) -> VersionKey {
        VersionKey {
            model: self.model.clone(),
            version: self.version,
        }
    }
}

/// `complete`: every episode the configuration asks for has an outcome; `partial`: some are
/// missing; `failed`: the evaluation did not finish (recorded by whoever ran it). Only a
/// complete evaluation can promote.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum EvalStatus {
    Complete,
    Partial,
    Failed,
}

impl EvalStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            EvalStatus::Complete => "complete",
            EvalStatus::Partial => "partial",
            EvalStatus::Failed => "failed",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "complete" => Some(EvalStatus::Complete),
            "partial" => Some(EvalStatus::Partial),
            "failed" => Some(EvalStatus::Failed),
            _ => None,
        }
    }
}

/// One evaluated episode. `(task, variant, seed)` identifies it across evaluations: the gate
/// pairs two evaluations on exactly these.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct EpisodeOutcome {
    pub task: String,
    pub variant: i64,
    /// The episode's seed, as a decimal string (seeds are u64).
    pub seed: String,
    pub success: bool,
    pub steps: i64,
    pub expert_steps: i64,
}

/// An evaluation to record against a version.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NewEvaluation {
    pub suite: String,
    pub seed_set: String,
    /// `policy` or `collab:N`.
    pub mode: String,
    pub expert: Option<String>,
    pub status: EvalStatus,
    /// Hash of the suite's task variants (the evaluation's `suite_fingerprint`), if known.
    pub suite_fingerprint: Option<String>,
    /// sha256 of the weights that were evaluated (must be the version's).
    pub weights_sha256: Option<String>,
    pub summary: Value,
    pub episodes: Vec<EpisodeOutcome>,
    /// Where the results came from (the results.json path).
    pub source: Option<String>,
    pub created_by: String,
}

/// A recorded evaluation.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Evaluation {
    pub id: i64,
    pub model: String,
    pub version: i64,
    pub suite: String,
    pub seed_set: String,
    pub mode: String,
    pub expert: Option<String>,
    pub status: EvalStatus,
    pub suite_fingerprint: Option<String>,
    pub summary: Value,
    pub episodes: Vec<EpisodeOutcome>,
    pub source: Option<String>,
    pub created_at: String,
    pub created_by: String,
}

impl Evaluation {
    /// `SUITE/SEED_SET/MODE`: what two evaluations must share to be compared.
    pub fn setting(&self) -> String {
        format!("{}/{}/{}", self.suite, self.seed_set, self.mode)
    }
}

/// A gate's verdict.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Every rule held: the candidate may take the alias.
    Pass,
    /// A rule failed: the alias stays.
    Fail,
    /// The evidence cannot decide (mismatched, partial or missing evaluations).
    Refused,
    /// The gate was skipped (`promote --force --reason`).
    Forced,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Pass => "pass",
            Outcome::Fail => "fail",
            Outcome::Refused => "refused",
            Outcome::Forced => "forced",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "pass" => Some(Outcome::Pass),
            "fail" => Some(Outcome::Fail),
            "refused" => Some(Outcome::Refused),
            "forced" => Some(Outcome::Forced),
            _ => None,
        }
    }

    /// Whether the alias may move on this verdict.
    pub fn moves(self) -> bool {
        matches!(self, Outcome::Pass | Outcome::Forced)
    }
}

/// A decision before it is stored.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DecisionDraft {
    pub model: String,
    pub candidate: i64,
    /// The alias's holder the candidate was compared against (None: the alias was unset).
    pub incumbent: Option<i64>,
    pub alias: String,
    pub outcome: Outcome,
    /// Why, one line per rule that failed or per reason the gate refused.
    pub reasons: Vec<String>,
    /// Everything the decision was made from: rules, evaluation ids, per-task table, the
    /// paired outcomes, the test statistic and p-value. `gate::recheck` re-derives the
    /// outcome from it.
    pub evidence: Value,
    pub created_by: String,
}

/// A stored decision.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Decision {
    pub id: i64,
    pub model: String,
    pub candidate: i64,
    pub incumbent: Option<i64>,
    pub alias: String,
    pub outcome: Outcome,
    pub reasons: Vec<String>,
    pub evidence: Value,
    pub created_at: String,
    pub created_by: String,
}

/// Why an alias moved.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum MoveKind {
    /// The gate passed.
    Promote,
    /// `--force --reason`: the gate was skipped.
    Force,
    /// Back to the previous holder.
    Rollback,
}

impl MoveKind {
    pub fn as_str(self) -> &'static str {
        match self {
            MoveKind::Promote => "promote",
            MoveKind::Force => "force",
            MoveKind::Rollback => "rollback",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "promote" => Some(MoveKind::Promote),
            "force" => Some(MoveKind::Force),
            "rollback" => Some(MoveKind::Rollback),
            _ => None,
        }
    }
}

/// One entry of the append-only audit log of alias moves. `seq` counts from 1 over the whole
/// registry with no gaps.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AliasEvent {
    pub seq: i64,
    pub model: String,
    pub alias: String,
    pub from: Option<i64>,
    pub to: i64,
    pub kind: MoveKind,
    pub who: String,
    pub why: String,
    pub at: String,
    pub decision: Option<i64>,
}

/// An alias move to make, if the alias still points where the caller saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct AliasMove {
    pub model: String,
    pub alias: String,
    /// The holder the caller saw (compare-and-swap: the move is skipped if it changed).
    pub expected_from: Option<i64>,
    /// Also the newest audit entry of this alias the caller saw (None: not checked): a
    /// rollback computed from history must not act on history that changed, even if the
    /// holder moved away and back (A-B-A).
    pub expected_last_seq: Option<i64>,
    pub to: i64,
    pub kind: MoveKind,
    pub who: String,
    pub why: String,
}

/// A scheduler's persisted state (the service's state machine, kept as JSON: the registry
/// does not interpret it). `revision` rises by one on every save.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SchedulerRow {
    pub model: String,
    pub state: Value,
    pub revision: i64,
    pub updated_at: String,
}

/// A job the service started: its spec and its newest status, as JSON.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobRecord {
    pub id: String,
    pub model: String,
    /// `train`, `evaluate`, ...
    pub kind: String,
    /// `running`, `succeeded`, `failed`, ... (the status's state, for queries).
    pub state: String,
    pub spec: Value,
    pub status: Option<Value>,
    pub created_at: String,
    pub updated_at: String,
}
