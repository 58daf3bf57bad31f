//! `faultgrid calibrator diagnose --data DIR`: what a collected dataset asks the residual to learn.
//!
//! The residual is trained on `r* = a_exec,xyz − a_base,xyz` of the successful teacher rollouts
//! (`train::residual_samples`). Per group of rollouts (each locked joint, all of them, and the
//! fault-free references, whose targets are zero by construction) this counts:
//! - the steps, and the share of them whose target is non-zero (the teacher left the tube);
//! - where non-zero: the mean `‖r*‖` against the mean `‖a_base,xyz‖`, and the share of corrected
//!   actions with a translational component at the ±1 clip (a saturated, bang-bang target);
//! - the distance `‖x_i − x^ref_{i+1}‖` from the grip site to the waypoint the teacher compared it
//!   with, median and 90th percentile: how much of the tube's "deviation" is lag.
//!
//! Nothing is rolled out and nothing is trained: the numbers come from the stored rows alone.

use std::collections::BTreeSet;

use faultgrid_policy::calibrator::jparc::teacher::norm;

use serde::Serialize;

use super::data::{Dataset, Rollout};

/// A target counts as non-zero above this norm (the teacher copies the base action bit for bit
/// inside the tube, so inside-tube targets are exactly zero).
const NONZERO: f64 = 1e-12;
/// A component counts as clipped within this of ±1.
const CLIP_EPS: f64 = 1e-9;

/// One group's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TargetStats {
    /// `lock:jK`, `all locks` or `fault-free`.
    pub group: String,
    /// Rollouts in the group (successful teacher rollouts; every reference rollout).
    pub rollouts: usize,
    /// Steps in them.
    pub steps: usize,
    /// Share of steps with a non-zero target.
    pub nonzero_share: f64,
    /// Mean `‖r*‖` over the non-zero steps (0 when there are none).
    pub mean_target_norm: f64,
    /// Mean `‖a_base,xyz‖` over the same steps.
    pub mean_base_norm: f64,
    /// Share of the non-zero steps whose executed translation has a component at ±1.
    pub clipped_share: f64,
    /// Median of `‖x_i − x^ref_{i+1}‖` over the steps (m).
    pub tube_median_m: f64,
    /// Its 90th percentile (m).
    pub tube_p90_m: f64,
}

/// The `q`-quantile of `v` (nearest rank; 0 for an empty slice).
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

fn stats<'a>(
    ds: &Dataset,
    group: String,
    rollouts: impl Iterator<Item = &'a Rollout>,
) -> TargetStats {
    let (mut n_rollouts, mut steps, mut nonzero, mut clipped) = (0, 0, 0, 0);
    let (mut sum_r, mut sum_base) = (0.0, 0.0);
    let mut tube = Vec::new();
    for r in rollouts {
        n_rollouts += 1;
        for row in &ds.rows[r.rows[0]..r.rows[1]] {
            steps += 1;
            let target = norm(std::array::from_fn(|x| row.exec[x] - row.base[x]));
            tube.push(norm(std::array::from_fn(|x| row.eef[x] - row.reference[x])));
            if target > NONZERO {
                nonzero += 1;
                sum_r += target;
                sum_base += norm([row.base[0], row.base[1], row.base[2]]);
                if row.exec[..3].iter().any(|v| v.abs() >= 1.0 - CLIP_EPS) {
                    clipped += 1;
                }
            }
        }
    }
    let per = |x: f64, n: usize| if n == 0 { 0.0 } else { x / n as f64 };
    TargetStats {
        group,
        rollouts: n_rollouts,
        steps,
        nonzero_share: per(nonzero as f64, steps),
        mean_target_norm: per(sum_r, nonzero),
        mean_base_norm: per(sum_base, nonzero),
        clipped_share: per(clipped as f64, nonzero),
        tube_median_m: quantile(&mut tube, 0.5),
        tube_p90_m: quantile(&mut tube, 0.9),
    }
}

/// The figures per locked joint, for all locks together, and for the fault-free references.
pub fn target_stats(ds: &Dataset) -> Vec<TargetStats> {
    let joints: BTreeSet<u8> = ds.kept_teacher().filter_map(|r| r.joint).collect();
    let mut out: Vec<TargetStats> = joints
        .iter()
        .map(|&j| {
            let of_joint = ds.kept_teacher().filter(move |r| r.joint == Some(j));
            stats(ds, format!("lock:j{j}"), of_joint)
        })
        .collect();
    out.push(stats(ds, "all locks".into(), ds.kept_teacher()));
    let references = ds.meta.rollouts.iter().filter(|r| r.joint.is_none());
    out.push(stats(ds, "fault-free".into(), references));
    out
}

/// The figures as a Markdown table.
pub fn markdown(stats: &[TargetStats]) -> String {
    let mut s = String::from(
        "| group | rollouts | steps | non-zero targets | mean ‖r*‖ | mean ‖a_base,xyz‖ | clipped at ±1 | tube distance median / p90 (cm) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for t in stats {
        s.push_str(&format!(
            "| {} | {} | {} | {:.1}% | {:.3} | {:.3} | {:.1}% | {:.2} / {:.2} |\n",
            t.group,
            t.rollouts,
            t.steps,
            100.0 * t.nonzero_share,
            t.mean_target_norm,
            t.mean_base_norm,
            100.0 * t.clipped_share,
            100.0 * t.tube_median_m,
            100.0 * t.tube_p90_m,
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use faultgrid_policy::calibrator::jparc::teacher::StepRow;
    use faultgrid_policy::calibrator::jparc::tokens::STATE_DIM;

    use super::super::data::DatasetMeta;
    use super::*;

    fn row(base: [f64; 3], exec: [f64; 3], eef: [f64; 3], reference: [f64; 3]) -> StepRow {
        let a = |v: [f64; 3]| [v[0], v[1], v[2], 0.0, 0.0, 0.0, -1.0];
        StepRow {
            base: a(base),
            exec: a(exec),
            state: [0.0; STATE_DIM],
            eef,
            reference,
            chunk: None,
        }
    }

    fn rollout(fault: &str, joint: Option<u8>, success: bool, rows: [usize; 2]) -> Rollout {
        Rollout {
            task: "libero_spatial/0".into(),
            init: 0,
            fault: fault.into(),
            joint,
            success,
            rows,
            chunks: [0, 0],
        }
    }

    #[test]
    fn counts_targets_clips_and_lag_per_group() {
        let o = [0.0; 3];
        let rows = vec![
            // reference rollout: no teacher, reference = eef
            row(
                [0.3, 0.0, 0.0],
                [0.3, 0.0, 0.0],
                [0.1, 0.0, 0.0],
                [0.1, 0.0, 0.0],
            ),
            // lock:j2, kept: inside the tube (target 0, 1 cm lag), then redirected to the clip
            row([0.3, 0.4, 0.0], [0.3, 0.4, 0.0], o, [0.01, 0.0, 0.0]),
            row([0.3, 0.4, 0.0], [1.0, 0.4, 0.0], o, [0.03, 0.0, 0.0]),
            // lock:j4, kept: redirected, not clipped
            row([0.0, 0.0, 0.5], [0.0, 0.3, 0.5], o, [0.0, 0.04, 0.0]),
            // lock:j5, failed: not a training rollout, left out
            row([0.0, 0.0, 0.5], [0.0, 1.0, 0.5], o, [0.0, 0.5, 0.0]),
        ];
        let ds = Dataset {
            meta: DatasetMeta {
                format: 1,
                backbone: "scripted@1".into(),
                scene_pack: "p".into(),
                tau: 0.02,
                chunk_len: 8,
                rollouts: vec![
                    rollout("none", None, true, [0, 1]),
                    rollout("lock:j2", Some(2), true, [1, 3]),
                    rollout("lock:j4", Some(4), true, [3, 4]),
                    rollout("lock:j5", Some(5), false, [4, 5]),
                ],
            },
            rows,
            chunk_row: vec![],
        };
        let s = target_stats(&ds);
        let groups: Vec<&str> = s.iter().map(|t| t.group.as_str()).collect();
        assert_eq!(groups, ["lock:j2", "lock:j4", "all locks", "fault-free"]);
        let j2 = &s[0];
        assert_eq!((j2.rollouts, j2.steps), (1, 2));
        assert_eq!(j2.nonzero_share, 0.5);
        assert!((j2.mean_target_norm - 0.7).abs() < 1e-12);
        assert!((j2.mean_base_norm - 0.5).abs() < 1e-12);
        assert_eq!(j2.clipped_share, 1.0);
        assert_eq!((j2.tube_median_m, j2.tube_p90_m), (0.01, 0.03));
        let all = &s[2];
        assert_eq!((all.rollouts, all.steps), (2, 3));
        assert!((all.nonzero_share - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(all.clipped_share, 0.5);
        assert!((all.mean_target_norm - 0.5).abs() < 1e-12);
        let free = &s[3];
        assert_eq!((free.rollouts, free.steps, free.nonzero_share), (1, 1, 0.0));
        assert_eq!((free.tube_median_m, free.clipped_share), (0.0, 0.0));
        let table = markdown(&s);
        assert!(
            table.contains("| lock:j2 | 1 | 2 | 50.0% | 0.700 | 0.500 | 100.0% | 1.00 / 3.00 |"),
            "{table}"
        );
    }

    #[test]
    fn quantile_is_nearest_rank() {
        let mut v = vec![5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile(&mut v, 0.5), 3.0);
        assert_eq!(quantile(&mut v, 0.9), 5.0);
        assert_eq!(quantile(&mut v, 0.0), 1.0);
        assert_eq!(quantile(&mut [], 0.5), 0.0);
    }
}
