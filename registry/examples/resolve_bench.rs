//! In-process `resolve NAME@production` on a large registry.
//!
//! ```text
//! cargo run --release -p collab-registry --example resolve_bench -- --registry DIR \
//!     [--models 100] [--versions 1000] [--moves 10000] [--iters 100000] [--artifacts 4] \
//!     [--seed 42] [--json PATH]
//! ```
//!
//! When DIR does not exist it is built first: `--artifacts` tiny checkpoint folders
//! (`model.safetensors`, `config.json`, `lineage.json`) registered through the real
//! `Registry::register` as `model-000@1..` (so their artifacts are copied in and sealed), then
//! the bulk rows in ONE transaction on `SqliteStore::connection()`: the other models, every
//! model's versions up to `--versions` (pointing at those artifacts, round robin), and
//! `--moves - 1` alias moves (`production` / `candidate`, each with its decision, audit
//! `seq` 1..N-1 contiguous). The last move goes through the real `Registry::force`, which
//! checks the bulk rows against the code that writes them (it must get seq N).
//!
//! Then it times, over random models (seeded xorshift), after a warm-up:
//! `Registry::version` (metadata only), `Store::artifact` (the manifest row),
//! `ArtifactStore::verify` (the seal check: one stat per file), `Registry::resolve` (all of
//! the above), and `Registry::open` + one resolve (what a fresh process pays besides exec);
//! then `version` and `resolve` again on a connection with `SQLITE_DBCONFIG_ENABLE_QPSG`.
//! Why: with the bundled SQLite (3.54, STAT4), the planner marks the bound parameters of
//! joins and ORDER BY queries as "re-plan on rebind", and rusqlite's statement cache calls
//! `sqlite3_clear_bindings` when a cached statement is returned, which then expires it: so
//! `prepare_cached` re-parses and re-plans the version query (and the aliases query) on
//! every call. QPSG (a stable plan) turns that off.
//! Prints a table and, last, one JSON line (also written to `--json PATH`).

use collab_registry::{ModelRef, Registry, SqliteStore};
use rusqlite::config::DbConfig;
use rusqlite::{params, OptionalExtension};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

type AnyResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;

struct Args {
    registry: PathBuf,
    models: usize,
    versions: usize,
    moves: usize,
    iters: usize,
    artifacts: usize,
    seed: u64,
    json: Option<PathBuf>,
}

fn parse_args() -> AnyResult<Args> {
    let mut a = Args {
        registry: PathBuf::new(),
        models: 100,
        versions: 1000,
        moves: 10_000,
        iters: 100_000,
        artifacts: 4,
        seed: 42,
        json: None,
    };
    let mut have_registry = false;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--registry" => {
                a.registry = val()?.into();
                have_registry = true;
            }
            "--models" => a.models = val()?.parse()?,
            "--versions" => a.versions = val()?.parse()?,
            "--moves" => a.moves = val()?.parse()?,
            "--iters" => a.iters = val()?.parse()?,
            "--artifacts" => a.artifacts = val()?.parse()?,
            "--seed" => a.seed = val()?.parse()?,
            "--json" => a.json = Some(val()?.into()),
            "-h" | "--help" => {
                println!(
                    "resolve_bench --registry DIR [--models 100] [--versions 1000] [--moves 10000] \
                     [--iters 100000] [--artifacts 4] [--seed 42] [--json PATH]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other:?} (see --help)").into()),
        }
    }
    if !have_registry {
        return Err("--registry DIR is required".into());
    }
    if a.models == 0 || a.versions < a.artifacts.max(2) || a.artifacts == 0 {
        return Err(
            "need --models >= 1, --artifacts >= 1 and --versions >= max(2, --artifacts)".into(),
        );
    }
    if a.moves < a.models {
        return Err("need --moves >= --models (every model gets a production alias)".into());
    }
    Ok(a)
}

/// xorshift64*: seeded, no dependency.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn model_name(m: usize) -> String {
    format!("model-{m:03}")
}

/// Alias and model of the audit log's `i`-th move (0-based): round robin over the models,
/// `production` on even rounds, `candidate` on odd ones.
fn move_slot(i: usize, models: usize) -> (usize, &'static str) {
    let alias = if (i / models) & 1 == 0 {
        "production"
    } else {
        "candidate"
    };
    (i % models, alias)
}

/// Writes a tiny `collab train`-like checkpoint folder.
fn write_checkpoint(dir: &Path, k: usize, rng: &mut Rng) -> AnyResult<()> {
    std::fs::create_dir_all(dir)?;
    let weights: Vec<u8> = (0..4096).map(|_| rng.next() as u8).collect();
    std::fs::write(dir.join("model.safetensors"), weights)?;
    std::fs::write(dir.join("config.json"), r#"{"policy": "vla-flow"}"#)?;
    std::fs::write(
        dir.join("lineage.json"),
        format!(r#"{{"model": "vla-flow", "steps": 1, "bench_checkpoint": {k}}}"#),
    )?;
    Ok(())
}

struct Template {
    artifact_sha256: String,
    uri: String,
    size: i64,
    weights_sha256: String,
    policy: String,
    training_config: String,
    metrics: String,
    lineage: String,
}

fn build_fixture(a: &Args, rng: &mut Rng) -> AnyResult<Value> {
    let who = "resolve-bench";
    let t0 = Instant::now();
    let scratch = tempfile::tempdir()?;
    {
        let mut reg = Registry::create(&a.registry)?;
        for k in 0..a.artifacts {
            let ck = scratch.path().join(format!("ckpt-{k}"));
            write_checkpoint(&ck, k, rng)?;
            reg.register(&model_name(0), &ck, who)?;
        }
    }
    let t_register = t0.elapsed();

    let t1 = Instant::now();
    let db = a.registry.join(collab_registry::registry::DB_FILE);
    let mut store = SqliteStore::open(&db, false)?;
    let conn = store.connection();
    let at = collab_ingest::writer::now_rfc3339();
    let tx = conn.transaction()?;
    let templates: Vec<Template> = {
        let mut s = tx.prepare(
            "SELECT v.artifact_sha256, v.uri, v.size, v.weights_sha256, v.policy, v.training_config, \
             v.metrics, v.lineage FROM versions v JOIN models m ON m.id = v.model_id \
             WHERE m.name = ?1 ORDER BY v.version",
        )?;
        let rows = s.query_map([model_name(0)], |r| {
            Ok(Template {
                artifact_sha256: r.get(0)?,
                uri: r.get(1)?,
                size: r.get(2)?,
                weights_sha256: r.get(3)?,
                policy: r.get(4)?,
                training_config: r.get(5)?,
                metrics: r.get(6)?,
                lineage: r.get(7)?,
            })
        })?;
        rows.collect::<rusqlite::Result<_>>()?
    };
    assert_eq!(
        templates.len(),
        a.artifacts,
        "the registered versions of {}",
        model_name(0)
    );

    // model_ids[m], version_ids[m][v - 1]
    let mut model_ids = Vec::with_capacity(a.models);
    let mut version_ids: Vec<Vec<i64>> = Vec::with_capacity(a.models);
    {
        let mut ins_model =
            tx.prepare("INSERT INTO models (name, created_at, created_by) VALUES (?1, ?2, ?3)")?;
        let mut ins_version = tx.prepare(
            "INSERT INTO versions (model_id, version, artifact_sha256, uri, size, weights_sha256, policy, \
             parent_id, dataset_dir, dataset_version, dataset_commit_sha256, training_config, metrics, \
             lineage, created_at, created_by) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, NULL, NULL, NULL, NULL, ?8, ?9, ?10, ?11, ?12)",
        )?;
        let mut existing = tx.prepare(
            "SELECT v.id FROM versions v JOIN models m ON m.id = v.model_id \
             WHERE m.name = ?1 ORDER BY v.version",
        )?;
        for m in 0..a.models {
            let name = model_name(m);
            let (id, mut ids): (i64, Vec<i64>) = if m == 0 {
                let id = tx.query_row("SELECT id FROM models WHERE name = ?1", [&name], |r| {
                    r.get(0)
                })?;
                let ids = existing
                    .query_map([&name], |r| r.get(0))?
                    .collect::<rusqlite::Result<_>>()?;
                (id, ids)
            } else {
                ins_model.execute(params![name, at, who])?;
                (tx.last_insert_rowid(), Vec::with_capacity(a.versions))
            };
            for v in ids.len() + 1..=a.versions {
                let t = &templates[(v - 1) % templates.len()];
                ins_version.execute(params![
                    id,
                    v as i64,
                    t.artifact_sha256,
                    t.uri,
                    t.size,
                    t.weights_sha256,
                    t.policy,
                    t.training_config,
                    t.metrics,
                    t.lineage,
                    at,
                    who
                ])?;
                ids.push(tx.last_insert_rowid());
            }
            model_ids.push(id);
            version_ids.push(ids);
        }
    }

    // The audit log: moves - 1 events in bulk (the last goes through the API below).
    let mut holder: HashMap<(usize, &'static str), usize> = HashMap::new(); // -> version (1-based)
    {
        let mut ins_decision = tx.prepare(
            "INSERT INTO decisions (model_id, candidate_id, incumbent_id, alias, outcome, reasons, \
             evidence, created_at, created_by) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        )?;
        let mut ins_event = tx.prepare(
            "INSERT INTO alias_events (seq, model_id, alias, from_version_id, to_version_id, kind, who, \
             why, at, decision_id) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        )?;
        for i in 0..a.moves - 1 {
            let (m, alias) = move_slot(i, a.models);
            let from = holder.get(&(m, alias)).copied();
            let to = loop {
                let v = 1 + rng.below(a.versions);
                if Some(v) != from {
                    break v;
                }
            };
            let from_id = from.map(|v| version_ids[m][v - 1]);
            let to_id = version_ids[m][to - 1];
            let forced = i % 10 == 9;
            let (kind, outcome, why, reasons, evidence) = if forced {
                (
                    "force",
                    "forced",
                    "bench fixture: forced move",
                    r#"["bench fixture: forced move"]"#,
                    r#"{"forced":true,"refused":true,"reason":"bench fixture: forced move"}"#,
                )
            } else {
                (
                    "promote",
                    "pass",
                    "the gate passed",
                    r#"["bench fixture"]"#,
                    r#"{"bench":true}"#,
                )
            };
            ins_decision.execute(params![
                model_ids[m],
                to_id,
                from_id,
                alias,
                outcome,
                reasons,
                evidence,
                at,
                who
            ])?;
            let decision_id = tx.last_insert_rowid();
            ins_event.execute(params![
                (i + 1) as i64,
                model_ids[m],
                alias,
                from_id,
                to_id,
                kind,
                who,
                why,
                at,
                decision_id
            ])?;
            holder.insert((m, alias), to);
        }
        let mut ins_alias = tx.prepare(
            "INSERT INTO aliases (model_id, name, version_id, updated_at) VALUES (?1, ?2, ?3, ?4)",
        )?;
        let mut held: Vec<_> = holder.iter().collect();
        held.sort();
        for (&(m, alias), &v) in held {
            ins_alias.execute(params![model_ids[m], alias, version_ids[m][v - 1], at])?;
        }
    }
    tx.commit()?;
    let bad_fk: Option<String> = conn
        .query_row("PRAGMA foreign_key_check", [], |r| r.get(0))
        .optional()?;
    if let Some(table) = bad_fk {
        return Err(format!("the bulk rows break a foreign key (table {table})").into());
    }
    conn.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))?;
    drop(store);
    let t_bulk = t1.elapsed();

    // The last move through the real API: it must see the bulk rows as its own.
    let t2 = Instant::now();
    let mut reg = Registry::open(&a.registry)?;
    let (m, alias) = move_slot(a.moves - 1, a.models);
    let from = holder.get(&(m, alias)).copied();
    let to = if from == Some(1) { 2 } else { 1 };
    let p = reg.force(
        &ModelRef::version(&model_name(m), to as i64),
        alias,
        who,
        "bench fixture: the last move, through Registry::force",
    )?;
    let ev = p.event.ok_or("force moved nothing")?;
    if ev.seq != a.moves as i64 || ev.from != from.map(|v| v as i64) || ev.to != to as i64 {
        return Err(format!(
            "Registry::force wrote seq {} ({:?} -> {}), expected seq {} ({from:?} -> {to})",
            ev.seq, ev.from, ev.to, a.moves
        )
        .into());
    }
    let t_api_move = t2.elapsed();
    Ok(json!({
        "built": true,
        "total_s": t0.elapsed().as_secs_f64(),
        "register_s": t_register.as_secs_f64(),
        "bulk_s": t_bulk.as_secs_f64(),
        "api_move_s": t_api_move.as_secs_f64(),
        "bulk_via": "one transaction on SqliteStore::connection() (prepared INSERTs)",
    }))
}

struct Stats {
    name: &'static str,
    note: &'static str,
    ns: Vec<u64>,
}

impl Stats {
    fn pct(&self, p: f64) -> f64 {
        // nearest rank on sorted samples, in µs
        let n = self.ns.len();
        let k = ((p / 100.0 * n as f64).ceil() as usize).clamp(1, n) - 1;
        self.ns[k] as f64 / 1000.0
    }
    fn to_json(&self) -> Value {
        json!({
            "n": self.ns.len(),
            "p50_us": self.pct(50.0),
            "p90_us": self.pct(90.0),
            "p99_us": self.pct(99.0),
            "p999_us": self.pct(99.9),
            "max_us": *self.ns.last().unwrap_or(&0) as f64 / 1000.0,
            "mean_us": self.ns.iter().sum::<u64>() as f64 / self.ns.len().max(1) as f64 / 1000.0,
        })
    }
}

/// Times `f` over `iters` calls after `warm` unrecorded ones.
fn time<F: FnMut() -> AnyResult<()>>(
    name: &'static str,
    note: &'static str,
    warm: usize,
    iters: usize,
    mut f: F,
) -> AnyResult<Stats> {
    for _ in 0..warm {
        f()?;
    }
    let mut ns = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        f()?;
        ns.push(t.elapsed().as_nanos() as u64);
    }
    ns.sort_unstable();
    Ok(Stats { name, note, ns })
}

fn main() -> AnyResult<()> {
    let a = parse_args()?;
    let mut rng = Rng::new(a.seed);
    let fixture = if a.registry.exists() {
        println!("using the existing registry {}", a.registry.display());
        json!({"built": false})
    } else {
        println!(
            "building {}: {} models x {} versions, {} alias moves ...",
            a.registry.display(),
            a.models,
            a.versions,
            a.moves
        );
        let f = build_fixture(&a, &mut rng)?;
        println!(
            "  built in {:.2} s (register {} checkpoints {:.3} s, bulk rows {:.2} s, one API move {:.3} s)",
            f["total_s"].as_f64().unwrap_or(0.0),
            a.artifacts,
            f["register_s"].as_f64().unwrap_or(0.0),
            f["bulk_s"].as_f64().unwrap_or(0.0),
            f["api_move_s"].as_f64().unwrap_or(0.0),
        );
        f
    };

    let reg = Registry::open(&a.registry)?;
    let models = reg.models()?;
    let refs: Vec<ModelRef> = models
        .iter()
        .filter(|m| m.aliases.contains_key("production"))
        .map(|m| format!("{}@production", m.name).parse())
        .collect::<collab_registry::Result<_>>()?;
    if refs.is_empty() {
        return Err("no model has a production alias".into());
    }
    let events = reg.store().audit_log()?.len();
    let versions: i64 = models.iter().map(|m| m.versions).sum();
    println!(
        "registry: {} models, {} versions, {} audit events; {} models with production",
        models.len(),
        versions,
        events,
        refs.len()
    );
    let artifacts: Vec<_> = {
        let mut shas: Vec<String> = Vec::new();
        for r in &refs {
            let sha = reg.version(r)?.artifact_sha256;
            if !shas.contains(&sha) {
                shas.push(sha);
            }
        }
        shas.iter()
            .map(|s| {
                reg.store()
                    .artifact(s)?
                    .ok_or("an artifact without a row".into())
            })
            .collect::<AnyResult<_>>()?
    };
    let files_per_artifact = artifacts.first().map_or(0, |x| x.files.len());

    let warm = (a.iters / 20).clamp(100, 5000);
    let pick = |rng: &mut Rng| &refs[rng.below(refs.len())];
    let mut r1 = Rng::new(a.seed ^ 1);
    let version = time(
        "version()",
        "metadata only (SQL: version row + its aliases)",
        warm,
        a.iters,
        || {
            black_box(reg.version(pick(&mut r1))?);
            Ok(())
        },
    )?;
    let mut r2 = Rng::new(a.seed ^ 2);
    let art_row = time(
        "store.artifact()",
        "the manifest row + JSON decode",
        warm,
        a.iters,
        || {
            let sha = &artifacts[r2.below(artifacts.len())].sha256;
            black_box(reg.store().artifact(sha)?);
            Ok(())
        },
    )?;
    let mut r3 = Rng::new(a.seed ^ 3);
    let verify = time(
        "artifacts.verify()",
        "the seal check alone (a stat per file)",
        warm,
        a.iters,
        || {
            reg.artifacts()
                .verify(&artifacts[r3.below(artifacts.len())], false)?;
            Ok(())
        },
    )?;
    let mut r4 = Rng::new(a.seed ^ 4);
    let resolve = time(
        "resolve()",
        "version + artifact row + seal check",
        warm,
        a.iters,
        || {
            black_box(reg.resolve(pick(&mut r4))?);
            Ok(())
        },
    )?;
    // The same two loops on a connection with SQLite's query-planner stability guarantee
    // (SQLITE_DBCONFIG_ENABLE_QPSG): the suggested fix for the re-prepare on every call
    // (see the report / `--help`), measured here through the public API only.
    let mut store = SqliteStore::open(&a.registry.join(collab_registry::registry::DB_FILE), false)?;
    store
        .connection()
        .set_db_config(DbConfig::SQLITE_DBCONFIG_ENABLE_QPSG, true)?;
    let fixed = Registry::with_store(reg.dir().to_path_buf(), Box::new(store));
    let mut r6 = Rng::new(a.seed ^ 1);
    let version_qpsg = time(
        "version() +QPSG",
        "as version(), the connection with ENABLE_QPSG",
        warm,
        a.iters,
        || {
            black_box(fixed.version(pick(&mut r6))?);
            Ok(())
        },
    )?;
    let mut r7 = Rng::new(a.seed ^ 4);
    let resolve_qpsg = time(
        "resolve() +QPSG",
        "as resolve(), the connection with ENABLE_QPSG",
        warm,
        a.iters,
        || {
            black_box(fixed.resolve(pick(&mut r7))?);
            Ok(())
        },
    )?;
    drop(fixed);
    let open_iters = (a.iters / 200).clamp(50, 500);
    let mut r5 = Rng::new(a.seed ^ 5);
    let open = time(
        "open()+resolve()",
        "a fresh Registry::open (pragmas, schema check) + one resolve",
        5,
        open_iters,
        || {
            let fresh = Registry::open(&a.registry)?;
            black_box(fresh.resolve(pick(&mut r5))?);
            Ok(())
        },
    )?;
    drop(reg);

    let all = [
        &version,
        &art_row,
        &verify,
        &resolve,
        &open,
        &version_qpsg,
        &resolve_qpsg,
    ];
    println!(
        "\n{:<20} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9}  what",
        "µs per call", "n", "p50", "p90", "p99", "p99.9", "max"
    );
    for s in all {
        println!(
            "{:<20} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}  {}",
            s.name,
            s.ns.len(),
            s.pct(50.0),
            s.pct(90.0),
            s.pct(99.0),
            s.pct(99.9),
            *s.ns.last().unwrap_or(&0) as f64 / 1000.0,
            s.note
        );
    }
    let p99 = resolve.pct(99.0);
    println!(
        "\nresolve NAME@production p99 {:.2} µs (target <= 50 µs: {}); seal check share of p50: {:.0} %",
        p99,
        if p99 <= 50.0 { "met" } else { "MISSED" },
        100.0 * verify.pct(50.0) / resolve.pct(50.0).max(1e-9)
    );
    let out = json!({
        "registry": a.registry.display().to_string(),
        "models": a.models,
        "versions_per_model": a.versions,
        "moves": a.moves,
        "registry_counts": {"models": models.len(), "versions": versions, "audit_events": events},
        "artifacts": artifacts.len(),
        "files_per_artifact": files_per_artifact,
        "iters": a.iters,
        "warmup": warm,
        "seed": a.seed,
        "fixture": fixture,
        "version": version.to_json(),
        "artifact_row": art_row.to_json(),
        "verify": verify.to_json(),
        "resolve": resolve.to_json(),
        "open_resolve": open.to_json(),
        "version_qpsg": version_qpsg.to_json(),
        "resolve_qpsg": resolve_qpsg.to_json(),
        "target_p99_us": 50.0,
        "target_met": p99 <= 50.0,
    });
    let line = serde_json::to_string(&out)?;
    if let Some(p) = &a.json {
        if let Some(d) = p.parent() {
            std::fs::create_dir_all(d)?;
        }
        std::fs::write(p, &line)?;
    }
    println!("{line}");
    Ok(())
}
