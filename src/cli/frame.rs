//! `collab-data frame`: one camera frame written to a PNG file.

use collab_curate::DatasetReader;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset root.
    pub dataset: PathBuf,
    #[arg(long)]
    pub episode: i64,
    /// Frame index within the episode.
    #[arg(long)]
    pub frame: i64,
    /// Camera name (`main`) or feature key (`observation.images.main`); the only camera by default.
    #[arg(long)]
    pub camera: Option<String>,
    /// Output PNG path.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open(&args.dataset)?;
    let camera = match args.camera {
        Some(c) => c,
        None => {
            let cams = reader.cameras();
            match cams.as_slice() {
                [only] => only.name.clone(),
                [] => anyhow::bail!("{}: the dataset has no camera features", args.dataset.display()),
                many => anyhow::bail!(
                    "{}: several cameras ({}); choose one with --camera",
                    args.dataset.display(),
                    many.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", ")
                ),
            }
        }
    };
    let png = reader.camera_frame_png(args.episode, args.frame, &camera)?;
    std::fs::write(&args.out, png).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    println!("{}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
