//! The study's analyses and figures as the API serves them: the regime encoder's embedding,
//! usage-weighted end-effector sensitivity, and the figure kinds.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::ResultRow;

/// `faultgrid calibrator embed`: the regime encoder's latents `u` on rollouts under each fault,
/// projected onto their first two principal components (the study's embedding figure).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddingReport {
    /// Hash of the checkpoint whose encoder made the latents.
    pub encoder: String,
    /// Backbone identity that drove the rollouts (no calibrator).
    pub backbone: String,
    /// Latent dimension d_u.
    pub latent_dim: usize,
    /// Share of the latents' variance along each of the two components.
    pub explained: [f64; 2],
    /// One per chunk boundary of every rollout.
    pub points: Vec<EmbeddingPoint>,
}

/// One latent, projected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddingPoint {
    /// The rollout's fault, e.g. `lock:j2`, `friction:j4:300`, `none`.
    pub fault: String,
    /// The fault's kind: `none`, `lock`, `range`, `friction`.
    pub kind: String,
    /// The faulted joint (`None` fault-free).
    pub joint: Option<u8>,
    /// Task.
    pub task: String,
    /// Init state.
    pub init: usize,
    /// Control step (from the first action) at which the latent was taken.
    pub step: usize,
    /// First principal component.
    pub x: f64,
    /// Second principal component.
    pub y: f64,
}

/// `GET /api/sweeps/{id}/sensitivity`: usage-weighted end-effector sensitivity per joint (the
/// study's appendix B) next to the success of a whole-episode lock of that joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensitivityReport {
    /// The sweep.
    pub sweep_id: i64,
    /// One per (backbone, calibrator) of the sweep with a fault-free cell; the study's is the
    /// base policy's (`calibrator = "none"`).
    pub groups: Vec<SensitivityGroup>,
}

/// The sensitivity of one policy (backbone + calibrator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensitivityGroup {
    /// Backbone.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// Successful fault-free episodes the averages are over (|D|).
    pub episodes: u64,
    /// Successful fault-free episodes left out because their worker did not record the
    /// sensitivity metrics (`joint_span`, `probe_jacobian_norm`): recorded by an older worker.
    pub episodes_without_metrics: u64,
    /// Joints 0..=6.
    pub joints: Vec<JointSensitivity>,
}

/// One joint's sensitivity and lock success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointSensitivity {
    /// 0-based arm joint.
    pub joint: u8,
    /// ū_j: mean over episodes of the joint's range used divided by its limit span.
    pub usage: f64,
    /// κ̄_j: mean over episodes of the per-step maximum, over the gripper probe sites, of the
    /// translational Jacobian column norm ‖J_s[:, j]‖ (m/rad).
    pub kappa: f64,
    /// S(j) = ū_j κ̄_j.
    pub sensitivity: f64,
    /// S(j) / max_k S(k); 0 when every S is 0.
    pub normalised: f64,
    /// Success of the cells that lock this joint for the whole episode, for this policy; absent
    /// when the sweep has none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lock: Option<RateSummary>,
}

/// A success rate with its count and Wilson 95% interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RateSummary {
    /// Recorded episodes.
    pub n: u64,
    /// Successes.
    pub successes: u64,
    /// `successes / n`; null when `n = 0`.
    pub rate: Option<f64>,
    /// Lower end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_low: Option<f64>,
    /// Upper end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_high: Option<f64>,
}

impl From<&ResultRow> for RateSummary {
    fn from(r: &ResultRow) -> Self {
        RateSummary {
            n: r.n,
            successes: r.successes,
            rate: r.rate,
            ci95_low: r.ci95_low,
            ci95_high: r.ci95_high,
        }
    }
}

/// A figure of `GET /api/sweeps/{id}/figures/{kind}` and `faultgrid results plot --kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum FigureKind {
    /// Success rate per joint × fault level, one panel per backbone and calibrator.
    Heatmap,
    /// Success rate against friction scale, one line per joint (and policy), fault-free at 1.
    FrictionCurve,
    /// Success rate against the step a lock was released at (`release_at`), fault-free at 0.
    Accumulation,
    /// Normalised usage-weighted sensitivity per joint beside lock success per joint.
    Sensitivity,
}

impl FigureKind {
    /// Every kind.
    pub const ALL: [FigureKind; 4] = [
        FigureKind::Heatmap,
        FigureKind::FrictionCurve,
        FigureKind::Accumulation,
        FigureKind::Sensitivity,
    ];

    /// The kind's name in URLs and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            FigureKind::Heatmap => "heatmap",
            FigureKind::FrictionCurve => "friction-curve",
            FigureKind::Accumulation => "accumulation",
            FigureKind::Sensitivity => "sensitivity",
        }
    }
}

impl fmt::Display for FigureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for FigureKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FigureKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown figure `{s}`: expected heatmap, friction-curve, accumulation or sensitivity"
                )
            })
    }
}
