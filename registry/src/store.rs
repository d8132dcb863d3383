//! `Store`: what the registry needs from its database. SQLite (`SqliteStore`) is the embedded
//! default; PostgreSQL (`PostgresStore`, a `postgres://` URL) implements the same trait, and
//! no caller changes.

use crate::error::Result;
use crate::model_ref::Selector;
use crate::records::{
    AliasEvent, AliasMove, Artifact, Decision, DecisionDraft, Evaluation, JobRecord, Model,
    NewEvaluation, NewVersion, SchedulerRow, Version, VersionKey,
};

/// The registry's storage. Every write is one transaction; `move_alias` is a compare-and-swap
/// so two processes promoting at once make exactly one move per decision.
pub trait Store: Send {
    /// Every model, by name.
    fn models(&self) -> Result<Vec<Model>>;
    /// One model (`UnknownModel` if there is none of that name).
    fn model(&self, name: &str) -> Result<Model>;
    /// A model's versions, oldest first.
    fn versions(&self, model: &str) -> Result<Vec<Version>>;
    /// The version a selector means (`UnknownModel` / `UnknownVersion` / `UnknownAlias`).
    fn version(&self, model: &str, selector: &Selector) -> Result<Version>;
    /// The checkpoint's whole `lineage.json`, as registered.
    fn version_lineage(&self, key: &VersionKey) -> Result<serde_json::Value>;
    /// Versions (of any model) whose weights have this sha256, oldest first.
    fn versions_with_weights(&self, weights_sha256: &str) -> Result<Vec<VersionKey>>;
    /// An artifact's manifest, if the registry holds it.
    fn artifact(&self, sha256: &str) -> Result<Option<Artifact>>;
    /// Records a new version (creating the model on its first version) and its artifact;
    /// numbers it one past the model's newest.
    fn insert_version(&mut self, model: &str, new: &NewVersion) -> Result<Version>;
    /// Records an evaluation of a version with its per-episode outcomes.
    fn insert_evaluation(&mut self, key: &VersionKey, eval: &NewEvaluation) -> Result<Evaluation>;
    /// A version's evaluations, oldest first.
    fn evaluations(&self, key: &VersionKey) -> Result<Vec<Evaluation>>;
    /// Stores a decision that moves nothing (`registry gate`).
    fn insert_decision(&mut self, draft: &DecisionDraft) -> Result<Decision>;
    /// One stored decision.
    fn decision(&self, id: i64) -> Result<Decision>;
    /// A model's decisions, oldest first.
    fn decisions(&self, model: &str) -> Result<Vec<Decision>>;
    /// In one transaction: if the alias still points at `mv.expected_from`, stores `decision`
    /// (if given), moves the alias and appends the audit event, returning both; otherwise
    /// writes nothing and returns `None` (the caller decides again against the new holder).
    fn move_alias(
        &mut self,
        mv: &AliasMove,
        decision: Option<&DecisionDraft>,
    ) -> Result<Option<(Option<Decision>, AliasEvent)>>;
    /// Records new seals (file mtimes) for an artifact whose files were re-hashed and found
    /// intact (e.g. after a copy that did not keep modification times).
    fn reseal_artifact(&self, artifact: &Artifact) -> Result<()>;
    /// The audit log of alias moves, oldest first (one model, optionally one alias).
    fn history(&self, model: &str, alias: Option<&str>) -> Result<Vec<AliasEvent>>;
    /// The whole audit log, oldest first.
    fn audit_log(&self) -> Result<Vec<AliasEvent>>;
    /// A model's scheduler state, if one was saved.
    fn scheduler_state(&self, model: &str) -> Result<Option<SchedulerRow>>;
    /// Saves a scheduler state if the stored revision is still `expected` (None: no row yet);
    /// returns the new revision, or `None` (nothing written) when someone else saved first.
    fn save_scheduler_state(
        &mut self,
        model: &str,
        state: &serde_json::Value,
        expected: Option<i64>,
    ) -> Result<Option<i64>>;
    /// Refreshes the state's `updated_at` if its revision is still `revision`, without
    /// counting as a save (the revision stays): a service's heartbeat on the state it holds.
    /// False when the revision moved on (or there is no row).
    fn renew_scheduler_state(&mut self, model: &str, revision: i64) -> Result<bool>;
    /// Inserts or updates a job (by id).
    fn save_job(&mut self, job: &JobRecord) -> Result<()>;
    /// One job.
    fn job(&self, id: &str) -> Result<Option<JobRecord>>;
    /// Jobs, newest first (one model or all), at most `limit`.
    fn jobs(&self, model: Option<&str>, limit: usize) -> Result<Vec<JobRecord>>;
}
