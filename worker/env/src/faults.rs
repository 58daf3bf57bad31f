//! Joint faults, applied to the compiled model and undone exactly.
//!
//! - `lock`: the joint's range collapses to its onset position, with the stiffest limit MuJoCo
//!   allows (solref time constant 2·timestep, solimp close to hard) and heavy joint damping, so
//!   the joint holds against full actuator torque.
//! - `range`: the range becomes `[q − s·R/2, q + s·R/2] ∩ [lo, hi]` (q onset position, s the
//!   original span, R the ratio), and nothing else changes: the new limits keep the model's own
//!   limit impedance (LIBERO's Panda: solref 0.02, solimp 0.9/0.95), as the study defines it.
//! - `range-stiff`: the same range with the lock's stiff limit, so a narrow range binds instead of
//!   springing (what `range` meant before issue 15; `worker/JPARC.md` measures the difference).
//! - `friction`: `frictionloss · scale + offset`, `damping · scale + offset`, and the actuator's
//!   force range scaled (from its control range when it had none).
//!
//! The onset is the first active control step (step 0 is right after the init state is set,
//! before the first action); a schedule's end restores the original parameters.

use faultgrid_schemas::{FaultKind, FaultSpec};
use mujoco_rs::mujoco_c::{mjModel, mjtObj};

use crate::error::{EnvError, Result};
use crate::pack::RobotMeta;
use crate::sim::{Sim, model_arrays as ma};

/// Limit impedance used for lock and range faults (see module docs).
const STIFF_SOLIMP: [f64; 5] = [0.99, 0.9999, 0.001, 0.5, 2.0];
/// Joint damping added while a joint is locked (N·m·s/rad); integrated implicitly by MuJoCo.
const LOCK_DAMPING: f64 = 1.0e4;

/// The per-joint parameters a fault may change.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JointParams {
    range: [f64; 2],
    limited: bool,
    solref: [f64; 2],
    solimp: [f64; 5],
    frictionloss: f64,
    damping: f64,
    forcerange: [f64; 2],
    forcelimited: bool,
}

/// Where the faulted joint lives in the model.
#[derive(Debug, Clone, Copy)]
struct JointIds {
    jnt: usize,
    qpos: usize,
    dof: usize,
    actuator: usize,
}

impl JointParams {
    fn read(m: &mut mjModel, j: JointIds) -> JointParams {
        let r = ma::jnt_range(m);
        let range = [r[2 * j.jnt], r[2 * j.jnt + 1]];
        let solref = ma::jnt_solref(m)[2 * j.jnt..2 * j.jnt + 2]
            .try_into()
            .expect("BUG: 2 solref entries");
        let solimp = ma::jnt_solimp(m)[5 * j.jnt..5 * j.jnt + 5]
            .try_into()
            .expect("BUG: 5 solimp entries");
        let f = ma::actuator_forcerange(m);
        let forcerange = [f[2 * j.actuator], f[2 * j.actuator + 1]];
        JointParams {
            range,
            limited: ma::jnt_limited(m)[j.jnt],
            solref,
            solimp,
            frictionloss: ma::dof_frictionloss(m)[j.dof],
            damping: ma::dof_damping(m)[j.dof],
            forcerange,
            forcelimited: ma::actuator_forcelimited(m)[j.actuator],
        }
    }

    fn write(&self, m: &mut mjModel, j: JointIds) {
        ma::jnt_range(m)[2 * j.jnt..2 * j.jnt + 2].copy_from_slice(&self.range);
        ma::jnt_limited(m)[j.jnt] = self.limited;
        ma::jnt_solref(m)[2 * j.jnt..2 * j.jnt + 2].copy_from_slice(&self.solref);
        ma::jnt_solimp(m)[5 * j.jnt..5 * j.jnt + 5].copy_from_slice(&self.solimp);
        ma::dof_frictionloss(m)[j.dof] = self.frictionloss;
        ma::dof_damping(m)[j.dof] = self.damping;
        ma::actuator_forcerange(m)[2 * j.actuator..2 * j.actuator + 2]
            .copy_from_slice(&self.forcerange);
        ma::actuator_forcelimited(m)[j.actuator] = self.forcelimited;
    }
}

/// `range:jK:R`: the span `s·R` centred on `q`, clipped to the original `[lo, hi]`.
fn range_around([lo, hi]: [f64; 2], q: f64, ratio: f64) -> [f64; 2] {
    let half = (hi - lo) * ratio / 2.0;
    [(q - half).clamp(lo, hi), (q + half).clamp(lo, hi)]
}

/// A fault bound to one env: knows the joint, the original parameters and whether it is on.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    spec: FaultSpec,
    ids: Option<JointIds>,
    original: Option<JointParams>,
    active: bool,
    onset_q: Option<f64>,
}

impl FaultInjector {
    /// Bind `spec` to the robot in `sim`.
    pub fn new(sim: &mut Sim, robot: &RobotMeta, spec: FaultSpec) -> Result<FaultInjector> {
        let ids = match (spec.kind, spec.joint) {
            (FaultKind::None, _) => None,
            (_, None) => return Err(EnvError::BadFaultJoint(u8::MAX)),
            (_, Some(j)) => {
                let jname = robot
                    .arm_joints
                    .get(j as usize)
                    .ok_or(EnvError::BadFaultJoint(j))?;
                let aname = robot
                    .arm_actuators
                    .get(j as usize)
                    .ok_or(EnvError::BadFaultJoint(j))?;
                let jnt = sim.id(mjtObj::mjOBJ_JOINT, jname)?;
                let actuator = sim.id(mjtObj::mjOBJ_ACTUATOR, aname)?;
                let m = sim.m();
                Some(JointIds {
                    jnt,
                    qpos: ma::jnt_qposadr(m)[jnt] as usize,
                    dof: ma::jnt_dofadr(m)[jnt] as usize,
                    actuator,
                })
            }
        };
        let original = ids.map(|j| JointParams::read(sim.m_mut(), j));
        Ok(FaultInjector {
            spec,
            ids,
            original,
            active: false,
            onset_q: None,
        })
    }

    /// The fault.
    pub fn spec(&self) -> &FaultSpec {
        &self.spec
    }

    /// Whether the fault is changing the model now.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// The joint position at the last onset.
    pub fn onset_q(&self) -> Option<f64> {
        self.onset_q
    }

    /// While a lock or range fault is active, the range it imposes on the joint (`[q, q]` for a
    /// lock); `None` otherwise. Oracle calibrators (CIK) read the constraint here.
    pub fn constrained_range(&self) -> Option<[f64; 2]> {
        let (orig, q) = (self.original?, self.onset_q?);
        if !self.active {
            return None;
        }
        match self.spec.kind {
            FaultKind::Lock => Some([q, q]),
            FaultKind::Range { ratio } | FaultKind::RangeStiff { ratio } => {
                Some(range_around(orig.range, q, ratio))
            }
            FaultKind::None | FaultKind::Friction { .. } => None,
        }
    }

    /// Bring the model in line with the schedule before control step `step`.
    pub fn update(&mut self, sim: &mut Sim, step: u32) {
        let want = self.spec.is_active(step);
        if want && !self.active {
            self.activate(sim);
        } else if !want && self.active {
            self.restore(sim);
        }
    }

    fn activate(&mut self, sim: &mut Sim) {
        let (Some(ids), Some(orig)) = (self.ids, self.original) else {
            return;
        };
        let q = sim.qpos()[ids.qpos];
        let timestep = sim.m().opt.timestep;
        let stiff = |p: &mut JointParams| {
            p.limited = true;
            p.solref = [2.0 * timestep, 1.0];
            p.solimp = STIFF_SOLIMP;
        };
        let mut p = orig;
        match self.spec.kind {
            FaultKind::None => return,
            FaultKind::Lock => {
                p.range = [q, q];
                p.damping = orig.damping + LOCK_DAMPING;
                stiff(&mut p);
            }
            FaultKind::Range { ratio } => {
                p.range = range_around(orig.range, q, ratio);
                p.limited = true;
            }
            FaultKind::RangeStiff { ratio } => {
                p.range = range_around(orig.range, q, ratio);
                stiff(&mut p);
            }
            FaultKind::Friction {
                scale,
                damping_scale,
                damping_offset,
                frictionloss_offset,
                forcerange_scale,
            } => {
                p.frictionloss = orig.frictionloss * scale + frictionloss_offset;
                p.damping = orig.damping * damping_scale + damping_offset;
                if forcerange_scale != 1.0 {
                    let base = if orig.forcelimited {
                        orig.forcerange
                    } else {
                        let g = ma::actuator_gear(sim.m_mut())[6 * ids.actuator];
                        let c = ma::actuator_ctrlrange(sim.m_mut());
                        [c[2 * ids.actuator] * g, c[2 * ids.actuator + 1] * g]
                    };
                    p.forcerange = [base[0] * forcerange_scale, base[1] * forcerange_scale];
                    p.forcelimited = true;
                }
            }
        }
        p.write(sim.m_mut(), ids);
        self.active = true;
        self.onset_q = Some(q);
    }

    /// Put the original parameters back (schedule end, or the env moving to another episode).
    pub fn restore(&mut self, sim: &mut Sim) {
        if let (Some(ids), Some(orig)) = (self.ids, self.original) {
            orig.write(sim.m_mut(), ids);
        }
        self.active = false;
    }
}
