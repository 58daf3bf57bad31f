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
//!
//! With an encoder ([`encoder_recall`], `--encoder CKPT`) it also runs the regime encoder over
//! every window of the dataset and reports, per group, how often it says "faulted" (p ≥ ½ and
//! p ≥ the deployment gate), apart for windows where the arm moves and where it stands still,
//! and how often it names the locked joint.

use std::collections::BTreeSet;

use faultgrid_policy::calibrator::jparc::teacher::norm;

use faultgrid_policy::calibrator::jparc::infer::fault_probability;
use faultgrid_policy::calibrator::jparc::model::JparcModel;
use serde::Serialize;

use super::data::{Dataset, Rollout};
use super::train::{encoder_outputs, windows};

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

/// A window counts as "still" when no joint moved more than this in any of its steps (rad per
/// control step; 0.02 rad/s at LIBERO's 20 Hz). A lock shows in `Δq` only when the others move,
/// so a still window looks the same healthy or locked.
pub const STILL: f64 = 1e-3;

/// What the regime encoder says about one group of windows (`calibrator diagnose --encoder`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecallStats {
    /// `fault-free`, `lock:jK` or `all locks`.
    pub group: String,
    /// Windows (every step of every rollout in the group).
    pub windows: usize,
    /// Share of them that are still ([`STILL`]).
    pub still_share: f64,
    /// Share of moving windows with fault probability ≥ ½: recall for locks, the false-alarm
    /// rate for fault-free windows.
    pub faulted_moving: f64,
    /// The same over still windows.
    pub faulted_still: f64,
    /// Share of moving windows with probability ≥ the gate.
    pub gated_on_moving: f64,
    /// Share of still windows with probability ≥ the gate.
    pub gated_on_still: f64,
    /// Mean fault probability over all the group's windows.
    pub mean_probability: f64,
    /// For locks: share of moving windows whose most likely joint is the locked one.
    pub joint_right_moving: Option<f64>,
}

/// The encoder's fault probability and joint guess on every window of `ds`, grouped as
/// [`target_stats`] groups (all rollouts, kept or not: the encoder sees failures too), against
/// `gate`. On a dataset collected from init states the encoder did not train on, this is its
/// held-out recall.
pub fn encoder_recall(
    ds: &Dataset,
    model: &JparcModel,
    gate: f64,
) -> faultgrid_policy::error::Result<Vec<RecallStats>> {
    let window = model.config.encoder.window;
    let w = windows(ds, &model.config.norm, window, 1);
    let dq = candle_core::Tensor::from_slice(
        &w.batch.dq,
        (
            w.batch.len,
            window,
            faultgrid_policy::calibrator::jparc::tokens::JOINTS,
        ),
        &candle_core::Device::Cpu,
    )?;
    let (logit, guess) = encoder_outputs(&model.encoder, &dq)?;
    // The gate's own arithmetic, so "p ≥ gate" here is what deployment decides.
    let p: Vec<f64> = logit
        .iter()
        .map(|l| f64::from(fault_probability(*l)))
        .collect();
    let group = |name: String, keep: &dyn Fn(usize) -> bool| {
        let idx: Vec<usize> = (0..w.batch.len).filter(|&i| keep(i)).collect();
        let (still, moving): (Vec<usize>, Vec<usize>) =
            idx.iter().partition(|&&i| w.motion[i] < STILL);
        let share = |of: &[usize], f: &dyn Fn(usize) -> bool| {
            if of.is_empty() {
                0.0
            } else {
                of.iter().filter(|&&i| f(i)).count() as f64 / of.len() as f64
            }
        };
        let faulted = idx.first().is_some_and(|&i| w.faulted[i] > 0.5);
        RecallStats {
            group: name,
            windows: idx.len(),
            still_share: share(&idx, &|i| w.motion[i] < STILL),
            faulted_moving: share(&moving, &|i| p[i] >= 0.5),
            faulted_still: share(&still, &|i| p[i] >= 0.5),
            gated_on_moving: share(&moving, &|i| p[i] >= gate),
            gated_on_still: share(&still, &|i| p[i] >= gate),
            mean_probability: idx.iter().map(|&i| p[i]).sum::<f64>() / idx.len().max(1) as f64,
            joint_right_moving: faulted.then(|| share(&moving, &|i| guess[i] == w.joint[i])),
        }
    };
    let joints: BTreeSet<u32> = (0..w.batch.len)
        .filter(|&i| w.faulted[i] > 0.5)
        .map(|i| w.joint[i])
        .collect();
    let mut out = vec![group("fault-free".into(), &|i| w.faulted[i] < 0.5)];
    for &j in &joints {
        out.push(group(format!("lock:j{j}"), &|i| {
            w.faulted[i] > 0.5 && w.joint[i] == j
        }));
    }
    out.push(group("all locks".into(), &|i| w.faulted[i] > 0.5));
    Ok(out)
}

/// [`encoder_recall`] as a Markdown table.
pub fn recall_markdown(stats: &[RecallStats], gate: f64) -> String {
    let mut s = format!(
        "| windows of | windows | still | p ≥ 0.5, moving | p ≥ 0.5, still | p ≥ {gate}, moving | p ≥ {gate}, still | mean p | joint right, moving |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let pc = |v: f64| format!("{:.1}%", 100.0 * v);
    for t in stats {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.3} | {} |\n",
            t.group,
            t.windows,
            pc(t.still_share),
            pc(t.faulted_moving),
            pc(t.faulted_still),
            pc(t.gated_on_moving),
            pc(t.gated_on_still),
            t.mean_probability,
            t.joint_right_moving.map_or("–".into(), pc),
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
            label: a(exec),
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
            driven: false,
            success,
            rows,
            chunks: [0, 0],
        }
    }

    /// A dataset of `rows` cut into `rollouts`.
    fn dataset_of(rows: Vec<StepRow>, rollouts: Vec<Rollout>) -> Dataset {
        Dataset {
            meta: DatasetMeta {
                format: 1,
                backbone: "scripted@1".into(),
                scene_pack: "p".into(),
                tau: 0.02,
                teacher: Default::default(),
                drive: None,
                chunk_len: 8,
                rollouts,
            },
            rows,
            chunk_row: vec![],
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
        let ds = dataset_of(
            rows,
            vec![
                rollout("none", None, true, [0, 1]),
                rollout("lock:j2", Some(2), true, [1, 3]),
                rollout("lock:j4", Some(4), true, [3, 4]),
                rollout("lock:j5", Some(5), false, [4, 5]),
            ],
        );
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

    /// A fault-free rollout moving for 9 steps then still; lock:j2 and lock:j4 rollouts moving.
    fn moving_dataset() -> Dataset {
        let mut rows = Vec::new();
        let mut push = |q0: f64| {
            let mut r = row([0.1, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0; 3], [0.0; 3]);
            r.state[8] = q0;
            rows.push(r);
        };
        for t in 0..20 {
            push(0.01 * f64::from(t.min(9)));
        }
        for _ in 0..2 {
            for t in 0..10 {
                push(0.01 * f64::from(t));
            }
        }
        dataset_of(
            rows,
            vec![
                rollout("none", None, true, [0, 20]),
                rollout("lock:j2", Some(2), true, [20, 30]),
                rollout("lock:j4", Some(4), false, [30, 40]),
            ],
        )
    }

    /// A fresh encoder whose heads ignore the window: fault logit `fault`, joint 2 most likely.
    fn constant_encoder(fault: f32) -> JparcModel {
        use faultgrid_policy::calibrator::jparc::model::{JparcConfig, ResidualShape};
        let varmap = candle_nn::VarMap::new();
        let m = JparcModel::fresh(JparcConfig::untrained(ResidualShape::CPU), &varmap, 1).unwrap();
        let mut t = JparcModel::tensors_of(&varmap);
        let dev = candle_core::Device::Cpu;
        for head in ["fault_head", "joint_head"] {
            let w = format!("encoder.{head}.weight");
            let z = t[&w].zeros_like().unwrap();
            t.insert(w, z);
        }
        let joint_bias: Vec<f32> = (0..7).map(|j| if j == 2 { 5.0 } else { 0.0 }).collect();
        t.insert(
            "encoder.joint_head.bias".into(),
            candle_core::Tensor::from_slice(&joint_bias, 7, &dev).unwrap(),
        );
        t.insert(
            "encoder.fault_head.bias".into(),
            candle_core::Tensor::from_slice(&[fault], 1, &dev).unwrap(),
        );
        JparcModel::from_tensors(m.config, t, "h".into(), std::path::Path::new("x")).unwrap()
    }

    #[test]
    fn encoder_recall_splits_moving_and_still_windows_and_reads_the_gate() {
        let ds = moving_dataset();
        let sure = encoder_recall(&ds, &constant_encoder(5.0), 0.9).unwrap();
        let groups: Vec<&str> = sure.iter().map(|t| t.group.as_str()).collect();
        assert_eq!(groups, ["fault-free", "lock:j2", "lock:j4", "all locks"]);
        let free = &sure[0];
        // Window 6: steps 1..=14 see motion; step 0 and 15..19 are still.
        assert_eq!((free.windows, free.still_share), (20, 0.3));
        assert_eq!((free.faulted_moving, free.faulted_still), (1.0, 1.0));
        assert_eq!((free.gated_on_moving, free.gated_on_still), (1.0, 1.0));
        assert!((free.mean_probability - 1.0 / (1.0 + (-5.0f64).exp())).abs() < 1e-6);
        assert_eq!(free.joint_right_moving, None);
        assert_eq!(sure[1].joint_right_moving, Some(1.0), "joint 2 named");
        assert_eq!(sure[2].joint_right_moving, Some(0.0));
        assert_eq!((sure[3].windows, sure[3].still_share), (20, 0.1));
        // p = σ(1) = 0.73: faulted at ½, below a 0.9 gate.
        let unsure = encoder_recall(&ds, &constant_encoder(1.0), 0.9).unwrap();
        assert_eq!(
            (unsure[1].faulted_moving, unsure[1].gated_on_moving),
            (1.0, 0.0)
        );
        let none = encoder_recall(&ds, &constant_encoder(-5.0), 0.5).unwrap();
        assert!(
            none.iter()
                .all(|t| t.faulted_moving == 0.0 && t.gated_on_still == 0.0)
        );
        let table = recall_markdown(&unsure, 0.9);
        assert!(
            table.contains(
                "| lock:j2 | 10 | 10.0% | 100.0% | 100.0% | 0.0% | 0.0% | 0.731 | 100.0% |"
            ),
            "{table}"
        );
    }
}
