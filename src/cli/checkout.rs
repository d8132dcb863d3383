//! `collab-data checkout DATASET@VERSION --out DIR`: one version as a plain LeRobot root
//! (hard links to the dataset's files, meta/ rebuilt for that version).

use super::output::{outln, print_json};
use collab_curate::{versions, DatasetRef};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// DATASET@VERSION: VERSION is a number, HEAD or HEAD~N (DATASET alone: HEAD).
    #[arg(value_name = "DATASET[@VERSION]", value_parser = super::parse_ref)]
    pub target: DatasetRef,
    /// Where to write the checkout (must not exist, or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print JSON instead of a line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let r = versions::checkout_ref(
        &super::remote::local_ref(&args.target, super::remote::Need::Version)?,
        &args.out,
    )?;
    let root = args.target.path();
    if args.json {
        print_json(&json!({
            "dataset": root,
            "ref": args.target.to_string(),
            "version": r.version,
            "out": r.out,
            "episodes": r.episodes,
            "frames": r.frames,
            "linked": r.linked,
            "copied": r.copied,
            "bytes": r.bytes,
        }))?;
    } else {
        outln!(
            "{}@{} -> {}: {} episodes, {} frames ({} files linked, {} copied)",
            root.display(),
            r.version,
            r.out.display(),
            r.episodes,
            r.frames,
            r.linked,
            r.copied
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
