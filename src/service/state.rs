//! What every request handler shares.

use super::config::Config;
use super::maintenance::Maintenance;
use super::metrics::Metrics;
use super::scheduler::Scheduler;
use collab_registry::Registry;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

pub struct AppState {
    pub config: Config,
    pub metrics: Metrics,
    /// The registry (SQLite handle); used from blocking threads only.
    pub registry: Mutex<Option<Registry>>,
    /// One lock per dataset: uploads to one dataset ingest one at a time (the log orders
    /// them anyway; this keeps a burst from rebasing over and over).
    pub dataset_locks: Mutex<HashMap<String, Arc<Mutex<()>>>>,
    /// The flywheel's jobs and wake-up signal (its thread is started by `serve`).
    pub scheduler: Scheduler,
    /// Where each dataset stands towards its next compaction.
    pub maintenance: Maintenance,
}

pub type Shared = Arc<AppState>;

impl AppState {
    pub fn new(config: Config) -> Self {
        AppState {
            config,
            metrics: Metrics::new(),
            registry: Mutex::new(None),
            dataset_locks: Mutex::new(HashMap::new()),
            scheduler: Scheduler::default(),
            maintenance: Maintenance::default(),
        }
    }

    pub fn dataset_path(&self, name: &str) -> PathBuf {
        self.config.datasets_dir().join(name)
    }

    /// The datasets under `datasets/`, by name (their stores `NAME.collab` and dot-files left out).
    pub fn dataset_names(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.config.datasets_dir())
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.ends_with(".collab") && !n.starts_with('.'))
            .collect();
        names.sort();
        names
    }

    pub fn dataset_lock(&self, name: &str) -> Arc<Mutex<()>> {
        let mut m = self.dataset_locks.lock().unwrap_or_else(|p| p.into_inner());
        m.entry(name.into()).or_default().clone()
    }

    /// Runs `f` on the registry (opened on first use; created if missing).
    pub fn with_registry<T>(
        &self,
        f: impl FnOnce(&mut Registry) -> collab_registry::Result<T>,
    ) -> collab_registry::Result<T> {
        let mut g = self.registry.lock().unwrap_or_else(|p| p.into_inner());
        if g.is_none() {
            *g = Some(Registry::create(self.config.registry_dir())?);
        }
        f(g.as_mut().expect("opened"))
    }
}

/// Dataset names in URLs: `a-z A-Z 0-9 _ -`, 1-128 characters (no path tricks).
pub fn check_dataset_name(name: &str) -> Result<(), super::error::ApiError> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(super::error::ApiError::new(
            axum::http::StatusCode::BAD_REQUEST,
            "bad_request",
            format!("dataset name {name:?}: expected 1-128 characters of A-Z a-z 0-9 _ -"),
        ))
    }
}
