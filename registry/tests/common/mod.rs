//! Test fixtures: checkpoint folders in `collab train`'s layout and `collab evaluate`
//! results in the `collab.evaluation.v1` schema.
#![allow(dead_code)]

use collab_registry::{parse_evaluation, NewEvaluation};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

pub fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

/// A checkpoint folder: weights `weights`, lineage naming `dataset@1` and optionally the
/// parent weights' sha256.
pub fn checkpoint(dir: &Path, weights: &[u8], parent_sha: Option<&str>) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("model.safetensors"), weights).unwrap();
    let sha = sha256_hex(weights);
    std::fs::write(
        dir.join("model.sha256"),
        format!("{sha}  model.safetensors\n"),
    )
    .unwrap();
    std::fs::write(
        dir.join("config.json"),
        r#"{"policy": "vla-flow", "format": "collab.vla.v1"}"#,
    )
    .unwrap();
    std::fs::write(dir.join("normalization.json"), "{}").unwrap();
    let lineage = json!({
        "format": "collab.lineage.v1", "model": "vla-flow", "steps": 100,
        "dataset": {"dir": "/nonexistent/ds", "version": 1, "commit": {"sha256": "00"}},
        "parent": parent_sha.map(|s| json!({"path": "/x", "sha256": s})),
        "config": {"steps": 100, "batch": 8}, "selection": {"actor": "expert"},
        "loss_curve": [{"step": 10, "loss": 1.0}, {"step": 100, "loss": 0.5}],
    });
    std::fs::write(dir.join("lineage.json"), lineage.to_string()).unwrap();
    dir.to_path_buf()
}

/// Results JSON: `per_task` episodes of each task, success as `success(task, i)` says.
pub fn results_json(
    tasks: &[&str],
    per_task: usize,
    seed_set: &str,
    mode: &str,
    weights_sha: &str,
    success: impl Fn(&str, usize) -> bool,
) -> Value {
    let mut episodes = Vec::new();
    for t in tasks {
        for i in 0..per_task {
            episodes.push(json!({
                "index": episodes.len(), "task": t, "variant": i, "seed": 1_000_000_007u64 * (i as u64 + 1),
                "success": success(t, i), "steps": 100, "expert_steps": 0, "policy_steps": 100,
            }));
        }
    }
    json!({
        "schema": "collab.evaluation.v1",
        "config": {"suite": "MT10", "tasks": tasks, "seed_set": seed_set, "mode": mode,
                   "episodes_per_task": per_task, "expert": null, "suite_fingerprint": format!("fp-{seed_set}"),
                   "checkpoint": {"path": "/x", "model_sha256": weights_sha}},
        "summary": {"episodes": episodes.len()},
        "episodes": episodes,
    })
}

pub fn evaluation(v: &Value) -> NewEvaluation {
    parse_evaluation(&v.to_string(), "results.json", "tester").unwrap()
}

pub mod postgres;

use collab_registry::{Registry, Store};
use std::sync::Arc;

/// Which store a test runs on: SQLite in the registry folder, or a fresh database on the
/// tests' private PostgreSQL server (`postgres.rs`).
pub struct Backend {
    url: Option<String>,
    pub server: Option<Arc<postgres::PgServer>>,
}

impl Backend {
    pub fn sqlite() -> Self {
        Backend {
            url: None,
            server: None,
        }
    }

    /// A fresh database for test `name`, or None (the test skips) without PostgreSQL.
    pub fn postgres(name: &str) -> Option<Self> {
        let server = postgres::PgServer::shared()?;
        Some(Backend {
            url: Some(server.database(name)),
            server: Some(server),
        })
    }

    /// The database URL (None: SQLite).
    pub fn database(&self) -> Option<&str> {
        self.url.as_deref()
    }

    pub fn is_postgres(&self) -> bool {
        self.url.is_some()
    }

    /// `Registry::create` on this store.
    pub fn create(&self, dir: impl AsRef<Path>) -> Registry {
        Registry::create_with_database(dir, self.database()).unwrap()
    }

    /// `Registry::open` on this store.
    pub fn open(&self, dir: impl AsRef<Path>) -> collab_registry::Result<Registry> {
        Registry::open_with_database(dir, self.database())
    }

    /// A second, independent handle on the store of the registry at `dir`.
    pub fn store(&self, dir: &Path) -> Box<dyn Store> {
        match self.database() {
            None => Box::new(
                collab_registry::SqliteStore::open(&dir.join("registry.db"), false).unwrap(),
            ),
            Some(url) => Box::new(collab_registry::PostgresStore::open(url, false).unwrap()),
        }
    }

    /// `psql -c SQL` on this backend's database (PostgreSQL only).
    pub fn psql(&self, sql: &str) -> String {
        let server = self.server.as_ref().expect("a PostgreSQL backend");
        server.psql(self.url.as_deref().unwrap(), sql)
    }
}
