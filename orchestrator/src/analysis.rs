//! The study's analyses over recorded episodes.
//!
//! **Usage-weighted end-effector sensitivity** (the study's appendix B). Over the successful
//! fault-free episodes D of a policy, for each arm joint j:
//!
//! ```text
//! u_j(τ) = (max_t q_{t,j} − min_t q_{t,j}) / (q_j^max − q_j^min)        joint usage of rollout τ
//! ū_j    = mean over τ ∈ D of u_j(τ)
//! κ̄_j    = mean over τ ∈ D of (1/T_τ) Σ_t max_{s ∈ G} ‖J_s(q_t)[:, j]‖   G: gripper probe sites
//! S(j)   = ū_j κ̄_j,        S̃(j) = S(j) / max_k S(k)
//! ```
//!
//! Workers record the per-episode pieces in the episode's metrics (`faultgrid_policy::probe`):
//! `joint_range_used` (max − min), `joint_span` (the healthy limits' q^max − q^min) and
//! `probe_jacobian_norm` ((1/T) Σ_t max_s ‖J_s[:, j]‖). [`sensitivity`] is the arithmetic;
//! [`Views::sensitivity`] reads a sweep's episodes and puts lock success beside it.

use std::collections::BTreeMap;

use faultgrid_schemas::EpisodeMetrics;
use faultgrid_schemas::api::{
    Axis, JointSensitivity, ResultRow, SensitivityGroup, SensitivityReport,
};
use faultgrid_schemas::fault::ARM_JOINTS;

use crate::error::Result;
use crate::scheduler::sql;
use crate::views::Views;

const JOINTS: usize = ARM_JOINTS as usize;

/// One successful fault-free episode's measurements, as its worker recorded them.
#[derive(Debug, Clone, PartialEq)]
pub struct UsageSample {
    /// `max_t q_{t,j} − min_t q_{t,j}` (rad).
    pub range_used: [f64; JOINTS],
    /// `q_j^max − q_j^min` of the healthy robot's limits (rad).
    pub span: [f64; JOINTS],
    /// `(1/T) Σ_t max_s ‖J_s(q_t)[:, j]‖` (m/rad).
    pub probe_jacobian_norm: [f64; JOINTS],
}

impl UsageSample {
    /// [`UsageSample::from_metrics`] of a stored row's metrics; a row whose metrics do not parse
    /// (written by an older version) is no sample.
    pub fn from_stored(metrics: &str) -> Option<UsageSample> {
        let metrics: EpisodeMetrics = serde_json::from_str(metrics).ok()?;
        UsageSample::from_metrics(&metrics)
    }

    /// The sample in an episode's metrics; `None` when the worker did not record all three
    /// fields (an older worker), so the episode cannot count.
    pub fn from_metrics(metrics: &EpisodeMetrics) -> Option<UsageSample> {
        let m = metrics.measurements.as_ref()?;
        Some(UsageSample {
            range_used: m.joint_range_used,
            span: m.joint_span?,
            probe_jacobian_norm: m.probe_jacobian_norm?,
        })
    }
}

/// ū, κ̄, S and S̃ per joint over `samples` (all zero when there are none). A joint whose span
/// is not positive (no limits) has usage 0.
pub fn sensitivity(samples: &[UsageSample]) -> [JointSensitivity; JOINTS] {
    let n = samples.len().max(1) as f64;
    let mean = |f: &dyn Fn(&UsageSample) -> f64| samples.iter().map(f).sum::<f64>() / n;
    let mut out: [JointSensitivity; JOINTS] = std::array::from_fn(|j| {
        let usage = mean(&|s| {
            if s.span[j] > 0.0 {
                s.range_used[j] / s.span[j]
            } else {
                0.0
            }
        });
        let kappa = mean(&|s| s.probe_jacobian_norm[j]);
        JointSensitivity {
            joint: j as u8,
            usage,
            kappa,
            sensitivity: usage * kappa,
            normalised: 0.0,
            lock: None,
        }
    });
    let max = out.iter().map(|j| j.sensitivity).fold(0.0, f64::max);
    if max > 0.0 {
        for j in &mut out {
            j.normalised = j.sensitivity / max;
        }
    }
    out
}

impl Views {
    /// Sweep `id`'s usage-weighted sensitivity per (backbone, calibrator) with a fault-free cell,
    /// beside the success of whole-episode locks of each joint.
    pub async fn sensitivity(&self, id: i64) -> Result<SensitivityReport> {
        let table = self
            .results(
                id,
                &[
                    Axis::Backbone,
                    Axis::Calibrator,
                    Axis::Fault,
                    Axis::ReleaseAt,
                    Axis::Joint,
                ],
            )
            .await?;
        let rows: Vec<(String, String, String)> = sqlx::query_as(sql!("sensitivity_episodes"))
            .bind(id)
            .fetch_all(&self.reader)
            .await?;
        let mut samples: BTreeMap<(String, String), (Vec<UsageSample>, u64)> = BTreeMap::new();
        for (backbone, calibrator, metrics) in rows {
            let entry = samples.entry((backbone, calibrator)).or_default();
            match UsageSample::from_stored(&metrics) {
                Some(s) => entry.0.push(s),
                None => entry.1 += 1,
            }
        }
        let key = |r: &ResultRow, axis: &str| r.group[axis].as_str().unwrap_or_default().to_owned();
        let mut groups = Vec::new();
        for fault_free in table.rows.iter().filter(|r| r.group["fault"] == "none") {
            let policy = (key(fault_free, "backbone"), key(fault_free, "calibrator"));
            let (used, without) = samples.remove(&policy).unwrap_or_default();
            let mut joints = sensitivity(&used);
            for r in table.rows.iter().filter(|r| {
                r.group["fault"] == "lock"
                    && r.group["release_at"].is_null()
                    && (key(r, "backbone"), key(r, "calibrator")) == policy
            }) {
                if let Some(j) = r.group["joint"].as_u64().filter(|&j| j < JOINTS as u64) {
                    joints[j as usize].lock = Some(r.into());
                }
            }
            groups.push(SensitivityGroup {
                backbone: policy.0,
                calibrator: policy.1,
                episodes: used.len() as u64,
                episodes_without_metrics: without,
                joints: joints.to_vec(),
            });
        }
        Ok(SensitivityReport {
            sweep_id: id,
            groups,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultgrid_schemas::Measurements;

    /// Two rollouts worked by hand.
    ///
    /// Spans: every joint 2 rad except j3 (4 rad) and j6 (0: no limits).
    /// Rollout a: range used 1.0 on every joint; probe norms 0.5 on every joint.
    /// Rollout b: range used 0.5 on every joint except j1 (2.0); norms 0.1, except j1 0.3 and
    /// j3 0.7.
    ///
    /// ū:  j0 (0.5 + 0.25)/2 = 0.375; j1 (0.5 + 1.0)/2 = 0.75; j3 (0.25 + 0.125)/2 = 0.1875; j6 0
    /// κ̄:  j0 (0.5 + 0.1)/2 = 0.3;    j1 (0.5 + 0.3)/2 = 0.4;  j3 (0.5 + 0.7)/2 = 0.6;      j6 0.3
    /// S:  j0 0.1125;                 j1 0.3;                  j3 0.1125;                   j6 0
    /// S̃:  j0 0.375;                  j1 1;                    j3 0.375;                    j6 0
    #[test]
    fn sensitivity_matches_a_hand_computed_case() {
        let span = [2.0, 2.0, 2.0, 4.0, 2.0, 2.0, 0.0];
        let a = UsageSample {
            range_used: [1.0; 7],
            span,
            probe_jacobian_norm: [0.5; 7],
        };
        let b = UsageSample {
            range_used: [0.5, 2.0, 0.5, 0.5, 0.5, 0.5, 0.5],
            span,
            probe_jacobian_norm: [0.1, 0.3, 0.1, 0.7, 0.1, 0.1, 0.1],
        };
        let s = sensitivity(&[a, b]);
        let close = |x: f64, y: f64| (x - y).abs() < 1e-12;
        let want = [
            (0, 0.375, 0.3, 0.1125, 0.375),
            (1, 0.75, 0.4, 0.3, 1.0),
            (3, 0.1875, 0.6, 0.1125, 0.375),
            (6, 0.0, 0.3, 0.0, 0.0),
        ];
        for (j, usage, kappa, sens, norm) in want {
            let got = &s[j];
            assert!(
                close(got.usage, usage)
                    && close(got.kappa, kappa)
                    && close(got.sensitivity, sens)
                    && close(got.normalised, norm),
                "joint {j}: {got:?}"
            );
        }
        // j2, j4, j5 are like j0.
        for j in [2, 4, 5] {
            assert!(close(s[j].normalised, 0.375), "{:?}", s[j]);
        }
    }

    #[test]
    fn no_samples_give_zeros_not_nan() {
        for j in sensitivity(&[]) {
            assert_eq!((j.usage, j.kappa, j.normalised), (0.0, 0.0, 0.0));
        }
    }

    #[test]
    fn metrics_without_the_probe_fields_are_not_a_sample() {
        let with = EpisodeMetrics {
            measurements: Some(Measurements {
                joint_range_used: [1.0; 7],
                joint_span: Some([2.0; 7]),
                probe_jacobian_norm: Some([0.5; 7]),
                ..Measurements::default()
            }),
            ..EpisodeMetrics::default()
        };
        assert_eq!(
            UsageSample::from_metrics(&with),
            Some(UsageSample {
                range_used: [1.0; 7],
                span: [2.0; 7],
                probe_jacobian_norm: [0.5; 7],
            })
        );
        let mut old = with.clone();
        old.measurements.as_mut().unwrap().probe_jacobian_norm = None;
        assert_eq!(UsageSample::from_metrics(&old), None);
        // An infra error's report has no measurements at all.
        assert_eq!(UsageSample::from_metrics(&EpisodeMetrics::default()), None);
        // A stored row with a short array is not a sample (it does not parse as measurements).
        let mut short = serde_json::to_value(&with).unwrap();
        short["joint_span"] = serde_json::json!([2, 2]);
        assert_eq!(UsageSample::from_stored(&short.to_string()), None);
        assert!(UsageSample::from_stored(&serde_json::to_string(&with).unwrap()).is_some());
    }
}
