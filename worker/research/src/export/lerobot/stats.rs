//! Summary statistics as LeRobot stores them (`meta/stats.json` and each episode's `stats/…`
//! columns): min, max, mean, std, count and the quantiles q01 … q99, per dimension of a vector
//! feature, and per channel of a camera's pixels scaled to [0, 1] (shape [3, 1, 1]).

use serde_json::{Value, json};

/// Quantiles LeRobot's stats carry.
pub(super) const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Summary statistics of one feature, LeRobot's keys, each a tensor of the feature's stats shape.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Stats {
    /// The stats shape (`[n]` for a vector, `[3, 1, 1]` for an image).
    pub(super) shape: Vec<usize>,
    /// min, max, mean, std, then the quantiles, each `shape`'s product long.
    pub(super) values: Vec<(&'static str, Vec<f64>)>,
    /// Frames counted.
    pub(super) count: i64,
}

impl Stats {
    pub(super) fn json(&self) -> Value {
        let mut o = serde_json::Map::new();
        for (name, v) in &self.values {
            o.insert((*name).into(), nest(v, &self.shape));
        }
        o.insert("count".into(), json!([self.count]));
        Value::Object(o)
    }
}

/// `flat` (row-major) as nested JSON arrays of `shape`.
fn nest(flat: &[f64], shape: &[usize]) -> Value {
    match shape {
        [] | [_] => json!(flat),
        [d, rest @ ..] => {
            let step = flat.len() / d;
            Value::Array(flat.chunks(step).map(|c| nest(c, rest)).collect())
        }
    }
}

/// Linear-interpolated quantile `q` of ascending `sorted` (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Stats of `rows` (one value per dimension per frame).
pub(super) fn vector_stats(rows: &[Vec<f64>]) -> Stats {
    let dims = rows.first().map_or(0, Vec::len);
    let n = rows.len() as f64;
    let mut values: Vec<(&'static str, Vec<f64>)> = ["min", "max", "mean", "std"]
        .map(|k| (k, Vec::new()))
        .to_vec();
    values.extend(QUANTILES.map(|(k, _)| (k, Vec::new())));
    for d in 0..dims {
        let mut col: Vec<f64> = rows.iter().map(|r| r[d]).collect();
        col.sort_by(f64::total_cmp);
        let mean = col.iter().sum::<f64>() / n;
        let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let row = [col[0], col[col.len() - 1], mean, var.sqrt()];
        for (i, x) in row.into_iter().enumerate() {
            values[i].1.push(x);
        }
        for (i, (_, q)) in QUANTILES.iter().enumerate() {
            values[4 + i].1.push(quantile(&col, *q));
        }
    }
    Stats {
        shape: vec![dims],
        values,
        count: rows.len() as i64,
    }
}

/// Per-channel histograms of a camera's frames, pixel values 0..=255.
#[derive(Debug, Clone)]
pub(super) struct PixelHistogram {
    bins: [[u64; 256]; 3],
    frames: i64,
}

impl Default for PixelHistogram {
    fn default() -> Self {
        PixelHistogram {
            bins: [[0; 256]; 3],
            frames: 0,
        }
    }
}

impl PixelHistogram {
    pub(super) fn add(&mut self, rgb: &[u8]) {
        for px in rgb.chunks_exact(3) {
            for (bins, v) in self.bins.iter_mut().zip(px) {
                bins[usize::from(*v)] += 1;
            }
        }
        self.frames += 1;
    }

    pub(super) fn merge(&mut self, other: &PixelHistogram) {
        for (mine, theirs) in self.bins.iter_mut().zip(&other.bins) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                *m += t;
            }
        }
        self.frames += other.frames;
    }

    /// Stats of pixel values scaled to [0, 1], as LeRobot normalises images: shape [3, 1, 1].
    pub(super) fn stats(&self) -> Stats {
        let mut values: Vec<(&'static str, Vec<f64>)> = ["min", "max", "mean", "std"]
            .map(|k| (k, Vec::new()))
            .to_vec();
        values.extend(QUANTILES.map(|(k, _)| (k, Vec::new())));
        for bins in &self.bins {
            let n: u64 = bins.iter().sum();
            let value = |b: usize| b as f64 / 255.0;
            // The value of the pixel at ascending rank `r`.
            let at_rank = |r: u64| {
                let mut seen = 0;
                for (b, k) in bins.iter().enumerate() {
                    seen += k;
                    if seen > r {
                        return value(b);
                    }
                }
                1.0
            };
            let min = bins.iter().position(|k| *k > 0).map_or(0.0, value);
            let max = bins.iter().rposition(|k| *k > 0).map_or(0.0, value);
            let mean = bins
                .iter()
                .enumerate()
                .map(|(b, k)| value(b) * *k as f64)
                .sum::<f64>()
                / n.max(1) as f64;
            let var = bins
                .iter()
                .enumerate()
                .map(|(b, k)| (value(b) - mean).powi(2) * *k as f64)
                .sum::<f64>()
                / n.max(1) as f64;
            for (i, x) in [min, max, mean, var.sqrt()].into_iter().enumerate() {
                values[i].1.push(x);
            }
            for (i, (_, q)) in QUANTILES.iter().enumerate() {
                let pos = q * (n.max(1) - 1) as f64;
                let (lo, hi) = (at_rank(pos.floor() as u64), at_rank(pos.ceil() as u64));
                values[4 + i].1.push(lo + (hi - lo) * (pos - pos.floor()));
            }
        }
        Stats {
            shape: vec![3, 1, 1],
            values,
            count: self.frames,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert!((quantile(&v, 0.9) - 3.7).abs() < 1e-12);
    }

    #[test]
    fn vector_stats_are_per_dimension() {
        let s = vector_stats(&[vec![0.0, 10.0], vec![2.0, 10.0]]);
        assert_eq!(s.shape, vec![2]);
        assert_eq!(s.count, 2);
        let get = |k: &str| s.values.iter().find(|(n, _)| *n == k).unwrap().1.clone();
        assert_eq!(get("min"), vec![0.0, 10.0]);
        assert_eq!(get("mean"), vec![1.0, 10.0]);
        assert_eq!(get("std"), vec![1.0, 0.0]);
        assert_eq!(get("q50"), vec![1.0, 10.0]);
    }

    #[test]
    fn pixel_stats_match_the_direct_computation() {
        let mut h = PixelHistogram::default();
        // Two 2-pixel frames: red channel 0, 255, 51, 102.
        h.add(&[0, 10, 20, 255, 10, 20]);
        h.add(&[51, 10, 20, 102, 10, 20]);
        let s = h.stats();
        assert_eq!(s.shape, vec![3, 1, 1]);
        assert_eq!(s.count, 2);
        let get = |k: &str| s.values.iter().find(|(n, _)| *n == k).unwrap().1.clone();
        let red = [0.0, 1.0, 0.2, 0.4];
        let mean = red.iter().sum::<f64>() / 4.0;
        assert!((get("mean")[0] - mean).abs() < 1e-12);
        assert_eq!(get("min")[0], 0.0);
        assert_eq!(get("max")[0], 1.0);
        let mut sorted = red.to_vec();
        sorted.sort_by(f64::total_cmp);
        assert!((get("q50")[0] - quantile(&sorted, 0.5)).abs() < 1e-12);
        assert_eq!(get("std")[1], 0.0);
        assert_eq!(
            s.json()["mean"],
            json!([[[get("mean")[0]]], [[get("mean")[1]]], [[get("mean")[2]]]])
        );
    }
}
