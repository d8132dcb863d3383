//! `collab-data repair DATASET`: finishes an interrupted publish and fixes what needs no
//! backup (strays moved to `_collab/lost+found/`, the live tree rebuilt); exit 1 when a
//! problem only a backup can fix remains.

use super::output::{outln, print_json};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset (the folder LeRobot opens).
    pub dataset: PathBuf,
    /// Print JSON instead of lines.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::remote::local_only(&args.dataset, "repair")?;
    let r = collab_curate::repair(&args.dataset, &super::store_options())?;
    if args.json {
        print_json(&r)?;
    } else {
        let name = args.dataset.display();
        for p in &r.found {
            outln!("{name}: found: {}: {}", p.path, p.reason)?;
        }
        for a in &r.actions {
            outln!("{name}: {a}")?;
        }
        for p in &r.unrepaired {
            outln!(
                "{name}: NOT repaired: {}: {} (restore it from a backup)",
                p.path,
                p.reason
            )?;
        }
        outln!(
            "{name}: {} — the live path shows version {}",
            if r.unrepaired.is_empty() {
                "ok"
            } else {
                "still damaged"
            },
            r.version
        )?;
    }
    Ok(if r.unrepaired.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
