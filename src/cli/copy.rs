//! `collab-data copy SRC DST`: a dataset with its whole history to another store (a local
//! folder or `s3://bucket/prefix`), every object read back and checked at the destination.

use super::output::{outln, print_json};
use collab_curate::remote::copy::{download, upload, CopyReport};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset to copy: a local dataset (the folder LeRobot opens) or s3://BUCKET/PREFIX.
    #[arg(value_name = "SRC")]
    pub src: PathBuf,
    /// Where to: an empty s3://BUCKET/PREFIX, or a new local folder.
    #[arg(value_name = "DST")]
    pub dst: PathBuf,
    /// Print JSON instead of a line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let t0 = Instant::now();
    let src = super::remote::remote_url(&args.src)?;
    let dst = super::remote::remote_url(&args.dst)?;
    let r: CopyReport = match (src, dst) {
        (None, Some(url)) => upload(&args.src, &super::remote::open(&url)?)?,
        (Some(url), None) => download(
            &super::remote::open(&url)?,
            &args.dst,
            &super::store_options(),
        )?,
        (Some(_), Some(_)) => anyhow::bail!(
            "copy from one remote to another goes through a local folder: copy {} to a folder, then the folder to {}",
            args.src.display(),
            args.dst.display()
        ),
        (None, None) => anyhow::bail!(
            "both ends are local: use `collab-data checkout` for one version, or cp -a of the dataset and its .collab store"
        ),
    };
    let secs = t0.elapsed().as_secs_f64();
    if args.json {
        let mut v = serde_json::to_value(&r)?;
        v["src"] = serde_json::json!(args.src);
        v["dst"] = serde_json::json!(args.dst);
        v["seconds"] = serde_json::json!(secs);
        print_json(&v)?;
    } else {
        outln!(
            "{} -> {}: versions 0..={}, {} log objects, {} files ({} bytes), {} objects verified at the destination ({secs:.1} s)",
            args.src.display(),
            args.dst.display(),
            r.head,
            r.log_objects,
            r.files,
            r.bytes,
            r.verified
        )?;
    }
    Ok(ExitCode::SUCCESS)
}
