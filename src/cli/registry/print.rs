//! The registry's human-readable tables.

use crate::cli::output::table;
use collab_registry::gate::Judgement;
use collab_registry::{AliasEvent, Decision, Evaluation, Lineage, Model, Resolved, Version};
use serde_json::{json, Value};

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map_or("-".into(), |v| v.to_string())
}

fn short(sha: &str) -> &str {
    sha.get(..12).unwrap_or(sha)
}

fn metric(v: &Version, key: &str) -> String {
    match v.metrics.get(key) {
        Some(Value::Number(n)) => match n.as_f64() {
            Some(f) if n.is_f64() => format!("{f:.4}"),
            _ => n.to_string(),
        },
        _ => "-".into(),
    }
}

pub fn models(models: &[Model]) -> String {
    let mut t = table(["model", "versions", "aliases", "created", "by"]);
    for m in models {
        let aliases: Vec<String> = m.aliases.iter().map(|(a, v)| format!("{a}={v}")).collect();
        t.add_row(vec![
            m.name.clone(),
            m.versions.to_string(),
            aliases.join(" "),
            m.created_at.clone(),
            m.created_by.clone(),
        ]);
    }
    format!("{t}\n{} models", models.len())
}

pub fn versions(model: &Model, versions: &[Version]) -> String {
    let mut t = table([
        "version", "aliases", "policy", "dataset", "parent", "steps", "loss", "weights", "created",
    ]);
    for v in versions {
        t.add_row(vec![
            v.version.to_string(),
            v.aliases.join(" "),
            v.policy.clone(),
            v.dataset.as_ref().map_or("-".into(), |d| d.display()),
            opt(v.parent.as_ref()),
            metric(v, "steps"),
            metric(v, "loss_last"),
            short(&v.weights_sha256).into(),
            v.created_at.clone(),
        ]);
    }
    format!("{}: {} versions\n{t}", model.name, model.versions)
}

pub fn version_detail(v: &Version, evals: &[Evaluation]) -> String {
    let mut t = table(["field", "value"]);
    let rows: Vec<(&str, String)> = vec![
        ("version", format!("{}@{}", v.model, v.version)),
        ("aliases", v.aliases.join(" ")),
        ("policy", v.policy.clone()),
        ("uri", v.uri.clone()),
        ("artifact sha256", v.artifact_sha256.clone()),
        ("weights sha256", v.weights_sha256.clone()),
        ("size", format!("{} bytes", v.size)),
        ("parent", opt(v.parent.as_ref())),
        (
            "dataset",
            v.dataset.as_ref().map_or("-".into(), |d| d.display()),
        ),
        (
            "dataset commit",
            opt(v.dataset.as_ref().and_then(|d| d.commit_sha256.clone())),
        ),
        ("metrics", v.metrics.to_string()),
        ("created", format!("{} by {}", v.created_at, v.created_by)),
    ];
    for (k, val) in rows {
        t.add_row(vec![k.to_string(), val]);
    }
    format!("{t}\n{}", evaluations(evals))
}

/// Evaluations without their per-episode lists (for `show`).
pub fn eval_summaries(evals: &[Evaluation]) -> Vec<Value> {
    evals
        .iter()
        .map(|e| {
            json!({
                "id": e.id, "model": e.model, "version": e.version, "suite": e.suite,
                "seed_set": e.seed_set, "mode": e.mode, "expert": e.expert, "status": e.status,
                "episodes": e.episodes.len(),
                "successes": e.episodes.iter().filter(|o| o.success).count(),
                "summary": e.summary, "source": e.source, "created_at": e.created_at,
                "created_by": e.created_by,
            })
        })
        .collect()
}

pub fn evaluations(evals: &[Evaluation]) -> String {
    let mut t = table([
        "id",
        "suite / seed set / mode",
        "status",
        "episodes",
        "success",
        "expert share",
        "created",
    ]);
    for e in evals {
        let n = e.episodes.len();
        let k = e.episodes.iter().filter(|o| o.success).count();
        let steps: i64 = e.episodes.iter().map(|o| o.steps).sum();
        let expert: i64 = e.episodes.iter().map(|o| o.expert_steps).sum();
        t.add_row(vec![
            e.id.to_string(),
            e.setting(),
            e.status.as_str().into(),
            n.to_string(),
            if n == 0 {
                "-".into()
            } else {
                format!("{:.1}%", 100.0 * k as f64 / n as f64)
            },
            crate::cli::output::fmt_share(expert as usize, steps as usize),
            e.created_at.clone(),
        ]);
    }
    format!("{t}\n{} evaluations", evals.len())
}

pub fn resolved_json(r: &Resolved) -> Value {
    let v = &r.version;
    json!({
        "model": v.model, "version": v.version, "aliases": v.aliases, "uri": v.uri,
        "path": r.path, "sha256": v.weights_sha256, "artifact_sha256": v.artifact_sha256,
        "policy": v.policy, "dataset": v.dataset.as_ref().map(|d| d.display()),
        "dataset_commit_sha256": v.dataset.as_ref().and_then(|d| d.commit_sha256.clone()),
        "metrics": v.metrics,
    })
}

pub fn resolved(r: &Resolved) -> String {
    let v = &r.version;
    format!(
        "{}@{}  {}\n  weights sha256  {}\n  dataset         {}\n  metrics         {}",
        v.model,
        v.version,
        v.uri,
        v.weights_sha256,
        v.dataset.as_ref().map_or("-".into(), |d| d.display()),
        v.metrics
    )
}

fn judgement(ev: &Value) -> Option<Judgement> {
    serde_json::from_value(ev.get("judgement")?.clone()).ok()
}

pub fn decision(d: &Decision) -> String {
    let mut out = format!(
        "decision {}: {}@{} for {} against {}: {}",
        d.id,
        d.model,
        d.candidate,
        d.alias,
        d.incumbent
            .map_or("no holder".into(), |v| format!("{}@{v}", d.model)),
        d.outcome.as_str().to_uppercase()
    );
    for r in &d.reasons {
        out.push_str(&format!("\n  - {r}"));
    }
    if let Some(j) = judgement(&d.evidence) {
        let mut t = table(["task", "episodes", "candidate", "incumbent", "drop"]);
        for row in &j.per_task {
            t.add_row(vec![
                row.task.clone(),
                row.episodes.to_string(),
                format!("{:.1}%", 100.0 * row.candidate_rate),
                row.incumbent_rate
                    .map_or("-".into(), |r| format!("{:.1}%", 100.0 * r)),
                row.drop.map_or("-".into(), |r| format!("{:+.3}", r)),
            ]);
        }
        out.push_str(&format!("\n{t}"));
        out.push_str(&format!(
            "\nsuccess {:.1}% vs {}; gain {}; McNemar (exact, one-sided) b = {}, c = {}, p = {}",
            100.0 * j.candidate_rate,
            j.incumbent_rate
                .map_or("-".into(), |r| format!("{:.1}%", 100.0 * r)),
            j.gain.map_or("-".into(), |g| format!("{g:+.3}")),
            j.b,
            j.c,
            j.p_value.map_or("-".into(), |p| format!("{p:.4}"))
        ));
        for c in &j.checks {
            out.push_str(&format!(
                "\n  {} {:<14} {:.4} (threshold {:.4})",
                if c.ok { "ok  " } else { "FAIL" },
                c.rule,
                c.value,
                c.threshold
            ));
        }
    }
    out
}

pub fn event_line(e: &AliasEvent) -> String {
    format!(
        "#{} {}: {} {} -> {} ({} by {}: {}{})",
        e.seq,
        e.model,
        e.alias,
        opt(e.from),
        e.to,
        e.kind.as_str(),
        e.who,
        e.why,
        e.decision
            .map_or(String::new(), |d| format!(", decision {d}"))
    )
}

pub fn history(events: &[AliasEvent]) -> String {
    let mut t = table([
        "seq", "alias", "from", "to", "kind", "who", "why", "decision", "at",
    ]);
    for e in events {
        t.add_row(vec![
            e.seq.to_string(),
            e.alias.clone(),
            opt(e.from),
            e.to.to_string(),
            e.kind.as_str().into(),
            e.who.clone(),
            e.why.clone(),
            opt(e.decision),
            e.at.clone(),
        ]);
    }
    format!("{t}\n{} alias moves", events.len())
}

pub fn lineage(l: &Lineage) -> String {
    let v = &l.version;
    let mut out = format!(
        "{}@{} ({}, weights {})",
        v.model,
        v.version,
        v.policy,
        short(&v.weights_sha256)
    );
    for a in &l.ancestors {
        out.push_str(&format!(
            "\n  <- fine-tuned from {}@{} ({})",
            a.model,
            a.version,
            short(&a.weights_sha256)
        ));
    }
    let Some(d) = &l.dataset else {
        out.push_str("\n  no dataset recorded");
        return out;
    };
    out.push_str(&format!(
        "\n  trained on {} (commit {}; selection {})",
        d.pin.display(),
        match d.commit_matches {
            Some(true) => "matches",
            Some(false) => "CHANGED since training",
            None => "not checked",
        },
        d.selection
    ));
    if let Some(why) = &d.unavailable {
        out.push_str(&format!("\n  episodes unavailable: {why}"));
        return out;
    }
    let mut t = table([
        "episode",
        "task",
        "source",
        "expert kind",
        "operator",
        "success",
        "frames used",
    ]);
    for e in &d.episodes {
        t.add_row(vec![
            e.episode_index.to_string(),
            e.task.clone(),
            opt(e.source.as_ref()),
            opt(e.expert_kind.as_ref()),
            opt(e.operator_id.as_ref().filter(|o| !o.is_empty())),
            opt(e.success),
            e.frames_used.to_string(),
        ]);
    }
    let counts = |m: &std::collections::BTreeMap<String, usize>| {
        m.iter()
            .map(|(k, n)| format!("{k} ({n})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    out.push_str(&format!(
        "\n{t}\n{} episodes, {} frames; sources: {}; expert kinds: {}; operators: {}",
        d.episodes.len(),
        d.frames_used,
        counts(&d.sources),
        counts(&d.expert_kinds),
        if d.operators.is_empty() {
            "-".into()
        } else {
            counts(&d.operators)
        }
    ));
    out
}
