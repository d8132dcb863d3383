//! `collab-data stats`: meta/stats.json, as a table or as JSON.

use super::output::{outln, print_json, table};
use super::DatasetArg;
use collab_curate::DatasetReader;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Only this feature.
    #[arg(long)]
    pub feature: Option<String>,
}

fn compact(v: &[f64]) -> String {
    let shown: Vec<String> = v.iter().take(4).map(|x| format!("{x:.4}")).collect();
    if v.len() > 4 {
        format!("[{}, …]", shown.join(", "))
    } else {
        format!("[{}]", shown.join(", "))
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open_ref(&super::remote::local_ref(
        &args.ds.dataset,
        super::remote::Need::Version,
    )?)?;
    let stats = reader
        .stats()?
        .ok_or_else(|| anyhow::anyhow!("{}: meta/stats.json is missing", args.ds.dataset))?;
    let wanted = |k: &str| args.feature.as_deref().is_none_or(|f| f == k);
    if let Some(f) = &args.feature {
        anyhow::ensure!(
            stats.get(f).is_some(),
            "{}: meta/stats.json has no feature `{f}`",
            args.ds.dataset
        );
    }
    if args.ds.json {
        let mut all = stats.to_json();
        if let Some(obj) = all.as_object_mut() {
            obj.retain(|k, _| wanted(k));
        }
        print_json(&all)?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut t = table(["feature", "count", "min", "max", "mean", "std"]);
    for (key, s) in stats.0.iter().filter(|(k, _)| wanted(k)) {
        t.add_row(vec![
            key.clone(),
            s.count.to_string(),
            compact(&s.min),
            compact(&s.max),
            compact(&s.mean),
            compact(&s.std),
        ]);
    }
    outln!("{t}")?;
    Ok(ExitCode::SUCCESS)
}
