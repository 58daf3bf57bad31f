//! Statistics over episode outcomes: an interval for one success rate ([`wilson95`]) and a paired
//! test of two calibrators or backbones on the same episodes ([`Paired`], [`mcnemar_exact`]).
//!
//! They live in `schemas` because both sides use them: the orchestrator's result views and the
//! worker-side research commands (`calibrator eval`), which must not depend on the orchestrator.

/// The Wilson score 95% interval of `successes` out of `n` trials; `None` when `n = 0`.
///
/// Chosen over the normal (Wald) interval because cells have few episodes (50) and rates near 0
/// or 1, where Wald collapses to a zero-width interval.
pub fn wilson95(successes: u64, n: u64) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let z = 1.959_963_984_540_054_f64;
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt() / denom;
    Some(((centre - half).max(0.0), (centre + half).min(1.0)))
}

/// Outcomes of two arms on the same episodes (same task, init state and fault): `both`, `neither`,
/// and the discordant pairs `only_a` / `only_b` that a paired test weighs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Paired {
    /// Pairs both arms solved.
    pub both: u64,
    /// Pairs only arm A solved.
    pub only_a: u64,
    /// Pairs only arm B solved.
    pub only_b: u64,
    /// Pairs neither solved.
    pub neither: u64,
}

impl Paired {
    /// Count one pair.
    pub fn add(&mut self, a: bool, b: bool) {
        match (a, b) {
            (true, true) => self.both += 1,
            (true, false) => self.only_a += 1,
            (false, true) => self.only_b += 1,
            (false, false) => self.neither += 1,
        }
    }

    /// Pairs counted.
    pub fn n(&self) -> u64 {
        self.both + self.only_a + self.only_b + self.neither
    }

    /// B's success rate minus A's, in points (0 when empty).
    pub fn delta_points(&self) -> f64 {
        100.0 * (self.only_b as f64 - self.only_a as f64) / self.n().max(1) as f64
    }

    /// The exact McNemar test's two-sided p-value on the discordant pairs.
    pub fn p_value(&self) -> f64 {
        mcnemar_exact(self.only_a, self.only_b)
    }
}

/// The exact (binomial) McNemar test: two-sided p-value that `b` and `c` discordant pairs came
/// from arms with the same success rate, `min(1, 2 · P[X ≤ min(b, c)])` with `X ~ Bin(b + c, ½)`.
/// 1 when there are no discordant pairs.
///
/// Exact rather than the χ² approximation because cell rows have few discordant pairs (often
/// under 10), where the approximation is poor. Summed in log space, so it holds for any count.
pub fn mcnemar_exact(b: u64, c: u64) -> f64 {
    let n = b + c;
    let k = b.min(c);
    // ln C(n, i) − n ln 2, i = 0..=k, built up by C(n, i+1) = C(n, i) (n − i) / (i + 1).
    let mut ln_term = -(n as f64) * std::f64::consts::LN_2;
    let mut tail = 0.0;
    for i in 0..=k {
        tail += ln_term.exp();
        ln_term += ((n - i) as f64).ln() - ((i + 1) as f64).ln();
    }
    (2.0 * tail).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_reference_values() {
        // Reference: statsmodels proportion_confint(4, 10, method="wilson").
        let (lo, hi) = wilson95(4, 10).unwrap();
        assert!((lo - 0.168_180_3).abs() < 1e-6, "{lo}");
        assert!((hi - 0.687_326).abs() < 1e-5, "{hi}");
        let (lo, hi) = wilson95(0, 50).unwrap();
        assert!(lo.abs() < 1e-12, "{lo}");
        assert!((hi - 0.071_348).abs() < 1e-5, "{hi}");
        let (lo, hi) = wilson95(50, 50).unwrap();
        assert!((lo - 0.928_652).abs() < 1e-5, "{lo}");
        assert!((hi - 1.0).abs() < 1e-12, "{hi}");
        assert_eq!(wilson95(0, 0), None);
    }

    #[test]
    fn mcnemar_matches_scipy_binomtest() {
        // Reference: scipy.stats.binomtest(k, n, 0.5).pvalue (two-sided).
        for (b, c, p) in [
            (1, 4, 0.375),
            (10, 20, 0.098_737_146_705_389_05),
            (700, 800, 0.010_559_255_466_711_506),
            (0, 12, 0.000_488_281_25),
        ] {
            let got = mcnemar_exact(b, c);
            assert!(
                (got - p).abs() < 1e-9 * p.max(1e-3),
                "{b}/{c}: {got} vs {p}"
            );
            assert_eq!(got, mcnemar_exact(c, b), "symmetric");
        }
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        assert_eq!(mcnemar_exact(5, 5), 1.0);
    }

    #[test]
    fn paired_counts_discordant_pairs() {
        let mut p = Paired::default();
        for (a, b) in [
            (true, true),
            (true, false),
            (false, true),
            (false, true),
            (false, false),
        ] {
            p.add(a, b);
        }
        assert_eq!(
            (p.both, p.only_a, p.only_b, p.neither, p.n()),
            (1, 1, 2, 1, 5)
        );
        assert!((p.delta_points() - 20.0).abs() < 1e-12);
        assert_eq!(p.p_value(), mcnemar_exact(1, 2));
    }
}
