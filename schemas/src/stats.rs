//! Statistics over episode outcomes: an interval for one success rate ([`wilson95`]), a paired
//! test of two calibrators or backbones on the same episodes ([`Paired`], [`mcnemar_exact`]), and
//! the always-valid confidence sequence adaptive stopping looks at after every episode
//! ([`confidence_sequence`]).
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

impl std::ops::AddAssign for Paired {
    /// Pools another set of pairs into this one.
    fn add_assign(&mut self, other: Paired) {
        self.both += other.both;
        self.only_a += other.only_a;
        self.only_b += other.only_b;
        self.neither += other.neither;
    }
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

    /// A 95% interval for B's success rate minus A's on these pairs: Newcombe's (1998) hybrid
    /// score interval for paired proportions (his method 10), built from both arms' Wilson
    /// intervals and the correlation of the pairs. `None` when there are no pairs.
    ///
    /// Newcombe, "Improved confidence intervals for the difference between binomial proportions
    /// based on paired data", Statistics in Medicine 17 (1998) 2635–2650.
    pub fn newcombe95(&self) -> Option<(f64, f64)> {
        let n = self.n();
        let (l1, u1) = wilson95(self.both + self.only_a, n)?;
        let (l2, u2) = wilson95(self.both + self.only_b, n)?;
        let nf = n as f64;
        let p1 = (self.both + self.only_a) as f64 / nf;
        let p2 = (self.both + self.only_b) as f64 / nf;
        let (a, b, c, d) = (
            self.both as f64,
            self.only_a as f64,
            self.only_b as f64,
            self.neither as f64,
        );
        let denom = ((a + b) * (c + d) * (a + c) * (b + d)).sqrt();
        let phi = if denom > 0.0 {
            (a * d - b * c) / denom
        } else {
            0.0
        };
        let delta = p2 - p1;
        let lo = delta
            - ((p2 - l2).powi(2) - 2.0 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1).powi(2))
                .max(0.0)
                .sqrt();
        let hi = delta
            + ((u2 - p2).powi(2) - 2.0 * phi * (u2 - p2) * (p1 - l1) + (p1 - l1).powi(2))
                .max(0.0)
                .sqrt();
        Some((lo.max(-1.0), hi.min(1.0)))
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

/// The confidence sequence for a success rate after `successes` of `n` episodes: Robbins' (1970)
/// beta-binomial mixture with a uniform prior, `{p : M_n(p) < 1/alpha}` where
///
/// `M_n(p) = B(1 + S, 1 + n − S) / (p^S (1 − p)^(n − S))`
///
/// is a non-negative martingale with `M_0 = 1` when the true rate is `p`. By Ville's inequality,
/// `P(∃ n: p ∉ CS_n) ≤ alpha`: the interval may be looked at after every episode, and a cell
/// stopped at whichever look, without the error rate growing with the number of looks (Howard,
/// Ramdas, McAuliffe & Sekhon 2021, "Time-uniform, nonparametric, nonasymptotic confidence
/// sequences", Sec. 3; Waudby-Smith & Ramdas 2023). The price is width: at `n = 50` it is about
/// 1.5× the Wilson interval's, for a guarantee Wilson re-checked after every episode lacks.
///
/// Returns `(0, 1)` for `n = 0`. `successes ≤ n` and `0 < alpha < 1` are the caller's to keep.
pub fn confidence_sequence(successes: u64, n: u64, alpha: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (s, f) = (successes as f64, (n - successes) as f64);
    // ln B(1 + S, 1 + F) = ln S! + ln F! − ln (n + 1)!.
    let ln_fact = |k: u64| (1..=k).map(|i| (i as f64).ln()).sum::<f64>();
    let ln_beta = ln_fact(successes) + ln_fact(n - successes) - ln_fact(n + 1);
    // p is inside while S ln p + F ln(1 − p) > ln B − ln(1/alpha): a concave function of p with its
    // maximum at S/n, so the set is an interval around it, found by bisection on each side.
    let threshold = ln_beta + alpha.ln();
    let ll = |p: f64| {
        let a = if s > 0.0 { s * p.ln() } else { 0.0 };
        let b = if f > 0.0 { f * (1.0 - p).ln() } else { 0.0 };
        a + b
    };
    let centre = s / n as f64;
    let edge = |mut inside: f64, mut outside: f64| {
        for _ in 0..100 {
            let mid = 0.5 * (inside + outside);
            if ll(mid) > threshold {
                inside = mid;
            } else {
                outside = mid;
            }
        }
        inside
    };
    let lo = if successes == 0 {
        0.0
    } else {
        edge(centre, 0.0)
    };
    let hi = if successes == n {
        1.0
    } else {
        edge(centre, 1.0)
    };
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform draws in [0, 1) from a fixed 64-bit LCG: simulations that repeat exactly.
    fn lcg(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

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
    fn the_confidence_sequence_is_where_the_mixture_martingale_stays_below_one_over_alpha() {
        // The martingale recomputed directly, in f64 with the Beta function from the factorials,
        // at the ends and just outside.
        let m = |s: u64, n: u64, p: f64| {
            let fact = |k: u64| (1..=k).map(|i| i as f64).product::<f64>();
            let beta = fact(s) * fact(n - s) / fact(n + 1);
            beta / (p.powi(s as i32) * (1.0 - p).powi((n - s) as i32))
        };
        for (s, n) in [(0, 15), (3, 10), (25, 50), (48, 50), (50, 50), (7, 20)] {
            let (lo, hi) = confidence_sequence(s, n, 0.05);
            assert!(lo <= s as f64 / n as f64 && s as f64 / n as f64 <= hi);
            if lo > 0.0 {
                assert!((m(s, n, lo) - 20.0).abs() < 1e-6 * 20.0, "{s}/{n} lo {lo}");
                assert!(m(s, n, lo - 1e-4) > 20.0);
            }
            if hi < 1.0 {
                assert!((m(s, n, hi) - 20.0).abs() < 1e-6 * 20.0, "{s}/{n} hi {hi}");
                assert!(m(s, n, hi + 1e-4) > 20.0);
            }
            let (wl, wh) = wilson95(s, n).unwrap();
            assert!(
                hi - lo > wh - wl,
                "{s}/{n}: wider than Wilson, the price of looking often"
            );
        }
        // 0 of 15: the rate is below 1 − (1/16 · 1/20)^(1/15), in closed form.
        let (_, hi) = confidence_sequence(0, 15, 0.05);
        assert!(
            (hi - (1.0 - (1.0f64 / 320.0).powf(1.0 / 15.0))).abs() < 1e-12,
            "{hi}"
        );
        assert_eq!(confidence_sequence(0, 0, 0.05), (0.0, 1.0));
    }

    #[test]
    fn the_confidence_sequence_covers_under_every_look_at_its_rate() {
        // 4000 runs of 50 Bernoulli(0.3) episodes from a fixed LCG; a run errs if any of its 50
        // looks excludes 0.3. Ville bounds that by alpha = 0.05; Wilson re-checked at each look errs
        // far more often.
        let mut uniform = lcg(0x2545_f491_4f6c_dd1d);
        let (mut cs_err, mut wilson_err) = (0, 0);
        for _ in 0..4000 {
            let (mut s, mut cs_bad, mut w_bad) = (0, false, false);
            for n in 1..=50 {
                s += u64::from(uniform() < 0.3);
                let (lo, hi) = confidence_sequence(s, n, 0.05);
                cs_bad |= !(lo..=hi).contains(&0.3);
                let (lo, hi) = wilson95(s, n).unwrap();
                w_bad |= !(lo..=hi).contains(&0.3);
            }
            cs_err += u32::from(cs_bad);
            wilson_err += u32::from(w_bad);
        }
        assert!(
            cs_err < 200,
            "{cs_err} of 4000 runs left the sequence (alpha 5% = 200)"
        );
        assert!(
            wilson_err > 2 * cs_err.max(100),
            "Wilson re-checked errs more: {wilson_err}"
        );
    }

    #[test]
    fn the_paired_interval_covers_at_its_rate_and_pairing_narrows_it() {
        // Correlated pairs (A succeeds with 0.7; B copies A with probability 0.6, else draws
        // with 0.5): the true difference is 0.4·0.5 − 0.4·0.7 = −0.08.
        let mut uniform = lcg(0x9e37_79b9_7f4a_7c15);
        let truth = 0.4 * 0.5 - 0.4 * 0.7;
        let mut covered = 0;
        for _ in 0..2000 {
            let mut p = Paired::default();
            for _ in 0..50 {
                let a = uniform() < 0.7;
                let b = if uniform() < 0.6 { a } else { uniform() < 0.5 };
                p.add(a, b);
            }
            let (lo, hi) = p.newcombe95().unwrap();
            let d = p.delta_points() / 100.0;
            assert!(lo <= d && d <= hi, "{p:?}: {d} outside [{lo}, {hi}]");
            covered += u32::from(lo <= truth && truth <= hi);
        }
        assert!(
            (1860..=1980).contains(&covered),
            "{covered} of 2000 cover the truth"
        );
        // Identical arms: the interval is narrower than two independent Wilson intervals allow.
        let mut same = Paired::default();
        for i in 0..40 {
            same.add(i % 4 != 0, i % 4 != 0);
        }
        let (lo, hi) = same.newcombe95().unwrap();
        let (l, u) = wilson95(30, 40).unwrap();
        let unpaired = 2.0 * ((0.75 - l).powi(2) + (u - 0.75).powi(2)).sqrt();
        assert!(lo < 0.0 && 0.0 < hi, "[{lo}, {hi}]");
        assert!(
            hi - lo < unpaired / 4.0,
            "pairing narrows: {} vs {unpaired}",
            hi - lo
        );
        assert_eq!(Paired::default().newcombe95(), None);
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
