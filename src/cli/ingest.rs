//! `collab-data ingest`: recordings in, one append per run.
//!
//! Each recording is accepted whole or not at all (a truncated file's complete episodes are
//! accepted); accepted episodes from every recording go into the dataset in one append, so a
//! run adds one set of files and a rejected recording changes nothing.

use super::output::{print_json, table};
use anyhow::Context;
use collab_curate::{Dataset, DatasetSpec};
use collab_ingest::{read_recording, IngestError, Recording};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recordings: .mcap files, or folders searched recursively for *.mcap.
    #[arg(required = true)]
    pub recordings: Vec<PathBuf>,
    /// Dataset root; created when it does not exist.
    #[arg(long)]
    pub dataset: PathBuf,
    /// repo_id recorded for a new dataset (default: local/<folder name>).
    #[arg(long)]
    pub repo_id: Option<String>,
    /// Print a JSON report instead of a table.
    #[arg(long)]
    pub json: bool,
    /// No progress bar (it is hidden anyway when stderr is not a terminal).
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Serialize)]
struct RecordingReport {
    path: PathBuf,
    status: &'static str,
    episodes: usize,
    frames: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error_kind: Option<&'static str>,
}

#[derive(Debug, Serialize)]
struct Report {
    dataset: PathBuf,
    recordings: Vec<RecordingReport>,
    episodes_added: usize,
    frames_added: usize,
    total_episodes: u64,
    total_frames: u64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let paths = expand(&args.recordings)?;
    let bar = progress(paths.len() as u64, args.quiet);
    let results: Vec<(PathBuf, Result<Recording, IngestError>)> = paths
        .par_iter()
        .map(|p| {
            let r = read_recording(p);
            bar.inc(1);
            (p.clone(), r)
        })
        .collect();
    bar.finish_and_clear();

    let mut reports = Vec::with_capacity(results.len());
    let mut episodes = Vec::new();
    let mut rejected = 0usize;
    for (path, result) in results {
        match result {
            Ok(rec) => {
                let status = match &rec.truncated {
                    Some(t) => {
                        eprintln!("warning: {}", t.to_error(&rec.path));
                        "truncated"
                    }
                    None => "ingested",
                };
                reports.push(RecordingReport {
                    path,
                    status,
                    episodes: rec.episodes.len(),
                    frames: rec.frames(),
                    error: rec.truncated.as_ref().map(|t| t.to_error(&rec.path).to_string()),
                    error_kind: rec.truncated.as_ref().map(|_| "truncated"),
                });
                episodes.extend(rec.episodes);
            }
            Err(e) => {
                eprintln!("error: {e}");
                rejected += 1;
                reports.push(RecordingReport {
                    path,
                    status: "rejected",
                    episodes: 0,
                    frames: 0,
                    error: Some(e.to_string()),
                    error_kind: Some(e.kind()),
                });
            }
        }
    }

    let (episodes_added, frames_added) = (episodes.len(), episodes.iter().map(|e| e.len()).sum());
    let (total_episodes, total_frames) = if episodes.is_empty() {
        match collab_curate::DatasetReader::open(&args.dataset) {
            Ok(r) => (r.info().total_episodes, r.info().total_frames),
            Err(_) => (0, 0),
        }
    } else {
        let report = open_or_create(&args, &episodes[0])?
            .append(&episodes)
            .with_context(|| format!("appending to {}", args.dataset.display()))?;
        (report.total_episodes, report.total_frames)
    };
    let report = Report {
        dataset: args.dataset.clone(),
        recordings: reports,
        episodes_added,
        frames_added,
        total_episodes,
        total_frames,
    };
    if args.json {
        print_json(&report)?;
    } else {
        print_table(&report);
    }
    Ok(if rejected > 0 { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// The dataset at `args.dataset`, created with `first`'s features when it does not exist yet.
fn open_or_create(args: &Args, first: &collab_ingest::Episode) -> anyhow::Result<Dataset> {
    let root = &args.dataset;
    if root.join("meta").join("info.json").exists() {
        return Dataset::open(root).with_context(|| format!("opening dataset {}", root.display()));
    }
    let repo_id = args.repo_id.clone().unwrap_or_else(|| {
        let name = root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
        format!("local/{name}")
    });
    let spec = DatasetSpec::for_episode(first)?;
    Dataset::create(root, &repo_id, &spec).with_context(|| format!("creating dataset {}", root.display()))
}

fn print_table(r: &Report) {
    let mut t = table(["recording", "status", "episodes", "frames"]);
    for rec in &r.recordings {
        t.add_row(vec![
            rec.path.display().to_string(),
            rec.status.to_string(),
            rec.episodes.to_string(),
            rec.frames.to_string(),
        ]);
    }
    println!("{t}");
    println!(
        "{}: +{} episodes, +{} frames (now {} episodes, {} frames)",
        r.dataset.display(),
        r.episodes_added,
        r.frames_added,
        r.total_episodes,
        r.total_frames
    );
}

/// Files as given; folders searched recursively for `*.mcap` (sorted, so runs are repeatable).
/// A folder whose own name ends in `.mcap` is passed on as a recording, so the reader can say
/// it is not a file rather than silently finding nothing in it.
fn expand(inputs: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() && !is_mcap_name(p) {
            let before = out.len();
            walk(p, &mut out).with_context(|| format!("listing {}", p.display()))?;
            out[before..].sort();
            if out.len() == before {
                anyhow::bail!("{}: no *.mcap recordings in this folder", p.display());
            }
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if is_mcap_name(&path) {
            out.push(path);
        } else if path.is_dir() {
            walk(&path, out)?;
        }
    }
    Ok(())
}

fn is_mcap_name(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "mcap")
}

fn progress(len: u64, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{spinner} reading recordings {bar:30} {pos}/{len} [{elapsed}]")
            .expect("valid template"),
    );
    bar
}
