//! `collab-data episodes`: one row per episode, filtered by task, actor share, success, source.

use super::output::{fmt_share, outln, print_json, table};
use super::DatasetArg;
use collab_curate::{expert_share, DatasetReader, EpisodeFilter, EpisodeRecord};
use serde_json::{json, Value};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Keep episodes whose task name or task string equals this.
    #[arg(long)]
    pub task: Option<String>,
    /// Keep episodes from this source (e.g. sim/metaworld).
    #[arg(long)]
    pub source: Option<String>,
    /// Keep successful (true) or failed (false) episodes.
    #[arg(long)]
    pub success: Option<bool>,
    /// Keep episodes whose expert share of frames is at least this (0..1).
    #[arg(long)]
    pub min_expert_share: Option<f64>,
    /// Keep episodes whose expert share of frames is at most this (0..1).
    #[arg(long)]
    pub max_expert_share: Option<f64>,
    /// Keep episodes this operator acted in as the expert.
    #[arg(long)]
    pub operator: Option<String>,
}

impl Args {
    /// The library's filter (the trainer and the service select episodes the same way).
    fn filter(&self) -> EpisodeFilter {
        EpisodeFilter {
            task: self.task.clone(),
            source: self.source.clone(),
            success: self.success,
            operator: self.operator.clone(),
            min_expert_share: self.min_expert_share,
            max_expert_share: self.max_expert_share,
        }
    }
}

/// The JSON row of an episode; `collab/*` fields are null for datasets without them.
pub fn episode_json(ep: &EpisodeRecord) -> Value {
    let c = ep.collab.as_ref();
    json!({
        "episode_index": ep.episode_index,
        "length": ep.length,
        "tasks": ep.tasks,
        "dataset_from_index": ep.dataset_from_index,
        "dataset_to_index": ep.dataset_to_index,
        "data_file": format!("data/chunk-{:03}/file-{:03}.parquet", ep.data_chunk_index, ep.data_file_index),
        "task_name": c.map(|c| &c.task_name),
        "source": c.map(|c| &c.source),
        "success": c.map(|c| c.success),
        "expert_steps": c.map(|c| c.expert_steps),
        "expert_share": expert_share(ep),
        "policy": c.map(|c| &c.policy),
        "expert_kind": c.map(|c| &c.expert_kind),
        "operator_id": c.map(|c| &c.operator_id),
        "schedule": c.map(|c| &c.schedule),
        "end_reason": c.map(|c| &c.end_reason),
        "recording_uid": c.map(|c| &c.recording_uid),
        "episode_uid": c.map(|c| &c.episode_uid),
        "content_hash": c.map(|c| &c.content_hash),
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open_ref(&super::remote::local_ref(
        &args.ds.dataset,
        super::remote::Need::Version,
    )?)?;
    let kept: Vec<&EpisodeRecord> = args.filter().apply(reader.episodes()?);
    if args.ds.json {
        print_json(&kept.iter().map(|e| episode_json(e)).collect::<Vec<_>>())?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut t = table([
        "#",
        "task",
        "frames",
        "expert",
        "share",
        "success",
        "source",
        "episode uid",
    ]);
    for ep in &kept {
        let c = ep.collab.as_ref();
        t.add_row(vec![
            ep.episode_index.to_string(),
            c.map(|c| c.task_name.clone())
                .unwrap_or_else(|| ep.tasks.join("; ")),
            ep.length.to_string(),
            c.map_or("-".into(), |c| c.expert_steps.to_string()),
            c.map_or("-".into(), |c| {
                fmt_share(c.expert_steps as usize, ep.length as usize)
            }),
            c.map_or("-".into(), |c| {
                if c.success {
                    "yes".into()
                } else {
                    "no".into()
                }
            }),
            c.map_or("-".into(), |c| c.source.clone()),
            c.map_or("-".into(), |c| c.episode_uid.clone()),
        ]);
    }
    outln!("{t}")?;
    outln!("{} of {} episodes", kept.len(), reader.episodes()?.len())?;
    Ok(ExitCode::SUCCESS)
}
