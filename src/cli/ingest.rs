//! `collab-data ingest`: recordings in, one append per run.
//!
//! Each recording is accepted whole or not at all (a truncated file's complete episodes are
//! accepted); accepted episodes from every recording go into the dataset in one append, so a
//! run adds one set of files and a rejected recording changes nothing in the dataset. Rejected
//! recordings are then moved into the quarantine (see `quarantine.rs`) unless `--no-quarantine`.

use super::output::{print_json, table};
use super::quarantine::{folder, quarantine_rejected, Quarantined};
use anyhow::Context;
use collab_curate::{Dataset, DatasetSpec};
use collab_ingest::{read_recording, Episode, IngestError, Quarantine, Recording};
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
    /// Move rejected recordings here (default: <dataset>/_collab/quarantine).
    #[arg(long, value_name = "DIR")]
    pub quarantine: Option<PathBuf>,
    /// Leave rejected recordings where they are.
    #[arg(long, conflicts_with = "quarantine")]
    pub no_quarantine: bool,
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
    /// Where a rejected recording went (its path in the quarantine folder).
    #[serde(skip_serializing_if = "Option::is_none")]
    quarantined: Option<PathBuf>,
    /// Why a rejected recording was left in place.
    #[serde(skip_serializing_if = "Option::is_none")]
    quarantine_error: Option<String>,
}

#[derive(Debug, Serialize)]
struct Report {
    dataset: PathBuf,
    recordings: Vec<RecordingReport>,
    #[serde(flatten)]
    appended: Appended,
    /// The quarantine folder (absent with `--no-quarantine`).
    #[serde(skip_serializing_if = "Option::is_none")]
    quarantine: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let paths = expand(&args.recordings)?;
    let results = read_all(&paths, args.quiet);

    let mut reports = Vec::with_capacity(results.len());
    let mut episodes = Vec::new();
    let mut rejected = Vec::new();
    for (path, result) in results {
        match result {
            Ok(rec) => {
                reports.push(accepted_report(path, &rec));
                episodes.extend(rec.episodes);
            }
            Err(e) => {
                eprintln!("error: {e}");
                reports.push(RecordingReport {
                    path: path.clone(),
                    status: "rejected",
                    episodes: 0,
                    frames: 0,
                    error: Some(e.to_string()),
                    error_kind: Some(e.kind()),
                    quarantined: None,
                    quarantine_error: None,
                });
                rejected.push((reports.len() - 1, path, e));
            }
        }
    }

    // The append comes first: a new dataset is then created in an empty folder, and a failed
    // append still lets the rejected recordings be quarantined below.
    let appended = append(&args.dataset, args.repo_id.as_deref(), &episodes);

    let quarantine = (!args.no_quarantine).then(|| folder(&args.dataset, args.quarantine.as_deref()));
    if let Some(q) = &quarantine {
        move_rejected(q, &rejected, &mut reports);
    }
    let appended = appended?;
    for s in &appended.skipped {
        eprintln!(
            "note: episode {} of recording {} is already in the dataset (episode {}, version {}): {}",
            s.episode_uid,
            s.recording_uid,
            s.episode_index.map_or("-".into(), |i| i.to_string()),
            s.version.map_or("-".into(), |v| v.to_string()),
            s.reason
        );
    }
    if let Some(q) = &quarantine {
        release_accepted(q, &reports);
    }
    let report = Report {
        dataset: args.dataset.clone(),
        recordings: reports,
        appended,
        quarantine: quarantine.map(|q| q.dir().to_path_buf()),
    };
    if args.json {
        print_json(&report)?;
    } else {
        print_table(&report);
    }
    Ok(if rejected.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Quarantines the rejected recordings (`(report index, path, error)`), noting in each report
/// where it went or why it stayed.
fn move_rejected(q: &Quarantine, rejected: &[(usize, PathBuf, IngestError)], reports: &mut [RecordingReport]) {
    let jobs: Vec<(&Path, &IngestError)> = rejected.iter().map(|(_, p, e)| (p.as_path(), e)).collect();
    for ((i, _, _), outcome) in rejected.iter().zip(quarantine_rejected(q, &jobs)) {
        match outcome {
            Quarantined::Moved(to) => reports[*i].quarantined = Some(to),
            Quarantined::LeftInPlace(why) => reports[*i].quarantine_error = Some(why),
        }
    }
}

/// An accepted recording that was given from inside the quarantine folder (a fixed file
/// ingested by hand) leaves it, as `quarantine retry` would do: else a later retry would
/// ingest it a second time.
fn release_accepted(q: &Quarantine, reports: &[RecordingReport]) {
    for r in reports.iter().filter(|r| r.status != "rejected") {
        if let Some(name) = q.name_of(&r.path) {
            match q.release(&name) {
                Ok(()) => eprintln!("released from quarantine: {}", r.path.display()),
                Err(e) => eprintln!("warning: {e}"),
            }
        }
    }
}

/// Reads every recording, in parallel, in input order.
pub(super) fn read_all(paths: &[PathBuf], quiet: bool) -> Vec<(PathBuf, Result<Recording, IngestError>)> {
    // Progress in bytes, so one large recording shows progress too.
    let size = |p: &PathBuf| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    let bar = progress(paths.iter().map(size).sum(), quiet);
    let results = paths
        .par_iter()
        .map(|p| {
            let r = read_recording(p);
            bar.inc(size(p));
            (p.clone(), r)
        })
        .collect();
    bar.finish_and_clear();
    results
}

/// The report of an accepted recording; a truncated one is reported (and warned about) but
/// never quarantined: its complete episodes are ingested, and it may be a file a recorder is
/// still writing.
fn accepted_report(path: PathBuf, rec: &Recording) -> RecordingReport {
    let cut = rec.truncated.as_ref().map(|t| t.to_error(&rec.path));
    if let Some(e) = &cut {
        eprintln!("warning: {e}");
    }
    RecordingReport {
        path,
        status: if cut.is_some() { "truncated" } else { "ingested" },
        episodes: rec.episodes.len(),
        frames: rec.frames(),
        error: cut.as_ref().map(|e| e.to_string()),
        error_kind: cut.as_ref().map(|_| "truncated"),
        quarantined: None,
        quarantine_error: None,
    }
}

/// What an append did, as the CLI reports it.
#[derive(Debug, Default, Serialize)]
pub(super) struct Appended {
    /// The version committed; None when nothing new was added.
    pub version: Option<u64>,
    pub episodes_added: usize,
    pub frames_added: u64,
    /// Episodes already in the dataset (same recording, uid and content): not added again.
    pub skipped: Vec<Skipped>,
    pub total_episodes: u64,
    pub total_frames: u64,
}

#[derive(Debug, Serialize)]
pub(super) struct Skipped {
    pub recording_uid: String,
    pub episode_uid: String,
    pub episode_index: Option<i64>,
    pub version: Option<u64>,
    pub reason: &'static str,
}

/// Appends `episodes` (creating the dataset with the first one's features if needed); with
/// no episodes, only reads the totals.
pub(super) fn append(root: &Path, repo_id: Option<&str>, episodes: &[Episode]) -> anyhow::Result<Appended> {
    let Some(first) = episodes.first() else {
        let (total_episodes, total_frames) = match collab_curate::DatasetReader::open(root) {
            Ok(r) => (r.info().total_episodes, r.info().total_frames),
            Err(_) => (0, 0),
        };
        return Ok(Appended { total_episodes, total_frames, ..Appended::default() });
    };
    let report = open_or_create(root, repo_id, first)?
        .append(episodes)
        .with_context(|| format!("appending to {}", root.display()))?;
    Ok(Appended {
        version: report.version,
        episodes_added: report.episodes.len(),
        frames_added: report.frames,
        skipped: report
            .skipped
            .into_iter()
            .map(|s| Skipped {
                recording_uid: s.recording_uid,
                episode_uid: s.episode_uid,
                episode_index: s.episode_index,
                version: s.version,
                reason: s.reason,
            })
            .collect(),
        total_episodes: report.total_episodes,
        total_frames: report.total_frames,
    })
}

/// The dataset at `root`, created with `first`'s features when it does not exist yet.
fn open_or_create(root: &Path, repo_id: Option<&str>, first: &Episode) -> anyhow::Result<Dataset> {
    if root.join("meta").join("info.json").exists() {
        return Dataset::open(root).with_context(|| format!("opening dataset {}", root.display()));
    }
    let repo_id = repo_id.map(str::to_string).unwrap_or_else(|| {
        let name = root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "dataset".into());
        format!("local/{name}")
    });
    // A root holding only `_collab/` (a quarantine made before the first accepted recording)
    // counts as empty for `Dataset::create`.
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
    let a = &r.appended;
    println!(
        "{}: +{} episodes, +{} frames{}{} (now {} episodes, {} frames)",
        r.dataset.display(),
        a.episodes_added,
        a.frames_added,
        a.version.map_or(String::new(), |v| format!(" as version {v}")),
        if a.skipped.is_empty() { String::new() } else { format!(", {} already present", a.skipped.len()) },
        a.total_episodes,
        a.total_frames
    );
    let moved = r.recordings.iter().filter(|x| x.quarantined.is_some()).count();
    if let (Some(q), true) = (&r.quarantine, moved > 0) {
        println!(
            "{moved} rejected recording(s) moved to {} (see `collab-data quarantine ls {}`)",
            q.display(),
            r.dataset.display()
        );
    }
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

/// Folder expansion skips `_collab/` folders: a dataset's own bookkeeping (its quarantine,
/// its log) is never a recording to ingest, even when a dataset sits among the recordings.
fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if is_mcap_name(&path) {
            out.push(path);
        } else if path.is_dir() && !matches!(path.file_name(), Some(n) if n == "_collab") {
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
        ProgressStyle::with_template("{spinner} reading recordings {bar:30} {bytes}/{total_bytes} {bytes_per_sec} [{elapsed}]")
            .expect("valid template"),
    );
    bar
}
