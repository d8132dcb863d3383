//! `collab-data verify`: every version's commit, every file's checksum, every invariant;
//! exit 1 on any problem.

use super::output::{outln, print_json};
use super::DatasetArg;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::unpinned(&args.ds.dataset, "verify")?;
    let root = &super::remote::local_ref(&args.ds.dataset, super::remote::Need::All)?
        .path()
        .to_path_buf();
    let r = collab_curate::verify(root)?;
    if args.ds.json {
        print_json(&r)?;
    } else {
        for n in &r.notes {
            outln!("{}: note: {n}", root.display())?;
        }
        for p in &r.problems {
            outln!("{}: {p}", root.display())?;
        }
        let head = r.head.map_or("-".into(), |h| h.to_string());
        outln!(
            "{}: {} — HEAD {head}, {} versions, {} checkpoints, {} files ({:.1} MB) checked, {} problem(s)",
            root.display(),
            if r.ok() { "ok" } else { "BROKEN" },
            r.versions_checked,
            r.checkpoints_checked,
            r.files_checked,
            r.bytes_checked as f64 / 1e6,
            r.problems.len()
        )?;
    }
    Ok(if r.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
