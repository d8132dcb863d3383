//! The `collab-data` command line: one module per command, each `run(args) -> ExitCode`.

mod checkout;
mod compact;
mod copy;
mod diff;
mod episodes;
mod frame;
mod gc;
mod import;
pub(crate) mod info;
mod ingest;
pub(crate) mod log;
mod output;
mod quarantine;
pub(crate) mod registry;
pub(crate) mod remote;
mod repair;
mod report;
mod show;
mod stats;
mod validate;
mod verify;

use clap::{Parser, Subcommand};
use collab_curate::{DatasetRef, StoreOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "collab-data",
    version,
    about = "Ingest collab.v1 recordings into LeRobot v3.0 datasets and inspect them"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Ingest MCAP recordings (files or folders of *.mcap) into a dataset, creating it if needed.
    Ingest(ingest::Args),
    /// Import foreign MCAP recordings (ROS 2 bags, protobuf or JSON channels) through a mapping
    /// file (docs/mapping.md), with a validation report per file.
    Import(import::Args),
    /// Summary of a dataset: format, fps, totals, features, who acted.
    Info(info::Args),
    /// One row per episode, optionally filtered.
    Episodes(episodes::Args),
    /// The frames of one episode.
    Show(show::Args),
    /// Per-feature statistics (meta/stats.json).
    Stats(stats::Args),
    /// Check every LeRobot v3.0 invariant and ours; exit 1 on any violation.
    Validate(validate::Args),
    /// Write one camera frame to a PNG file.
    Frame(frame::Args),
    /// Recordings ingest rejected, kept aside with their reasons: ls, show, retry.
    Quarantine(quarantine::Args),
    /// The dataset's versions (its commit log), newest first.
    Log(log::Args),
    /// What version B holds that version A does not: episodes, frames, tasks, actor shares.
    Diff(diff::Args),
    /// Write one version (DATASET@VERSION) as a plain LeRobot root: hard links, meta/ rebuilt.
    Checkout(checkout::Args),
    /// Check every version: commits, file checksums, invariants; exit 1 on any problem.
    Verify(verify::Args),
    /// Remove what no commit needs (staging of appends that never committed, old version
    /// trees, temporary files), older than a grace period.
    Gc(gc::Args),
    /// Finish an interrupted publish and fix what can be fixed without a backup: files no
    /// commit names are moved to _collab/lost+found/, the live tree is rebuilt.
    Repair(repair::Args),
    /// The model registry: versions, evaluations, the promotion gate, aliases, lineage.
    Registry(registry::Args),
    /// Analytics over the episodes table: `report operators` (human effort and learning).
    Report(report::Args),
    Compact(compact::Args),
    /// Copy a dataset with its whole history to another store (a local folder <->
    /// s3://BUCKET/PREFIX), then read every object back and check it there.
    Copy(copy::Args),
}

/// Who judged a recording, as quarantine reason files record it.
pub(crate) const TOOL: &str = concat!("collab-data ", env!("CARGO_PKG_VERSION"));

/// The dataset argument every inspection command takes.
#[derive(Debug, clap::Args)]
pub struct DatasetArg {
    /// The dataset (the folder LeRobot opens), optionally pinned to a version:
    /// DIR, DIR@12, DIR@HEAD, DIR@HEAD~3.
    #[arg(value_name = "DATASET[@VERSION]", value_parser = parse_ref)]
    pub dataset: DatasetRef,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// clap's parser for a [`DatasetRef`].
pub(crate) fn parse_ref(s: &str) -> Result<DatasetRef, String> {
    s.parse::<DatasetRef>().map_err(|e| e.to_string())
}

/// A dataset argument that names no version (commands that write, or check every version).
pub(crate) fn unpinned(r: &DatasetRef, command: &str) -> anyhow::Result<PathBuf> {
    if r.is_pinned() {
        anyhow::bail!(
            "{command} works on the whole dataset, not one version: drop `@{}`",
            r.version()
        );
    }
    Ok(r.path().to_path_buf())
}

/// Settings for dataset handles. The library reads no environment; the CLI takes these two
/// (tests and benchmarks set them).
pub(crate) fn store_options() -> StoreOptions {
    let mut o = StoreOptions::default();
    if let Some(n) = std::env::var("COLLAB_CHECKPOINT_INTERVAL")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        o.checkpoint_interval = n;
    }
    if let Some(s) = std::env::var("COLLAB_LOCK_TIMEOUT_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        o.lock_timeout = std::time::Duration::from_secs_f64(s);
    }
    o
}

pub fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_env("COLLAB_LOG"))
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Ingest(a) => ingest::run(a),
        Command::Import(a) => import::run(a),
        Command::Info(a) => info::run(a),
        Command::Episodes(a) => episodes::run(a),
        Command::Show(a) => show::run(a),
        Command::Stats(a) => stats::run(a),
        Command::Validate(a) => validate::run(a),
        Command::Frame(a) => frame::run(a),
        Command::Quarantine(a) => quarantine::run(a),
        Command::Log(a) => log::run(a),
        Command::Diff(a) => diff::run(a),
        Command::Checkout(a) => checkout::run(a),
        Command::Verify(a) => verify::run(a),
        Command::Gc(a) => gc::run(a),
        Command::Repair(a) => repair::run(a),
        Command::Registry(a) => registry::run(a),
        Command::Report(a) => report::run(a),
        Command::Compact(a) => compact::run(a),
        Command::Copy(a) => copy::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
