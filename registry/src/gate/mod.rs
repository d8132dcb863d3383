//! The promotion gate: pairs the candidate's and the incumbent's evaluations episode by
//! episode and applies a `Rules` set. `decide` picks the evaluations and refuses what cannot
//! be compared; `judge` is the pure verdict on paired outcomes, and `recheck` re-derives a
//! stored decision from its evidence alone.

pub mod mcnemar;
pub mod rules;

pub use mcnemar::mcnemar_exact_one_sided;
pub use rules::Rules;

use crate::records::{EpisodeOutcome, EvalStatus, Evaluation, Outcome};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;

/// One paired episode: `(task, variant, seed)` and both outcomes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pair {
    pub task: String,
    pub variant: i64,
    pub seed: String,
    pub candidate: bool,
    /// None when there is no incumbent.
    pub incumbent: Option<bool>,
}

/// One rule's check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    pub rule: String,
    pub value: f64,
    pub threshold: f64,
    pub ok: bool,
}

/// A task's row of the evidence table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskRow {
    pub task: String,
    pub episodes: u64,
    pub candidate_successes: u64,
    pub incumbent_successes: Option<u64>,
    pub candidate_rate: f64,
    pub incumbent_rate: Option<f64>,
    /// incumbent rate - candidate rate (positive: the candidate is worse on this task).
    pub drop: Option<f64>,
}

/// The verdict on paired outcomes and everything it rests on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    pub outcome: Outcome,
    pub reasons: Vec<String>,
    pub per_task: Vec<TaskRow>,
    pub candidate_rate: f64,
    pub incumbent_rate: Option<f64>,
    pub gain: Option<f64>,
    /// Discordant pairs: b favour the candidate, c the incumbent.
    pub b: u64,
    pub c: u64,
    pub p_value: Option<f64>,
    pub checks: Vec<Check>,
}

/// The test the gate uses, named in the evidence.
pub const TEST_NAME: &str = "mcnemar-exact-one-sided";

fn rate(k: u64, n: u64) -> f64 {
    if n == 0 {
        0.0
    } else {
        k as f64 / n as f64
    }
}

/// The pure verdict: `pairs` are every paired episode (incumbent `None` throughout when the
/// alias has no holder, `has_incumbent` false).
pub fn judge(rules: &Rules, pairs: &[Pair], has_incumbent: bool) -> Judgement {
    let n = pairs.len() as u64;
    let mut by_task: BTreeMap<&str, (u64, u64, u64)> = BTreeMap::new();
    let (mut b, mut c, mut cand, mut inc) = (0u64, 0u64, 0u64, 0u64);
    for p in pairs {
        let row = by_task.entry(&p.task).or_default();
        row.0 += 1;
        row.1 += p.candidate as u64;
        row.2 += p.incumbent.unwrap_or(false) as u64;
        cand += p.candidate as u64;
        inc += p.incumbent.unwrap_or(false) as u64;
        match (p.candidate, p.incumbent) {
            (true, Some(false)) => b += 1,
            (false, Some(true)) => c += 1,
            _ => {}
        }
    }
    let per_task: Vec<TaskRow> = by_task
        .into_iter()
        .map(|(task, (k, cs, is))| TaskRow {
            task: task.into(),
            episodes: k,
            candidate_successes: cs,
            incumbent_successes: has_incumbent.then_some(is),
            candidate_rate: rate(cs, k),
            incumbent_rate: has_incumbent.then(|| rate(is, k)),
            drop: has_incumbent.then(|| rate(is, k) - rate(cs, k)),
        })
        .collect();
    let candidate_rate = rate(cand, n);
    let incumbent_rate = has_incumbent.then(|| rate(inc, n));
    let gain = incumbent_rate.map(|i| candidate_rate - i);
    let p_value = has_incumbent.then(|| mcnemar_exact_one_sided(b, c));
    // Rates are compared with a little slack so that 0.1 - 0.0 >= 0.1 holds as people mean it.
    const EPS: f64 = 1e-9;
    let mut checks = vec![
        Check {
            rule: "min_episodes".into(),
            value: n as f64,
            threshold: rules.min_episodes as f64,
            ok: n >= rules.min_episodes,
        },
        Check {
            rule: "min_success".into(),
            value: candidate_rate,
            threshold: rules.min_success,
            ok: candidate_rate + EPS >= rules.min_success,
        },
    ];
    if let Some(g) = gain {
        checks.push(Check {
            rule: "min_mean_gain".into(),
            value: g,
            threshold: rules.min_mean_gain,
            ok: g + EPS >= rules.min_mean_gain,
        });
        let worst = per_task
            .iter()
            .filter_map(|r| r.drop)
            .fold(f64::NEG_INFINITY, f64::max);
        let worst = if worst.is_finite() { worst } else { 0.0 };
        checks.push(Check {
            rule: "max_task_drop".into(),
            value: worst,
            threshold: rules.max_task_drop,
            ok: worst <= rules.max_task_drop + EPS,
        });
        if let (Some(alpha), Some(p)) = (rules.alpha, p_value) {
            checks.push(Check {
                rule: "alpha".into(),
                value: p,
                threshold: alpha,
                ok: p <= alpha,
            });
        }
    }
    let reasons: Vec<String> = checks
        .iter()
        .filter(|c| !c.ok)
        .map(|ck| match ck.rule.as_str() {
            "min_episodes" => format!(
                "{} paired episodes, the rules need {}",
                ck.value, ck.threshold
            ),
            "min_success" => format!(
                "success {:.3} is below the floor {:.3}",
                ck.value, ck.threshold
            ),
            "min_mean_gain" => format!("mean gain {:+.3} is below {:+.3}", ck.value, ck.threshold),
            "max_task_drop" => format!(
                "a task drops by {:.3}, more than {:.3}",
                ck.value, ck.threshold
            ),
            _ => format!(
                "McNemar p = {:.4} (b = {b}, c = {c}) is above alpha = {}",
                ck.value, ck.threshold
            ),
        })
        .collect();
    Judgement {
        outcome: if reasons.is_empty() {
            Outcome::Pass
        } else {
            Outcome::Fail
        },
        reasons,
        per_task,
        candidate_rate,
        incumbent_rate,
        gain,
        b,
        c,
        p_value,
        checks,
    }
}

/// A decision's outcome, reasons and evidence (before it is stored).
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub outcome: Outcome,
    pub reasons: Vec<String>,
    pub evidence: Value,
}

fn eval_ref(e: &Evaluation) -> Value {
    json!({
        "version": e.version, "evaluation_id": e.id, "suite": e.suite, "seed_set": e.seed_set,
        "mode": e.mode, "status": e.status, "episodes": e.episodes.len(),
        "suite_fingerprint": e.suite_fingerprint,
    })
}

fn refused(rules: &Rules, reason: String, extra: Value) -> Verdict {
    Verdict {
        outcome: Outcome::Refused,
        reasons: vec![reason],
        evidence: json!({"rules": rules, "test": TEST_NAME, "refused": true, "context": extra}),
    }
}

fn key(e: &EpisodeOutcome) -> (String, i64, String) {
    (e.task.clone(), e.variant, e.seed.clone())
}

/// Picks the evaluations to compare and decides. `candidate_evals` / `incumbent_evals` are
/// the versions' evaluations (oldest first); `incumbent` is None when the alias has no holder.
pub fn decide(
    rules: &Rules,
    candidate: i64,
    candidate_evals: &[Evaluation],
    incumbent: Option<(i64, &[Evaluation])>,
) -> Verdict {
    let matches = |e: &&Evaluation| {
        e.mode == rules.mode
            && rules.suite.as_ref().is_none_or(|s| *s == e.suite)
            && rules.seed_set.as_ref().is_none_or(|s| *s == e.seed_set)
    };
    let settings = |evals: &[Evaluation]| -> String {
        let mut s: Vec<String> = evals.iter().map(|e| e.setting()).collect();
        s.dedup();
        if s.is_empty() {
            "none".into()
        } else {
            s.join(", ")
        }
    };
    let want = format!(
        "{}/{}/{}",
        rules.suite.as_deref().unwrap_or("*"),
        rules.seed_set.as_deref().unwrap_or("*"),
        rules.mode
    );
    let Some(cand) = candidate_evals.iter().rev().find(matches) else {
        return refused(
            rules,
            format!(
                "version {candidate} has no evaluation on {want} (it has: {})",
                settings(candidate_evals)
            ),
            json!({"candidate": candidate}),
        );
    };
    if cand.status != EvalStatus::Complete {
        return refused(
            rules,
            format!(
                "the candidate's newest evaluation on {} (id {}) is {}: only a complete evaluation can promote",
                cand.setting(),
                cand.id,
                cand.status.as_str()
            ),
            json!({"candidate": eval_ref(cand)}),
        );
    }
    let pairs: Vec<Pair> = match incumbent {
        None => cand
            .episodes
            .iter()
            .map(|e| Pair {
                task: e.task.clone(),
                variant: e.variant,
                seed: e.seed.clone(),
                candidate: e.success,
                incumbent: None,
            })
            .collect(),
        Some((inc_version, inc_evals)) => {
            let same = |e: &&Evaluation| {
                e.suite == cand.suite && e.seed_set == cand.seed_set && e.mode == cand.mode
            };
            let Some(inc) = inc_evals.iter().rev().find(same) else {
                return refused(
                    rules,
                    format!(
                        "the incumbent (version {inc_version}) has no evaluation on {} to pair with the candidate's (it has: {})",
                        cand.setting(),
                        settings(inc_evals)
                    ),
                    json!({"candidate": eval_ref(cand), "incumbent_version": inc_version}),
                );
            };
            if inc.status != EvalStatus::Complete {
                return refused(
                    rules,
                    format!(
                        "the incumbent's newest evaluation on {} (id {}) is {}",
                        inc.setting(),
                        inc.id,
                        inc.status.as_str()
                    ),
                    json!({"candidate": eval_ref(cand), "incumbent": eval_ref(inc)}),
                );
            }
            if let (Some(a), Some(b)) = (&cand.suite_fingerprint, &inc.suite_fingerprint) {
                if a != b {
                    return refused(
                        rules,
                        format!("the two evaluations ran different task variants (suite fingerprints {a} and {b})"),
                        json!({"candidate": eval_ref(cand), "incumbent": eval_ref(inc)}),
                    );
                }
            }
            let theirs: BTreeMap<_, bool> =
                inc.episodes.iter().map(|e| (key(e), e.success)).collect();
            let ours: BTreeMap<_, bool> =
                cand.episodes.iter().map(|e| (key(e), e.success)).collect();
            let only_c = ours.keys().filter(|k| !theirs.contains_key(*k)).count();
            let only_i = theirs.keys().filter(|k| !ours.contains_key(*k)).count();
            if only_c + only_i > 0 {
                let example = ours
                    .keys()
                    .find(|k| !theirs.contains_key(*k))
                    .or_else(|| theirs.keys().find(|k| !ours.contains_key(*k)))
                    .map(|(t, v, s)| format!("{t} variant {v} seed {s}"))
                    .unwrap_or_default();
                return refused(
                    rules,
                    format!(
                        "the evaluations are not paired episode for episode: {only_c} episodes only in the candidate's, {only_i} only in the incumbent's (e.g. {example})"
                    ),
                    json!({"candidate": eval_ref(cand), "incumbent": eval_ref(inc)}),
                );
            }
            ours.into_iter()
                .map(|((task, variant, seed), success)| Pair {
                    incumbent: Some(theirs[&(task.clone(), variant, seed.clone())]),
                    task,
                    variant,
                    seed,
                    candidate: success,
                })
                .collect()
        }
    };
    let j = judge(rules, &pairs, incumbent.is_some());
    let inc_eval = incumbent.and_then(|(_, evals)| {
        evals
            .iter()
            .rev()
            .find(|e| e.suite == cand.suite && e.seed_set == cand.seed_set && e.mode == cand.mode)
    });
    Verdict {
        outcome: j.outcome,
        reasons: j.reasons.clone(),
        evidence: json!({
            "rules": rules,
            "test": TEST_NAME,
            "candidate": eval_ref(cand),
            "incumbent": inc_eval.map(eval_ref),
            "pairs": pairs,
            "has_incumbent": incumbent.is_some(),
            "judgement": j,
        }),
    }
}

/// Re-derives a stored decision's verdict from its evidence alone (the rules and the paired
/// outcomes it recorded): `Some(judgement)` to compare with what was stored, `None` for a
/// refusal (nothing was judged).
pub fn recheck(evidence: &Value) -> Result<Option<Judgement>, String> {
    let flag = |k: &str| evidence.get(k).and_then(Value::as_bool) == Some(true);
    if flag("refused") || flag("forced") {
        return Ok(None);
    }
    let rules: Rules =
        serde_json::from_value(evidence.get("rules").cloned().unwrap_or(Value::Null))
            .map_err(|e| format!("evidence.rules: {e}"))?;
    let pairs: Vec<Pair> =
        serde_json::from_value(evidence.get("pairs").cloned().unwrap_or(Value::Null))
            .map_err(|e| format!("evidence.pairs: {e}"))?;
    let has_incumbent = evidence
        .get("has_incumbent")
        .and_then(Value::as_bool)
        .unwrap_or_else(|| pairs.iter().any(|p| p.incumbent.is_some()));
    Ok(Some(judge(&rules, &pairs, has_incumbent)))
}
