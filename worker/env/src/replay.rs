//! Open-loop replays: recorded actions applied verbatim (no evaluator wait steps, no policy),
//! for parity checks against LIBERO and for seeing what a fault does to a known motion.
//!
//! - [`replay`]: an action sequence from an init state under a fault, every step's full `qpos`,
//!   grip site and success recorded ([`Replay`], what `faultgrid env replay` writes).
//! - [`compare`]: LIBERO's own recorded reference actions of a task replayed healthy and under
//!   each fault: how far the grip site is pushed off the healthy path and how far the faulted
//!   joint still travels ([`FaultEffect`], what `faultgrid env compare` tabulates).

use faultgrid_schemas::{FaultSpec, TaskId};
use serde::{Deserialize, Serialize};

use crate::{EnvError, LiberoEnv, Result, ScenePack, mujoco_version};

/// A replayed action sequence, step by step (the `faultgrid env replay` output file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    /// `<suite>/<index>`.
    pub task: String,
    /// Init state index.
    pub init: usize,
    /// The fault injected at reset.
    pub fault: FaultSpec,
    /// The task's content hash in the pack.
    pub task_hash: String,
    /// MuJoCo version that simulated it.
    pub mujoco_version: String,
    /// Full `qpos` after each action.
    pub qpos: Vec<Vec<f64>>,
    /// Grip-site position after each action.
    pub eef_pos: Vec<[f64; 3]>,
    /// Whether every goal atom held after each action.
    pub success: Vec<bool>,
}

/// Apply `actions` verbatim to `task` from `init` under `fault`.
pub fn replay(
    pack: &ScenePack,
    task: TaskId,
    init: usize,
    fault: FaultSpec,
    actions: &[[f64; 7]],
) -> Result<Replay> {
    let data = pack.load_task(task)?;
    let task_hash = data.hash.clone();
    let mut env = LiberoEnv::new(data)?;
    env.reset(init, fault)?;
    let mut out = Replay {
        task: task.to_string(),
        init,
        fault,
        task_hash,
        mujoco_version: mujoco_version(),
        qpos: Vec::with_capacity(actions.len()),
        eef_pos: Vec::with_capacity(actions.len()),
        success: Vec::with_capacity(actions.len()),
    };
    for (i, a) in actions.iter().enumerate() {
        let r = env.step(a).map_err(|e| EnvError::Replay {
            step: i,
            reason: e.to_string(),
        })?;
        out.qpos.push(env.qpos().to_vec());
        out.eef_pos.push(env.eef_pos());
        out.success.push(r.success);
    }
    Ok(out)
}

/// What one fault does to LIBERO's reference motion of a task.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultEffect {
    /// The task.
    pub task: TaskId,
    /// The fault.
    pub fault: FaultSpec,
    /// Largest distance (m) between the grip site's faulted and healthy paths, step for step.
    pub eef_shift_m: f64,
    /// How far (rad) the faulted joint (j0 for `none`) strays from its start, faulted.
    pub joint_travel: f64,
    /// The same on the healthy robot.
    pub healthy_joint_travel: f64,
}

/// Replay the first reference rollout of each task healthy and under each of `faults`.
pub fn compare(
    pack: &ScenePack,
    tasks: &[TaskId],
    faults: &[FaultSpec],
) -> Result<Vec<FaultEffect>> {
    let mut out = Vec::with_capacity(tasks.len() * faults.len());
    for &task in tasks {
        let reference = pack.load_reference(task)?;
        let r = &reference.rollouts[0];
        let mut env = LiberoEnv::new(pack.load_task(task)?)?;
        type Trace = (Vec<[f64; 3]>, Vec<[f64; 7]>);
        let mut run = |fault: FaultSpec| -> Result<Trace> {
            env.reset(r.init, fault)?;
            let (mut eef, mut q) = (Vec::new(), Vec::new());
            for a in &r.actions {
                env.step(a)?;
                eef.push(env.eef_pos());
                q.push(env.arm_q());
            }
            Ok((eef, q))
        };
        let (eef0, q0) = run(FaultSpec::NONE)?;
        for &fault in faults {
            let (eef, q) = run(fault)?;
            let shift = eef
                .iter()
                .zip(&eef0)
                .map(|(a, b)| {
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            let j = fault.joint.unwrap_or(0) as usize;
            let travel =
                |q: &[[f64; 7]]| q.iter().map(|x| (x[j] - q[0][j]).abs()).fold(0.0, f64::max);
            out.push(FaultEffect {
                task,
                fault,
                eef_shift_m: shift,
                joint_travel: travel(&q),
                healthy_joint_travel: travel(&q0),
            });
        }
    }
    Ok(out)
}
