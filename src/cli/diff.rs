//! `collab-data diff DATASET A B`: what version B holds that A does not (episodes, frames,
//! tasks, who acted on the added frames).

use super::output::{fmt_share, outln, print_json, table};
use collab_curate::versions::{self, diff::Share};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset (the folder LeRobot opens).
    pub dataset: PathBuf,
    /// From this version (a number, HEAD, HEAD~N).
    pub a: String,
    /// To this version.
    pub b: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

fn shares(s: &Share) -> String {
    match (s.expert_frames, s.policy_frames) {
        (Some(e), Some(p)) => format!(
            "expert {} ({e} frames), policy {} ({p} frames)",
            fmt_share(e as usize, s.frames as usize),
            fmt_share(p as usize, s.frames as usize)
        ),
        _ => "who acted is not recorded".into(),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let local = super::remote::local_path(&args.dataset, super::remote::Need::All)?;
    let log = versions::open_log(&local)?;
    let a = versions::resolve_version(&log, &args.a)?;
    let b = versions::resolve_version(&log, &args.b)?;
    let d = versions::diff(&local, a, b)?;
    if args.json {
        print_json(&d)?;
        return Ok(ExitCode::SUCCESS);
    }
    outln!("{}: version {a} -> {b}", args.dataset.display())?;
    outln!(
        "episodes     +{} (+{} frames), -{} (-{} frames)",
        d.episodes_added.len(),
        d.added.frames,
        d.episodes_removed.len(),
        d.episodes_removed.iter().map(|e| e.length).sum::<i64>()
    )?;
    outln!("tasks        +{} {:?}", d.tasks_added.len(), d.tasks_added)?;
    outln!("added frames {}", shares(&d.added))?;
    outln!(
        "expert share {} -> {}",
        d.at_from
            .expert_share
            .map_or("-".into(), |s| format!("{:.1}%", 100.0 * s)),
        d.at_to
            .expert_share
            .map_or("-".into(), |s| format!("{:.1}%", 100.0 * s))
    )?;
    outln!("files        +{} ({} bytes)", d.files_added, d.bytes_added)?;
    if !d.episodes_added.is_empty() {
        let mut t = table([
            "+episode",
            "recording",
            "episode uid",
            "frames",
            "expert",
            "task",
        ]);
        for e in &d.episodes_added {
            t.add_row(vec![
                e.episode_index.to_string(),
                e.recording_uid.clone(),
                e.episode_uid.clone(),
                e.length.to_string(),
                e.expert_frames
                    .map_or("-".into(), |x| fmt_share(x as usize, e.length as usize)),
                e.task.clone(),
            ]);
        }
        outln!("{t}")?;
    }
    Ok(ExitCode::SUCCESS)
}
