//! `collab-data info`: what a dataset is, at a glance.

use super::output::{fmt_share, outln, print_json, table};
use super::DatasetArg;
use collab_curate::{DatasetReader, EpisodeRecord};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open_ref(&super::remote::local_ref(
        &args.ds.dataset,
        super::remote::Need::Version,
    )?)?;
    let mut summary = summary(&reader)?;
    // Named as the user named it (the live path), with the version read.
    summary["dataset"] = json!(args.ds.dataset.path());
    summary["version"] = json!(reader.version());
    if args.ds.json {
        print_json(&summary)?;
    } else {
        print_human(&reader, &summary)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Totals over the `collab/*` episode columns; `None` for datasets without them.
struct Collab {
    expert_frames: i64,
    successes: usize,
    sources: BTreeMap<String, usize>,
}

fn collab_totals(episodes: &[EpisodeRecord]) -> Option<Collab> {
    let mut c = Collab {
        expert_frames: 0,
        successes: 0,
        sources: BTreeMap::new(),
    };
    for ep in episodes {
        let meta = ep.collab.as_ref()?;
        c.expert_frames += meta.expert_steps;
        c.successes += usize::from(meta.success);
        *c.sources.entry(meta.source.clone()).or_default() += 1;
    }
    Some(c)
}

pub(crate) fn summary(reader: &DatasetReader) -> collab_curate::Result<Value> {
    let info = reader.info();
    let mut v = serde_json::to_value(info).unwrap_or(Value::Null);
    if let Some(c) = collab_totals(reader.episodes()?) {
        v["collab"] = json!({
            "expert_frames": c.expert_frames,
            "expert_share": if info.total_frames > 0 { c.expert_frames as f64 / info.total_frames as f64 } else { 0.0 },
            "successes": c.successes,
            "sources": c.sources,
        });
    }
    // Where the files are read from (the store of a versioned dataset).
    v["root"] = json!(reader.root());
    v["tasks"] = json!(reader.tasks());
    Ok(v)
}

fn print_human(reader: &DatasetReader, summary: &Value) -> anyhow::Result<()> {
    let info = reader.info();
    let version = reader
        .version()
        .map_or("no log".to_string(), |v| format!("version {v}"));
    outln!(
        "dataset      {} ({version})",
        summary["dataset"].as_str().unwrap_or_default()
    )?;
    outln!("format       LeRobot {}", info.codebase_version)?;
    outln!("robot        {}", info.robot_type.as_deref().unwrap_or("-"))?;
    outln!("fps          {}", info.fps)?;
    outln!("episodes     {}", info.total_episodes)?;
    outln!("frames       {}", info.total_frames)?;
    outln!("tasks        {}", info.total_tasks)?;
    if let Some(c) = summary.get("collab") {
        let expert = c["expert_frames"].as_i64().unwrap_or(0) as usize;
        let ok = c["successes"].as_u64().unwrap_or(0) as usize;
        outln!(
            "expert share {} ({} expert frames)",
            fmt_share(expert, info.total_frames as usize),
            expert
        )?;
        outln!(
            "success      {} ({} of {} episodes)",
            fmt_share(ok, info.total_episodes as usize),
            ok,
            info.total_episodes
        )?;
        let sources: Vec<String> = c["sources"]
            .as_object()
            .map(|m| m.iter().map(|(k, n)| format!("{k} ({n})")).collect())
            .unwrap_or_default();
        outln!("sources      {}", sources.join(", "))?;
    }
    let mut t = table(["feature", "dtype", "shape"]);
    for (key, f) in info.features.iter() {
        t.add_row(vec![
            key.to_string(),
            f.dtype.clone(),
            format!("{:?}", f.shape),
        ]);
    }
    outln!("{t}")
}
