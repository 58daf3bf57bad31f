//! The episode runner: one LIBERO episode exactly as LIBERO's evaluators (OpenVLA-OFT's
//! `run_libero_eval.py`, openpi's `examples/libero/main.py`) run it.
//!
//! `reset(init, fault)`, then the suite's wait steps of `[0, 0, 0, 0, 0, 0, −1]` (they count
//! toward the fault schedule, which counts env steps, but not toward the step budget, and success
//! during them is ignored), then up to `max_steps` control steps, querying the backbone whenever
//! the queue of planned actions is empty and keeping the first `replan_steps` of each chunk,
//! stopping at the first step after which every goal atom holds.
//!
//! Anything that goes wrong inside the episode (the env diverges, rejects an action, the
//! backbone fails) is an [`EpisodeOutcome::InfraError`] with its reason: never a task failure.

use std::collections::VecDeque;
use std::time::Instant;

use faultgrid_env::pack::GoalAtom;
use faultgrid_env::sim::model_arrays;
use faultgrid_env::{LiberoEnv, mujoco_version};
use faultgrid_schemas::stall::{STALL_PROBES, StallRule};
use faultgrid_schemas::{EpisodeOutcome, FaultSpec, Measurements};
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::backbone::{Action, Backbone, BackboneIdentity, ChunkConfig, EpisodeStart, Query};
use crate::calibrator::{Calibrator, CalibratorStart, NoCalibrator};
use crate::error::WorkerError;
use crate::probe::JacobianProbe;
use crate::stall::{StallSample, StallWatch};

/// The action LIBERO's evaluators send while objects settle.
pub const WAIT_ACTION: Action = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];

/// Version of the [`EpisodeResult`] layout; bumped when a field changes meaning. 2: `outcome` is
/// the wire's [`EpisodeOutcome`] (`{"kind": "infra_error", "reason": …}`), no longer a bare name.
pub const RESULT_FORMAT: u32 = 2;

/// What to run.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeSpec {
    /// Init state index.
    pub init: usize,
    /// The fault injected at reset (with its schedule).
    pub fault: FaultSpec,
    /// Chunking.
    pub chunk: ChunkConfig,
    /// Keep every action, eef position and joint position in the result.
    pub record_trajectory: bool,
    /// End the episode as a task failure once this stall rule holds (opt-in early termination,
    /// issue 17); `None` runs every failing episode to the step budget, as LIBERO's evaluators do.
    pub stop_stalled: Option<StallRule>,
}

/// Where an infrastructure error happened.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InfraError {
    /// `reset`, `wait`, `render`, `policy`, `calibrator` or `step`.
    pub stage: String,
    /// Control step (wait steps excluded) at which it happened.
    pub step: u32,
    /// The error's message.
    pub reason: String,
}

/// One finished episode: the verdict, its identity, and what a later analysis may want.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// [`RESULT_FORMAT`].
    pub format: u32,
    /// `<suite>/<index>`.
    pub task: String,
    /// The task's content hash from the pack manifest.
    pub task_hash: String,
    /// Init state index.
    pub init: usize,
    /// The fault, in its string form.
    pub fault: FaultSpec,
    /// Which policy ran.
    pub backbone: BackboneIdentity,
    /// Which calibrator ran: `none`, `cik`, `jparc`.
    pub calibrator: String,
    /// The calibrator's checkpoint hash (`none` when it has none).
    #[serde(default = "no_checkpoint")]
    pub calibrator_checkpoint: String,
    /// Chunking used.
    pub chunk: ChunkConfig,
    /// The verdict; an infrastructure error's reason names the stage and step ([`InfraError`]
    /// in `error` has them apart).
    pub outcome: EpisodeOutcome,
    /// `outcome == Success`.
    pub success: bool,
    /// Control steps taken, wait steps excluded (the step of success included).
    pub steps: u32,
    /// The suite's step budget.
    pub max_steps: u32,
    /// Wait steps run before the policy acted.
    pub wait_steps: u32,
    /// Backbone queries made.
    pub replans: u32,
    /// Set when [`EpisodeSpec::stop_stalled`] ended the episode: the rule (the step is `steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_stalled: Option<StallRule>,
    /// Set when `outcome` is `infra_error`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<InfraError>,
    /// Wall time of the whole episode (reset to verdict), seconds.
    pub wall_s: f64,
    /// Of which in the backbone, seconds.
    pub policy_s: f64,
    /// Of which in `env.step`, seconds.
    pub env_s: f64,
    /// Of which rendering camera images for the backbone, seconds.
    #[serde(default)]
    pub render_s: f64,
    /// Of which in the calibrator, seconds.
    #[serde(default)]
    pub calibrator_s: f64,
    /// MuJoCo version that simulated it.
    pub mujoco_version: String,
    /// Per-episode measurements.
    pub metrics: Measurements,
    /// Every step, when asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Trajectory>,
    /// Extra data a calibrator attaches for later use ([`crate::calibrator::CalibratorEpisode::finish`]:
    /// the J-PARC teacher's logged rollouts); workers report each entry among the episode's
    /// metrics.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub attachments: std::collections::BTreeMap<String, serde_json::Value>,
}

/// The episode step by step (after the wait steps).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Trajectory {
    /// Actions applied.
    pub actions: Vec<Action>,
    /// Grip-site position after each action.
    pub eef_pos: Vec<[f64; 3]>,
    /// Arm joint positions after each action.
    pub joint_pos: Vec<[f64; 7]>,
    /// The backbone's action before the calibrator, per step.
    #[serde(default)]
    pub base_actions: Vec<Action>,
    /// Arm joint velocities after each action.
    #[serde(default)]
    pub joint_vel: Vec<[f64; 7]>,
    /// The arm torques the controller commanded in each step's last substep.
    #[serde(default)]
    pub torque: Vec<[f64; 7]>,
    /// The constraint force on each arm joint after each action.
    #[serde(default)]
    pub constraint: Vec<[f64; 7]>,
    /// Whether the fault was acting during each step.
    #[serde(default)]
    pub fault_active: Vec<bool>,
}

fn no_checkpoint() -> String {
    "none".into()
}

/// Runs one episode on `env` (a task's env, reused across episodes) with `backbone` and no
/// calibrator.
///
/// Never fails: problems become [`EpisodeOutcome::InfraError`] so a worker can report them.
pub fn run_episode(
    env: &mut LiberoEnv,
    backbone: &dyn Backbone,
    spec: &EpisodeSpec,
) -> EpisodeResult {
    run_episode_with(env, backbone, &NoCalibrator, spec)
}

/// [`run_episode`] with `calibrator` between the backbone and the env: each chunk goes through
/// [`crate::calibrator::CalibratorEpisode::calibrate`], each action through `before_step`, and
/// the calibrator hears what ran in `after_step`. A calibrator error is an infra error at stage
/// `calibrator`.
pub fn run_episode_with(
    env: &mut LiberoEnv,
    backbone: &dyn Backbone,
    calibrator: &dyn Calibrator,
    spec: &EpisodeSpec,
) -> EpisodeResult {
    let started = Instant::now();
    let cal_id = calibrator.identity();
    let meta = &env.task().meta;
    let (max_steps, wait_steps) = (meta.max_steps, meta.wait_steps);
    let mut result = EpisodeResult {
        format: RESULT_FORMAT,
        task: env.task().id.to_string(),
        task_hash: env.task().hash.clone(),
        init: spec.init,
        fault: spec.fault,
        backbone: backbone.identity(),
        calibrator: cal_id.name,
        calibrator_checkpoint: cal_id.checkpoint,
        chunk: spec.chunk,
        outcome: EpisodeOutcome::TaskFailure,
        success: false,
        steps: 0,
        max_steps,
        wait_steps,
        replans: 0,
        ended_stalled: None,
        error: None,
        wall_s: 0.0,
        policy_s: 0.0,
        env_s: 0.0,
        render_s: 0.0,
        calibrator_s: 0.0,
        mujoco_version: mujoco_version(),
        metrics: Measurements::default(),
        trajectory: spec.record_trajectory.then(Trajectory::default),
        attachments: Default::default(),
    };
    if let Err((stage, e)) = drive(env, backbone, calibrator, spec, &mut result) {
        let error = InfraError {
            stage: stage.into(),
            step: result.steps,
            reason: e.to_string(),
        };
        result.outcome = EpisodeOutcome::InfraError {
            reason: format!("{} at step {}: {}", error.stage, error.step, error.reason),
        };
        result.success = false;
        result.error = Some(error);
    }
    result.metrics.atoms = env.atoms();
    result.metrics.goal_residual = goal_residuals(env);
    result.metrics.final_eef_pos = env.eef_pos();
    result.wall_s = started.elapsed().as_secs_f64();
    result
}

type Staged<T> = std::result::Result<T, (&'static str, WorkerError)>;

fn at<E: Into<WorkerError>>(stage: &'static str) -> impl FnOnce(E) -> (&'static str, WorkerError) {
    move |e| (stage, e.into())
}

fn drive(
    env: &mut LiberoEnv,
    backbone: &dyn Backbone,
    calibrator: &dyn Calibrator,
    spec: &EpisodeSpec,
    r: &mut EpisodeResult,
) -> Staged<()> {
    env.reset(spec.init, spec.fault).map_err(at("reset"))?;
    let privileged = backbone.uses_privileged_state();
    let images = backbone.uses_images();
    let task = env.task().clone();
    let prompt = task.meta.language.clone();
    let mut episode = backbone
        .start_episode(&EpisodeStart {
            task: &task,
            prompt: &prompt,
            chunk: spec.chunk,
            env: privileged.then_some(&*env),
        })
        .map_err(at("policy"))?;
    for _ in 0..r.wait_steps {
        let t0 = Instant::now();
        env.step(&WAIT_ACTION).map_err(at("wait"))?;
        r.env_s += t0.elapsed().as_secs_f64();
    }
    let mut cal = calibrator
        .start_episode(&CalibratorStart {
            task: &task,
            init: spec.init,
            fault: spec.fault,
            chunk: spec.chunk,
            env,
            backbone,
        })
        .map_err(at("calibrator"))?;
    // (base action, action to execute) pairs.
    let mut queue: VecDeque<(Action, Action)> = VecDeque::with_capacity(spec.chunk.chunk_len);
    let q0 = env.arm_q();
    let (mut qmin, mut qmax) = (q0, q0);
    let mut probe = JacobianProbe::new(env);
    r.metrics.joint_span = Some(env.arm_joint_limits().map(|[lo, hi]| hi - lo));
    let mut last_eef = env.eef_pos();
    let watched: Vec<StallRule> = STALL_PROBES
        .iter()
        .copied()
        .chain(spec.stop_stalled)
        .collect();
    let mut stalls = StallWatch::new(&watched);
    stalls.observe(0, stall_sample(env));
    while r.steps < r.max_steps {
        if queue.is_empty() {
            let observation = env.observation();
            let t0 = Instant::now();
            let frames = if images {
                Some(env.camera_images().map_err(at("render"))?)
            } else {
                None
            };
            r.render_s += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let chunk = episode
                .next_chunk(&Query {
                    observation: &observation,
                    prompt: &prompt,
                    step: r.steps,
                    chunk_len: spec.chunk.chunk_len,
                    images: frames.as_ref(),
                    env: privileged.then_some(&*env),
                })
                .map_err(at("policy"))?;
            r.policy_s += t0.elapsed().as_secs_f64();
            r.replans += 1;
            if chunk.len() != spec.chunk.chunk_len {
                return Err((
                    "policy",
                    WorkerError::BadChunk {
                        backbone: r.backbone.name.clone(),
                        got: chunk.len(),
                        expected: spec.chunk.chunk_len,
                    },
                ));
            }
            let t0 = Instant::now();
            let planned = cal
                .calibrate(env, &chunk, spec.chunk.replan_steps)
                .map_err(at("calibrator"))?;
            r.calibrator_s += t0.elapsed().as_secs_f64();
            if planned.len() != spec.chunk.replan_steps {
                return Err((
                    "calibrator",
                    WorkerError::BadChunk {
                        backbone: format!("calibrator {}", r.calibrator),
                        got: planned.len(),
                        expected: spec.chunk.replan_steps,
                    },
                ));
            }
            queue.extend(chunk.iter().copied().zip(planned));
        }
        let (base, planned) = queue.pop_front().expect("BUG: the queue was just refilled");
        let t0 = Instant::now();
        let action = cal
            .before_step(env, &base, planned)
            .map_err(at("calibrator"))?;
        r.calibrator_s += t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let step = env.step(&action).map_err(at("step"))?;
        r.env_s += t0.elapsed().as_secs_f64();
        r.steps += 1;
        let t0 = Instant::now();
        cal.after_step(env, &base, &action);
        r.calibrator_s += t0.elapsed().as_secs_f64();
        let q = env.arm_q();
        for j in 0..7 {
            qmin[j] = qmin[j].min(q[j]);
            qmax[j] = qmax[j].max(q[j]);
        }
        probe.sample(env);
        let eef = env.eef_pos();
        r.metrics.eef_path_m += dist(eef, last_eef);
        last_eef = eef;
        if let Some(t) = r.trajectory.as_mut() {
            t.actions.push(action);
            t.eef_pos.push(eef);
            t.joint_pos.push(q);
            t.base_actions.push(base);
            t.joint_vel.push(env.arm_qd());
            t.torque.push(env.arm_torque_cmd());
            t.constraint.push(env.arm_constraint_force());
            t.fault_active
                .push(env.fault().is_some_and(|f| f.is_active()));
        }
        if step.success {
            r.outcome = EpisodeOutcome::Success;
            r.success = true;
            break;
        }
        stalls.observe(r.steps, stall_sample(env));
        if let Some(rule) = spec.stop_stalled
            && stalls.held(&rule)
        {
            r.ended_stalled = Some(rule);
            break;
        }
    }
    r.metrics.stalled_at = Some(stalls.into_first());
    r.metrics.joint_min = qmin;
    r.metrics.joint_max = qmax;
    r.metrics.joint_range_used = std::array::from_fn(|j| qmax[j] - qmin[j]);
    r.metrics.probe_jacobian_norm = Some(probe.mean());
    r.attachments.extend(cal.finish(r.success));
    Ok(())
}

/// What the stall watch compares, after the last step.
fn stall_sample(env: &LiberoEnv) -> StallSample {
    let [a, b] = env.gripper_q();
    StallSample {
        eef: env.eef_pos(),
        quat: env.hand_quat(),
        fingers: a + b,
        atoms: env.atoms(),
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// How far each goal atom is from holding (see [`Measurements::goal_residual`]).
fn goal_residuals(env: &LiberoEnv) -> Vec<f64> {
    let sim = env.sim();
    let body = |name: &str| {
        sim.id(mjtObj::mjOBJ_BODY, name)
            .map(|b| Vector3::from_column_slice(&sim.xpos()[3 * b..3 * b + 3]))
    };
    let horizontal = |a: Vector3<f64>, b: Vector3<f64>| (a - b).xy().norm();
    let region = |a: &str, site: &str| -> Option<f64> {
        let pa = body(a).ok()?;
        let s = sim.id(mjtObj::mjOBJ_SITE, site).ok()?;
        let c = Vector3::from_column_slice(&sim.site_xpos()[3 * s..3 * s + 3]);
        let r = Matrix3::from_row_slice(&sim.site_xmat()[9 * s..9 * s + 9]);
        // In the region's frame, as LIBERO's check measures it (R, not Rᵀ).
        Some((r * (pa - c)).xy().norm())
    };
    env.task()
        .meta
        .goal
        .iter()
        .map(|atom| {
            let v = match atom {
                GoalAtom::OnObject { a, b, .. } => body(&a.body)
                    .ok()
                    .zip(body(&b.body).ok())
                    .map(|(pa, pb)| horizontal(pa, pb)),
                GoalAtom::OnRegion { a, site, .. } | GoalAtom::InRegion { a, site, .. } => {
                    region(&a.body, site)
                }
                GoalAtom::Open(x)
                | GoalAtom::Close(x)
                | GoalAtom::Turnon(x)
                | GoalAtom::Turnoff(x) => {
                    let qposadr = model_arrays::jnt_qposadr(sim.m());
                    let togo: Vec<f64> = x
                        .joints
                        .iter()
                        .filter_map(|j| sim.id(mjtObj::mjOBJ_JOINT, j).ok())
                        .map(|j| {
                            let q = sim.qpos()[qposadr[j] as usize];
                            match x.rule.op.as_str() {
                                "lt" => (q - x.rule.value).max(0.0),
                                _ => (x.rule.value - q).max(0.0),
                            }
                        })
                        .collect();
                    if togo.is_empty() {
                        None
                    } else if x.quantifier == "any" {
                        Some(togo.iter().copied().fold(f64::INFINITY, f64::min))
                    } else {
                        Some(togo.iter().copied().fold(0.0, f64::max))
                    }
                }
            };
            v.expect("BUG: the env resolved every goal atom's names when it loaded the task")
        })
        .collect()
}
