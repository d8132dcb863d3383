//! `collab-data report operators DATASET [--out DIR] [--json]` (definitions:
//! `collab_curate::operators`, docs/operators-report.md).

use super::super::output::{outln, print_json, table};
use super::super::DatasetArg;
use super::plot;
use collab_curate::operators::{operators_report, OperatorsReport};
use collab_curate::DatasetReader;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub ds: DatasetArg,
    /// Also write report.json and the learning curves (success_by_round.png,
    /// expert_steps_by_round.png) into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let reader = DatasetReader::open_ref(&crate::cli::remote::local_ref(
        &args.ds.dataset,
        crate::cli::remote::Need::Version,
    )?)?;
    let report = operators_report(reader.episodes()?);
    let doc = json!({
        "dataset": args.ds.dataset.path(),
        "version": reader.version(),
        "report": &report,
    });
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        let path = dir.join("report.json");
        std::fs::write(&path, serde_json::to_vec_pretty(&doc)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        plot::learning_curves(&report, dir)?;
    }
    if args.ds.json {
        print_json(&doc)?;
    } else {
        print_human(&report)?;
        if let Some(dir) = &args.out {
            outln!(
                "wrote {}/report.json and the learning curves",
                dir.display()
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn print_human(r: &OperatorsReport) -> anyhow::Result<()> {
    if r.operators.is_empty() {
        outln!("no episodes with an operator (collab/operator_id) in this dataset")?;
        return Ok(());
    }
    let mut t = table([
        "operator",
        "round",
        "episodes",
        "success",
        "expert steps/ep",
        "steps/success",
        "expert steps/success",
        "successes/expert step",
        "vs expert-only",
    ]);
    for op in &r.operators {
        for row in &op.rounds {
            let x = &row.totals;
            t.add_row(vec![
                op.operator.clone(),
                row.round.to_string(),
                x.episodes.to_string(),
                format!("{:.1}%", 100.0 * x.success_rate),
                format!("{:.1}", x.mean_expert_steps),
                opt(x.steps_per_success, 1),
                opt(x.expert_steps_per_success, 1),
                opt(x.successes_per_expert_step, 3),
                row.reduction.as_ref().map_or("-".into(), |d| {
                    format!(
                        "{:+.1}% steps ({} paired, {})",
                        -100.0 * d.expert_steps_reduction,
                        d.paired_episodes,
                        d.baseline_from
                    )
                }),
            ]);
        }
    }
    outln!("{t}")?;
    for op in &r.operators {
        let base = op.baseline.as_ref().map_or(String::new(), |b| {
            format!(
                "; expert-only: {} episodes, {:.1}% success, {:.1} steps/ep",
                b.episodes,
                100.0 * b.success_rate,
                b.mean_expert_steps
            )
        });
        outln!(
            "{}: r(success, round) {}, r(expert steps, round) {}{base}",
            op.operator,
            opt(op.pearson_success_vs_round, 2),
            opt(op.pearson_expert_steps_vs_round, 2)
        )?;
    }
    Ok(())
}
