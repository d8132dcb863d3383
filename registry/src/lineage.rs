//! `lineage`: where a version came from — its parent versions, the dataset version it was
//! trained on and, read from that version of the dataset, the episodes its selection took,
//! with their sources, expert kinds and operators.

use crate::error::Result;
use crate::records::{DatasetPin, Version};
use collab_curate::{DatasetReader, DatasetRef, EpisodeFilter, EpisodeRecord, VersionSpec};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// One episode a version was trained on.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LineageEpisode {
    pub episode_index: i64,
    pub task: String,
    pub source: Option<String>,
    pub expert_kind: Option<String>,
    pub operator_id: Option<String>,
    pub success: Option<bool>,
    pub episode_uid: Option<String>,
    pub recording_uid: Option<String>,
    pub length: i64,
    pub expert_steps: Option<i64>,
    /// Frames the training selection took from this episode.
    pub frames_used: i64,
}

/// The dataset side of a version's lineage.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DatasetLineage {
    pub pin: DatasetPin,
    /// Whether the dataset version's commit-log entry still hashes to what training recorded
    /// (None when either side has no hash).
    pub commit_matches: Option<bool>,
    /// The training selection (`--select`), as lineage.json recorded it.
    pub selection: Value,
    pub episodes: Vec<LineageEpisode>,
    pub frames_used: i64,
    /// Episodes per source / expert kind / operator.
    pub sources: BTreeMap<String, usize>,
    pub expert_kinds: BTreeMap<String, usize>,
    pub operators: BTreeMap<String, usize>,
    /// Why the episodes could not be listed (the dataset is gone, the version missing).
    pub unavailable: Option<String>,
}

/// A version's whole lineage.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Lineage {
    pub version: Version,
    /// Parent, grandparent, ... (each fine-tuned from the next).
    pub ancestors: Vec<Version>,
    pub dataset: Option<DatasetLineage>,
}

fn filter_of(selection: &Value) -> (EpisodeFilter, Option<Vec<i64>>, Option<String>) {
    let s = |k: &str| selection.get(k).and_then(Value::as_str).map(String::from);
    let f = EpisodeFilter {
        task: s("task"),
        source: s("source"),
        success: selection.get("success").and_then(Value::as_bool),
        operator: s("operator"),
        min_expert_share: selection.get("min_expert_share").and_then(Value::as_f64),
        max_expert_share: selection.get("max_expert_share").and_then(Value::as_f64),
    };
    let episodes = selection
        .get("episodes")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_i64).collect());
    (f, episodes, s("actor"))
}

fn frames_used(ep: &EpisodeRecord, actor: Option<&str>) -> i64 {
    let expert = ep.collab.as_ref().map(|c| c.expert_steps);
    match actor {
        Some("expert") => expert.unwrap_or(0),
        Some("policy") => ep.length - expert.unwrap_or(0),
        _ => ep.length,
    }
}

fn count<'a>(it: impl Iterator<Item = Option<&'a String>>) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for v in it.flatten() {
        *m.entry(v.clone()).or_default() += 1;
    }
    m
}

/// The dataset side of `lineage` (a lineage.json value): reads the pinned dataset version.
pub fn dataset_lineage(pin: &DatasetPin, lineage: &Value) -> DatasetLineage {
    let selection = lineage.get("selection").cloned().unwrap_or(Value::Null);
    let mut out = DatasetLineage {
        pin: pin.clone(),
        commit_matches: None,
        selection: selection.clone(),
        episodes: Vec::new(),
        frames_used: 0,
        sources: BTreeMap::new(),
        expert_kinds: BTreeMap::new(),
        operators: BTreeMap::new(),
        unavailable: None,
    };
    // An s3:// dataset is read from its mirror, pulled to the pinned version first.
    let spec = pin.version.map_or(VersionSpec::Head, VersionSpec::Number);
    let dir = match collab_curate::remote::local_ref(
        &DatasetRef::new(&pin.dir, spec),
        &collab_curate::remote::RemoteSettings::from_env(),
        &collab_curate::StoreOptions::default(),
        collab_curate::remote::Need::Version,
    ) {
        Ok((local, _)) => local.path().to_path_buf(),
        Err(e) => {
            out.unavailable = Some(e.to_string());
            return out;
        }
    };
    let reader = match pin.version {
        Some(v) => {
            if let Some(want) = &pin.commit_sha256 {
                // Through the log, not the commit file: gc may have packed the commit into a
                // log segment (its file then empty); commit_bytes gives the bytes as committed.
                out.commit_matches = collab_curate::versions::open_log(&dir)
                    .and_then(|log| log.commit_bytes(v))
                    .ok()
                    .flatten()
                    .map(|b| &format!("{:x}", Sha256::digest(&b)) == want);
            }
            DatasetReader::open_version(&dir, v)
        }
        None => DatasetReader::open(&dir),
    };
    let reader = match reader {
        Ok(r) => r,
        Err(e) => {
            out.unavailable = Some(e.to_string());
            return out;
        }
    };
    let episodes = match reader.episodes() {
        Ok(e) => e,
        Err(e) => {
            out.unavailable = Some(e.to_string());
            return out;
        }
    };
    let (filter, only, actor) = filter_of(&selection);
    for ep in filter.apply(episodes) {
        if only
            .as_ref()
            .is_some_and(|o| !o.contains(&ep.episode_index))
        {
            continue;
        }
        let used = frames_used(ep, actor.as_deref());
        if used == 0 {
            continue; // the selection took no frame of it (e.g. no expert step)
        }
        let c = ep.collab.as_ref();
        out.episodes.push(LineageEpisode {
            episode_index: ep.episode_index,
            task: c
                .map(|c| c.task_name.clone())
                .unwrap_or_else(|| ep.tasks.join("; ")),
            source: c.map(|c| c.source.clone()),
            expert_kind: c.map(|c| c.expert_kind.clone()),
            operator_id: c.map(|c| c.operator_id.clone()),
            success: c.map(|c| c.success),
            episode_uid: c.map(|c| c.episode_uid.clone()),
            recording_uid: c.map(|c| c.recording_uid.clone()),
            length: ep.length,
            expert_steps: c.map(|c| c.expert_steps),
            frames_used: used,
        });
    }
    out.frames_used = out.episodes.iter().map(|e| e.frames_used).sum();
    out.sources = count(out.episodes.iter().map(|e| e.source.as_ref()));
    out.expert_kinds = count(out.episodes.iter().map(|e| e.expert_kind.as_ref()));
    out.operators = count(
        out.episodes
            .iter()
            .map(|e| e.operator_id.as_ref().filter(|o| !o.is_empty())),
    );
    out
}

pub(crate) fn build(
    version: Version,
    ancestors: Vec<Version>,
    lineage_json: &Value,
) -> Result<Lineage> {
    let dataset = version
        .dataset
        .as_ref()
        .map(|pin| dataset_lineage(pin, lineage_json));
    Ok(Lineage {
        version,
        ancestors,
        dataset,
    })
}
