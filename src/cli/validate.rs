//! `collab-data validate`: every LeRobot v3.0 invariant and ours; exit 1 on any violation.
//! Decodes every stored image unless `--shallow`.

use super::output::{outln, print_json};
use super::DatasetArg;
use collab_curate::validate::{validate_with, ImageCheck, ValidateOptions};
use serde_json::json;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Images: by default every stored PNG/JPEG frame is decoded in full, on all cores, as \
    LeRobot decodes it when it loads the frame, so damage inside an image (a flipped byte in its \
    compressed data) is reported with its episode, frame and camera. That costs about 50 us of CPU \
    per 64x64 PNG frame (100 episodes x 200 frames: 1.4 s on 2 cores, 0.3 s with --shallow). \
    --shallow checks only each image's header (signature, size, pixel type) and misses such damage."
)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Check only each image's header (signature, size, pixel type), not its pixels: faster,
    /// and blind to damage inside an image.
    #[arg(long)]
    pub shallow: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let opts = ValidateOptions {
        images: if args.shallow {
            ImageCheck::Header
        } else {
            ImageCheck::Decode
        },
        ..Default::default()
    };
    let local = super::remote::local_ref(&args.ds.dataset, super::remote::Need::Version)?;
    let violations =
        collab_curate::versions::with_version_root(&local, |root| validate_with(root, &opts))?;
    let images = if args.shallow { "headers" } else { "decoded" };
    if args.ds.json {
        let rows: Vec<_> = violations
            .iter()
            .map(|v| json!({ "file": v.file, "field": v.field, "reason": v.reason }))
            .collect();
        print_json(&json!({
            "dataset": args.ds.dataset.to_string(),
            "valid": violations.is_empty(),
            "images": images,
            "violations": rows,
        }))?;
    } else if violations.is_empty() {
        let how = if args.shallow {
            " (image headers only: --shallow)"
        } else {
            ""
        };
        outln!("{}: valid{how}", args.ds.dataset)?;
    } else {
        for v in &violations {
            outln!("{}: {v}", args.ds.dataset)?;
        }
        outln!("{} violation(s)", violations.len())?;
    }
    Ok(if violations.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
