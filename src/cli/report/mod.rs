//! `collab-data report`: analytics over a dataset's episodes table (no frame is read).

mod operators;
mod plot;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Report,
}

#[derive(Debug, clap::Subcommand)]
pub enum Report {
    /// Per operator and round: success, expert steps, steps per success, the reduction
    /// against pure teleoperation (expert-only) on the same seeds, Pearson r against round,
    /// successes per expert step; a table, --json, and PNG learning curves with --out.
    Operators(operators::Args),
}

pub fn run(args: Args) -> anyhow::Result<std::process::ExitCode> {
    match args.command {
        Report::Operators(a) => operators::run(a),
    }
}
