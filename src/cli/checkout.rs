//! `collab-data checkout DATASET@VERSION --out DIR`: one version as a plain LeRobot root
//! (hard links to the dataset's files, meta/ rebuilt for that version).

use super::output::print_json;
use collab_curate::versions;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// DATASET@VERSION: VERSION is a number, HEAD or HEAD~N (DATASET alone: HEAD).
    pub target: String,
    /// Where to write the checkout (must not exist, or be empty).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print JSON instead of a line.
    #[arg(long)]
    pub json: bool,
}

/// `path@version` -> (path, version spec). A path that itself holds `@` works when the part
/// after the last `@` is not a version.
pub fn split_target(target: &str) -> (PathBuf, String) {
    if let Some((path, v)) = target.rsplit_once('@') {
        let is_version = v.eq_ignore_ascii_case("head")
            || v.eq_ignore_ascii_case("latest")
            || v.to_ascii_lowercase().strip_prefix("head~").is_some_and(|n| n.parse::<u64>().is_ok())
            || v.parse::<u64>().is_ok();
        if is_version && !path.is_empty() {
            return (PathBuf::from(path), v.to_string());
        }
    }
    (PathBuf::from(target), "HEAD".into())
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (root, spec) = split_target(&args.target);
    let log = versions::open_log(&root)?;
    let version = versions::resolve_version(&log, &spec)?;
    let r = versions::checkout(&root, version, &args.out)?;
    if args.json {
        print_json(&json!({
            "dataset": root,
            "version": r.version,
            "out": r.out,
            "episodes": r.episodes,
            "frames": r.frames,
            "linked": r.linked,
            "copied": r.copied,
            "bytes": r.bytes,
        }))?;
    } else {
        println!(
            "{}@{} -> {}: {} episodes, {} frames ({} files linked, {} copied)",
            root.display(),
            r.version,
            r.out.display(),
            r.episodes,
            r.frames,
            r.linked,
            r.copied
        );
    }
    Ok(ExitCode::SUCCESS)
}
