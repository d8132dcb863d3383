//! `collab-data gc`: removes files no commit names (uncommitted staging, strays, temporary
//! files) once older than the grace period.

use super::output::{outln, print_json, table};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset root.
    pub dataset: PathBuf,
    /// Keep unnamed files younger than this (an append may still be writing them):
    /// e.g. 90s, 30m, 1h, 2d.
    #[arg(long, default_value = "1h", value_parser = parse_duration)]
    pub grace_period: Duration,
    /// Only say what would be removed.
    #[arg(long)]
    pub dry_run: bool,
    /// Also pack the commits up to the newest checkpoint into one log segment (their files
    /// are emptied; every version still reads, checks out and verifies): keeps the log a few
    /// MB however many versions it has.
    #[arg(long)]
    pub pack_log: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `90`, `90s`, `30m`, `1h`, `2d`.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let (num, unit) = s
        .find(|c: char| !c.is_ascii_digit())
        .map_or((s, ""), |i| s.split_at(i));
    let n: u64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (e.g. 90s, 30m, 1h, 2d)"))?;
    let secs = match unit.trim() {
        "" | "s" => n,
        "m" | "min" => n * 60,
        "h" => n * 3600,
        "d" => n * 86_400,
        u => return Err(format!("unknown unit {u:?} (s, m, h or d)")),
    };
    Ok(Duration::from_secs(secs))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::remote::local_only(&args.dataset, "gc")?;
    let r = collab_curate::gc_with(
        &args.dataset,
        &collab_curate::GcOptions {
            grace_period: args.grace_period,
            dry_run: args.dry_run,
            pack_log: args.pack_log,
        },
    )?;
    if args.json {
        print_json(&r)?;
        return Ok(ExitCode::SUCCESS);
    }
    let verb = if r.dry_run { "would remove" } else { "removed" };
    if !r.removed.is_empty() {
        let mut t = table([verb, "bytes", "age", "why"]);
        for i in &r.removed {
            t.add_row(vec![
                i.path.clone(),
                i.bytes.to_string(),
                format!("{}s", i.age_s),
                i.why.to_string(),
            ]);
        }
        outln!("{t}")?;
    }
    outln!(
        "{}: {verb} {} item(s), {} bytes freed; kept {} younger than {}s",
        args.dataset.display(),
        r.removed.len(),
        r.bytes_freed,
        r.kept.len(),
        r.grace_period_s
    )?;
    if let Some(p) = r.log_packed.as_ref().filter(|p| p.segment.is_some()) {
        outln!(
            "log: commits {}..={} packed ({} commit files, {} bytes -> {} byte segment)",
            p.first,
            p.last,
            p.commits_packed,
            p.commit_bytes,
            p.segment_bytes
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
