//! `inbox/<dataset>/`: a folder per dataset where recordings may be dropped instead of
//! uploaded. Each pass ingests the `*.mcap` files there (oldest name first) through the same
//! pipeline as uploads; an ingested file moves to `inbox/<dataset>/processed/`, a rejected
//! one to the dataset's quarantine (with its reason), and one the pipeline could not judge
//! (a full disk, a lock held too long) stays for the next pass.
//!
//! Writers must make a file appear whole: write it elsewhere on the same file system (or as
//! a dot-file, or with a `.part` suffix, which are ignored) and rename it in.
//!
//! `inbox/<dataset>/<mapping>/`, for each name in the config's `[mappings]`: foreign MCAP
//! files (ROS 2 bags, ...) imported through that mapping, as `?mapping=NAME` uploads are; they
//! move to that folder's own `processed/`.

use super::state::AppState;
use super::upload::{count, ingest_file};
use collab_curate::pipeline::Status;
use collab_ingest::LoadedMapping;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One pass over every dataset's inbox.
pub fn scan(app: &AppState) {
    let root = app.config.inbox_dir();
    let Ok(rd) = std::fs::read_dir(&root) else {
        return; // no inbox yet
    };
    let mut names: Vec<String> = rd
        .flatten()
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| super::state::check_dataset_name(n).is_ok())
        .collect();
    names.sort();
    for name in names {
        let dir = root.join(&name);
        let mapped = app.config.loaded_mappings.iter();
        let folders = std::iter::once((dir.clone(), None))
            .chain(mapped.map(|(m, loaded)| (dir.join(m), Some(loaded))));
        for (folder, mapping) in folders {
            for file in pending(&folder) {
                if let Err(e) = take(app, &name, &file, mapping) {
                    tracing::warn!(file = %file.display(), "inbox: {e:#}");
                }
            }
        }
    }
}

/// The recordings waiting in one inbox, oldest name first.
fn pending(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = rd
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let n = p.file_name().map(|n| n.to_string_lossy().into_owned());
            p.is_file() && n.is_some_and(|n| !n.starts_with('.') && n.ends_with(".mcap"))
        })
        .collect();
    files.sort();
    files
}

fn take(
    app: &AppState,
    name: &str,
    file: &Path,
    mapping: Option<&Arc<LoadedMapping>>,
) -> anyhow::Result<()> {
    let bytes = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
    let lock = app.dataset_lock(name);
    let _held = lock.lock().unwrap_or_else(|p| p.into_inner());
    let report = ingest_file(app, name, file, mapping).map_err(|e| anyhow::anyhow!(e.message))?;
    count(app, &report, bytes);
    if let Some(f) = &report.failure {
        anyhow::bail!("not ingested, will retry: {}", serde_json::to_string(f)?);
    }
    let status = report.recordings.first().map(|r| r.status);
    tracing::info!(file = %file.display(), ?status, "inbox");
    if matches!(
        status,
        Some(
            Status::Ingested | Status::AlreadyPresent | Status::Truncated | Status::PublishPending
        )
    ) && file.exists()
    {
        let done = file.parent().unwrap_or(Path::new(".")).join("processed");
        std::fs::create_dir_all(&done)?;
        let to = done.join(file.file_name().unwrap_or_default());
        std::fs::rename(file, &to)?;
    }
    Ok(())
}
