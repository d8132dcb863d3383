//! `collab-data validate`: every LeRobot v3.0 invariant and ours; exit 1 on any violation.

use super::output::print_json;
use super::DatasetArg;
use serde_json::json;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let violations = collab_curate::validate(&args.ds.dataset);
    if args.ds.json {
        let rows: Vec<_> = violations
            .iter()
            .map(|v| json!({ "file": v.file, "field": v.field, "reason": v.reason }))
            .collect();
        print_json(&json!({ "dataset": args.ds.dataset, "valid": violations.is_empty(), "violations": rows }))?;
    } else if violations.is_empty() {
        println!("{}: valid", args.ds.dataset.display());
    } else {
        for v in &violations {
            println!("{}: {v}", args.ds.dataset.display());
        }
        println!("{} violation(s)", violations.len());
    }
    Ok(if violations.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
