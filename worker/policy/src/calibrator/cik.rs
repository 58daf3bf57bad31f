//! CIK: constrained inverse kinematics with oracle identification of the faulted joint, the
//! study's baseline.
//!
//! OSC_POSE turns a commanded end-effector displacement into joint torques assuming all seven
//! joints move. With joint j held (a lock, or a range fault at its bound), the arm realises a
//! different end-effector motion. Per step, CIK models both with the operational-space dynamics
//! robosuite's controller uses (grip-site Jacobian J, joint-space inertia M):
//!
//! - the controller's decoupled wrench is `w = blkdiag(Λ_pos, Λ_ori) · kp ∘ δ` for the commanded
//!   displacement `δ = output_max ∘ a` (velocity terms are the same either way and drop out);
//! - the healthy arm's task-space acceleration is `A w` with `A = J M⁻¹ Jᵀ`;
//! - with joint j held, the arm has the other six: `A_c = J_c M_c⁻¹ J_cᵀ` (column j of J and row
//!   and column j of M removed).
//!
//! CIK solves `A_c w' = A w` for the wrench that makes the constrained arm move as the healthy one
//! would (damped least squares), maps it back to a displacement `δ'` and an action
//! `a' = δ' / output_max`, scaled down uniformly if any arm component leaves [−1, 1] (so the
//! direction survives); the gripper is untouched. A range-faulted joint counts as held only when
//! the controller would push it further into the bound it is within [`Cik::margin`] of; away from
//! the bounds the arm is healthy and CIK leaves the action alone.
//!
//! Friction is not a constraint CIK can impose: it refuses friction cells (the sweep grid never
//! creates them, see `faultgrid_schemas::CalibratorSpec::skip_reason`).

use faultgrid_env::LiberoEnv;
use faultgrid_schemas::{FaultKind, FaultSpec};
use nalgebra::{SMatrix, SVector};

use super::{Calibrator, CalibratorEpisode, CalibratorIdentity, CalibratorStart};
use crate::backbone::Action;
use crate::error::{Result, WorkerError};

type M6 = SMatrix<f64, 6, 6>;
type V6 = SVector<f64, 6>;

/// The CIK baseline.
#[derive(Debug, Clone, Copy)]
pub struct Cik {
    /// A range-faulted joint within this many radians of a bound counts as held against it.
    pub margin: f64,
    /// Tikhonov damping of the 6×6 solve, relative to the constrained operator's mean diagonal.
    pub damping: f64,
}

impl Default for Cik {
    fn default() -> Self {
        Cik {
            margin: 0.02,
            damping: 1e-3,
        }
    }
}

impl Cik {
    /// Its name.
    pub const NAME: &'static str = "cik";
    /// Bumped whenever the correction changes; recorded as the "checkpoint".
    pub const VERSION: &'static str = "cik-v1";
}

impl Calibrator for Cik {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: Self::NAME.into(),
            checkpoint: Self::VERSION.into(),
        }
    }

    fn uses_oracle_fault(&self) -> bool {
        true
    }

    fn start_episode(&self, start: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        if let FaultKind::Friction { .. } = start.fault.kind {
            return Err(WorkerError::CalibratorInapplicable {
                calibrator: Self::NAME.into(),
                fault: start.fault.to_string(),
                why: "friction is not a joint constraint CIK can impose".into(),
            });
        }
        let meta = &start.env.task().meta.controller;
        Ok(Box::new(CikEpisode {
            cik: *self,
            fault: start.fault,
            scale: V6::from_column_slice(&meta.output_max),
            kp: V6::from_column_slice(&meta.kp),
        }))
    }
}

struct CikEpisode {
    cik: Cik,
    fault: FaultSpec,
    scale: V6,
    kp: V6,
}

impl CalibratorEpisode for CikEpisode {
    fn calibrate(&mut self, _: &LiberoEnv, base: &[Action], execute: usize) -> Result<Vec<Action>> {
        // Corrected per step, from the state at that step (`before_step`).
        Ok(base[..execute].to_vec())
    }

    fn before_step(&mut self, env: &LiberoEnv, _: &Action, planned: Action) -> Result<Action> {
        let (Some(joint), Some(range)) = (
            self.fault.joint,
            env.fault().and_then(|f| f.constrained_range()),
        ) else {
            return Ok(planned); // healthy now (no fault, or outside its schedule)
        };
        Ok(self.correct(env, usize::from(joint), range, planned))
    }
}

impl CikEpisode {
    fn correct(&self, env: &LiberoEnv, j: usize, [lo, hi]: [f64; 2], a: Action) -> Action {
        let jac = env.arm_jacobian();
        let mass = env.arm_inertia();
        let Some(m_inv) = mass.try_inverse() else {
            return a;
        };
        let delta = V6::from_fn(|i, _| a[i] * self.scale[i]);
        let lambda = |a6: &M6| {
            let mut l = M6::zeros();
            for b in [0, 3] {
                let blk = a6.fixed_view::<3, 3>(b, b).into_owned();
                let inv = blk
                    .try_inverse()
                    .unwrap_or_else(SMatrix::<f64, 3, 3>::zeros);
                l.fixed_view_mut::<3, 3>(b, b).copy_from(&inv);
            }
            l
        };
        let a_full: M6 = jac * m_inv * jac.transpose();
        let wrench = lambda(&a_full) * self.kp.component_mul(&delta);

        // Is the joint held? A lock always; a range only at the bound it is pushed into.
        let q = env.arm_q()[j];
        let qdd = m_inv * jac.transpose() * wrench;
        let held = hi - lo < 1e-9
            || (qdd[j] > 0.0 && hi - q < self.cik.margin)
            || (qdd[j] < 0.0 && q - lo < self.cik.margin);
        if !held {
            return a;
        }

        // The six free joints.
        let keep: Vec<usize> = (0..7).filter(|&k| k != j).collect();
        let jc = SMatrix::<f64, 6, 6>::from_fn(|r, c| jac[(r, keep[c])]);
        let mc = SMatrix::<f64, 6, 6>::from_fn(|r, c| mass[(keep[r], keep[c])]);
        let Some(mc_inv) = mc.try_inverse() else {
            return a;
        };
        let a_c: M6 = jc * mc_inv * jc.transpose();
        let want = a_full * wrench;
        let mu = self.cik.damping * a_c.trace() / 6.0;
        let normal = a_c.transpose() * a_c + M6::identity() * (mu * mu);
        let Some(w2) = normal.try_inverse().map(|inv| inv * a_c.transpose() * want) else {
            return a;
        };
        // Back to a displacement: kp ∘ δ' = blkdiag(Λ_pos, Λ_ori)⁻¹ w'.
        let lambda_inv = {
            let mut l = M6::zeros();
            for b in [0, 3] {
                l.fixed_view_mut::<3, 3>(b, b)
                    .copy_from(&a_full.fixed_view::<3, 3>(b, b));
            }
            l
        };
        let delta2 = (lambda_inv * w2).component_div(&self.kp);
        let mut out = a;
        let arm: V6 = delta2.component_div(&self.scale);
        if arm.iter().any(|v| !v.is_finite()) {
            return a;
        }
        let peak = arm.amax();
        let shrink = if peak > 1.0 { 1.0 / peak } else { 1.0 };
        for i in 0..6 {
            out[i] = arm[i] * shrink;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_names_the_version() {
        let id = Cik::default().identity();
        assert_eq!(id.name, "cik");
        assert_eq!(id.checkpoint, Cik::VERSION);
        assert!(Cik::default().uses_oracle_fault());
    }
}
