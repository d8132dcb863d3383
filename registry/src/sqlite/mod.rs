//! `SqliteStore`: the embedded `Store` (one `registry.db`, WAL, a busy timeout, migrations by
//! `rusqlite_migration`). Writes run in `BEGIN IMMEDIATE` transactions: the writer takes the
//! lock before it reads what it is about to change, so concurrent writers serialise.

use crate::error::{RegistryError, Result};
use crate::model_ref::Selector;
use crate::records::{
    AliasEvent, AliasMove, Artifact, ArtifactFile, DatasetPin, Decision, DecisionDraft,
    EpisodeOutcome, EvalStatus, Evaluation, JobRecord, Model, MoveKind, NewEvaluation, NewVersion,
    Outcome, SchedulerRow, Version, VersionKey,
};
use crate::store::Store;
use collab_ingest::writer::now_rfc3339;
use rusqlite::{params, Connection, OptionalExtension, Row, TransactionBehavior};
use rusqlite_migration::{Migrations, M};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The schema, one migration per release that changed it (never edit a released one).
pub fn migrations() -> Migrations<'static> {
    Migrations::new(vec![
        M::up(include_str!("m1_initial.sql")),
        M::up(include_str!("m2_append_only.sql")),
        M::up(include_str!("m3_alias_index.sql")),
        M::up(include_str!("m4_scheduler.sql")),
    ])
}

/// The schema version this build writes (`PRAGMA user_version` after migrating).
pub const SCHEMA_VERSION: i64 = 4;

/// How long a writer waits for another's lock before giving up.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

pub struct SqliteStore {
    conn: Connection,
    path: PathBuf,
}

const VERSION_COLUMNS: &str =
    "m.name, v.version, v.artifact_sha256, v.uri, v.size, v.weights_sha256, \
     v.policy, pm.name, p.version, v.dataset_dir, v.dataset_version, v.dataset_commit_sha256, \
     v.training_config, v.metrics, v.created_at, v.created_by, v.id";
const VERSION_FROM: &str = "versions v JOIN models m ON m.id = v.model_id \
     LEFT JOIN versions p ON p.id = v.parent_id LEFT JOIN models pm ON pm.id = p.model_id";

impl SqliteStore {
    /// Opens (and migrates) `path`, creating it when `create`. A database written by a newer
    /// schema is refused before anything is written to it.
    pub fn open(path: &Path, create: bool) -> Result<Self> {
        if !create && !path.exists() {
            return Err(RegistryError::NoRegistry(
                path.parent().unwrap_or(path).to_path_buf(),
            ));
        }
        let at = |source| RegistryError::Sqlite {
            path: path.to_path_buf(),
            source,
        };
        let mut conn = Connection::open(path).map_err(at)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(at)?;
        let found: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(at)?;
        if found > SCHEMA_VERSION {
            return Err(RegistryError::SchemaTooNew {
                path: path.to_path_buf(),
                found,
                supported: SCHEMA_VERSION,
            });
        }
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(at)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(at)?;
        conn.pragma_update(None, "foreign_keys", "ON").map_err(at)?;
        // Keep one query plan per statement: otherwise SQLite re-plans joins on every rebind
        // and `prepare_cached` re-prepares each resolve (~70% of its time). The registry never
        // runs ANALYZE, so plans that depend on bound values gain nothing.
        conn.set_db_config(
            rusqlite::config::DbConfig::SQLITE_DBCONFIG_ENABLE_QPSG,
            true,
        )
        .map_err(at)?;
        if found < SCHEMA_VERSION {
            if let Err(e) = migrations().to_latest(&mut conn) {
                // Another process may have migrated it first: that is success too.
                let now: i64 = conn
                    .query_row("PRAGMA user_version", [], |r| r.get(0))
                    .map_err(at)?;
                if now != SCHEMA_VERSION {
                    return Err(RegistryError::Migration {
                        path: path.to_path_buf(),
                        reason: e.to_string(),
                    });
                }
            }
        }
        Ok(SqliteStore {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open connection (for tests and the benchmark's bulk loading).
    pub fn connection(&mut self) -> &mut Connection {
        &mut self.conn
    }

    fn err(&self) -> impl Fn(rusqlite::Error) -> RegistryError + '_ {
        // Clones the path only when there is an error (this runs on every read).
        move |source| RegistryError::Sqlite {
            path: self.path.clone(),
            source,
        }
    }

    fn model_id(&self, name: &str) -> Result<i64> {
        self.conn
            .prepare_cached("SELECT id FROM models WHERE name = ?1")
            .and_then(|mut s| s.query_row([name], |r| r.get(0)).optional())
            .map_err(self.err())?
            .ok_or_else(|| RegistryError::UnknownModel(name.into()))
    }

    fn aliases_of(&self, model_id: i64) -> Result<BTreeMap<String, i64>> {
        let mut s = self
            .conn
            .prepare_cached(
                "SELECT a.name, v.version FROM aliases a JOIN versions v ON v.id = a.version_id \
                 WHERE a.model_id = ?1 ORDER BY a.name",
            )
            .map_err(self.err())?;
        let rows = s
            .query_map([model_id], |r| Ok((r.get(0)?, r.get(1)?)))
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    fn version_aliases(&self, version_id: i64) -> Result<Vec<String>> {
        let mut s = self
            .conn
            .prepare_cached("SELECT name FROM aliases WHERE version_id = ?1 ORDER BY name")
            .map_err(self.err())?;
        let rows = s
            .query_map([version_id], |r| r.get(0))
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    fn version_id(&self, key: &VersionKey) -> Result<i64> {
        self.version_row(&key.model, &Selector::Version(key.version))
            .map(|(_, id)| id)
    }

    fn version_row(&self, model: &str, selector: &Selector) -> Result<(Version, i64)> {
        let (sql, arg): (String, Option<rusqlite::types::Value>) = match selector {
            Selector::Latest => (
                format!("SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE m.name = ?1 ORDER BY v.version DESC LIMIT 1"),
                None,
            ),
            Selector::Version(n) => (
                format!("SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE m.name = ?1 AND v.version = ?2"),
                Some((*n).into()),
            ),
            Selector::Alias(a) => (
                format!("SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} JOIN aliases a ON a.version_id = v.id \
                         WHERE m.name = ?1 AND a.model_id = m.id AND a.name = ?2"),
                Some(a.clone().into()),
            ),
        };
        let mut s = self.conn.prepare_cached(&sql).map_err(self.err())?;
        let found = match arg {
            None => s.query_row([model], version_from_row),
            Some(a) => s.query_row(params![model, a], version_from_row),
        }
        .optional()
        .map_err(self.err())?;
        match found {
            Some((mut v, id)) => {
                v.aliases = self.version_aliases(id)?;
                Ok((v, id))
            }
            None => Err(self.not_found(model, selector)),
        }
    }

    fn not_found(&self, model: &str, selector: &Selector) -> RegistryError {
        let id = match self.model_id(model) {
            Ok(id) => id,
            Err(e) => return e,
        };
        match selector {
            Selector::Alias(a) => RegistryError::UnknownAlias {
                model: model.into(),
                alias: a.clone(),
                known: self
                    .aliases_of(id)
                    .map(|m| m.into_keys().collect())
                    .unwrap_or_default(),
            },
            Selector::Version(n) => RegistryError::UnknownVersion {
                model: model.into(),
                version: *n,
                count: self.count_versions(id).unwrap_or(0),
            },
            Selector::Latest => RegistryError::UnknownVersion {
                model: model.into(),
                version: 1,
                count: 0,
            },
        }
    }

    fn count_versions(&self, model_id: i64) -> Result<i64> {
        self.conn
            .prepare_cached("SELECT COUNT(*) FROM versions WHERE model_id = ?1")
            .and_then(|mut s| s.query_row([model_id], |r| r.get(0)))
            .map_err(self.err())
    }

    fn model_from_row(&self, name: String, id: i64, at: String, by: String) -> Result<Model> {
        Ok(Model {
            name,
            created_at: at,
            created_by: by,
            versions: self.count_versions(id)?,
            aliases: self.aliases_of(id)?,
        })
    }

    fn episodes_of(&self, evaluation_id: i64) -> Result<Vec<EpisodeOutcome>> {
        let mut s = self
            .conn
            .prepare_cached(
                "SELECT task, variant, seed, success, steps, expert_steps FROM evaluation_episodes \
                 WHERE evaluation_id = ?1 ORDER BY task, variant, seed",
            )
            .map_err(self.err())?;
        let rows = s
            .query_map([evaluation_id], |r| {
                Ok(EpisodeOutcome {
                    task: r.get(0)?,
                    variant: r.get(1)?,
                    seed: r.get(2)?,
                    success: r.get::<_, i64>(3)? != 0,
                    steps: r.get(4)?,
                    expert_steps: r.get(5)?,
                })
            })
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    fn decisions_where(&self, clause: &str, arg: i64) -> Result<Vec<Decision>> {
        let sql = format!(
            "SELECT d.id, m.name, c.version, i.version, d.alias, d.outcome, d.reasons, d.evidence, \
             d.created_at, d.created_by FROM decisions d JOIN models m ON m.id = d.model_id \
             JOIN versions c ON c.id = d.candidate_id LEFT JOIN versions i ON i.id = d.incumbent_id \
             WHERE {clause} ORDER BY d.id"
        );
        let mut s = self.conn.prepare_cached(&sql).map_err(self.err())?;
        let rows = s
            .query_map([arg], |r| {
                Ok(Decision {
                    id: r.get(0)?,
                    model: r.get(1)?,
                    candidate: r.get(2)?,
                    incumbent: r.get(3)?,
                    alias: r.get(4)?,
                    outcome: Outcome::parse(&r.get::<_, String>(5)?).unwrap_or(Outcome::Refused),
                    reasons: json_col(r, 6)?,
                    evidence: json_col(r, 7)?,
                    created_at: r.get(8)?,
                    created_by: r.get(9)?,
                })
            })
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    fn events_where(&self, clause: &str, args: &[&dyn rusqlite::ToSql]) -> Result<Vec<AliasEvent>> {
        let sql = format!(
            "SELECT e.seq, m.name, e.alias, f.version, t.version, e.kind, e.who, e.why, e.at, e.decision_id \
             FROM alias_events e JOIN models m ON m.id = e.model_id \
             LEFT JOIN versions f ON f.id = e.from_version_id JOIN versions t ON t.id = e.to_version_id \
             WHERE {clause} ORDER BY e.seq"
        );
        let mut s = self.conn.prepare_cached(&sql).map_err(self.err())?;
        let rows = s.query_map(args, event_from_row).map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }
}

/// `rusqlite::Error` -> `RegistryError::Sqlite` naming the database (for writers, which
/// cannot borrow `self` while a transaction holds the connection).
fn sql_at(path: PathBuf) -> impl Fn(rusqlite::Error) -> RegistryError {
    move |source| RegistryError::Sqlite {
        path: path.clone(),
        source,
    }
}

fn json_col<T: serde::de::DeserializeOwned>(r: &Row, i: usize) -> rusqlite::Result<T> {
    let s: String = r.get(i)?;
    serde_json::from_str(&s).map_err(|e| {
        rusqlite::Error::FromSqlConversionFailure(i, rusqlite::types::Type::Text, Box::new(e))
    })
}

fn to_json<T: serde::Serialize>(v: &T, what: &str) -> Result<String> {
    serde_json::to_string(v).map_err(|source| RegistryError::Json {
        context: what.into(),
        source,
    })
}

fn version_from_row(r: &Row) -> rusqlite::Result<(Version, i64)> {
    let parent = match (r.get::<_, Option<String>>(7)?, r.get::<_, Option<i64>>(8)?) {
        (Some(model), Some(version)) => Some(VersionKey { model, version }),
        _ => None,
    };
    let dataset = r.get::<_, Option<String>>(9)?.map(|dir| DatasetPin {
        dir,
        version: r.get::<_, Option<i64>>(10).ok().flatten().map(|v| v as u64),
        commit_sha256: r.get(11).ok().flatten(),
    });
    Ok((
        Version {
            model: r.get(0)?,
            version: r.get(1)?,
            artifact_sha256: r.get(2)?,
            uri: r.get(3)?,
            size: r.get::<_, i64>(4)? as u64,
            weights_sha256: r.get(5)?,
            policy: r.get(6)?,
            parent,
            dataset,
            training_config: json_col(r, 12)?,
            metrics: json_col(r, 13)?,
            created_at: r.get(14)?,
            created_by: r.get(15)?,
            aliases: Vec::new(),
        },
        r.get(16)?,
    ))
}

fn event_from_row(r: &Row) -> rusqlite::Result<AliasEvent> {
    Ok(AliasEvent {
        seq: r.get(0)?,
        model: r.get(1)?,
        alias: r.get(2)?,
        from: r.get(3)?,
        to: r.get(4)?,
        kind: MoveKind::parse(&r.get::<_, String>(5)?).unwrap_or(MoveKind::Force),
        who: r.get(6)?,
        why: r.get(7)?,
        at: r.get(8)?,
        decision: r.get(9)?,
    })
}

/// Inserts a decision inside the caller's transaction; returns its id.
fn insert_decision_tx(
    tx: &rusqlite::Transaction,
    model_id: i64,
    candidate_id: i64,
    incumbent_id: Option<i64>,
    d: &DecisionDraft,
    at: &str,
) -> Result<std::result::Result<i64, rusqlite::Error>> {
    let reasons = to_json(&d.reasons, "decision reasons")?;
    let evidence = to_json(&d.evidence, "decision evidence")?;
    Ok(tx
        .execute(
            "INSERT INTO decisions (model_id, candidate_id, incumbent_id, alias, outcome, reasons, \
             evidence, created_at, created_by) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            params![
                model_id,
                candidate_id,
                incumbent_id,
                d.alias,
                d.outcome.as_str(),
                reasons,
                evidence,
                at,
                d.created_by
            ],
        )
        .map(|_| tx.last_insert_rowid()))
}

impl Store for SqliteStore {
    fn models(&self) -> Result<Vec<Model>> {
        let mut s = self
            .conn
            .prepare_cached("SELECT name, id, created_at, created_by FROM models ORDER BY name")
            .map_err(self.err())?;
        let rows: Vec<(String, i64, String, String)> = s
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .map_err(self.err())?
            .collect::<rusqlite::Result<_>>()
            .map_err(self.err())?;
        rows.into_iter()
            .map(|(n, id, at, by)| self.model_from_row(n, id, at, by))
            .collect()
    }

    fn model(&self, name: &str) -> Result<Model> {
        let row: Option<(i64, String, String)> = self
            .conn
            .prepare_cached("SELECT id, created_at, created_by FROM models WHERE name = ?1")
            .and_then(|mut s| {
                s.query_row([name], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
                    .optional()
            })
            .map_err(self.err())?;
        let (id, at, by) = row.ok_or_else(|| RegistryError::UnknownModel(name.into()))?;
        self.model_from_row(name.into(), id, at, by)
    }

    fn versions(&self, model: &str) -> Result<Vec<Version>> {
        let id = self.model_id(model)?;
        let sql = format!(
            "SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE v.model_id = ?1 ORDER BY v.version"
        );
        let mut s = self.conn.prepare_cached(&sql).map_err(self.err())?;
        let rows: Vec<(Version, i64)> = s
            .query_map([id], version_from_row)
            .map_err(self.err())?
            .collect::<rusqlite::Result<_>>()
            .map_err(self.err())?;
        let aliases = self.aliases_of(id)?;
        Ok(rows
            .into_iter()
            .map(|(mut v, _)| {
                v.aliases = aliases
                    .iter()
                    .filter(|(_, n)| **n == v.version)
                    .map(|(a, _)| a.clone())
                    .collect();
                v
            })
            .collect())
    }

    fn version(&self, model: &str, selector: &Selector) -> Result<Version> {
        self.version_row(model, selector).map(|(v, _)| v)
    }

    fn version_lineage(&self, key: &VersionKey) -> Result<Value> {
        let id = self.version_id(key)?;
        self.conn
            .prepare_cached("SELECT lineage FROM versions WHERE id = ?1")
            .and_then(|mut s| s.query_row([id], |r| json_col(r, 0)))
            .map_err(self.err())
    }

    fn versions_with_weights(&self, weights_sha256: &str) -> Result<Vec<VersionKey>> {
        let mut s = self
            .conn
            .prepare_cached(
                "SELECT m.name, v.version FROM versions v JOIN models m ON m.id = v.model_id \
                 WHERE v.weights_sha256 = ?1 ORDER BY v.id",
            )
            .map_err(self.err())?;
        let rows = s
            .query_map([weights_sha256], |r| {
                Ok(VersionKey {
                    model: r.get(0)?,
                    version: r.get(1)?,
                })
            })
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<_>>().map_err(self.err())
    }

    fn artifact(&self, sha256: &str) -> Result<Option<Artifact>> {
        self.conn
            .prepare_cached("SELECT size, files FROM artifacts WHERE sha256 = ?1")
            .and_then(|mut s| {
                s.query_row([sha256], |r| {
                    Ok(Artifact {
                        sha256: sha256.into(),
                        size: r.get::<_, i64>(0)? as u64,
                        files: json_col::<Vec<ArtifactFile>>(r, 1)?,
                    })
                })
                .optional()
            })
            .map_err(self.err())
    }

    fn insert_version(&mut self, model: &str, new: &NewVersion) -> Result<Version> {
        let at = now_rfc3339();
        let files = to_json(&new.artifact.files, "artifact manifest")?;
        let config = to_json(&new.training_config, "training config")?;
        let metrics = to_json(&new.metrics, "metrics")?;
        let lineage = to_json(&new.lineage, "lineage")?;
        let parent_id = match &new.parent {
            Some(k) => Some(self.version_id(k)?),
            None => None,
        };
        let e = sql_at(self.path.clone());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&e)?;
        tx.execute(
            "INSERT OR IGNORE INTO models (name, created_at, created_by) VALUES (?1, ?2, ?3)",
            params![model, at, new.created_by],
        )
        .map_err(&e)?;
        let model_id: i64 = tx
            .query_row("SELECT id FROM models WHERE name = ?1", [model], |r| {
                r.get(0)
            })
            .map_err(&e)?;
        tx.execute(
            "INSERT OR IGNORE INTO artifacts (sha256, size, files, created_at) VALUES (?1, ?2, ?3, ?4)",
            params![new.artifact.sha256, new.artifact.size as i64, files, at],
        )
        .map_err(&e)?;
        let next: i64 = tx
            .query_row(
                "SELECT COALESCE(MAX(version), 0) + 1 FROM versions WHERE model_id = ?1",
                [model_id],
                |r| r.get(0),
            )
            .map_err(&e)?;
        let ds = new.dataset.as_ref();
        tx.execute(
            "INSERT INTO versions (model_id, version, artifact_sha256, uri, size, weights_sha256, policy, \
             parent_id, dataset_dir, dataset_version, dataset_commit_sha256, training_config, metrics, \
             lineage, created_at, created_by) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)",
            params![
                model_id,
                next,
                new.artifact.sha256,
                new.uri,
                new.artifact.size as i64,
                new.weights_sha256,
                new.policy,
                parent_id,
                ds.map(|d| d.dir.clone()),
                ds.and_then(|d| d.version).map(|v| v as i64),
                ds.and_then(|d| d.commit_sha256.clone()),
                config,
                metrics,
                lineage,
                at,
                new.created_by
            ],
        )
        .map_err(&e)?;
        tx.commit().map_err(&e)?;
        self.version(model, &Selector::Version(next))
    }

    fn insert_evaluation(&mut self, key: &VersionKey, ev: &NewEvaluation) -> Result<Evaluation> {
        let version_id = self.version_id(key)?;
        let at = now_rfc3339();
        let summary = to_json(&ev.summary, "evaluation summary")?;
        let e = sql_at(self.path.clone());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&e)?;
        tx.execute(
            "INSERT INTO evaluations (version_id, suite, seed_set, mode, expert, status, suite_fingerprint, \
             summary, source, created_at, created_by) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
            params![
                version_id,
                ev.suite,
                ev.seed_set,
                ev.mode,
                ev.expert,
                ev.status.as_str(),
                ev.suite_fingerprint,
                summary,
                ev.source,
                at,
                ev.created_by
            ],
        )
        .map_err(&e)?;
        let id = tx.last_insert_rowid();
        {
            let mut ins = tx
                .prepare(
                    "INSERT INTO evaluation_episodes (evaluation_id, task, variant, seed, success, steps, \
                     expert_steps) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )
                .map_err(&e)?;
            for o in &ev.episodes {
                ins.execute(params![
                    id,
                    o.task,
                    o.variant,
                    o.seed,
                    o.success as i64,
                    o.steps,
                    o.expert_steps
                ])
                .map_err(&e)?;
            }
        }
        tx.commit().map_err(&e)?;
        let mut episodes = ev.episodes.clone();
        episodes.sort_by(|a, b| (&a.task, a.variant, &a.seed).cmp(&(&b.task, b.variant, &b.seed)));
        Ok(Evaluation {
            id,
            model: key.model.clone(),
            version: key.version,
            suite: ev.suite.clone(),
            seed_set: ev.seed_set.clone(),
            mode: ev.mode.clone(),
            expert: ev.expert.clone(),
            status: ev.status,
            suite_fingerprint: ev.suite_fingerprint.clone(),
            summary: ev.summary.clone(),
            episodes,
            source: ev.source.clone(),
            created_at: at,
            created_by: ev.created_by.clone(),
        })
    }

    fn evaluations(&self, key: &VersionKey) -> Result<Vec<Evaluation>> {
        let version_id = self.version_id(key)?;
        let mut s = self
            .conn
            .prepare_cached(
                "SELECT id, suite, seed_set, mode, expert, status, suite_fingerprint, summary, source, \
                 created_at, created_by FROM evaluations WHERE version_id = ?1 ORDER BY id",
            )
            .map_err(self.err())?;
        let rows: Vec<Evaluation> = s
            .query_map([version_id], |r| {
                Ok(Evaluation {
                    id: r.get(0)?,
                    model: key.model.clone(),
                    version: key.version,
                    suite: r.get(1)?,
                    seed_set: r.get(2)?,
                    mode: r.get(3)?,
                    expert: r.get(4)?,
                    status: EvalStatus::parse(&r.get::<_, String>(5)?)
                        .unwrap_or(EvalStatus::Failed),
                    suite_fingerprint: r.get(6)?,
                    summary: json_col(r, 7)?,
                    episodes: Vec::new(),
                    source: r.get(8)?,
                    created_at: r.get(9)?,
                    created_by: r.get(10)?,
                })
            })
            .map_err(self.err())?
            .collect::<rusqlite::Result<_>>()
            .map_err(self.err())?;
        rows.into_iter()
            .map(|mut ev| {
                ev.episodes = self.episodes_of(ev.id)?;
                Ok(ev)
            })
            .collect()
    }

    fn insert_decision(&mut self, d: &DecisionDraft) -> Result<Decision> {
        let model_id = self.model_id(&d.model)?;
        let candidate_id = self.version_id(&VersionKey {
            model: d.model.clone(),
            version: d.candidate,
        })?;
        let incumbent_id = match d.incumbent {
            Some(v) => Some(self.version_id(&VersionKey {
                model: d.model.clone(),
                version: v,
            })?),
            None => None,
        };
        let at = now_rfc3339();
        let e = sql_at(self.path.clone());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&e)?;
        let id =
            insert_decision_tx(&tx, model_id, candidate_id, incumbent_id, d, &at)?.map_err(&e)?;
        tx.commit().map_err(&e)?;
        self.decision(id)
    }

    fn decision(&self, id: i64) -> Result<Decision> {
        self.decisions_where("d.id = ?1", id)?
            .pop()
            .ok_or(RegistryError::UnknownDecision(id))
    }

    fn decisions(&self, model: &str) -> Result<Vec<Decision>> {
        let id = self.model_id(model)?;
        self.decisions_where("d.model_id = ?1", id)
    }

    fn move_alias(
        &mut self,
        mv: &AliasMove,
        decision: Option<&DecisionDraft>,
    ) -> Result<Option<(Option<Decision>, AliasEvent)>> {
        let model_id = self.model_id(&mv.model)?;
        let id_of = |v: i64| {
            self.version_id(&VersionKey {
                model: mv.model.clone(),
                version: v,
            })
        };
        let to_id = id_of(mv.to)?;
        let incumbent_id = match decision.and_then(|d| d.incumbent) {
            Some(v) => Some(id_of(v)?),
            None => None,
        };
        let at = now_rfc3339();
        let e = sql_at(self.path.clone());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&e)?;
        let current: Option<(i64, i64)> = tx
            .query_row(
                "SELECT a.version_id, v.version FROM aliases a JOIN versions v ON v.id = a.version_id \
                 WHERE a.model_id = ?1 AND a.name = ?2",
                params![model_id, mv.alias],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(&e)?;
        if current.map(|(_, n)| n) != mv.expected_from {
            return Ok(None); // someone moved it since the caller looked: nothing written
        }
        if let Some(seen) = mv.expected_last_seq {
            let last: Option<i64> = tx
                .query_row(
                    "SELECT MAX(seq) FROM alias_events WHERE model_id = ?1 AND alias = ?2",
                    params![model_id, mv.alias],
                    |r| r.get(0),
                )
                .map_err(&e)?;
            if last != Some(seen) {
                return Ok(None); // it moved and came back: the caller's history is stale
            }
        }
        let decision_id = match decision {
            Some(d) => {
                Some(insert_decision_tx(&tx, model_id, to_id, incumbent_id, d, &at)?.map_err(&e)?)
            }
            None => None,
        };
        tx.execute(
            "INSERT INTO aliases (model_id, name, version_id, updated_at) VALUES (?1, ?2, ?3, ?4) \
             ON CONFLICT (model_id, name) DO UPDATE SET version_id = excluded.version_id, \
             updated_at = excluded.updated_at",
            params![model_id, mv.alias, to_id, at],
        )
        .map_err(&e)?;
        tx.execute(
            "INSERT INTO alias_events (seq, model_id, alias, from_version_id, to_version_id, kind, who, why, at, \
             decision_id) VALUES ((SELECT COALESCE(MAX(seq), 0) + 1 FROM alias_events), ?1, ?2, ?3, ?4, ?5, ?6, \
             ?7, ?8, ?9)",
            params![
                model_id,
                mv.alias,
                current.map(|(id, _)| id),
                to_id,
                mv.kind.as_str(),
                mv.who,
                mv.why,
                at,
                decision_id
            ],
        )
        .map_err(&e)?;
        let seq = tx.last_insert_rowid();
        tx.commit().map_err(&e)?;
        let event = self
            .events_where("e.seq = ?1", &[&seq])?
            .pop()
            .expect("the event just written");
        let decision = match decision_id {
            Some(id) => Some(self.decision(id)?),
            None => None,
        };
        Ok(Some((decision, event)))
    }

    fn reseal_artifact(&self, artifact: &Artifact) -> Result<()> {
        let files = to_json(&artifact.files, "artifact manifest")?;
        self.conn
            .execute(
                "UPDATE artifacts SET files = ?2 WHERE sha256 = ?1",
                params![artifact.sha256, files],
            )
            .map(|_| ())
            .map_err(self.err())
    }

    fn history(&self, model: &str, alias: Option<&str>) -> Result<Vec<AliasEvent>> {
        let id = self.model_id(model)?;
        match alias {
            Some(a) => self.events_where("e.model_id = ?1 AND e.alias = ?2", &[&id, &a]),
            None => self.events_where("e.model_id = ?1", &[&id]),
        }
    }

    fn audit_log(&self) -> Result<Vec<AliasEvent>> {
        self.events_where("1 = 1", &[])
    }

    fn scheduler_state(&self, model: &str) -> Result<Option<SchedulerRow>> {
        self.conn
            .query_row(
                "SELECT model, state, revision, updated_at FROM scheduler_states WHERE model = ?1",
                params![model],
                |r| {
                    Ok(SchedulerRow {
                        model: r.get(0)?,
                        state: json_col(r, 1)?,
                        revision: r.get(2)?,
                        updated_at: r.get(3)?,
                    })
                },
            )
            .optional()
            .map_err(self.err())
    }

    fn save_scheduler_state(
        &mut self,
        model: &str,
        state: &Value,
        expected: Option<i64>,
    ) -> Result<Option<i64>> {
        let text = to_json(state, "scheduler state")?;
        let e = sql_at(self.path.clone());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&e)?;
        let current: Option<i64> = tx
            .query_row(
                "SELECT revision FROM scheduler_states WHERE model = ?1",
                params![model],
                |r| r.get(0),
            )
            .optional()
            .map_err(&e)?;
        if current != expected {
            return Ok(None);
        }
        let next = current.unwrap_or(0) + 1;
        tx.execute(
            "INSERT INTO scheduler_states (model, state, revision, updated_at) VALUES (?1, ?2, ?3, ?4) \
             ON CONFLICT (model) DO UPDATE SET state = excluded.state, revision = excluded.revision, \
             updated_at = excluded.updated_at",
            params![model, text, next, now_rfc3339()],
        )
        .map_err(&e)?;
        tx.commit().map_err(&e)?;
        Ok(Some(next))
    }

    fn renew_scheduler_state(&mut self, model: &str, revision: i64) -> Result<bool> {
        self.conn
            .execute(
                "UPDATE scheduler_states SET updated_at = ?2 WHERE model = ?1 AND revision = ?3",
                params![model, now_rfc3339(), revision],
            )
            .map(|n| n == 1)
            .map_err(self.err())
    }

    fn save_job(&mut self, job: &JobRecord) -> Result<()> {
        let spec = to_json(&job.spec, "job spec")?;
        let status = match &job.status {
            Some(s) => Some(to_json(s, "job status")?),
            None => None,
        };
        self.conn
            .execute(
                "INSERT INTO jobs (id, model, kind, state, spec, status, created_at, updated_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8) ON CONFLICT (id) DO UPDATE SET \
                 state = excluded.state, spec = excluded.spec, status = excluded.status, \
                 updated_at = excluded.updated_at",
                params![
                    job.id,
                    job.model,
                    job.kind,
                    job.state,
                    spec,
                    status,
                    job.created_at,
                    job.updated_at
                ],
            )
            .map(|_| ())
            .map_err(self.err())
    }

    fn job(&self, id: &str) -> Result<Option<JobRecord>> {
        Ok(self.jobs_where("id = ?1", &[&id], 1)?.pop())
    }

    fn jobs(&self, model: Option<&str>, limit: usize) -> Result<Vec<JobRecord>> {
        match model {
            Some(m) => self.jobs_where("model = ?1", &[&m], limit),
            None => self.jobs_where("1 = 1", &[], limit),
        }
    }
}

impl SqliteStore {
    fn jobs_where(
        &self,
        clause: &str,
        args: &[&dyn rusqlite::ToSql],
        limit: usize,
    ) -> Result<Vec<JobRecord>> {
        let sql = format!(
            "SELECT id, model, kind, state, spec, status, created_at, updated_at FROM jobs \
             WHERE {clause} ORDER BY created_at DESC, id DESC LIMIT {limit}"
        );
        let mut st = self.conn.prepare_cached(&sql).map_err(self.err())?;
        let rows = st
            .query_map(args, |r| {
                let status: Option<String> = r.get(5)?;
                Ok(JobRecord {
                    id: r.get(0)?,
                    model: r.get(1)?,
                    kind: r.get(2)?,
                    state: r.get(3)?,
                    spec: json_col(r, 4)?,
                    status: status.and_then(|s| serde_json::from_str(&s).ok()),
                    created_at: r.get(6)?,
                    updated_at: r.get(7)?,
                })
            })
            .map_err(self.err())?;
        rows.collect::<rusqlite::Result<Vec<_>>>()
            .map_err(self.err())
    }
}
