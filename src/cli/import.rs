//! `collab-data import`: foreign MCAP recordings (ROS 2 bags, protobuf or JSON channels) into
//! a dataset through a mapping file (docs/mapping.md). The same pipeline as `ingest`
//! (exactly-once by content, quarantine with located reasons, one commit per batch), read with
//! `collab_ingest::import_recording`; after the usual table, each file's validation report.
//!
//! Exit status as `ingest`; a mapping that does not load stops the run before anything is read
//! (status 2).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use collab_curate::pipeline::Reader;
use collab_ingest::{ImportReport, LoadedMapping};

use super::output::{outln, print_json, table};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ingest: super::ingest::Args,
    /// The mapping file (TOML, docs/mapping.md): topics and fields -> features, the control
    /// rate and the alignment rule.
    #[arg(long, value_name = "MAP.toml")]
    pub mapping: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mapping = match LoadedMapping::load(&args.mapping) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let (report, json) =
        super::ingest::ingest_with(args.ingest, Reader::Mapped(Arc::new(mapping)))?;
    if json {
        print_json(&report)?;
    } else {
        super::ingest::print_table(&report)?;
        for r in report.recordings.iter().filter_map(|r| r.import.as_deref()) {
            print_import(r)?;
        }
    }
    Ok(ExitCode::from(report.exit_code()))
}

fn ms(s: Option<f64>) -> String {
    // A frame a hair before its step would print as -0.0.
    s.map_or("-".into(), |s| {
        let v = s * 1e3;
        format!("{:.1}", if v.abs() < 0.05 { 0.0 } else { v })
    })
}

/// One file's validation report as tables.
pub(super) fn print_import(r: &ImportReport) -> anyhow::Result<()> {
    outln!()?;
    outln!(
        "{}: mapping {} ({} sample, {} Hz, staleness limit {} ms): {} ticks, {} steps, {} dropped{}",
        r.file,
        r.mapping,
        r.rule,
        r.fps,
        ms(Some(r.max_staleness_s)),
        r.ticks,
        r.steps,
        r.dropped,
        if r.dropped_by.is_empty() {
            String::new()
        } else {
            format!(
                " ({})",
                r.dropped_by
                    .iter()
                    .map(|(k, v)| format!("{k} stale: {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    )?;
    let mut t = table([
        "topic",
        "schema",
        "messages",
        "rate Hz",
        "gaps",
        "max interval ms",
        "used as",
    ]);
    for x in &r.topics {
        t.add_row(vec![
            x.topic.clone(),
            x.schema.clone(),
            x.messages.to_string(),
            x.rate_hz.map_or("-".into(), |h| format!("{h:.1}")),
            x.gaps.to_string(),
            ms(x.max_interval_s),
            if x.roles.is_empty() {
                "(ignored)".into()
            } else {
                x.roles.join(", ")
            },
        ]);
    }
    outln!("{t}")?;
    let mut t = table([
        "stream",
        "topic",
        "staleness p50 ms",
        "p95 ms",
        "max ms",
        "limit ms",
        "stale ticks",
    ]);
    for s in &r.streams {
        t.add_row(vec![
            s.role.clone(),
            s.topic.clone(),
            ms(s.staleness_p50_s),
            ms(s.staleness_p95_s),
            ms(s.staleness_max_s),
            ms(Some(s.max_staleness_s)),
            s.stale_ticks.to_string(),
        ]);
    }
    outln!("{t}")?;
    if !r.cameras.is_empty() {
        let mut t = table([
            "camera",
            "topic",
            "size",
            "stored as (from)",
            "offset mean ms",
            "max |offset| ms",
            "frames used / sent",
            "steps repeating a frame",
        ]);
        for c in &r.cameras {
            t.add_row(vec![
                c.name.clone(),
                c.topic.clone(),
                format!("{}x{}", c.width, c.height),
                format!("{} ({})", c.format, c.encoding),
                ms(c.offset_mean_s),
                ms(c.offset_max_abs_s),
                format!("{} / {}", c.frames_used, c.frames_in_span),
                c.steps_repeating.to_string(),
            ]);
        }
        outln!("{t}")?;
    }
    if r.episodes.len() > 1 || r.episodes.iter().any(|e| e.dropped > 0) {
        let mut t = table([
            "episode",
            "start s",
            "ticks",
            "steps",
            "dropped",
            "stored as",
        ]);
        for e in &r.episodes {
            t.add_row(vec![
                e.uid.clone(),
                format!("{:.3}", e.start_s),
                e.ticks.to_string(),
                e.steps.to_string(),
                e.dropped.to_string(),
                match e.episodes {
                    0 => "-".into(),
                    1 => "1 episode".into(),
                    n => format!("{n} episodes (split at drops)"),
                },
            ]);
        }
        outln!("{t}")?;
    }
    Ok(())
}
