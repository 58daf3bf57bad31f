//! `scripted`: a privileged-state expert. It plans from object and fixture poses (grasp, lift,
//! carry, place) and re-plans at every chunk from the current simulation state, so it reacts to
//! what the (possibly faulted) body actually did. It never sees the fault: under a fault it fails
//! only because the arm does not go where it is told.
//!
//! # How it plans
//! The goal's atoms are handled in order (the goal's, except that a fixture is closed after what
//! goes into it), one skill per atom ([`skill`]). A skill turns the current
//! state into a short list of [`Segment`]s (move to a point with a given yaw and gripper command,
//! or hold for some steps). A chunk is produced by rolling a model of the OSC_POSE controller
//! ([`model::SiteModel`]) through those segments open-loop, so one chunk can finish a descent and
//! start closing the gripper. Where the skill stands ([`skill::Stage`]) is kept between chunks
//! but re-checked against the real state every time (an object that slipped out of the hand
//! sends the skill back to its approach).
//!
//! Deterministic: the same state gives the same chunk (no randomness, no clocks).

mod articulate;
mod model;
mod scene;
mod skill;

use faultgrid_env::LiberoEnv;
use nalgebra::{Matrix3, Vector3};

use crate::backbone::{Action, Backbone, BackboneEpisode, BackboneIdentity, EpisodeStart, Query};
use crate::error::{Result, WorkerError};
use model::{OscGains, POS_SCALE, ROT_SCALE, SiteModel, rotation_between};
use scene::Scene;
use skill::{Skill, Stage};

/// The scripted expert (no parameters: everything it needs is in the task metadata).
#[derive(Debug, Clone, Default)]
pub struct Scripted;

impl Scripted {
    /// Registry name.
    pub const NAME: &'static str = "scripted";
    /// Bumped whenever a change can change an action.
    pub const VERSION: &'static str = "5";
}

impl Backbone for Scripted {
    fn identity(&self) -> BackboneIdentity {
        BackboneIdentity {
            name: Self::NAME.into(),
            version: format!("{}-v{}", Self::NAME, Self::VERSION),
        }
    }

    fn uses_privileged_state(&self) -> bool {
        true
    }

    fn start_episode(&self, start: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>> {
        let env = start
            .env
            .ok_or_else(|| WorkerError::NeedsPrivilegedState(Self::NAME.into()))?;
        Ok(Box::new(ScriptedEpisode::new(env)?))
    }
}

/// One waypoint of a plan.
#[derive(Debug, Clone)]
pub(crate) struct Segment {
    /// The skill stage this segment belongs to.
    pub stage: Stage,
    /// Grip-site target.
    pub target: Vector3<f64>,
    /// Grip-site orientation to reach (world frame; see [`Scene::down`] for the usual one).
    pub rot: Matrix3<f64>,
    /// Gripper state to reach: −1 fully open, +1 closed, in between partly open (the env's
    /// gripper integrates the sign of the command, so 0 holds the opening).
    pub grip: f64,
    /// Largest position action norm (1 is the controller's full 5 cm step).
    pub vmax: f64,
    /// When the segment is over.
    pub done: Done,
}

/// When a segment is over.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Done {
    /// Within `tol` of the target, rotation within `rot_tol`, slower than `speed`.
    Reached { tol: f64, rot_tol: f64, speed: f64 },
    /// After this many steps in the segment.
    Steps(u32),
}

struct ScriptedEpisode {
    scene: Scene,
    skills: Vec<Skill>,
    current: usize,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    gains: OscGains,
    /// The env's gripper state as our commands drove it (it integrates the command's sign).
    grip_state: f64,
    /// Gripper state change per control step at a non-zero command.
    grip_rate: f64,
    /// The last chunk and the step it was asked at, to replay what was executed of it.
    last: Option<(u32, Vec<Action>)>,
    /// Integral correction added to targets: the OSC law has no integral term, so near joint
    /// limits or under load the arm settles short of its goal. Learned from where the arm came to
    /// rest versus where the model said it would.
    bias: Vector3<f64>,
    /// The (uncorrected) target the last chunk's model came to rest at, if it did.
    settle_target: Option<Vector3<f64>>,
}

impl ScriptedEpisode {
    fn new(env: &LiberoEnv) -> Result<ScriptedEpisode> {
        let task = env.task();
        let scene = Scene::new(task, env)?;
        let mut skills = Vec::new();
        for i in Skill::order(&task.meta.goal, env)? {
            let atom = &task.meta.goal[i];
            skills.extend(Skill::precondition(atom, env)?);
            skills.push(Skill::for_atom(i, atom, &scene, env)?);
        }
        Skill::share_regions(&mut skills, &scene, env.sim());
        let c = &task.meta.controller;
        let nv = task.meta.nv;
        Ok(ScriptedEpisode {
            scene,
            skills,
            current: 0,
            jacp: vec![0.0; 3 * nv],
            jacr: vec![0.0; 3 * nv],
            gains: OscGains {
                kp: [c.kp[0], c.kp[3]],
                kd: [c.kd[0], c.kd[3]],
                substeps: c.control_substeps,
                dt: env.sim().m().opt.timestep,
            },
            // Reset leaves the gripper at 0; the evaluator's wait steps open it fully.
            grip_state: (-grip_rate(task) * f64::from(task.meta.wait_steps)).max(-1.0),
            grip_rate: grip_rate(task),
            last: None,
            bias: Vector3::zeros(),
            settle_target: None,
        })
    }
}

fn grip_rate(task: &faultgrid_env::TaskData) -> f64 {
    task.meta.robot.gripper_speed * f64::from(task.meta.controller.control_substeps)
}

/// The gripper state after one command.
fn grip_after(state: f64, command: f64, rate: f64) -> f64 {
    (state + rate * command.signum() * f64::from(command != 0.0)).clamp(-1.0, 1.0)
}

impl BackboneEpisode for ScriptedEpisode {
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>> {
        let env = query.privileged(Scripted::NAME)?;
        let executed_all = self
            .last
            .as_ref()
            .is_some_and(|(step, chunk)| query.step.saturating_sub(*step) as usize >= chunk.len());
        if let Some((step, chunk)) = self.last.take() {
            let executed = (query.step.saturating_sub(step) as usize).min(chunk.len());
            for a in &chunk[..executed] {
                self.grip_state = grip_after(self.grip_state, a[6], self.grip_rate);
            }
        }
        let sim = env.sim();
        let atoms = env.atoms();
        let eff = self.scene.effector(sim, &mut self.jacp, &mut self.jacr);
        match self.settle_target.take() {
            Some(t) if executed_all && eff.vel.norm() < 0.03 => {
                self.bias += 0.7 * (t - eff.pos);
                let n = self.bias.norm();
                if n > MAX_BIAS {
                    self.bias *= MAX_BIAS / n;
                }
            }
            _ => self.bias *= 0.7,
        }
        // Skip atoms that already hold (finished earlier, or true from the start).
        while self.current < self.skills.len() && self.skills[self.current].finished(sim, &atoms) {
            self.current += 1;
        }
        let segments = match self.skills.get_mut(self.current) {
            Some(skill) => skill.plan(&self.scene, sim, &eff, &atoms),
            None => Vec::new(),
        };
        let segments = if segments.is_empty() {
            // Nothing left to do (or nothing this expert can do): hold still, hand open.
            vec![Segment {
                stage: Stage::Idle,
                target: eff.pos,
                rot: self.scene.down(yaw_of(&self.scene.home_rot, &eff.rot)),
                grip: -1.0,
                vmax: 1.0,
                done: Done::Steps(u32::MAX),
            }]
        } else {
            segments
        };
        let mut model = SiteModel::new((eff.pos, eff.vel), (eff.rot, eff.ang_vel), &self.gains);
        let start_count = self
            .skills
            .get(self.current)
            .map_or(0, |s| s.count_in(segments[0].stage));
        let biased: Vec<Segment> = segments
            .iter()
            .map(|s| Segment {
                target: s.target + self.bias,
                ..s.clone()
            })
            .collect();
        let (actions, idx, count) = rollout(
            &mut model,
            &biased,
            start_count,
            query.chunk_len,
            (self.grip_state, self.grip_rate),
        );
        self.last = Some((query.step, actions.clone()));
        let end = &biased[idx.min(biased.len() - 1)];
        if model.vel.norm() < 0.02 && (model.pos - end.target).norm() < 0.01 {
            self.settle_target = Some(end.target - self.bias);
        }
        if let Some(skill) = self.skills.get_mut(self.current) {
            match segments.get(idx) {
                Some(seg) => skill.advance(seg.stage, count),
                None => skill.advance(Stage::Check, 0),
            }
        }
        Ok(actions)
    }
}

/// Largest integral correction (m).
const MAX_BIAS: f64 = 0.03;

/// The yaw (about world z) of `rot` relative to `home`.
fn yaw_of(home: &Matrix3<f64>, rot: &Matrix3<f64>) -> f64 {
    let (a, b) = (home.column(0), rot.column(0));
    b.y.atan2(b.x) - a.y.atan2(a.x)
}

fn done(seg: &Segment, m: &SiteModel, count: u32) -> bool {
    match seg.done {
        Done::Steps(n) => count >= n,
        Done::Reached {
            tol,
            rot_tol,
            speed,
        } => {
            (seg.target - m.pos).norm() < tol
                && rotation_between(&m.rot, &seg.rot).norm() < rot_tol
                && m.vel.norm() < speed
        }
    }
}

fn action(seg: &Segment, m: &SiteModel, grip: f64, rate: f64) -> Action {
    let mut dp = (seg.target - m.pos) / POS_SCALE;
    let n = dp.norm();
    if n > seg.vmax {
        dp *= seg.vmax / n;
    }
    let mut dr = rotation_between(&m.rot, &seg.rot) / ROT_SCALE;
    let n = dr.norm();
    if n > 1.0 {
        dr /= n;
    }
    let c = |x: f64| x.clamp(-1.0, 1.0);
    // Step the gripper state toward the segment's; 0 holds it where it is. Fully open or closed
    // targets keep commanding ±1 (squeezing an object needs the command held).
    let g = if seg.grip >= 1.0 || seg.grip > grip + 0.5 * rate {
        1.0
    } else if seg.grip <= -1.0 || seg.grip < grip - 0.5 * rate {
        -1.0
    } else {
        0.0
    };
    [c(dp.x), c(dp.y), c(dp.z), c(dr.x), c(dr.y), c(dr.z), g]
}

/// Roll the model through `segments` for `n` actions. Returns the actions, the index of the
/// segment in progress at the end (`segments.len()` once all are done) and the steps spent in it.
fn rollout(
    m: &mut SiteModel,
    segments: &[Segment],
    start_count: u32,
    n: usize,
    (mut grip, rate): (f64, f64),
) -> (Vec<Action>, usize, u32) {
    let (mut i, mut count) = (0, start_count);
    let mut actions = Vec::with_capacity(n);
    for _ in 0..n {
        while i < segments.len() && done(&segments[i], m, count) {
            i += 1;
            count = 0;
        }
        let seg = &segments[i.min(segments.len() - 1)];
        let a = action(seg, m, grip, rate);
        grip = grip_after(grip, a[6], rate);
        m.step(&a);
        count += 1;
        actions.push(a);
    }
    while i < segments.len() && done(&segments[i], m, count) {
        i += 1;
        count = 0;
    }
    (actions, i, count)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use faultgrid_env::ScenePack;
    use faultgrid_schemas::FaultSpec;

    /// `task` of the default scene pack, reset to init state 0 without a fault.
    pub(crate) fn env(task: &str) -> LiberoEnv {
        let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
        let mut env = LiberoEnv::new(pack.load_task(task.parse().unwrap()).unwrap()).unwrap();
        env.reset(0, FaultSpec::NONE).unwrap();
        env
    }

    /// The open-loop model a chunk is planned with tracks the real controller in free space:
    /// after 8 steps of one action the real grip site is within 2 cm and 0.1 rad of the
    /// prediction. Measured: 1.2 cm on a 6.7 cm move, 1.7 cm on a 4.5 cm move (the real arm lags
    /// the ideal unit-mass law), 0.06 rad on a 1.2 rad turn. Re-planning every chunk absorbs it.
    #[test]
    fn site_model_predicts_the_real_arm_in_free_space() {
        let mut env = env("libero_spatial/0");
        for _ in 0..10 {
            env.step(&crate::episode::WAIT_ACTION).unwrap();
        }
        let ep = ScriptedEpisode::new(&env).unwrap();
        let (mut jacp, mut jacr) = (
            vec![0.0; 3 * env.task().meta.nv],
            vec![0.0; 3 * env.task().meta.nv],
        );
        for a in [
            [0.6, 0.0, -0.4, 0.0, 0.0, 0.3, -1.0],
            [-0.3, 0.5, 0.2, 0.0, 0.0, -0.3, -1.0],
        ] {
            let eff = ep.scene.effector(env.sim(), &mut jacp, &mut jacr);
            let mut m = SiteModel::new((eff.pos, eff.vel), (eff.rot, eff.ang_vel), &ep.gains);
            for _ in 0..8 {
                m.step(&a);
                env.step(&a).unwrap();
            }
            let real = ep.scene.effector(env.sim(), &mut jacp, &mut jacr);
            let moved = (real.pos - eff.pos).norm();
            let err = (real.pos - m.pos).norm();
            assert!(moved > 0.03, "the arm moved {moved} m");
            assert!(
                err < 0.02,
                "model off by {err} m after a chunk (moved {moved} m)"
            );
            let rot_err = rotation_between(&real.rot, &m.rot).norm();
            eprintln!(
                "moved {moved:.3} m: position off {err:.4} m, orientation off {rot_err:.3} rad"
            );
            assert!(rot_err < 0.1, "orientation off by {rot_err} rad");
        }
    }

    #[test]
    fn gripper_state_integrates_the_command_sign() {
        let rate = 0.25;
        assert_eq!(grip_after(-1.0, 1.0, rate), -0.75);
        assert_eq!(grip_after(-1.0, 0.0, rate), -1.0);
        assert_eq!(grip_after(0.9, 1.0, rate), 1.0);
        assert_eq!(grip_after(0.0, -0.2, rate), -0.25);
    }
}
