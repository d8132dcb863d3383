//! `collab-data show`: the frames of one episode.

use super::episodes::episode_json;
use super::output::{fmt_vec, outln, print_json, table};
use super::DatasetArg;
use collab_curate::{DatasetReader, EpisodeFrames};
use serde_json::{json, Value};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Episode index.
    pub episode: i64,
    /// Show at most this many frames (all with --json unless given).
    #[arg(long)]
    pub limit: Option<usize>,
}

fn actor_name(code: i64) -> &'static str {
    match code {
        0 => "policy",
        1 => "expert",
        _ => "unknown",
    }
}

fn frame_json(f: &EpisodeFrames, i: usize, tasks: &[String]) -> Value {
    json!({
        "index": f.index[i],
        "frame_index": f.frame_index[i],
        "timestamp": f.timestamp[i],
        "task": usize::try_from(f.task_index[i]).ok().and_then(|t| tasks.get(t)),
        "observation.state": f.state.as_ref().map(|c| c.row(i)),
        "action": f.action.as_ref().map(|c| c.row(i)),
        "actor": f.actor.as_ref().map(|a| actor_name(a[i])),
        "intervention": f.intervention.as_ref().map(|v| v[i]),
        "expert_latency_s": f.expert_latency_s.as_ref().map(|v| v[i]),
        "next.reward": f.reward.as_ref().map(|v| v[i]),
        "next.done": f.done.as_ref().map(|v| v[i]),
        "next.success": f.success.as_ref().map(|v| v[i]),
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open_ref(&super::remote::local_ref(
        &args.ds.dataset,
        super::remote::Need::Version,
    )?)?;
    let episode = reader.episode(args.episode)?;
    let frames = reader.frames(args.episode)?;
    let n = args
        .limit
        .unwrap_or(if args.ds.json { usize::MAX } else { 40 })
        .min(frames.len());
    if args.ds.json {
        let rows: Vec<Value> = (0..n)
            .map(|i| frame_json(&frames, i, reader.tasks()))
            .collect();
        print_json(&json!({ "episode": episode_json(episode), "frames": rows }))?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut t = table(["frame", "t (s)", "actor", "action", "reward", "state"]);
    for i in 0..n {
        t.add_row(vec![
            frames.frame_index[i].to_string(),
            format!("{:.4}", frames.timestamp[i]),
            frames
                .actor
                .as_ref()
                .map_or("-", |a| actor_name(a[i]))
                .to_string(),
            frames
                .action
                .as_ref()
                .map_or("-".into(), |c| fmt_vec(c.row(i), 4)),
            frames
                .reward
                .as_ref()
                .map_or("-".into(), |r| format!("{:.3}", r[i])),
            frames
                .state
                .as_ref()
                .map_or("-".into(), |c| fmt_vec(c.row(i), 4)),
        ]);
    }
    outln!(
        "episode {} · {} · {} frames",
        episode.episode_index,
        episode.tasks.join("; "),
        frames.len()
    )?;
    outln!("{t}")?;
    if n < frames.len() {
        outln!(
            "… {} more frames (--limit, or --json for all)",
            frames.len() - n
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
