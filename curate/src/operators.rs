//! Human-effort and learning analytics (`collab-data report operators`): per operator and
//! collaboration round, how often the pair succeeded, how many steps the person took, how
//! that compares with the person doing everything (the `expert-only` schedule) on the same
//! seeds, and whether the person improved over rounds.
//!
//! Computed from the episodes table alone (`collab/*` columns and the `round`,
//! `episode_seed` keys the runtime writes into `collab/extra_json`, docs/recording-format.md),
//! so it reads no frame.
//!
//! Definitions (docs/operators-report.md):
//! - an episode's *operator* is `collab/operator_id`; its *round* is `extra_json.round`
//!   (0 where the recording names none); episodes without `collab/*` columns or without an
//!   operator are left out;
//! - *baseline* episodes are those of the `expert-only` schedule; every other schedule's are
//!   *collaboration* episodes, reported per (operator, round);
//! - *reduction*: over the collaboration episodes of a row that have baseline episodes on the
//!   same (task, episode seed), `1 - sum(expert steps) / sum(mean baseline expert steps of
//!   that seed)`; the baseline is the same operator's where there is one, else every
//!   operator's (`baseline_from`);
//! - *Pearson r* per operator: over its rounds, of the round number against the round's
//!   success rate and against its mean expert steps per episode (None below two rounds or
//!   where either side does not vary);
//! - *return on human effort*: successes per expert step.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::episodes::{CollabEpisode, EpisodeRecord};

/// The schedule name of pure teleoperation (`collab.schedules.ExpertOnly`).
pub const BASELINE_SCHEDULE: &str = "expert-only";

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OperatorsReport {
    /// Episodes with an operator (collaboration + baseline).
    pub episodes: usize,
    pub baseline_episodes: usize,
    pub operators: Vec<OperatorReport>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OperatorReport {
    pub operator: String,
    /// Collaboration episodes, per round (ascending).
    pub rounds: Vec<RoundRow>,
    /// All its collaboration rounds together.
    pub total: Totals,
    /// The operator's own baseline (expert-only) episodes.
    pub baseline: Option<Totals>,
    pub pearson_success_vs_round: Option<f64>,
    pub pearson_expert_steps_vs_round: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoundRow {
    pub round: i64,
    #[serde(flatten)]
    pub totals: Totals,
    /// Against pure teleoperation on the same seeds (None: no baseline on any of them).
    pub reduction: Option<Reduction>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Totals {
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// Frames the expert acted in, and all frames.
    pub expert_steps: i64,
    pub steps: i64,
    pub mean_expert_steps: f64,
    /// None without a success.
    pub steps_per_success: Option<f64>,
    pub expert_steps_per_success: Option<f64>,
    /// Successes per expert step (None without expert steps).
    pub successes_per_expert_step: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reduction {
    /// Collaboration episodes that had a baseline on their (task, seed).
    pub paired_episodes: usize,
    pub expert_steps: i64,
    pub baseline_expert_steps: f64,
    /// `1 - expert_steps / baseline_expert_steps`.
    pub expert_steps_reduction: f64,
    /// "operator" (its own baseline episodes) or "pooled" (every operator's).
    pub baseline_from: &'static str,
}

/// What one episode contributes.
struct Ep<'a> {
    meta: &'a CollabEpisode,
    length: i64,
    round: i64,
    seed: Option<i64>,
}

impl<'a> Ep<'a> {
    fn of(rec: &'a EpisodeRecord) -> Option<Self> {
        let meta = rec.collab.as_ref().filter(|c| !c.operator_id.is_empty())?;
        let extra: serde_json::Value = serde_json::from_str(&meta.extra_json).unwrap_or_default();
        Some(Ep {
            meta,
            length: rec.length,
            round: extra.get("round").and_then(int_of).unwrap_or(0),
            seed: extra.get("episode_seed").and_then(int_of),
        })
    }

    fn is_baseline(&self) -> bool {
        self.meta.schedule == BASELINE_SCHEDULE
    }

    fn key(&self) -> Option<(&'a str, i64)> {
        Some((self.meta.task_name.as_str(), self.seed?))
    }
}

/// A JSON integer, or a string holding one (session metadata values are strings).
fn int_of(v: &serde_json::Value) -> Option<i64> {
    v.as_i64().or_else(|| v.as_str()?.trim().parse().ok())
}

/// The report over `episodes` (a dataset's episodes table, in any order).
pub fn operators_report(episodes: &[EpisodeRecord]) -> OperatorsReport {
    let eps: Vec<Ep> = episodes.iter().filter_map(Ep::of).collect();
    let baselines = BaselineIndex::new(&eps);
    let mut by_operator: BTreeMap<&str, Vec<&Ep>> = BTreeMap::new();
    for e in &eps {
        by_operator.entry(&e.meta.operator_id).or_default().push(e);
    }
    let operators = by_operator
        .into_iter()
        .map(|(op, mine)| operator_report(op, &mine, &baselines))
        .collect();
    OperatorsReport {
        episodes: eps.len(),
        baseline_episodes: eps.iter().filter(|e| e.is_baseline()).count(),
        operators,
    }
}

fn operator_report<'a>(
    operator: &'a str,
    mine: &[&Ep<'a>],
    baselines: &BaselineIndex<'a>,
) -> OperatorReport {
    let (base, collab): (Vec<&Ep<'a>>, Vec<&Ep<'a>>) = mine.iter().partition(|e| e.is_baseline());
    let mut by_round: BTreeMap<i64, Vec<&Ep<'a>>> = BTreeMap::new();
    for e in &collab {
        by_round.entry(e.round).or_default().push(e);
    }
    let rounds: Vec<RoundRow> = by_round
        .into_iter()
        .map(|(round, eps)| RoundRow {
            round,
            totals: totals(&eps),
            reduction: baselines.reduction(operator, &eps),
        })
        .collect();
    let xs: Vec<f64> = rounds.iter().map(|r| r.round as f64).collect();
    let success: Vec<f64> = rounds.iter().map(|r| r.totals.success_rate).collect();
    let steps: Vec<f64> = rounds.iter().map(|r| r.totals.mean_expert_steps).collect();
    OperatorReport {
        operator: operator.to_string(),
        total: totals(&collab),
        baseline: (!base.is_empty()).then(|| totals(&base)),
        pearson_success_vs_round: pearson(&xs, &success),
        pearson_expert_steps_vs_round: pearson(&xs, &steps),
        rounds,
    }
}

fn totals(eps: &[&Ep]) -> Totals {
    let n = eps.len();
    let successes = eps.iter().filter(|e| e.meta.success).count();
    let expert_steps: i64 = eps.iter().map(|e| e.meta.expert_steps.max(0)).sum();
    let steps: i64 = eps.iter().map(|e| e.length.max(0)).sum();
    let per_success = |x: i64| (successes > 0).then(|| x as f64 / successes as f64);
    Totals {
        episodes: n,
        successes,
        success_rate: if n > 0 {
            successes as f64 / n as f64
        } else {
            0.0
        },
        expert_steps,
        steps,
        mean_expert_steps: if n > 0 {
            expert_steps as f64 / n as f64
        } else {
            0.0
        },
        steps_per_success: per_success(steps),
        expert_steps_per_success: per_success(expert_steps),
        successes_per_expert_step: (expert_steps > 0)
            .then(|| successes as f64 / expert_steps as f64),
    }
}

/// Baseline expert steps per (task, seed): every operator's, and each operator's own.
struct BaselineIndex<'a> {
    pooled: BTreeMap<(&'a str, i64), Vec<i64>>,
    own: BTreeMap<(&'a str, (&'a str, i64)), Vec<i64>>,
}

impl<'a> BaselineIndex<'a> {
    fn new(eps: &[Ep<'a>]) -> Self {
        let mut idx = BaselineIndex {
            pooled: BTreeMap::new(),
            own: BTreeMap::new(),
        };
        for e in eps.iter().filter(|e| e.is_baseline()) {
            if let Some(k) = e.key() {
                let steps = e.meta.expert_steps.max(0);
                idx.pooled.entry(k).or_default().push(steps);
                idx.own
                    .entry((e.meta.operator_id.as_str(), k))
                    .or_default()
                    .push(steps);
            }
        }
        idx
    }

    fn reduction(&self, operator: &'a str, eps: &[&Ep<'a>]) -> Option<Reduction> {
        let own_any = eps
            .iter()
            .filter_map(|e| e.key())
            .any(|k| self.own.contains_key(&(operator, k)));
        let lookup = |k: (&'a str, i64)| -> Option<&Vec<i64>> {
            if own_any {
                self.own.get(&(operator, k))
            } else {
                self.pooled.get(&k)
            }
        };
        let (mut paired, mut steps, mut base) = (0usize, 0i64, 0f64);
        for e in eps {
            if let Some(b) = e.key().and_then(lookup) {
                paired += 1;
                steps += e.meta.expert_steps.max(0);
                base += b.iter().sum::<i64>() as f64 / b.len() as f64;
            }
        }
        (paired > 0 && base > 0.0).then(|| Reduction {
            paired_episodes: paired,
            expert_steps: steps,
            baseline_expert_steps: base,
            expert_steps_reduction: 1.0 - steps as f64 / base,
            baseline_from: if own_any { "operator" } else { "pooled" },
        })
    }
}

/// Pearson's r of two equally long samples (None below two points or without variance).
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len();
    if n < 2 || y.len() != n {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n as f64;
    let my = y.iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearson_of_a_line_is_one_and_of_its_mirror_minus_one() {
        let x = [1.0, 2.0, 3.0];
        assert!((pearson(&x, &[2.0, 4.0, 6.0]).unwrap() - 1.0).abs() < 1e-12);
        assert!((pearson(&x, &[3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(pearson(&x, &[1.0, 1.0, 1.0]), None);
        assert_eq!(pearson(&[1.0], &[1.0]), None);
    }
}
