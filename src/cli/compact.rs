//! `collab-data compact`: merges the small data and episodes files many appends leave into
//! larger ones, as a new version with the same frames (older versions keep theirs until `gc`).

use super::output::{outln, print_json};
use std::path::PathBuf;
use std::process::ExitCode;

/// Merge small data/episodes files into larger ones as a new version (same frames; older
/// versions keep their files until gc).
#[derive(Debug, clap::Args)]
#[command(
    about = "Merge small data/episodes files into larger ones as a new version (same frames; older versions keep their files until gc)"
)]
pub struct Args {
    /// The dataset (the folder LeRobot opens).
    pub dataset: PathBuf,
    /// Merged data files hold up to this many MiB (default: info.json's
    /// data_files_size_in_mb); smaller than half of it counts as small.
    #[arg(long, value_name = "MIB")]
    pub data_file_mb: Option<u64>,
    /// Merged episodes files hold up to this many MiB (default 16).
    #[arg(long, value_name = "MIB")]
    pub episodes_file_mb: Option<u64>,
    /// Print JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let opts = collab_curate::versions::CompactOptions {
        data_file_bytes: args.data_file_mb.map(|m| m << 20),
        episodes_file_bytes: args.episodes_file_mb.map(|m| m << 20),
        ..Default::default()
    };
    let (dataset, store) = super::remote::writer(&args.dataset)?;
    let r = collab_curate::versions::compact::compact(&dataset, &store, &opts)?;
    if args.json {
        print_json(&r)?;
        return Ok(ExitCode::SUCCESS);
    }
    match r.version {
        None => outln!(
            "{}: nothing to compact at version {} (fewer than two small files at the end)",
            args.dataset.display(),
            r.base_version
        )?,
        Some(v) => outln!(
            "{}: version {v} (compact): {} data files -> {}, {} episodes files -> {} ({} episodes, {} bytes written); the {} replaced files stay for versions up to {} until gc",
            args.dataset.display(),
            r.data_files_removed,
            r.data_files_added,
            r.episodes_files_removed,
            r.episodes_files_added,
            r.episodes_rewritten,
            r.bytes_written,
            r.files_removed.len(),
            r.base_version
        )?,
    }
    Ok(ExitCode::SUCCESS)
}
