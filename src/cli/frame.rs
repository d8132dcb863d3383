//! `collab-data frame`: one camera frame written to a PNG file; a frame that does not decode
//! is refused (exit 2, nothing written).

use super::output::outln;
use collab_curate::DatasetReader;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset, optionally pinned to a version (DIR, DIR@12, DIR@HEAD~1).
    #[arg(value_name = "DATASET[@VERSION]", value_parser = super::parse_ref)]
    pub dataset: collab_curate::DatasetRef,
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
    let reader = DatasetReader::open_ref(&super::remote::local_ref(
        &args.dataset,
        super::remote::Need::Version,
    )?)?;
    let camera = match args.camera {
        Some(c) => c,
        None => {
            let cams = reader.cameras();
            match cams.as_slice() {
                [only] => only.name.clone(),
                [] => anyhow::bail!("{}: the dataset has no camera features", args.dataset),
                many => anyhow::bail!(
                    "{}: several cameras ({}); choose one with --camera",
                    args.dataset,
                    many.iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }
        }
    };
    let png = reader.camera_frame_png(args.episode, args.frame, &camera)?;
    // A stored PNG comes back as it is: decode it, so a damaged one is refused, not exported.
    if let Err(reason) = collab_curate::validate::decode_image(&png) {
        let rec = reader.episode(args.episode)?;
        let file = reader.info().data_file(
            rec.data_chunk_index.max(0) as u64,
            rec.data_file_index.max(0) as u64,
        );
        anyhow::bail!(
            "{}: episode {} frame {} camera {}: the stored image in {file} {reason}; nothing written \
             to {} (`collab-data validate` lists every damaged image)",
            args.dataset,
            args.episode,
            args.frame,
            reader.camera(&camera)?.key,
            args.out.display()
        );
    }
    std::fs::write(&args.out, png).map_err(|e| anyhow::anyhow!("{}: {e}", args.out.display()))?;
    outln!("{}", args.out.display())?;
    Ok(ExitCode::SUCCESS)
}
