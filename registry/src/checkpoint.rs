//! Reading a `collab train` checkpoint folder for registration: `model.safetensors` (the
//! weights), `config.json` (the policy), `lineage.json` (dataset version, parent, config,
//! loss curve) and, when present, `model.sha256` (checked against the weights).

use crate::error::{RegistryError, Result};
use crate::records::DatasetPin;
use serde_json::{json, Value};
use std::fs;
use std::path::{Path, PathBuf};

/// What registration takes from a checkpoint folder.
#[derive(Debug, Clone)]
pub struct CheckpointInfo {
    pub dir: PathBuf,
    /// What `model.sha256` says the weights hash to, if the folder has one (checked against
    /// the registry's copy at registration).
    pub recorded_weights_sha256: Option<String>,
    pub policy: String,
    pub lineage: Value,
    pub dataset: Option<DatasetPin>,
    /// sha256 of the weights it was fine-tuned from (`lineage.parent.sha256`).
    pub parent_weights_sha256: Option<String>,
    pub training_config: Value,
    pub metrics: Value,
}

fn bad(dir: &Path, reason: impl Into<String>) -> RegistryError {
    RegistryError::BadCheckpoint {
        path: dir.to_path_buf(),
        reason: reason.into(),
    }
}

fn read_json(dir: &Path, name: &str, what: &str) -> Result<Value> {
    let p = dir.join(name);
    let text = match fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(bad(dir, format!("no {name} ({what})")))
        }
        Err(e) => return Err(bad(dir, format!("{name}: {e}"))),
    };
    serde_json::from_str(&text).map_err(|e| bad(dir, format!("{name}: not JSON: {e}")))
}

/// Reads and checks a checkpoint folder.
pub fn read_checkpoint(dir: &Path) -> Result<CheckpointInfo> {
    if !dir.is_dir() {
        return Err(bad(dir, "not a folder"));
    }
    let weights = dir.join("model.safetensors");
    if !weights.is_file() {
        let dangling = fs::symlink_metadata(&weights).is_ok();
        return Err(bad(
            dir,
            if dangling {
                "model.safetensors is a link to nothing"
            } else {
                "no model.safetensors (the weights)"
            },
        ));
    }
    let config = read_json(dir, "config.json", "the policy's config")?;
    let lineage = read_json(
        dir,
        "lineage.json",
        "where the weights came from; `collab train` writes it",
    )?;
    let recorded_weights_sha256 = fs::read_to_string(dir.join("model.sha256"))
        .ok()
        .map(|t| t.split_whitespace().next().unwrap_or("").to_string());
    let policy = config
        .get("policy")
        .or_else(|| lineage.get("model"))
        .and_then(Value::as_str)
        .ok_or_else(|| {
            bad(
                dir,
                "config.json has no \"policy\" and lineage.json no \"model\"",
            )
        })?
        .to_string();
    let dataset = lineage.get("dataset").and_then(|d| {
        Some(DatasetPin {
            dir: d.get("dir")?.as_str()?.to_string(),
            version: d.get("version").and_then(Value::as_u64),
            commit_sha256: d
                .pointer("/commit/sha256")
                .and_then(Value::as_str)
                .map(String::from),
        })
    });
    let parent_weights_sha256 = lineage
        .pointer("/parent/sha256")
        .and_then(Value::as_str)
        .map(String::from);
    let curve = lineage.get("loss_curve").and_then(Value::as_array);
    let metrics = json!({
        "steps": lineage.get("steps"),
        "loss_first": curve.and_then(|c| c.first()).and_then(|p| p.get("loss")),
        "loss_last": curve.and_then(|c| c.last()).and_then(|p| p.get("loss")),
        "wall_time_s": lineage.get("wall_time_s"),
        "samples_per_s": lineage.pointer("/throughput/samples_per_s"),
    });
    Ok(CheckpointInfo {
        dir: dir.to_path_buf(),
        recorded_weights_sha256,
        policy,
        training_config: lineage.get("config").cloned().unwrap_or(Value::Null),
        dataset,
        parent_weights_sha256,
        metrics,
        lineage,
    })
}
