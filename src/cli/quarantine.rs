//! `collab-data quarantine ls | show | retry`: the recordings ingest rejected, kept aside with
//! their reasons (collab_ingest::quarantine), and a way to take them back once fixed.

use super::ingest::{append, read_all};
use super::output::{print_json, table};
use super::{DatasetArg, TOOL};
use anyhow::Context;
use clap::Subcommand;
use collab_ingest::quarantine::{file_digest, Entry};
use collab_ingest::{IngestError, Quarantine, Reason};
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
    fn folder(&self) -> Quarantine {
        folder(&self.ds.dataset, self.quarantine.as_deref())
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
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        Sub::Ls(a) => ls(a),
        Sub::Show(a) => show(a),
        Sub::Retry(a) => retry(a),
    }
}

/// The quarantine of `dataset`: `custom`, else `<dataset>/_collab/quarantine`.
pub(super) fn folder(dataset: &Path, custom: Option<&Path>) -> Quarantine {
    match custom {
        Some(dir) => Quarantine::new(dir),
        None => Quarantine::of_dataset(dataset),
    }
}

/// What became of one rejected recording.
pub(super) enum Quarantined {
    /// Moved to this path.
    Moved(PathBuf),
    /// Not moved, and why.
    LeftInPlace(String),
}

/// Moves each rejected recording into `q`, telling stderr where it went. A failure leaves that
/// recording in place and is reported, never fatal: the dataset is already settled.
pub(super) fn quarantine_rejected(q: &Quarantine, rejected: &[(&Path, &IngestError)]) -> Vec<Quarantined> {
    let mut done: Vec<&Path> = Vec::new();
    rejected
        .iter()
        .map(|(path, err)| {
            if !Quarantine::applies_to(err) {
                return Quarantined::LeftInPlace(format!("{} errors are not quarantined", err.kind()));
            }
            if done.contains(path) {
                return Quarantined::LeftInPlace("given twice; quarantined once".into());
            }
            match q.admit(path, err, TOOL) {
                Ok(reason) => {
                    done.push(path);
                    let to = q.path_of(&reason.name);
                    eprintln!("quarantined: {} -> {}", path.display(), to.display());
                    Quarantined::Moved(to)
                }
                Err(e) => {
                    eprintln!("warning: not quarantined: {e}");
                    Quarantined::LeftInPlace(e.to_string())
                }
            }
        })
        .collect()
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
    Some(file_digest(&q.path_of(&e.name)).is_ok_and(|(size, hash)| Some(size) == r.size && &hash == want))
}

fn ls(a: LsArgs) -> anyhow::Result<ExitCode> {
    let q = a.at.folder();
    let entries = q.entries()?;
    if a.at.ds.json {
        print_json(&entries.iter().map(|e| entry_json(&q, e)).collect::<Vec<_>>())?;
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
    println!("{t}");
    println!("{}: {} quarantined recording(s)", q.dir().display(), entries.len());
    Ok(ExitCode::SUCCESS)
}

fn show(a: ShowArgs) -> anyhow::Result<ExitCode> {
    let q = a.at.folder();
    let e = q.entry(&a.name)?;
    let intact = intact(&q, &e);
    if a.at.ds.json {
        print_json(&EntryJson { intact, ..entry_json(&q, &e) })?;
        return Ok(ExitCode::SUCCESS);
    }
    println!("{}{}", q.path_of(&e.name).display(), if e.present { "" } else { " (missing)" });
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
                ("intact", opt(intact.map(|ok| if ok { "yes".into() } else { "NO: the file changed since".into() }))),
                ("quarantined at", r.quarantined_at.clone()),
                ("last checked", format!("{} ({} check(s), {})", r.checked_at, r.checks, r.tool)),
            ];
            let mut t = table(["field", "value"]);
            for (k, v) in rows {
                t.add_row(vec![k.to_string(), v]);
            }
            println!("{t}");
        }
        Err(problem) => println!("{problem}"),
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct RetryRow {
    name: String,
    /// `ingested`, `truncated` (its complete episodes ingested), `rejected` or `missing`.
    status: &'static str,
    episodes: usize,
    frames: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    error_kind: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
}

fn retry(a: RetryArgs) -> anyhow::Result<ExitCode> {
    let q = a.at.folder();
    let names: Vec<String> = if a.all {
        q.entries()?.into_iter().map(|e| e.name).collect()
    } else {
        // Every name must exist before anything is read or changed.
        a.names.iter().map(|n| q.entry(n).map(|e| e.name)).collect::<Result<_, _>>()?
    };
    let present: Vec<PathBuf> = names.iter().map(|n| q.path_of(n)).filter(|p| p.symlink_metadata().is_ok()).collect();
    let mut results = read_all(&present, a.quiet).into_iter();

    let (mut rows, mut episodes, mut accepted) = (Vec::new(), Vec::new(), Vec::new());
    for name in &names {
        let row = |status, episodes, frames, err: Option<&IngestError>| RetryRow {
            name: name.clone(),
            status,
            episodes,
            frames,
            error_kind: err.map(|e| e.kind().to_string()),
            error: err.map(|e| e.to_string()),
        };
        if q.path_of(name).symlink_metadata().is_err() {
            rows.push(RetryRow { error: Some("the recording is not in the quarantine folder".into()), ..row("missing", 0, 0, None) });
            continue;
        }
        let (_, result) = results.next().expect("one result per present entry");
        match result {
            Ok(rec) => {
                let cut = rec.truncated.as_ref().map(|t| t.to_error(&rec.path));
                if let Some(e) = &cut {
                    eprintln!("warning: {e}");
                }
                let status = if cut.is_some() { "truncated" } else { "ingested" };
                rows.push(row(status, rec.episodes.len(), rec.frames(), cut.as_ref()));
                episodes.extend(rec.episodes);
                accepted.push(name.clone());
            }
            Err(e) => {
                eprintln!("error: {e}");
                q.recheck(name, &e, TOOL)?;
                rows.push(row("rejected", 0, 0, Some(&e)));
            }
        }
    }
    // Released only once their episodes are in the dataset: a crash in between leaves them in
    // quarantine, never lost (a second retry would append them again until the commit log's
    // idempotency key turns re-sent recordings away).
    let appended = append(&a.at.ds.dataset, a.repo_id.as_deref(), &episodes)?;
    let (total_episodes, total_frames) = (appended.total_episodes, appended.total_frames);
    for name in &accepted {
        q.release(name).with_context(|| format!("removing {name} from {}", q.dir().display()))?;
    }
    let still = rows.iter().filter(|r| matches!(r.status, "rejected" | "missing")).count();
    if a.at.ds.json {
        print_json(&serde_json::json!({
            "dataset": a.at.ds.dataset,
            "quarantine": q.dir(),
            "recordings": rows,
            "episodes_added": episodes.len(),
            "frames_added": episodes.iter().map(|e| e.len()).sum::<usize>(),
            "total_episodes": total_episodes,
            "total_frames": total_frames,
        }))?;
    } else {
        print_retry_table(&rows, accepted.len(), still);
    }
    Ok(if still == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn print_retry_table(rows: &[RetryRow], released: usize, still: usize) {
    let mut t = table(["name", "status", "episodes", "frames", "kind"]);
    for r in rows {
        t.add_row(vec![r.name.clone(), r.status.into(), r.episodes.to_string(), r.frames.to_string(), r.error_kind.clone().unwrap_or_default()]);
    }
    println!("{t}");
    println!("{released} ingested and removed from quarantine, {still} still quarantined");
}
