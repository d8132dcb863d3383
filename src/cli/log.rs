//! `collab-data log`: the dataset's versions, newest first.

use super::output::{outln, print_json, table};
use super::DatasetArg;
use collab_curate::versions::{self, Commit};
use serde_json::{json, Value};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Only the newest N versions.
    #[arg(long, value_name = "N")]
    pub limit: Option<u64>,
    /// After the table, the validation report each `collab-data import` stored in its commit.
    #[arg(long)]
    pub imports: bool,
}

pub(crate) fn commit_json(c: &Commit) -> Value {
    json!({
        "version": c.version,
        "parent": c.parent,
        "timestamp": c.timestamp,
        "operation": c.operation.as_str(),
        "txn": c.txn,
        "writer": c.writer,
        "episodes_added": c.episodes_added.len(),
        "frames_added": c.frames_added(),
        "expert_frames_added": c.episodes_added.iter().map(|e| e.expert_frames).sum::<Option<i64>>(),
        "tasks_added": c.meta.tasks_added,
        "files_added": c.files_added,
        "bytes_added": c.bytes_added(),
        "total_episodes": c.meta.total_episodes,
        "total_frames": c.meta.total_frames,
        "total_tasks": c.meta.total_tasks,
        "episodes": c.episodes_added,
        "imports": c.imports,
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::unpinned(&args.ds.dataset, "log")?;
    let root = &super::remote::local_ref(&args.ds.dataset, super::remote::Need::Log)?
        .path()
        .to_path_buf();
    let log = versions::open_log(root)?;
    let Some(head) = log.head()? else {
        anyhow::bail!(
            "{}: no versions yet (a dataset's log starts with its first append)",
            root.display()
        );
    };
    let oldest = args
        .limit
        .map_or(0, |n| head.saturating_sub(n.saturating_sub(1)));
    let commits = (oldest..=head)
        .rev()
        .map(|v| log.get(v))
        .collect::<Result<Vec<_>, _>>()?;
    if args.ds.json {
        print_json(&commits.iter().map(commit_json).collect::<Vec<_>>())?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut t = table([
        "version",
        "time",
        "operation",
        "+episodes",
        "+frames",
        "+files",
        "episodes",
        "frames",
        "new tasks",
    ]);
    for c in &commits {
        t.add_row(vec![
            c.version.to_string(),
            c.timestamp.clone(),
            c.operation.as_str().to_string(),
            c.episodes_added.len().to_string(),
            c.frames_added().to_string(),
            c.files_added.len().to_string(),
            c.meta.total_episodes.to_string(),
            c.meta.total_frames.to_string(),
            c.meta.tasks_added.join("; "),
        ]);
    }
    outln!("{t}")?;
    if args.imports {
        for c in &commits {
            for r in &c.imports {
                let r: collab_ingest::ImportReport = serde_json::from_value(r.clone())?;
                outln!()?;
                outln!("version {}:", c.version)?;
                super::import::print_import(&r)?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
