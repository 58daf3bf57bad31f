//! Interval estimates for success rates.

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
}
