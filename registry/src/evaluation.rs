//! Reading `collab evaluate` results (`collab.evaluation.v1` JSON) into a `NewEvaluation`.

use crate::error::{RegistryError, Result};
use crate::records::{EpisodeOutcome, EvalStatus, NewEvaluation};
use serde_json::Value;
use std::collections::BTreeSet;

/// The results schema this reads.
pub const EVALUATION_SCHEMA: &str = "collab.evaluation.v1";

/// Parses results JSON (`source` names it in errors). The status is the file's `status` if
/// it has one, else `complete` when every task has `episodes_per_task` episodes and
/// `partial` otherwise.
pub fn parse_evaluation(text: &str, source: &str, created_by: &str) -> Result<NewEvaluation> {
    let bad = |reason: String| RegistryError::BadEvaluation {
        path: source.into(),
        reason,
    };
    let v: Value = serde_json::from_str(text).map_err(|e| bad(format!("not JSON: {e}")))?;
    match v.get("schema").and_then(Value::as_str) {
        Some(EVALUATION_SCHEMA) => {}
        other => {
            return Err(bad(format!(
                "schema is {other:?}, expected {EVALUATION_SCHEMA:?} (`collab evaluate --out` writes it)"
            )))
        }
    }
    let cfg = v.get("config").ok_or_else(|| bad("no \"config\"".into()))?;
    let text_field = |key: &str| -> Result<String> {
        cfg.get(key)
            .and_then(Value::as_str)
            .map(String::from)
            .ok_or_else(|| bad(format!("config.{key} is missing or not a string")))
    };
    let suite = text_field("suite")?;
    let seed_set = text_field("seed_set")?;
    let mode = text_field("mode")?;
    let episodes_json = v
        .get("episodes")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("no \"episodes\" list (per-episode outcomes)".into()))?;
    let mut episodes = Vec::with_capacity(episodes_json.len());
    let mut seen = BTreeSet::new();
    for (i, e) in episodes_json.iter().enumerate() {
        let field = |k: &str| {
            e.get(k)
                .ok_or_else(|| bad(format!("episodes[{i}].{k} is missing")))
        };
        let int = |k: &str| -> Result<i64> {
            field(k)?
                .as_i64()
                .filter(|n| *n >= 0)
                .ok_or_else(|| bad(format!("episodes[{i}].{k} is not an integer >= 0")))
        };
        let seed = match field("seed")? {
            Value::Number(n) if n.is_u64() || n.is_i64() => n.to_string(),
            Value::String(s) => s.clone(),
            _ => return Err(bad(format!("episodes[{i}].seed is not an integer"))),
        };
        let o = EpisodeOutcome {
            task: field("task")?
                .as_str()
                .ok_or_else(|| bad(format!("episodes[{i}].task is not a string")))?
                .to_string(),
            variant: int("variant")?,
            seed,
            success: field("success")?
                .as_bool()
                .ok_or_else(|| bad(format!("episodes[{i}].success is not true/false")))?,
            steps: int("steps")?,
            expert_steps: int("expert_steps")?,
        };
        if !seen.insert((o.task.clone(), o.variant, o.seed.clone())) {
            return Err(bad(format!(
                "episodes[{i}]: task {} variant {} seed {} appears twice",
                o.task, o.variant, o.seed
            )));
        }
        episodes.push(o);
    }
    let status = match v.get("status").and_then(Value::as_str) {
        Some(s) => EvalStatus::parse(s).ok_or_else(|| {
            bad(format!(
                "status {s:?}: expected complete, partial or failed"
            ))
        })?,
        None => derived_status(cfg, &episodes),
    };
    Ok(NewEvaluation {
        suite,
        seed_set,
        mode,
        expert: cfg.get("expert").and_then(Value::as_str).map(String::from),
        status,
        suite_fingerprint: cfg
            .get("suite_fingerprint")
            .and_then(Value::as_str)
            .map(String::from),
        weights_sha256: Some(
            cfg.pointer("/checkpoint/model_sha256")
                .and_then(Value::as_str)
                .map(String::from)
                .ok_or_else(|| {
                    bad("config.checkpoint.model_sha256 is missing: the registry pairs results with the weights they evaluated".into())
                })?,
        ),
        summary: v.get("summary").cloned().unwrap_or(Value::Null),
        episodes,
        source: Some(source.into()),
        created_by: created_by.into(),
    })
}

fn derived_status(cfg: &Value, episodes: &[EpisodeOutcome]) -> EvalStatus {
    let tasks: Vec<&str> = cfg
        .get("tasks")
        .and_then(Value::as_array)
        .map(|t| t.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    let per_task = cfg.get("episodes_per_task").and_then(Value::as_u64);
    match per_task {
        Some(k) if !tasks.is_empty() => {
            let complete = tasks
                .iter()
                .all(|t| episodes.iter().filter(|e| e.task == *t).count() as u64 == k)
                && episodes.len() as u64 == k * tasks.len() as u64;
            if complete {
                EvalStatus::Complete
            } else {
                EvalStatus::Partial
            }
        }
        _ => EvalStatus::Partial,
    }
}
