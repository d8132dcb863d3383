//! The control clock and the alignment rule: which sample of each stream a tick takes, and
//! how stale it is.

use super::mapping::Rule;

/// Nanoseconds.
pub(crate) type Ns = i64;

/// The ticks `t0, t0 + 1/fps, …` up to and including `end`.
pub(crate) fn ticks(t0: Ns, end: Ns, fps: f64) -> Vec<Ns> {
    let mut out = Vec::new();
    let mut k = 0u64;
    loop {
        // From k each time (not by adding a rounded period) so no drift builds up.
        let t = t0 + (k as f64 * 1e9 / fps).round() as Ns;
        if t > end {
            return out;
        }
        out.push(t);
        k += 1;
    }
}

/// For each tick, the index of the sample the rule picks in `times` (sorted), and its
/// staleness in ns (`|tick - sample|`); `None` when the stream has no sample the rule can take
/// (previous: none at or before the tick).
pub(crate) fn select(times: &[Ns], ticks: &[Ns], rule: Rule) -> Vec<Option<(usize, Ns)>> {
    let mut out = Vec::with_capacity(ticks.len());
    // The first sample after the tick; ticks are increasing, so it only moves forward.
    let mut after = 0usize;
    for &t in ticks {
        while after < times.len() && times[after] <= t {
            after += 1;
        }
        let prev = after.checked_sub(1);
        let pick = match rule {
            Rule::Previous => prev.map(|i| (i, t - times[i])),
            Rule::Nearest => {
                let p = prev.map(|i| (i, t - times[i]));
                let n = (after < times.len()).then(|| (after, times[after] - t));
                match (p, n) {
                    // A tie goes to the earlier sample.
                    (Some(p), Some(n)) => Some(if n.1 < p.1 { n } else { p }),
                    (p, n) => p.or(n),
                }
            }
        };
        out.push(pick);
    }
    out
}

/// Staleness percentiles (seconds) of the picked samples.
pub(crate) fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    // Nearest rank, as numpy's `method="inverted_cdf"`, so tests can check it exactly.
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_include_the_end_and_do_not_drift() {
        assert_eq!(
            ticks(0, 300_000_000, 10.0),
            vec![0, 100_000_000, 200_000_000, 300_000_000]
        );
        let t = ticks(5, 10_000_000_005, 3.0);
        assert_eq!(t.len(), 31);
        assert_eq!(*t.last().unwrap(), 10_000_000_005);
    }

    #[test]
    fn previous_takes_the_latest_at_or_before_and_nearest_the_closest() {
        let times = [0, 40, 100];
        let ticks = [0, 30, 60, 75, 120];
        let p = select(&times, &ticks, Rule::Previous);
        assert_eq!(
            p,
            vec![
                Some((0, 0)),
                Some((0, 30)),
                Some((1, 20)),
                Some((1, 35)),
                Some((2, 20))
            ]
        );
        let n = select(&times, &ticks, Rule::Nearest);
        assert_eq!(
            n,
            vec![
                Some((0, 0)),
                Some((1, 10)),
                Some((1, 20)),
                Some((2, 25)),
                Some((2, 20))
            ]
        );
        assert_eq!(select(&[50], &[10], Rule::Previous), vec![None]);
        assert_eq!(select(&[50], &[10], Rule::Nearest), vec![Some((0, 40))]);
        // A tie goes to the earlier sample.
        assert_eq!(select(&[0, 20], &[10], Rule::Nearest), vec![Some((0, 10))]);
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&v, 0.5), Some(2.0));
        assert_eq!(percentile(&v, 0.95), Some(4.0));
        assert_eq!(percentile(&[], 0.5), None);
    }
}
