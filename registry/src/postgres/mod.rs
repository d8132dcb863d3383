//! `PostgresStore`: the `Store` on a PostgreSQL server, chosen by a database URL
//! (`postgres://user[:password]@host[:port]/db`, or `postgresql://`), for a registry that
//! several services and command lines share. Artifacts stay in the registry folder.
//!
//! Why the synchronous `postgres` crate rather than sqlx: the `Store` trait is synchronous and
//! its callers are plain threads or tokio's `spawn_blocking`. `postgres` is tokio-postgres
//! driven by a private current-thread runtime per connection, so each call is one plain
//! blocking call: no runtime of ours to start or pass in, no pool (one connection per
//! `Registry`, as SQLite has one per handle), and no build-time database for sqlx's checked
//! queries. Its one hazard is that its `block_on` panics on a thread that drives a tokio
//! runtime; every call here therefore runs inside `tokio::task::block_in_place` when the
//! caller is on a multi-thread runtime (a no-op on `spawn_blocking` threads and outside any
//! runtime), so even a call from an async task is correct, only slower. On a current-thread
//! runtime's own thread there is no such way out: call it from `spawn_blocking` there.
//!
//! Schema: `m1..m4*.sql` beside this file are the same schema as `../sqlite/m*.sql` (tables,
//! columns, keys, checks, indexes, append-only triggers), written in PostgreSQL's dialect.
//! They are applied in order, each in its own transaction together with its row in
//! `registry_migrations` (the version table), under an advisory lock, so services that start
//! together migrate once. A database whose version is newer than this build's is refused
//! before anything is written to it.
//!
//! Transactions: every write is one transaction at READ COMMITTED (set explicitly, whatever
//! the server's default) with explicit locks where a read decides the write:
//! - registering takes the model's row `FOR UPDATE` before numbering the version (two
//!   registrations of one model get consecutive numbers);
//! - `move_alias` takes the model's row `FOR UPDATE`, compares the holder (and the newest
//!   audit seq) and only if unchanged writes the decision, the alias and the audit entry,
//!   whose `seq` is taken under `LOCK TABLE alias_events IN EXCLUSIVE MODE` (readers are not
//!   blocked), so the log stays gapless across models;
//! - scheduler states save by a conditional `UPDATE ... WHERE revision = $n` (the first by
//!   `INSERT ... ON CONFLICT DO NOTHING`): compare-and-swap in one statement.
//!
//! A serialization failure or a deadlock (which a server's settings could still cause)
//! reruns the whole transaction, at most `RETRIES` times. A connection that dropped (a server
//! restart) is opened again on the next call. Text is ordered with `COLLATE "C"`, byte order,
//! as SQLite orders it, whatever the database's collation.

use crate::error::{RegistryError, Result};
use crate::model_ref::Selector;
use crate::records::{
    AliasEvent, AliasMove, Artifact, ArtifactFile, DatasetPin, Decision, DecisionDraft,
    EpisodeOutcome, EvalStatus, Evaluation, JobRecord, Model, MoveKind, NewEvaluation, NewVersion,
    Outcome, SchedulerRow, Version, VersionKey,
};
use crate::store::Store;
use collab_ingest::writer::now_rfc3339;
use postgres::config::Host;
use postgres::error::SqlState;
use postgres::types::{FromSql, ToSql};
use postgres::{Client, GenericClient, IsolationLevel, NoTls, Row, Transaction};
use serde_json::Value;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::Duration;

/// The schema, one migration per release that changed it (never edit a released one); the
/// same schema, version for version, as `crate::sqlite::migrations()`.
pub const MIGRATIONS: [(&str, &str); 4] = [
    ("m1_initial", include_str!("m1_initial.sql")),
    ("m2_append_only", include_str!("m2_append_only.sql")),
    ("m3_alias_index", include_str!("m3_alias_index.sql")),
    ("m4_scheduler", include_str!("m4_scheduler.sql")),
];

/// The schema version this build writes (the newest row of `registry_migrations`).
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// How many times a transaction that hit a serialization failure or deadlock is run.
pub const RETRIES: usize = 10;

/// How long opening a connection may take when the URL does not say (`connect_timeout`).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// `pg_advisory_xact_lock` key that serialises migrations ("collabrg").
const MIGRATION_LOCK: i64 = 0x636f_6c6c_6162_7267;

const VERSION_TABLE: &str = "CREATE TABLE IF NOT EXISTS registry_migrations (
    version     BIGINT PRIMARY KEY,
    name        TEXT NOT NULL,
    applied_at  TEXT NOT NULL
)";

const VERSION_COLUMNS: &str =
    "m.name, v.version, v.artifact_sha256, v.uri, v.size, v.weights_sha256, \
     v.policy, pm.name, p.version, v.dataset_dir, v.dataset_version, v.dataset_commit_sha256, \
     v.training_config, v.metrics, v.created_at, v.created_by, v.id";
const VERSION_FROM: &str = "versions v JOIN models m ON m.id = v.model_id \
     LEFT JOIN versions p ON p.id = v.parent_id LEFT JOIN models pm ON pm.id = p.model_id";

type Params<'a> = [&'a (dyn ToSql + Sync)];

/// Whether `database` names a PostgreSQL server (`postgres://` or `postgresql://`).
pub fn is_postgres_url(database: &str) -> bool {
    database.starts_with("postgres://") || database.starts_with("postgresql://")
}

/// The URL with its password (if any) replaced by `***`: what error messages may show.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.split('?').next().unwrap_or(url).to_string();
    };
    let end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(end);
    let tail = tail.split('?').next().unwrap_or("");
    match authority.rsplit_once('@') {
        Some((userinfo, host)) => {
            let user = userinfo.split(':').next().unwrap_or("");
            let hidden = if userinfo.contains(':') { ":***" } else { "" };
            format!("{scheme}://{user}{hidden}@{host}{tail}")
        }
        None => format!("{scheme}://{authority}{tail}"),
    }
}

/// `postgres://user@host:port/db` of a parsed configuration (never the password).
pub fn describe(config: &postgres::Config) -> String {
    let user = config.get_user().unwrap_or("(default user)");
    let ports = config.get_ports();
    let hosts: Vec<String> = config
        .get_hosts()
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let port = ports.get(i).or(ports.first()).copied().unwrap_or(5432);
            match h {
                Host::Tcp(name) => format!("{name}:{port}"),
                Host::Unix(dir) => format!("{}:{port}", dir.display()),
            }
        })
        .collect();
    let hosts = if hosts.is_empty() {
        "localhost:5432".to_string()
    } else {
        hosts.join(",")
    };
    let db = config.get_dbname().unwrap_or(user);
    format!("postgres://{user}@{hosts}/{db}")
}

/// `postgres::Error` -> `RegistryError::Postgres` naming the server and database.
fn pg(target: &str) -> impl Fn(postgres::Error) -> RegistryError + '_ {
    move |error| RegistryError::Postgres {
        target: target.to_string(),
        error,
    }
}

fn retryable(e: &postgres::Error) -> bool {
    matches!(
        e.code(),
        Some(c) if *c == SqlState::T_R_SERIALIZATION_FAILURE || *c == SqlState::T_R_DEADLOCK_DETECTED
    )
}

/// Runs `f` where the synchronous client may block: outside the caller's tokio runtime, if
/// the caller is on a multi-thread one (see the module comment).
fn outside_runtime<T>(f: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current() {
        Ok(h) if h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(f)
        }
        _ => f(),
    }
}

pub struct PostgresStore {
    /// None until the first call, and after the connection dropped.
    client: RefCell<Option<Client>>,
    config: postgres::Config,
    target: String,
}

impl PostgresStore {
    /// Connects to `url` and checks (creating or migrating when needed) the schema. Opening
    /// without `create` a database that holds no registry is `NoRegistry` and writes nothing;
    /// one of a newer schema is `SchemaTooNew`, also untouched.
    pub fn open(url: &str, create: bool) -> Result<Self> {
        let mut config: postgres::Config =
            url.parse().map_err(|error| RegistryError::Postgres {
                target: redact(url),
                error,
            })?;
        if config.get_connect_timeout().is_none() {
            config.connect_timeout(CONNECT_TIMEOUT);
        }
        let store = PostgresStore {
            client: RefCell::new(None),
            target: describe(&config),
            config,
        };
        store.with(|c, t| match schema_version(c, t)? {
            Some(found) if found > SCHEMA_VERSION => Err(RegistryError::SchemaTooNew {
                path: t.into(),
                found,
                supported: SCHEMA_VERSION,
            }),
            Some(SCHEMA_VERSION) => Ok(()),
            None if !create => Err(RegistryError::NoRegistry(t.into())),
            _ => migrate(c, t, SCHEMA_VERSION).map(|_| ()),
        })?;
        Ok(store)
    }

    /// `postgres://user@host:port/db`: the server and database, as errors name them.
    pub fn target(&self) -> &str {
        &self.target
    }

    /// Runs `f` on the connection (opened first if there is none or it dropped).
    fn with<T>(&self, f: impl FnOnce(&mut Client, &str) -> Result<T>) -> Result<T> {
        outside_runtime(|| {
            let mut slot = self.client.borrow_mut();
            let usable = matches!(slot.as_ref(), Some(c) if !c.is_closed());
            if !usable {
                *slot = None;
                *slot = Some(self.config.connect(NoTls).map_err(pg(&self.target))?);
            }
            f(slot.as_mut().expect("connected above"), &self.target)
        })
    }

    /// Runs `f` in one READ COMMITTED transaction, committed if it returns `Ok`; reruns it
    /// after a serialization failure or deadlock (at most `RETRIES` times).
    fn write<T>(&self, mut f: impl FnMut(&mut Transaction<'_>, &str) -> Result<T>) -> Result<T> {
        self.with(|c, t| {
            let mut attempt = 0;
            loop {
                attempt += 1;
                let once = (|| {
                    let mut tx = c
                        .build_transaction()
                        .isolation_level(IsolationLevel::ReadCommitted)
                        .start()
                        .map_err(pg(t))?;
                    let v = f(&mut tx, t)?;
                    tx.commit().map_err(pg(t))?;
                    Ok(v)
                })();
                match once {
                    Err(RegistryError::Postgres { error, .. })
                        if attempt < RETRIES && retryable(&error) => {}
                    other => return other,
                }
            }
        })
    }
}

impl Drop for PostgresStore {
    fn drop(&mut self) {
        // Closing the connection blocks on its runtime too.
        if let Some(c) = self.client.get_mut().take() {
            outside_runtime(move || drop(c));
        }
    }
}

/// The newest applied migration, or None when the database has no version table.
fn schema_version(c: &mut impl GenericClient, t: &str) -> Result<Option<i64>> {
    let exists: bool = get(
        &c.query_one("SELECT to_regclass('registry_migrations') IS NOT NULL", &[])
            .map_err(pg(t))?,
        0,
        t,
    )?;
    if !exists {
        return Ok(None);
    }
    let row = c
        .query_one(
            "SELECT COALESCE(MAX(version), 0)::BIGINT FROM registry_migrations",
            &[],
        )
        .map_err(pg(t))?;
    Ok(Some(get(&row, 0, t)?))
}

/// Applies the migrations up to version `up_to` (for tests: an older schema), each in its own
/// transaction under an advisory lock; returns the version the database is at.
pub fn migrate(client: &mut Client, target: &str, up_to: i64) -> Result<i64> {
    let db = pg(target);
    let mut at = 0;
    for (i, (name, sql)) in MIGRATIONS.iter().enumerate() {
        let version = i as i64 + 1;
        if version > up_to {
            break;
        }
        let mut tx = client.transaction().map_err(&db)?;
        tx.batch_execute(&format!("SELECT pg_advisory_xact_lock({MIGRATION_LOCK})"))
            .map_err(&db)?;
        tx.batch_execute(VERSION_TABLE).map_err(&db)?;
        let found: i64 = get(
            &tx.query_one(
                "SELECT COALESCE(MAX(version), 0)::BIGINT FROM registry_migrations",
                &[],
            )
            .map_err(&db)?,
            0,
            target,
        )?;
        if found > SCHEMA_VERSION {
            // A newer build migrated it meanwhile.
            return Err(RegistryError::SchemaTooNew {
                path: target.into(),
                found,
                supported: SCHEMA_VERSION,
            });
        }
        at = found;
        if found >= version {
            continue; // another process applied it first (the dropped transaction wrote nothing)
        }
        tx.batch_execute(sql)
            .map_err(|e| RegistryError::Migration {
                path: target.into(),
                reason: format!(
                    "{name}: {}",
                    e.as_db_error()
                        .map_or_else(|| e.to_string(), |d| d.message().to_string())
                ),
            })?;
        tx.execute(
            "INSERT INTO registry_migrations (version, name, applied_at) VALUES ($1, $2, $3)",
            &[&version, name, &now_rfc3339()],
        )
        .map_err(&db)?;
        tx.commit().map_err(&db)?;
        at = version;
    }
    Ok(at)
}

fn get<'a, T: FromSql<'a>>(r: &'a Row, i: usize, t: &str) -> Result<T> {
    r.try_get(i).map_err(pg(t))
}

fn json<T: serde::de::DeserializeOwned>(r: &Row, i: usize, t: &str, what: &str) -> Result<T> {
    let s: String = get(r, i, t)?;
    serde_json::from_str(&s).map_err(|source| RegistryError::Json {
        context: format!("{t}: {what}"),
        source,
    })
}

fn to_json<T: serde::Serialize>(v: &T, what: &str) -> Result<String> {
    serde_json::to_string(v).map_err(|source| RegistryError::Json {
        context: what.into(),
        source,
    })
}

fn model_id(c: &mut impl GenericClient, t: &str, name: &str) -> Result<i64> {
    let row = c
        .query_opt("SELECT id FROM models WHERE name = $1", &[&name])
        .map_err(pg(t))?
        .ok_or_else(|| RegistryError::UnknownModel(name.into()))?;
    get(&row, 0, t)
}

fn aliases_of(c: &mut impl GenericClient, t: &str, model_id: i64) -> Result<BTreeMap<String, i64>> {
    c.query(
        "SELECT a.name, v.version FROM aliases a JOIN versions v ON v.id = a.version_id \
         WHERE a.model_id = $1 ORDER BY a.name COLLATE \"C\"",
        &[&model_id],
    )
    .map_err(pg(t))?
    .iter()
    .map(|r| Ok((get(r, 0, t)?, get(r, 1, t)?)))
    .collect()
}

fn version_aliases(c: &mut impl GenericClient, t: &str, version_id: i64) -> Result<Vec<String>> {
    c.query(
        "SELECT name FROM aliases WHERE version_id = $1 ORDER BY name COLLATE \"C\"",
        &[&version_id],
    )
    .map_err(pg(t))?
    .iter()
    .map(|r| get(r, 0, t))
    .collect()
}

fn count_versions(c: &mut impl GenericClient, t: &str, model_id: i64) -> Result<i64> {
    get(
        &c.query_one(
            "SELECT COUNT(*) FROM versions WHERE model_id = $1",
            &[&model_id],
        )
        .map_err(pg(t))?,
        0,
        t,
    )
}

fn version_from_row(r: &Row, t: &str) -> Result<(Version, i64)> {
    let parent = match (
        get::<Option<String>>(r, 7, t)?,
        get::<Option<i64>>(r, 8, t)?,
    ) {
        (Some(model), Some(version)) => Some(VersionKey { model, version }),
        _ => None,
    };
    let dataset = match get::<Option<String>>(r, 9, t)? {
        Some(dir) => Some(DatasetPin {
            dir,
            version: get::<Option<i64>>(r, 10, t)?.map(|v| v as u64),
            commit_sha256: get(r, 11, t)?,
        }),
        None => None,
    };
    Ok((
        Version {
            model: get(r, 0, t)?,
            version: get(r, 1, t)?,
            artifact_sha256: get(r, 2, t)?,
            uri: get(r, 3, t)?,
            size: get::<i64>(r, 4, t)? as u64,
            weights_sha256: get(r, 5, t)?,
            policy: get(r, 6, t)?,
            parent,
            dataset,
            training_config: json(r, 12, t, "training config")?,
            metrics: json(r, 13, t, "metrics")?,
            created_at: get(r, 14, t)?,
            created_by: get(r, 15, t)?,
            aliases: Vec::new(),
        },
        get(r, 16, t)?,
    ))
}

fn version_row(
    c: &mut impl GenericClient,
    t: &str,
    model: &str,
    selector: &Selector,
) -> Result<(Version, i64)> {
    let found = match selector {
        Selector::Latest => c.query_opt(
            &format!(
                "SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE m.name = $1 \
                 ORDER BY v.version DESC LIMIT 1"
            ),
            &[&model],
        ),
        Selector::Version(n) => c.query_opt(
            &format!(
                "SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE m.name = $1 AND v.version = $2"
            ),
            &[&model, n],
        ),
        Selector::Alias(a) => c.query_opt(
            &format!(
                "SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} JOIN aliases a ON a.version_id = v.id \
                 WHERE m.name = $1 AND a.model_id = m.id AND a.name = $2"
            ),
            &[&model, a],
        ),
    }
    .map_err(pg(t))?;
    match found {
        Some(row) => {
            let (mut v, id) = version_from_row(&row, t)?;
            v.aliases = version_aliases(c, t, id)?;
            Ok((v, id))
        }
        None => Err(not_found(c, t, model, selector)),
    }
}

fn version_id(c: &mut impl GenericClient, t: &str, key: &VersionKey) -> Result<i64> {
    version_row(c, t, &key.model, &Selector::Version(key.version)).map(|(_, id)| id)
}

fn not_found(
    c: &mut impl GenericClient,
    t: &str,
    model: &str,
    selector: &Selector,
) -> RegistryError {
    let id = match model_id(c, t, model) {
        Ok(id) => id,
        Err(e) => return e,
    };
    match selector {
        Selector::Alias(a) => RegistryError::UnknownAlias {
            model: model.into(),
            alias: a.clone(),
            known: aliases_of(c, t, id)
                .map(|m| m.into_keys().collect())
                .unwrap_or_default(),
        },
        Selector::Version(n) => RegistryError::UnknownVersion {
            model: model.into(),
            version: *n,
            count: count_versions(c, t, id).unwrap_or(0),
        },
        Selector::Latest => RegistryError::UnknownVersion {
            model: model.into(),
            version: 1,
            count: 0,
        },
    }
}

fn model_from_row(
    c: &mut impl GenericClient,
    t: &str,
    name: String,
    id: i64,
    at: String,
    by: String,
) -> Result<Model> {
    Ok(Model {
        name,
        created_at: at,
        created_by: by,
        versions: count_versions(c, t, id)?,
        aliases: aliases_of(c, t, id)?,
    })
}

fn episodes_of(
    c: &mut impl GenericClient,
    t: &str,
    evaluation_id: i64,
) -> Result<Vec<EpisodeOutcome>> {
    c.query(
        "SELECT task, variant, seed, success, steps, expert_steps FROM evaluation_episodes \
         WHERE evaluation_id = $1 ORDER BY task COLLATE \"C\", variant, seed COLLATE \"C\"",
        &[&evaluation_id],
    )
    .map_err(pg(t))?
    .iter()
    .map(|r| {
        Ok(EpisodeOutcome {
            task: get(r, 0, t)?,
            variant: get(r, 1, t)?,
            seed: get(r, 2, t)?,
            success: get(r, 3, t)?,
            steps: get(r, 4, t)?,
            expert_steps: get(r, 5, t)?,
        })
    })
    .collect()
}

fn decisions_where(
    c: &mut impl GenericClient,
    t: &str,
    clause: &str,
    arg: i64,
) -> Result<Vec<Decision>> {
    let sql = format!(
        "SELECT d.id, m.name, c.version, i.version, d.alias, d.outcome, d.reasons, d.evidence, \
         d.created_at, d.created_by FROM decisions d JOIN models m ON m.id = d.model_id \
         JOIN versions c ON c.id = d.candidate_id LEFT JOIN versions i ON i.id = d.incumbent_id \
         WHERE {clause} ORDER BY d.id"
    );
    c.query(&sql, &[&arg])
        .map_err(pg(t))?
        .iter()
        .map(|r| {
            Ok(Decision {
                id: get(r, 0, t)?,
                model: get(r, 1, t)?,
                candidate: get(r, 2, t)?,
                incumbent: get(r, 3, t)?,
                alias: get(r, 4, t)?,
                outcome: Outcome::parse(&get::<String>(r, 5, t)?).unwrap_or(Outcome::Refused),
                reasons: json(r, 6, t, "decision reasons")?,
                evidence: json(r, 7, t, "decision evidence")?,
                created_at: get(r, 8, t)?,
                created_by: get(r, 9, t)?,
            })
        })
        .collect()
}

fn events_where(
    c: &mut impl GenericClient,
    t: &str,
    clause: &str,
    args: &Params<'_>,
) -> Result<Vec<AliasEvent>> {
    let sql = format!(
        "SELECT e.seq, m.name, e.alias, f.version, t.version, e.kind, e.who, e.why, e.at, e.decision_id \
         FROM alias_events e JOIN models m ON m.id = e.model_id \
         LEFT JOIN versions f ON f.id = e.from_version_id JOIN versions t ON t.id = e.to_version_id \
         WHERE {clause} ORDER BY e.seq"
    );
    c.query(&sql, args)
        .map_err(pg(t))?
        .iter()
        .map(|r| {
            Ok(AliasEvent {
                seq: get(r, 0, t)?,
                model: get(r, 1, t)?,
                alias: get(r, 2, t)?,
                from: get(r, 3, t)?,
                to: get(r, 4, t)?,
                kind: MoveKind::parse(&get::<String>(r, 5, t)?).unwrap_or(MoveKind::Force),
                who: get(r, 6, t)?,
                why: get(r, 7, t)?,
                at: get(r, 8, t)?,
                decision: get(r, 9, t)?,
            })
        })
        .collect()
}

fn jobs_where(
    c: &mut impl GenericClient,
    t: &str,
    clause: &str,
    args: &Params<'_>,
    limit: usize,
) -> Result<Vec<JobRecord>> {
    let limit = i64::try_from(limit).unwrap_or(i64::MAX);
    let sql = format!(
        "SELECT id, model, kind, state, spec, status, created_at, updated_at FROM jobs \
         WHERE {clause} ORDER BY created_at COLLATE \"C\" DESC, id COLLATE \"C\" DESC LIMIT {limit}"
    );
    c.query(&sql, args)
        .map_err(pg(t))?
        .iter()
        .map(|r| {
            let status: Option<String> = get(r, 5, t)?;
            Ok(JobRecord {
                id: get(r, 0, t)?,
                model: get(r, 1, t)?,
                kind: get(r, 2, t)?,
                state: get(r, 3, t)?,
                spec: json(r, 4, t, "job spec")?,
                status: status.and_then(|s| serde_json::from_str(&s).ok()),
                created_at: get(r, 6, t)?,
                updated_at: get(r, 7, t)?,
            })
        })
        .collect()
}

/// Inserts a decision inside the caller's transaction; returns its id.
fn insert_decision_tx(
    tx: &mut Transaction<'_>,
    t: &str,
    model_id: i64,
    candidate_id: i64,
    incumbent_id: Option<i64>,
    d: &DecisionDraft,
    at: &str,
) -> Result<i64> {
    let reasons = to_json(&d.reasons, "decision reasons")?;
    let evidence = to_json(&d.evidence, "decision evidence")?;
    let row = tx
        .query_one(
            "INSERT INTO decisions (model_id, candidate_id, incumbent_id, alias, outcome, reasons, \
             evidence, created_at, created_by) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) RETURNING id",
            &[
                &model_id,
                &candidate_id,
                &incumbent_id,
                &d.alias,
                &d.outcome.as_str(),
                &reasons,
                &evidence,
                &at,
                &d.created_by,
            ],
        )
        .map_err(pg(t))?;
    get(&row, 0, t)
}

impl Store for PostgresStore {
    fn models(&self) -> Result<Vec<Model>> {
        self.with(|c, t| {
            let rows = c
                .query(
                    "SELECT name, id, created_at, created_by FROM models ORDER BY name COLLATE \"C\"",
                    &[],
                )
                .map_err(pg(t))?;
            rows.iter()
                .map(|r| {
                    model_from_row(c, t, get(r, 0, t)?, get(r, 1, t)?, get(r, 2, t)?, get(r, 3, t)?)
                })
                .collect()
        })
    }

    fn model(&self, name: &str) -> Result<Model> {
        self.with(|c, t| {
            let r = c
                .query_opt(
                    "SELECT id, created_at, created_by FROM models WHERE name = $1",
                    &[&name],
                )
                .map_err(pg(t))?
                .ok_or_else(|| RegistryError::UnknownModel(name.into()))?;
            model_from_row(
                c,
                t,
                name.into(),
                get(&r, 0, t)?,
                get(&r, 1, t)?,
                get(&r, 2, t)?,
            )
        })
    }

    fn versions(&self, model: &str) -> Result<Vec<Version>> {
        self.with(|c, t| {
            let id = model_id(c, t, model)?;
            let rows = c
                .query(
                    &format!(
                        "SELECT {VERSION_COLUMNS} FROM {VERSION_FROM} WHERE v.model_id = $1 \
                         ORDER BY v.version"
                    ),
                    &[&id],
                )
                .map_err(pg(t))?;
            let aliases = aliases_of(c, t, id)?;
            rows.iter()
                .map(|r| {
                    let (mut v, _) = version_from_row(r, t)?;
                    v.aliases = aliases
                        .iter()
                        .filter(|(_, n)| **n == v.version)
                        .map(|(a, _)| a.clone())
                        .collect();
                    Ok(v)
                })
                .collect()
        })
    }

    fn version(&self, model: &str, selector: &Selector) -> Result<Version> {
        self.with(|c, t| version_row(c, t, model, selector).map(|(v, _)| v))
    }

    fn version_lineage(&self, key: &VersionKey) -> Result<Value> {
        self.with(|c, t| {
            let id = version_id(c, t, key)?;
            let row = c
                .query_one("SELECT lineage FROM versions WHERE id = $1", &[&id])
                .map_err(pg(t))?;
            json(&row, 0, t, "lineage")
        })
    }

    fn versions_with_weights(&self, weights_sha256: &str) -> Result<Vec<VersionKey>> {
        self.with(|c, t| {
            c.query(
                "SELECT m.name, v.version FROM versions v JOIN models m ON m.id = v.model_id \
                 WHERE v.weights_sha256 = $1 ORDER BY v.id",
                &[&weights_sha256],
            )
            .map_err(pg(t))?
            .iter()
            .map(|r| {
                Ok(VersionKey {
                    model: get(r, 0, t)?,
                    version: get(r, 1, t)?,
                })
            })
            .collect()
        })
    }

    fn artifact(&self, sha256: &str) -> Result<Option<Artifact>> {
        self.with(|c, t| {
            let Some(r) = c
                .query_opt(
                    "SELECT size, files FROM artifacts WHERE sha256 = $1",
                    &[&sha256],
                )
                .map_err(pg(t))?
            else {
                return Ok(None);
            };
            Ok(Some(Artifact {
                sha256: sha256.into(),
                size: get::<i64>(&r, 0, t)? as u64,
                files: json::<Vec<ArtifactFile>>(&r, 1, t, "artifact manifest")?,
            }))
        })
    }

    fn insert_version(&mut self, model: &str, new: &NewVersion) -> Result<Version> {
        let at = now_rfc3339();
        let files = to_json(&new.artifact.files, "artifact manifest")?;
        let config = to_json(&new.training_config, "training config")?;
        let metrics = to_json(&new.metrics, "metrics")?;
        let lineage = to_json(&new.lineage, "lineage")?;
        let ds = new.dataset.as_ref();
        let dataset_dir = ds.map(|d| d.dir.clone());
        let dataset_version = ds.and_then(|d| d.version).map(|v| v as i64);
        let dataset_commit = ds.and_then(|d| d.commit_sha256.clone());
        let size = new.artifact.size as i64;
        let next = self.write(|tx, t| {
            let parent_id = match &new.parent {
                Some(k) => Some(version_id(tx, t, k)?),
                None => None,
            };
            tx.execute(
                "INSERT INTO models (name, created_at, created_by) VALUES ($1, $2, $3) \
                 ON CONFLICT (name) DO NOTHING",
                &[&model, &at, &new.created_by],
            )
            .map_err(pg(t))?;
            // The model's row, locked: registrations of one model number one at a time.
            let model_id: i64 = get(
                &tx.query_one(
                    "SELECT id FROM models WHERE name = $1 FOR UPDATE",
                    &[&model],
                )
                .map_err(pg(t))?,
                0,
                t,
            )?;
            tx.execute(
                "INSERT INTO artifacts (sha256, size, files, created_at) VALUES ($1, $2, $3, $4) \
                 ON CONFLICT (sha256) DO NOTHING",
                &[&new.artifact.sha256, &size, &files, &at],
            )
            .map_err(pg(t))?;
            let next: i64 = get(
                &tx.query_one(
                    "SELECT COALESCE(MAX(version), 0) + 1 FROM versions WHERE model_id = $1",
                    &[&model_id],
                )
                .map_err(pg(t))?,
                0,
                t,
            )?;
            tx.execute(
                "INSERT INTO versions (model_id, version, artifact_sha256, uri, size, weights_sha256, \
                 policy, parent_id, dataset_dir, dataset_version, dataset_commit_sha256, \
                 training_config, metrics, lineage, created_at, created_by) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16)",
                &[
                    &model_id,
                    &next,
                    &new.artifact.sha256,
                    &new.uri,
                    &size,
                    &new.weights_sha256,
                    &new.policy,
                    &parent_id,
                    &dataset_dir,
                    &dataset_version,
                    &dataset_commit,
                    &config,
                    &metrics,
                    &lineage,
                    &at,
                    &new.created_by,
                ],
            )
            .map_err(pg(t))?;
            Ok(next)
        })?;
        self.version(model, &Selector::Version(next))
    }

    fn insert_evaluation(&mut self, key: &VersionKey, ev: &NewEvaluation) -> Result<Evaluation> {
        let at = now_rfc3339();
        let summary = to_json(&ev.summary, "evaluation summary")?;
        let id = self.write(|tx, t| {
            let version_id = version_id(tx, t, key)?;
            let id: i64 = get(
                &tx.query_one(
                    "INSERT INTO evaluations (version_id, suite, seed_set, mode, expert, status, \
                     suite_fingerprint, summary, source, created_at, created_by) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) RETURNING id",
                    &[
                        &version_id,
                        &ev.suite,
                        &ev.seed_set,
                        &ev.mode,
                        &ev.expert,
                        &ev.status.as_str(),
                        &ev.suite_fingerprint,
                        &summary,
                        &ev.source,
                        &at,
                        &ev.created_by,
                    ],
                )
                .map_err(pg(t))?,
                0,
                t,
            )?;
            let ins = tx
                .prepare(
                    "INSERT INTO evaluation_episodes (evaluation_id, task, variant, seed, success, \
                     steps, expert_steps) VALUES ($1, $2, $3, $4, $5, $6, $7)",
                )
                .map_err(pg(t))?;
            for o in &ev.episodes {
                tx.execute(
                    &ins,
                    &[
                        &id,
                        &o.task,
                        &o.variant,
                        &o.seed,
                        &o.success,
                        &o.steps,
                        &o.expert_steps,
                    ],
                )
                .map_err(pg(t))?;
            }
            Ok(id)
        })?;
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
        self.with(|c, t| {
            let version_id = version_id(c, t, key)?;
            let rows = c
                .query(
                    "SELECT id, suite, seed_set, mode, expert, status, suite_fingerprint, summary, \
                     source, created_at, created_by FROM evaluations WHERE version_id = $1 ORDER BY id",
                    &[&version_id],
                )
                .map_err(pg(t))?;
            rows.iter()
                .map(|r| {
                    let id: i64 = get(r, 0, t)?;
                    Ok(Evaluation {
                        id,
                        model: key.model.clone(),
                        version: key.version,
                        suite: get(r, 1, t)?,
                        seed_set: get(r, 2, t)?,
                        mode: get(r, 3, t)?,
                        expert: get(r, 4, t)?,
                        status: EvalStatus::parse(&get::<String>(r, 5, t)?)
                            .unwrap_or(EvalStatus::Failed),
                        suite_fingerprint: get(r, 6, t)?,
                        summary: json(r, 7, t, "evaluation summary")?,
                        episodes: episodes_of(c, t, id)?,
                        source: get(r, 8, t)?,
                        created_at: get(r, 9, t)?,
                        created_by: get(r, 10, t)?,
                    })
                })
                .collect()
        })
    }

    fn insert_decision(&mut self, d: &DecisionDraft) -> Result<Decision> {
        let at = now_rfc3339();
        let id = self.write(|tx, t| {
            let model_id = model_id(tx, t, &d.model)?;
            let key = |version| VersionKey {
                model: d.model.clone(),
                version,
            };
            let candidate_id = version_id(tx, t, &key(d.candidate))?;
            let incumbent_id = match d.incumbent {
                Some(v) => Some(version_id(tx, t, &key(v))?),
                None => None,
            };
            insert_decision_tx(tx, t, model_id, candidate_id, incumbent_id, d, &at)
        })?;
        self.decision(id)
    }

    fn decision(&self, id: i64) -> Result<Decision> {
        self.with(|c, t| decisions_where(c, t, "d.id = $1", id))?
            .pop()
            .ok_or(RegistryError::UnknownDecision(id))
    }

    fn decisions(&self, model: &str) -> Result<Vec<Decision>> {
        self.with(|c, t| {
            let id = model_id(c, t, model)?;
            decisions_where(c, t, "d.model_id = $1", id)
        })
    }

    fn move_alias(
        &mut self,
        mv: &AliasMove,
        decision: Option<&DecisionDraft>,
    ) -> Result<Option<(Option<Decision>, AliasEvent)>> {
        let at = now_rfc3339();
        let moved = self.write(|tx, t| {
            // The model's row, locked: moves of one model's aliases compare and write one at a
            // time.
            let model_id: i64 = match tx
                .query_opt(
                    "SELECT id FROM models WHERE name = $1 FOR UPDATE",
                    &[&mv.model],
                )
                .map_err(pg(t))?
            {
                Some(r) => get(&r, 0, t)?,
                None => return Err(RegistryError::UnknownModel(mv.model.clone())),
            };
            let key = |version| VersionKey {
                model: mv.model.clone(),
                version,
            };
            let to_id = version_id(tx, t, &key(mv.to))?;
            let incumbent_id = match decision.and_then(|d| d.incumbent) {
                Some(v) => Some(version_id(tx, t, &key(v))?),
                None => None,
            };
            let current: Option<(i64, i64)> = match tx
                .query_opt(
                    "SELECT a.version_id, v.version FROM aliases a JOIN versions v ON v.id = a.version_id \
                     WHERE a.model_id = $1 AND a.name = $2",
                    &[&model_id, &mv.alias],
                )
                .map_err(pg(t))?
            {
                Some(r) => Some((get(&r, 0, t)?, get(&r, 1, t)?)),
                None => None,
            };
            if current.map(|(_, n)| n) != mv.expected_from {
                return Ok(None); // someone moved it since the caller looked: nothing written
            }
            if let Some(seen) = mv.expected_last_seq {
                let last: Option<i64> = get(
                    &tx.query_one(
                        "SELECT MAX(seq) FROM alias_events WHERE model_id = $1 AND alias = $2",
                        &[&model_id, &mv.alias],
                    )
                    .map_err(pg(t))?,
                    0,
                    t,
                )?;
                if last != Some(seen) {
                    return Ok(None); // it moved and came back: the caller's history is stale
                }
            }
            let decision_id = match decision {
                Some(d) => Some(insert_decision_tx(
                    tx,
                    t,
                    model_id,
                    to_id,
                    incumbent_id,
                    d,
                    &at,
                )?),
                None => None,
            };
            tx.execute(
                "INSERT INTO aliases (model_id, name, version_id, updated_at) VALUES ($1, $2, $3, $4) \
                 ON CONFLICT (model_id, name) DO UPDATE SET version_id = EXCLUDED.version_id, \
                 updated_at = EXCLUDED.updated_at",
                &[&model_id, &mv.alias, &to_id, &at],
            )
            .map_err(pg(t))?;
            // One writer of the audit log at a time (readers go on): seq is gapless.
            tx.batch_execute("LOCK TABLE alias_events IN EXCLUSIVE MODE")
                .map_err(pg(t))?;
            let from_id = current.map(|(id, _)| id);
            let seq: i64 = get(
                &tx.query_one(
                    "INSERT INTO alias_events (seq, model_id, alias, from_version_id, to_version_id, \
                     kind, who, why, at, decision_id) VALUES \
                     ((SELECT COALESCE(MAX(seq), 0) + 1 FROM alias_events), $1, $2, $3, $4, $5, $6, \
                     $7, $8, $9) RETURNING seq",
                    &[
                        &model_id,
                        &mv.alias,
                        &from_id,
                        &to_id,
                        &mv.kind.as_str(),
                        &mv.who,
                        &mv.why,
                        &at,
                        &decision_id,
                    ],
                )
                .map_err(pg(t))?,
                0,
                t,
            )?;
            Ok(Some((seq, decision_id)))
        })?;
        let Some((seq, decision_id)) = moved else {
            return Ok(None);
        };
        let event = self
            .with(|c, t| events_where(c, t, "e.seq = $1", &[&seq]))?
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
        self.with(|c, t| {
            c.execute(
                "UPDATE artifacts SET files = $2 WHERE sha256 = $1",
                &[&artifact.sha256, &files],
            )
            .map(|_| ())
            .map_err(pg(t))
        })
    }

    fn history(&self, model: &str, alias: Option<&str>) -> Result<Vec<AliasEvent>> {
        self.with(|c, t| {
            let id = model_id(c, t, model)?;
            match alias {
                Some(a) => events_where(c, t, "e.model_id = $1 AND e.alias = $2", &[&id, &a]),
                None => events_where(c, t, "e.model_id = $1", &[&id]),
            }
        })
    }

    fn audit_log(&self) -> Result<Vec<AliasEvent>> {
        self.with(|c, t| events_where(c, t, "TRUE", &[]))
    }

    fn scheduler_state(&self, model: &str) -> Result<Option<SchedulerRow>> {
        self.with(|c, t| {
            let Some(r) = c
                .query_opt(
                    "SELECT model, state, revision, updated_at FROM scheduler_states WHERE model = $1",
                    &[&model],
                )
                .map_err(pg(t))?
            else {
                return Ok(None);
            };
            Ok(Some(SchedulerRow {
                model: get(&r, 0, t)?,
                state: json(&r, 1, t, "scheduler state")?,
                revision: get(&r, 2, t)?,
                updated_at: get(&r, 3, t)?,
            }))
        })
    }

    fn save_scheduler_state(
        &mut self,
        model: &str,
        state: &Value,
        expected: Option<i64>,
    ) -> Result<Option<i64>> {
        let text = to_json(state, "scheduler state")?;
        let at = now_rfc3339();
        self.write(|tx, t| {
            // Compare-and-swap in one statement: the first save inserts unless a row exists;
            // later ones update only the revision they read (a concurrent one waits for the
            // row and then finds the revision changed).
            let row = match expected {
                None => tx.query_opt(
                    "INSERT INTO scheduler_states (model, state, revision, updated_at) \
                     VALUES ($1, $2, 1, $3) ON CONFLICT (model) DO NOTHING RETURNING revision",
                    &[&model, &text, &at],
                ),
                Some(rev) => tx.query_opt(
                    "UPDATE scheduler_states SET state = $2, revision = revision + 1, updated_at = $3 \
                     WHERE model = $1 AND revision = $4 RETURNING revision",
                    &[&model, &text, &at, &rev],
                ),
            }
            .map_err(pg(t))?;
            row.map(|r| get(&r, 0, t)).transpose()
        })
    }

    fn renew_scheduler_state(&mut self, model: &str, revision: i64) -> Result<bool> {
        let at = now_rfc3339();
        self.with(|c, t| {
            c.execute(
                "UPDATE scheduler_states SET updated_at = $2 WHERE model = $1 AND revision = $3",
                &[&model, &at, &revision],
            )
            .map(|n| n == 1)
            .map_err(pg(t))
        })
    }

    fn save_job(&mut self, job: &JobRecord) -> Result<()> {
        let spec = to_json(&job.spec, "job spec")?;
        let status = match &job.status {
            Some(s) => Some(to_json(s, "job status")?),
            None => None,
        };
        self.with(|c, t| {
            c.execute(
                "INSERT INTO jobs (id, model, kind, state, spec, status, created_at, updated_at) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (id) DO UPDATE SET \
                 state = EXCLUDED.state, spec = EXCLUDED.spec, status = EXCLUDED.status, \
                 updated_at = EXCLUDED.updated_at",
                &[
                    &job.id,
                    &job.model,
                    &job.kind,
                    &job.state,
                    &spec,
                    &status,
                    &job.created_at,
                    &job.updated_at,
                ],
            )
            .map(|_| ())
            .map_err(pg(t))
        })
    }

    fn job(&self, id: &str) -> Result<Option<JobRecord>> {
        Ok(self
            .with(|c, t| jobs_where(c, t, "id = $1", &[&id], 1))?
            .pop())
    }

    fn jobs(&self, model: Option<&str>, limit: usize) -> Result<Vec<JobRecord>> {
        self.with(|c, t| match model {
            Some(m) => jobs_where(c, t, "model = $1", &[&m], limit),
            None => jobs_where(c, t, "TRUE", &[], limit),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_told_apart_and_passwords_never_shown() {
        assert!(is_postgres_url("postgres://u@h/db") && is_postgres_url("postgresql://h/db"));
        assert!(!is_postgres_url("sqlite:///x") && !is_postgres_url("/srv/registry"));
        assert_eq!(
            redact("postgres://collab:hunter2@db.example:6543/reg?sslmode=disable"),
            "postgres://collab:***@db.example:6543/reg"
        );
        assert_eq!(redact("postgres://collab@h/reg"), "postgres://collab@h/reg");
        assert_eq!(redact("postgres://h:5432"), "postgres://h:5432");
        let c: postgres::Config = "postgres://collab:hunter2@db.example:6543/reg"
            .parse()
            .unwrap();
        assert_eq!(describe(&c), "postgres://collab@db.example:6543/reg");
        let c: postgres::Config = "postgresql://collab@localhost/reg".parse().unwrap();
        assert_eq!(describe(&c), "postgres://collab@localhost:5432/reg");
    }

    #[test]
    fn the_migrations_mirror_sqlites_one_for_one() {
        assert_eq!(SCHEMA_VERSION, crate::sqlite::SCHEMA_VERSION);
        // Every table and index SQLite's schema creates, PostgreSQL's creates too.
        let sqlite: Vec<&str> = [
            include_str!("../sqlite/m1_initial.sql"),
            include_str!("../sqlite/m2_append_only.sql"),
            include_str!("../sqlite/m3_alias_index.sql"),
            include_str!("../sqlite/m4_scheduler.sql"),
        ]
        .to_vec();
        for (i, (name, pg)) in MIGRATIONS.iter().enumerate() {
            for line in sqlite[i].lines() {
                let line = line.trim();
                for kw in ["CREATE TABLE ", "CREATE INDEX ", "CREATE TRIGGER "] {
                    if let Some(rest) = line.strip_prefix(kw) {
                        let obj = rest.split_whitespace().next().unwrap();
                        assert!(
                            pg.contains(&format!("{kw}{obj} ")),
                            "{name}: no {kw}{obj} in the PostgreSQL migration"
                        );
                    }
                }
            }
        }
    }
}
