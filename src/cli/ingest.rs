//! `collab-data ingest`: a thin caller of the ingest pipeline (`collab_curate::pipeline`), which
//! expands the inputs, reads and checks each recording, commits the accepted ones (one version
//! per batch of `--batch-mib` decoded MiB, so a small run is one commit), quarantines the
//! rejected ones and reports. This module turns its events into a progress bar and stderr
//! lines, and its report into a table or `--json`.
//!
//! Exit status: 0 every recording accepted (or already present), 1 some recording rejected,
//! 2 the run could not proceed (the dataset needs repair, a publish is pending, ...).

use super::output::{outln, print_json, table};
use super::TOOL;
use collab_curate::pipeline::{
    self, Event, Observer, QuarantinePolicy, Reader, Report, Settings, Status,
};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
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
    /// Move rejected recordings here (default: the dataset's own, <dataset>.collab/_collab/quarantine).
    #[arg(long, value_name = "DIR")]
    pub quarantine: Option<PathBuf>,
    /// Leave rejected recordings where they are.
    #[arg(long, conflicts_with = "quarantine")]
    pub no_quarantine: bool,
    /// Commit once the accepted recordings hold this many MiB of decoded episodes (a larger
    /// run becomes several versions, each of whole recordings); bounds memory.
    #[arg(long, value_name = "MIB", default_value_t = pipeline::DEFAULT_BATCH_BYTES >> 20,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub batch_mib: u64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (report, json) = ingest_with(args, Reader::CollabV1)?;
    if json {
        print_json(&report)?;
    } else {
        print_table(&report)?;
    }
    Ok(ExitCode::from(report.exit_code()))
}

/// Runs the pipeline over `args` with this reader (collab.v1, or a mapping for `import`);
/// returns the report (the dataset named as the user named it) and whether `--json` was asked.
pub(super) fn ingest_with(args: Args, reader: Reader) -> anyhow::Result<(Report, bool)> {
    let quarantine = match (args.no_quarantine, args.quarantine) {
        (true, _) => QuarantinePolicy::Off,
        (false, Some(dir)) => QuarantinePolicy::Folder(dir),
        (false, None) => QuarantinePolicy::Dataset,
    };
    let (dataset, store) = super::remote::writer(&args.dataset)?;
    let settings = Settings {
        repo_id: args.repo_id,
        quarantine,
        batch_bytes: args.batch_mib << 20,
        tool: TOOL.into(),
        store,
        reader,
        ..Settings::default()
    };
    let mut ui = Ui::new(args.quiet);
    let mut report = pipeline::ingest(&dataset, &args.recordings, &settings, &mut ui)?;
    // Named as the user named it (an s3:// URL, not its mirror).
    report.dataset = args.dataset.clone();
    ui.finish();
    Ok((report, args.json))
}

/// The pipeline's events on the terminal: a progress bar in bytes (so one large recording
/// shows progress too), and one stderr line per rejection, warning, quarantine move and
/// failure. Shared with `quarantine retry`.
pub(super) struct Ui {
    bar: ProgressBar,
}

impl Ui {
    pub(super) fn new(quiet: bool) -> Self {
        let bar = if quiet {
            ProgressBar::hidden()
        } else {
            ProgressBar::new(0)
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} {msg} {bar:30} {bytes}/{total_bytes} {bytes_per_sec} [{elapsed}]",
            )
            .expect("valid template"),
        );
        bar.set_message("reading recordings");
        Ui { bar }
    }

    pub(super) fn finish(&self) {
        self.bar.finish_and_clear();
    }

    fn say(&self, line: String) {
        self.bar.suspend(|| eprintln!("{line}"));
    }
}

impl Observer for Ui {
    fn event(&mut self, e: &Event) {
        match e {
            Event::Started { bytes, .. } => self.bar.set_length(*bytes),
            Event::Read { bytes, .. } => self.bar.inc(*bytes),
            Event::Committing { episodes, .. } => self.bar.set_message(format!("committing {episodes} episode(s)")),
            Event::Committed { .. } => self.bar.set_message("reading recordings"),
            Event::AlreadyPresent { skipped: s } => self.say(format!(
                "note: episode {} of recording {} is already in the dataset (episode {}, version {}): {}",
                s.episode_uid,
                s.recording_uid,
                s.episode_index.map_or("-".into(), |i| i.to_string()),
                s.version.map_or("-".into(), |v| v.to_string()),
                s.reason
            )),
            Event::Quarantined { path, to } => {
                self.say(format!("quarantined: {} -> {}", path.display(), to.display()))
            }
            Event::NotQuarantined { why, failed: true, .. } => self.say(format!("warning: not quarantined: {why}")),
            Event::Released { path, .. } => self.say(format!("released from quarantine: {}", path.display())),
            Event::NotReleased { path, why, .. } => {
                self.say(format!("warning: {} stays in quarantine: {why}", path.display()))
            }
            Event::Recording { report: r } => match (r.status, &r.error) {
                (Status::Rejected, Some(msg)) => self.say(format!("error: {msg}")),
                (Status::Truncated, Some(msg)) => self.say(format!("warning: {msg}")),
                (Status::Missing, Some(msg)) => self.say(format!("error: {}: {msg}", r.path.display())),
                _ => {}
            },
            Event::Stopped { failure: f } => {
                self.say(format!("error: {}", f.message));
                if let Some(repair) = &f.repair {
                    self.say(format!("hint: repair with `{repair}`"));
                }
            }
            _ => {}
        }
    }
}

pub(super) fn print_table(r: &Report) -> anyhow::Result<()> {
    let mut t = table(["recording", "status", "episodes", "frames", "added"]);
    for rec in &r.recordings {
        t.add_row(vec![
            rec.path.display().to_string(),
            status_name(rec.status).to_string(),
            rec.episodes.to_string(),
            rec.frames.to_string(),
            rec.episodes_added.to_string(),
        ]);
    }
    outln!("{t}")?;
    outln!(
        "{}: +{} episodes, +{} frames{}{} (now {} episodes, {} frames)",
        r.dataset.display(),
        r.episodes_added,
        r.frames_added,
        versions_phrase(r),
        if r.skipped.is_empty() {
            String::new()
        } else {
            format!(", {} already present", r.skipped.len())
        },
        r.total_episodes,
        r.total_frames
    )?;
    let moved = r
        .recordings
        .iter()
        .filter(|x| x.quarantined.is_some())
        .count();
    if let (Some(q), true) = (&r.quarantine, moved > 0) {
        outln!(
            "{moved} rejected recording(s) moved to {} (see `collab-data quarantine ls {}`)",
            q.display(),
            r.dataset.display()
        )?;
    }
    print_failure(r)
}

/// ` as version 4`, ` as versions 4-6`, or nothing.
pub(super) fn versions_phrase(r: &Report) -> String {
    let published: Vec<u64> = r
        .commits
        .iter()
        .filter(|c| c.published)
        .map(|c| c.version)
        .collect();
    match published.as_slice() {
        [] => String::new(),
        [v] => format!(" as version {v}"),
        [first, .., last] => format!(" as versions {first}-{last} ({} commits)", published.len()),
    }
}

/// What stopped the run, on stdout after the table (stderr has said it as it happened).
pub(super) fn print_failure(r: &Report) -> anyhow::Result<()> {
    let Some(f) = &r.failure else { return Ok(()) };
    if let Some(v) = r.commits.iter().find(|c| !c.published).map(|c| c.version) {
        outln!(
            "version {v} is committed, but publishing it is pending: {}",
            f.message
        )?;
    } else {
        outln!("stopped: {}", f.message)?;
    }
    if let Some(repair) = &f.repair {
        outln!("repair with: {repair}")?;
    }
    let left = r.count(Status::NotIngested);
    if left > 0 {
        outln!("{left} recording(s) not ingested (left where they are)")?;
    }
    Ok(())
}

pub(super) fn status_name(s: Status) -> &'static str {
    match s {
        Status::Ingested => "ingested",
        Status::Truncated => "truncated",
        Status::AlreadyPresent => "already present",
        Status::Rejected => "rejected",
        Status::Missing => "missing",
        Status::PublishPending => "publish pending",
        Status::NotIngested => "not ingested",
    }
}
