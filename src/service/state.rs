//! What every request handler shares.

use super::config::Config;
use super::maintenance::Maintenance;
use super::metrics::Metrics;
use super::scheduler::Scheduler;
use collab_curate::remote::{self, RemoteSettings, RemoteUrl};
use collab_curate::StoreOptions;
use collab_registry::Registry;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

pub struct AppState {
    pub config: Config,
    pub metrics: Metrics,
    /// The registry (SQLite, or PostgreSQL with `[registry] database`); used from blocking
    /// threads (a PostgreSQL call from an async task steps out with `block_in_place`).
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

    /// `[storage] datasets = "s3://…"`: the dataset's remote URL (None: local datasets).
    pub fn dataset_url(&self, name: &str) -> Option<RemoteUrl> {
        let root: RemoteUrl = self.config.storage.datasets.as_ref()?.parse().ok()?;
        root.join(name).ok()
    }

    /// Remote settings: the environment's `AWS_*`; mirrors in `data_dir/cache/`.
    pub fn remote_settings(&self) -> RemoteSettings {
        RemoteSettings {
            cache_dir: self.config.data_dir().join("cache"),
            ..RemoteSettings::from_env()
        }
    }

    /// The dataset's folder here: `datasets/NAME`, or the mirror of its remote (as of its last
    /// pull; [`fresh_dataset_path`](Self::fresh_dataset_path) pulls first).
    pub fn dataset_path(&self, name: &str) -> PathBuf {
        match self.dataset_url(name) {
            Some(u) => self.remote_settings().mirror_path(&u),
            None => self.config.datasets_dir().join(name),
        }
    }

    /// The dataset as jobs name it: its s3:// URL (any machine reads it) or its local path.
    pub fn dataset_arg(&self, name: &str) -> String {
        match self.dataset_url(name) {
            Some(u) => u.to_string(),
            None => self.dataset_path(name).display().to_string(),
        }
    }

    /// [`dataset_path`](Self::dataset_path), a remote one's mirror first pulled to the remote
    /// HEAD (other writers' commits).
    pub fn fresh_dataset_path(&self, name: &str) -> collab_curate::Result<PathBuf> {
        let Some(u) = self.dataset_url(name) else {
            return Ok(self.dataset_path(name));
        };
        let r = collab_curate::DatasetRef::head(u.to_string());
        let (local, _) = remote::local_ref(
            &r,
            &self.remote_settings(),
            &StoreOptions::default(),
            remote::Need::Version,
        )?;
        Ok(local.path().to_path_buf())
    }

    /// The folder and options a writer of the dataset uses (a remote one's mirror, pulled,
    /// committing to the remote first).
    pub fn dataset_writer(&self, name: &str) -> collab_curate::Result<(PathBuf, StoreOptions)> {
        match self.dataset_url(name) {
            Some(u) => {
                let (p, o, _) = remote::writer(
                    std::path::Path::new(&u.to_string()),
                    &self.remote_settings(),
                    &StoreOptions::default(),
                )?;
                Ok((p, o))
            }
            None => Ok((self.dataset_path(name), StoreOptions::default())),
        }
    }

    /// The datasets this service holds, by name (stores `NAME.collab` and dot-files left out):
    /// the folders under `datasets/`, or the mirrors it has made of its remote prefix.
    pub fn dataset_names(&self) -> Vec<String> {
        let dir = match self.config.storage.datasets.as_ref() {
            Some(_) => self
                .dataset_path("x")
                .parent()
                .map(PathBuf::from)
                .unwrap_or_default(),
            None => self.config.datasets_dir(),
        };
        let mut names: Vec<String> = std::fs::read_dir(dir)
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
            *g = Some(self.config.open_registry(true)?);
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
