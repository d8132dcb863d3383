//! The exact one-sided McNemar test on paired binary outcomes.
//!
//! Of the pairs where the two policies disagree, `b` favour the candidate (it succeeded, the
//! incumbent failed) and `c` the incumbent. If neither is better, each disagreement is a fair
//! coin: `b ~ Binomial(b + c, 1/2)`. The p-value is `P(X >= b)`, exact (no normal
//! approximation: gate evaluations often have few disagreements).

/// `P(X >= b)` for `X ~ Binomial(b + c, 1/2)`; 1 when there are no disagreements.
pub fn mcnemar_exact_one_sided(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    // Sum the upper tail in log space: ln C(n, k) - n ln 2, accumulated from k = n down.
    let ln2 = std::f64::consts::LN_2;
    let mut ln_choose = 0.0f64; // ln C(n, n)
    let mut terms = Vec::with_capacity((n - b + 1) as usize);
    let mut k = n;
    loop {
        terms.push(ln_choose - n as f64 * ln2);
        if k == b {
            break;
        }
        // C(n, k-1) = C(n, k) * k / (n - k + 1)
        ln_choose += (k as f64).ln() - ((n - k + 1) as f64).ln();
        k -= 1;
    }
    let max = terms.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let p = max.exp() * terms.iter().map(|t| (t - max).exp()).sum::<f64>();
    p.min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_examples() {
        // b = 5, c = 0: (1/2)^5.
        assert!((mcnemar_exact_one_sided(5, 0) - 1.0 / 32.0).abs() < 1e-15);
        // b = 0: the whole distribution.
        assert!((mcnemar_exact_one_sided(0, 7) - 1.0).abs() < 1e-12);
        // b = 8, c = 2: (C(10,8) + C(10,9) + C(10,10)) / 1024 = 56 / 1024.
        assert!((mcnemar_exact_one_sided(8, 2) - 56.0 / 1024.0).abs() < 1e-14);
        assert_eq!(mcnemar_exact_one_sided(0, 0), 1.0);
        // Large n stays finite and tiny: b = 600, c = 400.
        let p = mcnemar_exact_one_sided(600, 400);
        assert!(p > 0.0 && p < 1e-9, "{p}");
    }
}
