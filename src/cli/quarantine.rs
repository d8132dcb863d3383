//! `collab-data quarantine ls | show | retry`: the recordings ingest rejected, kept aside with
//! their reasons (collab_ingest::quarantine), and a way to take them back once fixed.

use super::ingest::{print_failure, status_name, versions_phrase, Ui};
use super::output::{outln, print_json, table};
use super::{DatasetArg, TOOL};
use clap::Subcommand;
use collab_curate::pipeline::{self, QuarantinePolicy, Report, Selection, Settings};
use collab_ingest::quarantine::{file_digest, Entry};
use collab_ingest::{Quarantine, Reason};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Sub,
}

#[derive(Debug, Subcommand)]
pub enum Sub {
    /// List quarantined recordings: name, error kind, reason, when.
    Ls(LsArgs),
    /// One quarantined recording's reason file.
    Show(ShowArgs),
    /// Read quarantined recordings again: ingest those now accepted (and remove them from
    /// quarantine); record the new reason for the others.
    Retry(RetryArgs),
}

/// Where a dataset's quarantine is.
#[derive(Debug, clap::Args)]
pub struct Where {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// The quarantine folder, where ingest was given `--quarantine DIR`.
    #[arg(long, value_name = "DIR")]
    pub quarantine: Option<PathBuf>,
}

impl Where {
    /// The dataset folder (a quarantine belongs to the dataset, not to one of its versions).
    fn dataset(&self) -> anyhow::Result<&Path> {
        if self.ds.dataset.is_pinned() {
            anyhow::bail!(
                "{}: the quarantine belongs to the dataset, not to a version: give the dataset without @VERSION",
                self.ds.dataset
            );
        }
        Ok(self.ds.dataset.path())
    }

    fn folder(&self) -> anyhow::Result<Quarantine> {
        Ok(folder(self.dataset()?, self.quarantine.as_deref()))
    }
}

#[derive(Debug, clap::Args)]
pub struct LsArgs {
    #[command(flatten)]
    pub at: Where,
}

#[derive(Debug, clap::Args)]
pub struct ShowArgs {
    #[command(flatten)]
    pub at: Where,
    /// Entry name (as `quarantine ls` shows it).
    pub name: String,
}

#[derive(Debug, clap::Args)]
pub struct RetryArgs {
    #[command(flatten)]
    pub at: Where,
    /// Entry names (as `quarantine ls` shows them).
    #[arg(required_unless_present = "all", conflicts_with = "all")]
    pub names: Vec<String>,
    /// Retry every entry.
    #[arg(long)]
    pub all: bool,
    /// repo_id for the dataset, where the retry creates it.
    #[arg(long)]
    pub repo_id: Option<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Read the entries as foreign MCAP through this mapping (files `collab-data import`
    /// rejected; docs/mapping.md).
    #[arg(long, value_name = "MAP.toml")]
    pub mapping: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Sub::Ls(a) => ls(a),
        Sub::Show(a) => show(a),
        Sub::Retry(a) => retry(a),
    }
}

/// The quarantine of `dataset`: `custom`, else the dataset's own (in its store).
fn folder(dataset: &Path, custom: Option<&Path>) -> Quarantine {
    match custom {
        Some(dir) => Quarantine::new(dir),
        None => Quarantine::new(pipeline::default_quarantine_dir(dataset)),
    }
}

/// An entry as `--json` prints it.
#[derive(Serialize)]
struct EntryJson<'a> {
    name: &'a str,
    path: PathBuf,
    /// Whether the recording itself is in the folder (a crash can leave a reason alone).
    present: bool,
    reason: Option<&'a Reason>,
    #[serde(skip_serializing_if = "Option::is_none")]
    problem: Option<&'a str>,
    /// `show` only: whether the file still has the size and BLAKE3 its reason records.
    #[serde(skip_serializing_if = "Option::is_none")]
    intact: Option<bool>,
}

fn entry_json<'a>(q: &Quarantine, e: &'a Entry) -> EntryJson<'a> {
    EntryJson {
        name: &e.name,
        path: q.path_of(&e.name),
        present: e.present,
        reason: e.reason.as_ref().ok(),
        problem: e.reason.as_ref().err().map(String::as_str),
        intact: None,
    }
}

/// Whether the entry's file still matches its reason (`None`: a folder, or nothing to compare).
fn intact(q: &Quarantine, e: &Entry) -> Option<bool> {
    let r = e.reason.as_ref().ok()?;
    let want = r.blake3.as_ref()?;
    Some(
        file_digest(&q.path_of(&e.name))
            .is_ok_and(|(size, hash)| Some(size) == r.size && &hash == want),
    )
}

fn ls(a: LsArgs) -> anyhow::Result<ExitCode> {
    let q = a.at.folder()?;
    let entries = q.entries()?;
    if a.at.ds.json {
        print_json(
            &entries
                .iter()
                .map(|e| entry_json(&q, e))
                .collect::<Vec<_>>(),
        )?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut t = table(["name", "kind", "reason", "when"]);
    for e in &entries {
        let (kind, mut summary, when) = match &e.reason {
            Ok(r) => (r.kind.clone(), r.detail.clone(), r.quarantined_at.clone()),
            Err(problem) => ("?".into(), problem.clone(), String::new()),
        };
        if !e.present {
            summary = format!("(recording missing) {summary}");
        }
        t.add_row(vec![e.name.clone(), kind, summary, when]);
    }
    outln!("{t}")?;
    outln!(
        "{}: {} quarantined recording(s)",
        q.dir().display(),
        entries.len()
    )?;
    Ok(ExitCode::SUCCESS)
}

fn show(a: ShowArgs) -> anyhow::Result<ExitCode> {
    let q = a.at.folder()?;
    let e = q.entry(&a.name)?;
    let intact = intact(&q, &e);
    if a.at.ds.json {
        print_json(&EntryJson {
            intact,
            ..entry_json(&q, &e)
        })?;
        return Ok(ExitCode::SUCCESS);
    }
    outln!(
        "{}{}",
        q.path_of(&e.name).display(),
        if e.present { "" } else { " (missing)" }
    )?;
    match &e.reason {
        Ok(r) => {
            let opt = |v: Option<String>| v.unwrap_or_else(|| "-".into());
            let rows = [
                ("kind", r.kind.clone()),
                ("message", r.message.clone()),
                ("channel", opt(r.channel.clone())),
                ("episode", opt(r.episode.clone())),
                ("step", opt(r.step.map(|s| s.to_string()))),
                ("original path", r.original_path.display().to_string()),
                ("size", opt(r.size.map(|s| format!("{s} bytes")))),
                ("blake3", opt(r.blake3.clone())),
                (
                    "intact",
                    opt(intact.map(|ok| {
                        if ok {
                            "yes".into()
                        } else {
                            "NO: the file changed since".into()
                        }
                    })),
                ),
                ("quarantined at", r.quarantined_at.clone()),
                (
                    "last checked",
                    format!("{} ({} check(s), {})", r.checked_at, r.checks, r.tool),
                ),
            ];
            let mut t = table(["field", "value"]);
            for (k, v) in rows {
                t.add_row(vec![k.to_string(), v]);
            }
            outln!("{t}")?;
        }
        Err(problem) => outln!("{problem}")?,
    }
    Ok(ExitCode::SUCCESS)
}

fn retry(a: RetryArgs) -> anyhow::Result<ExitCode> {
    let quarantine = match &a.at.quarantine {
        Some(dir) => QuarantinePolicy::Folder(dir.clone()),
        None => QuarantinePolicy::Dataset,
    };
    let reader = match &a.mapping {
        None => pipeline::Reader::CollabV1,
        Some(m) => {
            pipeline::Reader::Mapped(std::sync::Arc::new(collab_ingest::LoadedMapping::load(m)?))
        }
    };
    let settings = Settings {
        repo_id: a.repo_id,
        quarantine,
        tool: TOOL.into(),
        store: super::store_options(),
        reader,
        ..Settings::default()
    };
    let which = if a.all {
        Selection::All
    } else {
        Selection::Names(a.names)
    };
    let mut ui = Ui::new(a.quiet);
    // Every name must exist before anything is read or changed (else exit 2).
    let report = pipeline::retry(a.at.dataset()?, which, &settings, &mut ui)?;
    ui.finish();
    if a.at.ds.json {
        print_json(&report)?;
    } else {
        print_retry_table(&report)?;
    }
    Ok(ExitCode::from(report.exit_code()))
}

fn print_retry_table(r: &Report) -> anyhow::Result<()> {
    let mut t = table(["name", "status", "episodes", "added", "frames", "kind"]);
    for row in &r.recordings {
        t.add_row(vec![
            row.name.clone().unwrap_or_default(),
            status_name(row.status).into(),
            row.episodes.to_string(),
            row.episodes_added.to_string(),
            row.frames.to_string(),
            row.error_kind.clone().unwrap_or_default(),
        ]);
    }
    outln!("{t}")?;
    let released = r.recordings.iter().filter(|x| x.released).count();
    // Every row of a retry is a quarantine entry: those not released are still there.
    let still = r.recordings.iter().filter(|x| !x.released).count();
    outln!(
        "{released} accepted and removed from quarantine: +{} episodes{}, {} already present; {still} still quarantined",
        r.episodes_added,
        versions_phrase(r),
        r.skipped.len(),
    )?;
    print_failure(r)
}
