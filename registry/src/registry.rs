//! `Registry`: a registry directory (`registry.db` + `artifacts/`) and every operation on it;
//! with a `postgres://` database URL, the records in PostgreSQL and the artifacts in the
//! directory; optionally the artifacts also on S3 (`with_remote_artifacts`).

use crate::artifacts::ArtifactStore;
use crate::checkpoint::read_checkpoint;
use crate::error::{io_at, RegistryError, Result};
use crate::gate::{self, Rules};
use crate::lineage::{self, Lineage};
use crate::model_ref::{check_alias, check_model_name, ModelRef, Selector};
use crate::postgres::{is_postgres_url, redact, PostgresStore};
use crate::records::{
    AliasEvent, AliasMove, Decision, DecisionDraft, Evaluation, JobRecord, Model, MoveKind,
    NewEvaluation, NewVersion, Outcome, SchedulerRow, Version,
};
use crate::sqlite::SqliteStore;
use crate::store::Store;
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};

/// The database file inside a registry directory.
pub const DB_FILE: &str = "registry.db";
/// The artifact folder inside a registry directory.
pub const ARTIFACTS_DIR: &str = "artifacts";
/// The registry's default gate rules (used by `promote` without `--rules`), if present.
pub const RULES_FILE: &str = "gate.toml";
/// How many times a promotion re-decides when another process moved the alias meanwhile.
const CAS_RETRIES: usize = 20;

pub struct Registry {
    dir: PathBuf,
    store: Box<dyn Store>,
    artifacts: ArtifactStore,
}

/// A resolved version: its record and the verified artifact folder.
#[derive(Debug, Clone, Serialize)]
pub struct Resolved {
    pub version: Version,
    /// The registry's (read-only) copy of the checkpoint.
    pub path: PathBuf,
}

/// What a promotion did: the stored decision and, if the alias moved, the audit entry.
#[derive(Debug, Clone, Serialize)]
pub struct Promotion {
    pub decision: Decision,
    pub event: Option<AliasEvent>,
}

/// Who is acting: `$COLLAB_USER`, else `$USER`, else `unknown`.
pub fn current_user() -> String {
    std::env::var("COLLAB_USER")
        .or_else(|_| std::env::var("USER"))
        .ok()
        .filter(|s| !s.trim().is_empty())
        .unwrap_or_else(|| "unknown".into())
}

impl Registry {
    /// Opens an existing registry (`NoRegistry` if `dir` has none).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(dir.as_ref(), false)
    }

    /// Opens the registry at `dir`, creating it if needed.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(dir.as_ref(), true)
    }

    /// Opens an existing registry: SQLite in `dir` when `database` is None (as `open`), else
    /// the PostgreSQL database of that `postgres://` URL with artifacts under `dir/artifacts`
    /// (`NoRegistry` if the database holds no registry yet; nothing is created).
    pub fn open_with_database(dir: impl AsRef<Path>, database: Option<&str>) -> Result<Self> {
        match database {
            None => Self::open_with(dir.as_ref(), false),
            Some(url) => Self::open_postgres(dir.as_ref(), url, false),
        }
    }

    /// As `open_with_database`, creating what is missing: the artifacts folder and (in
    /// PostgreSQL) the schema; migrating an older one.
    pub fn create_with_database(dir: impl AsRef<Path>, database: Option<&str>) -> Result<Self> {
        match database {
            None => Self::open_with(dir.as_ref(), true),
            Some(url) => Self::open_postgres(dir.as_ref(), url, true),
        }
    }

    fn open_postgres(dir: &Path, url: &str, create: bool) -> Result<Self> {
        if !is_postgres_url(url) {
            return Err(RegistryError::BadName {
                what: "registry database",
                value: redact(url),
                reason: "expected a postgres://user[:password]@host[:port]/db URL (no database: SQLite in the registry folder)",
            });
        }
        let store = PostgresStore::open(url, create)?;
        if create {
            std::fs::create_dir_all(dir.join(ARTIFACTS_DIR)).map_err(io_at(dir))?;
        }
        let dir = std::path::absolute(dir).map_err(io_at(dir))?;
        Ok(Self::with_store(dir, Box::new(store)))
    }

    fn open_with(dir: &Path, create: bool) -> Result<Self> {
        if create {
            std::fs::create_dir_all(dir.join(ARTIFACTS_DIR)).map_err(io_at(dir))?;
        } else if !dir.join(DB_FILE).is_file() {
            return Err(RegistryError::NoRegistry(dir.to_path_buf()));
        }
        let dir = std::path::absolute(dir).map_err(io_at(dir))?;
        let store = SqliteStore::open(&dir.join(DB_FILE), create)?;
        Ok(Self::with_store(dir, Box::new(store)))
    }

    /// A registry on any `Store` (artifacts under `dir/artifacts`).
    pub fn with_store(dir: PathBuf, store: Box<dyn Store>) -> Self {
        Registry {
            artifacts: ArtifactStore::new(dir.join(ARTIFACTS_DIR)),
            dir,
            store,
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn store(&self) -> &dyn Store {
        self.store.as_ref()
    }

    pub fn artifacts(&self) -> &ArtifactStore {
        &self.artifacts
    }

    /// The same registry with its artifacts also in `remote` (`s3://bucket/prefix`):
    /// `register` uploads each new artifact there (manifest last) before recording the
    /// version, and `resolve`/`fetch` download an artifact this folder lacks (registered on
    /// another machine sharing the database), verified against the registered sha256s.
    pub fn with_remote_artifacts(mut self, remote: collab_curate::remote::Remote) -> Self {
        self.artifacts = ArtifactStore::new(self.dir.join(ARTIFACTS_DIR))
            .with_remote(std::sync::Arc::new(remote));
        self
    }

    pub fn models(&self) -> Result<Vec<Model>> {
        self.store.models()
    }

    pub fn model(&self, name: &str) -> Result<Model> {
        self.store.model(name)
    }

    pub fn versions(&self, name: &str) -> Result<Vec<Version>> {
        self.store.versions(name)
    }

    /// The version a reference means (no artifact check: see `resolve`).
    pub fn version(&self, r: &ModelRef) -> Result<Version> {
        self.store.version(&r.name, &r.selector)
    }

    /// Copies `checkpoint` in and records it as the model's next version. Its parent is the
    /// registered version whose weights it was fine-tuned from (lineage.json's parent), if any.
    pub fn register(&mut self, name: &str, checkpoint: &Path, who: &str) -> Result<Version> {
        check_model_name(name)?;
        let info = read_checkpoint(checkpoint)?;
        let artifact = self.artifacts.ingest(checkpoint)?;
        // The weights' hash is the registry copy's (hashed as it was copied), so what is
        // recorded is exactly what deployments get, even if the folder changed meanwhile.
        let bad = |reason: String| RegistryError::BadCheckpoint {
            path: checkpoint.to_path_buf(),
            reason,
        };
        for required in ["model.safetensors", "config.json", "lineage.json"] {
            if !artifact.files.iter().any(|f| f.path == required) {
                return Err(bad(format!(
                    "{required} was not copied (a link to a folder or to nothing?)"
                )));
            }
        }
        let weights_sha256 = artifact
            .files
            .iter()
            .find(|f| f.path == "model.safetensors")
            .map(|f| f.sha256.clone())
            .expect("checked above");
        if let Some(want) = &info.recorded_weights_sha256 {
            if *want != weights_sha256 {
                return Err(bad(format!(
                    "model.safetensors has sha256 {weights_sha256}, model.sha256 says {want:?}"
                )));
            }
        }
        let parent = match &info.parent_weights_sha256 {
            Some(sha) => {
                let found = self.store.versions_with_weights(sha)?;
                // Prefer a version of the same model, else the oldest of any.
                found
                    .iter()
                    .find(|k| k.model == name)
                    .or(found.first())
                    .cloned()
            }
            None => None,
        };
        // Uploaded before the version is recorded: a version any machine can see is one whose
        // artifact is complete on the remote.
        self.artifacts.upload(&artifact)?;
        let new = NewVersion {
            uri: self.artifacts.uri_of(&artifact.sha256),
            artifact,
            weights_sha256,
            policy: info.policy,
            parent,
            dataset: info.dataset,
            training_config: info.training_config,
            metrics: info.metrics,
            lineage: info.lineage,
            created_by: who.into(),
        };
        self.store.insert_version(name, &new)
    }

    /// The version `r` means, after checking the registry's copy of its checkpoint (sizes
    /// and seals; a file whose seal changed is re-hashed): a damaged artifact is an error. With
    /// remote artifacts, a copy this folder lacks is downloaded and verified first.
    pub fn resolve(&self, r: &ModelRef) -> Result<Resolved> {
        let version = self.version(r)?;
        let mut artifact = self
            .store
            .artifact(&version.artifact_sha256)?
            .ok_or_else(|| RegistryError::ArtifactCorrupt {
                path: self.artifacts.path_of(&version.artifact_sha256),
                sha256: version.artifact_sha256.clone(),
                reason: "the registry has no record of this artifact".into(),
            })?;
        if self.artifacts.remote().is_some() && !self.artifacts.path_of(&artifact.sha256).exists() {
            // Registered on another machine: download it (verified byte for byte) and seal
            // the local copy (best effort, as below).
            artifact = self.artifacts.download(&artifact)?;
            let _ = self.store.reseal_artifact(&artifact);
        }
        if let Some(fresh) = self.artifacts.verify(&artifact, false)? {
            // Intact but with new mtimes (a copy that did not keep them): seal them, so the
            // next resolve is a stat again rather than a re-hash. Best effort: a read-only
            // registry still resolves.
            let _ = self.store.reseal_artifact(&fresh);
        }
        Ok(Resolved {
            path: self.artifacts.path_of(&artifact.sha256),
            version,
        })
    }

    /// Copies the checkpoint of `r` to the new folder `dest`, hashing every byte.
    pub fn fetch(&self, r: &ModelRef, dest: &Path) -> Result<Resolved> {
        let resolved = self.resolve(r)?;
        let artifact = self
            .store
            .artifact(&resolved.version.artifact_sha256)?
            .expect("resolve checked it");
        self.artifacts.fetch(&artifact, dest)?;
        Ok(Resolved {
            path: dest.to_path_buf(),
            version: resolved.version,
        })
    }

    /// Records an evaluation of `r`. The results must be of this version's weights.
    pub fn add_evaluation(&mut self, r: &ModelRef, eval: &NewEvaluation) -> Result<Evaluation> {
        let v = self.version(r)?;
        if let Some(sha) = &eval.weights_sha256 {
            if *sha != v.weights_sha256 {
                return Err(RegistryError::BadEvaluation {
                    path: eval.source.clone().unwrap_or_else(|| "evaluation".into()),
                    reason: format!(
                        "it evaluated weights {sha}, but {} has weights {}",
                        v.key(),
                        v.weights_sha256
                    ),
                });
            }
        }
        self.store.insert_evaluation(&v.key(), eval)
    }

    pub fn evaluations(&self, r: &ModelRef) -> Result<Vec<Evaluation>> {
        let v = self.version(r)?;
        self.store.evaluations(&v.key())
    }

    /// The registry's `gate.toml`, or the built-in `Rules::default()`.
    pub fn default_rules(&self) -> Result<Rules> {
        let p = self.dir.join(RULES_FILE);
        if p.is_file() {
            Rules::load(&p)
        } else {
            Ok(Rules::default())
        }
    }

    /// The alias's holder, or None when the alias is not set.
    fn holder(&self, model: &str, alias: &str) -> Result<Option<Version>> {
        match self.store.version(model, &Selector::Alias(alias.into())) {
            Ok(v) => Ok(Some(v)),
            Err(RegistryError::UnknownAlias { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn draft(
        &self,
        candidate: &Version,
        alias: &str,
        rules: &Rules,
        holder: Option<&Version>,
        who: &str,
    ) -> Result<DecisionDraft> {
        let cand_evals = self.store.evaluations(&candidate.key())?;
        let inc_evals = match holder {
            Some(h) => Some(self.store.evaluations(&h.key())?),
            None => None,
        };
        let verdict = gate::decide(
            rules,
            candidate.version,
            &cand_evals,
            holder.map(|h| h.version).zip(inc_evals.as_deref()),
        );
        Ok(DecisionDraft {
            model: candidate.model.clone(),
            candidate: candidate.version,
            incumbent: holder.map(|h| h.version),
            alias: alias.into(),
            outcome: verdict.outcome,
            reasons: verdict.reasons,
            evidence: verdict.evidence,
            created_by: who.into(),
        })
    }

    fn candidate(&self, r: &ModelRef, alias: &str) -> Result<Version> {
        check_alias(alias)?;
        self.version(r)
    }

    /// Decides whether `candidate` may take `alias` from its holder, stores the decision and
    /// its evidence, and moves nothing.
    pub fn gate(
        &mut self,
        candidate: &ModelRef,
        alias: &str,
        rules: &Rules,
        who: &str,
    ) -> Result<Decision> {
        let cand = self.candidate(candidate, alias)?;
        let holder = self.holder(&cand.model, alias)?;
        let draft = self.draft(&cand, alias, rules, holder.as_ref(), who)?;
        self.store.insert_decision(&draft)
    }

    /// Runs the gate and, if it passes, moves `alias` to `candidate` — only if the alias still
    /// points where the gate looked (else it decides again against the new holder).
    pub fn promote(
        &mut self,
        candidate: &ModelRef,
        alias: &str,
        rules: &Rules,
        who: &str,
    ) -> Result<Promotion> {
        let cand = self.candidate(candidate, alias)?;
        self.decide_and_move(
            &cand,
            alias,
            who,
            MoveKind::Promote,
            "the gate passed",
            |reg, holder| reg.draft(&cand, alias, rules, holder, who),
        )
    }

    /// Moves `alias` to `candidate` without the gate; the decision and the audit entry say
    /// it was forced, by whom and why.
    pub fn force(
        &mut self,
        candidate: &ModelRef,
        alias: &str,
        who: &str,
        reason: &str,
    ) -> Result<Promotion> {
        let cand = self.candidate(candidate, alias)?;
        if reason.trim().is_empty() {
            return Err(RegistryError::GateRefused(
                "a forced promotion needs --reason TEXT (it is audited)".into(),
            ));
        }
        self.decide_and_move(&cand, alias, who, MoveKind::Force, reason, |_, holder| {
            Ok(DecisionDraft {
                model: cand.model.clone(),
                candidate: cand.version,
                incumbent: holder.map(|h| h.version),
                alias: alias.into(),
                outcome: Outcome::Forced,
                reasons: vec![reason.into()],
                evidence: json!({"forced": true, "reason": reason}),
                created_by: who.into(),
            })
        })
    }

    /// The compare-and-swap loop behind `promote` and `force`: decide against the holder
    /// seen now; a verdict that does not move is stored as it is; one that moves is stored
    /// with the move only if the alias still points at that holder, else decide again.
    fn decide_and_move(
        &mut self,
        cand: &Version,
        alias: &str,
        who: &str,
        kind: MoveKind,
        why: &str,
        mut decide: impl FnMut(&Self, Option<&Version>) -> Result<DecisionDraft>,
    ) -> Result<Promotion> {
        for _ in 0..CAS_RETRIES {
            let holder = self.holder(&cand.model, alias)?;
            if holder.as_ref().is_some_and(|h| h.version == cand.version) {
                return Err(RegistryError::GateRefused(format!(
                    "{} already holds {alias}",
                    cand.key()
                )));
            }
            let draft = decide(self, holder.as_ref())?;
            if !draft.outcome.moves() {
                let decision = self.store.insert_decision(&draft)?;
                return Ok(Promotion {
                    decision,
                    event: None,
                });
            }
            let mv = AliasMove {
                model: cand.model.clone(),
                alias: alias.into(),
                expected_from: holder.as_ref().map(|h| h.version),
                expected_last_seq: None,
                to: cand.version,
                kind,
                who: who.into(),
                why: why.into(),
            };
            if let Some((decision, event)) = self.store.move_alias(&mv, Some(&draft))? {
                return Ok(Promotion {
                    decision: decision.expect("stored with the move"),
                    event: Some(event),
                });
            }
        }
        Err(RegistryError::GateRefused(format!(
            "{alias} of {} kept moving while deciding ({CAS_RETRIES} tries)",
            cand.model
        )))
    }

    /// The holder `alias` had before its current one, undoing rollbacks in turn: after
    /// v1 -> v2 -> v3, rollbacks go to v2, then v1.
    pub fn previous_holder(&self, model: &str, alias: &str) -> Result<Option<i64>> {
        let events = self.store.history(model, Some(alias))?;
        let mut undone = 0usize;
        for e in events.iter().rev() {
            if e.kind == MoveKind::Rollback {
                undone += 1;
            } else if undone > 0 {
                undone -= 1;
            } else {
                return Ok(e.from);
            }
        }
        Ok(None)
    }

    /// Moves `alias` back to its previous holder (audited as a rollback).
    pub fn rollback(
        &mut self,
        model: &str,
        alias: &str,
        who: &str,
        why: &str,
    ) -> Result<AliasEvent> {
        check_alias(alias)?;
        self.store.model(model)?;
        let current = self
            .holder(model, alias)?
            .ok_or_else(|| RegistryError::Rollback {
                model: model.into(),
                reason: format!("alias {alias:?} is not set"),
            })?;
        let last_seq = self
            .store
            .history(model, Some(alias))?
            .last()
            .map(|e| e.seq);
        let prev = self
            .previous_holder(model, alias)?
            .ok_or_else(|| RegistryError::Rollback {
                model: model.into(),
                reason: format!(
                    "{alias} has had no holder before version {} to go back to",
                    current.version
                ),
            })?;
        let mv = AliasMove {
            model: model.into(),
            alias: alias.into(),
            expected_from: Some(current.version),
            expected_last_seq: last_seq,
            to: prev,
            kind: MoveKind::Rollback,
            who: who.into(),
            why: if why.trim().is_empty() {
                format!("rollback from version {}", current.version)
            } else {
                why.into()
            },
        };
        match self.store.move_alias(&mv, None)? {
            Some((_, event)) => Ok(event),
            None => Err(RegistryError::Rollback {
                model: model.into(),
                reason: format!(
                    "{alias} moved while rolling back; look at `history` and try again"
                ),
            }),
        }
    }

    pub fn history(&self, model: &str, alias: Option<&str>) -> Result<Vec<AliasEvent>> {
        if let Some(a) = alias {
            check_alias(a)?;
        }
        self.store.history(model, alias)
    }

    /// A model's decisions, oldest first.
    pub fn decisions(&self, model: &str) -> Result<Vec<Decision>> {
        self.store.decisions(model)
    }

    /// The version of `model` with these weights, if one is registered (oldest first): lets
    /// a caller that may run twice (a restarted service) register a checkpoint once.
    pub fn version_with_weights(
        &self,
        model: &str,
        weights_sha256: &str,
    ) -> Result<Option<Version>> {
        let found = self.store.versions_with_weights(weights_sha256)?;
        match found.into_iter().find(|k| k.model == model) {
            Some(k) => Ok(Some(
                self.store.version(model, &Selector::Version(k.version))?,
            )),
            None => Ok(None),
        }
    }

    /// The service's persisted scheduler state of `model` (see `Store::scheduler_state`).
    pub fn scheduler_state(&self, model: &str) -> Result<Option<SchedulerRow>> {
        self.store.scheduler_state(model)
    }

    /// Refreshes a scheduler state's `updated_at` at an unchanged revision (see
    /// `Store::renew_scheduler_state`).
    pub fn renew_scheduler_state(&mut self, model: &str, revision: i64) -> Result<bool> {
        self.store.renew_scheduler_state(model, revision)
    }

    /// Compare-and-swap save of a scheduler state (see `Store::save_scheduler_state`).
    pub fn save_scheduler_state(
        &mut self,
        model: &str,
        state: &serde_json::Value,
        expected: Option<i64>,
    ) -> Result<Option<i64>> {
        self.store.save_scheduler_state(model, state, expected)
    }

    pub fn save_job(&mut self, job: &JobRecord) -> Result<()> {
        self.store.save_job(job)
    }

    pub fn job(&self, id: &str) -> Result<Option<JobRecord>> {
        self.store.job(id)
    }

    pub fn jobs(&self, model: Option<&str>, limit: usize) -> Result<Vec<JobRecord>> {
        self.store.jobs(model, limit)
    }

    pub fn decision(&self, id: i64) -> Result<Decision> {
        self.store.decision(id)
    }

    /// The version, its parent chain and the dataset episodes it was trained on.
    pub fn lineage(&self, r: &ModelRef) -> Result<Lineage> {
        let version = self.version(r)?;
        let lineage_json = self.store.version_lineage(&version.key())?;
        let mut ancestors = Vec::new();
        let mut next = version.parent.clone();
        while let Some(k) = next {
            if ancestors.len() > 10_000 || k == version.key() {
                break; // a cycle cannot be registered, but never loop on a damaged database
            }
            let p = self
                .store
                .version(&k.model, &Selector::Version(k.version))?;
            next = p.parent.clone();
            ancestors.push(p);
        }
        lineage::build(version, ancestors, &lineage_json)
    }
}
