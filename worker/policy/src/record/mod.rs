//! Recording an episode after it ran (issue 18): its video and its [`StepTrace`].
//!
//! The run itself renders nothing it does not need. When an episode is to be kept,
//! [`record_episode`] replays its executed actions in the same env from the same init state under
//! the same fault: the env is deterministic, so the replay passes through exactly the run's states
//! (checked at every step, bit for bit, against the joint positions the run recorded), and the
//! frames rendered on the way are the run's frames. The same replay with no fault gives the
//! "commanded" motion, and a closed-loop fault-free run on the same init state gives the twin's
//! path (see [`StepTrace`]).

pub mod video;

use std::time::Instant;

use faultgrid_env::LiberoEnv;
use faultgrid_schemas::record::{StepTrace, TRACE_FORMAT};
use faultgrid_schemas::{EpisodeOutcome, FaultKind, FaultSpec};

use crate::backbone::{Action, Backbone};
use crate::calibrator::Calibrator;
use crate::episode::{EpisodeResult, EpisodeSpec, WAIT_ACTION, run_episode_with};
use crate::error::WorkerError;
use video::{CAPTION_CHARS, VideoWriter, compose};

/// How to record.
#[derive(Debug, Clone, Copy)]
pub struct RecordOptions {
    /// A frame every `stride` control steps (and the first and last).
    pub stride: u32,
    /// Run the fault-free twin for the trace (one more episode, closed loop, not rendered).
    pub twin: bool,
}

/// What recording took, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RecordTiming {
    /// Replaying the actions (both replays), rendering excluded.
    pub replay_s: f64,
    /// Rendering both cameras.
    pub render_s: f64,
    /// Composing and encoding frames.
    pub encode_s: f64,
    /// The twin episode.
    pub twin_s: f64,
}

/// An episode's recording.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The MP4.
    pub video: Vec<u8>,
    /// Frames in it.
    pub frames: u32,
    /// The stride it was rendered at.
    pub stride: u32,
    /// The step trace.
    pub trace: StepTrace,
    /// Where the time went.
    pub timing: RecordTiming,
}

fn f32s<const N: usize>(rows: &[[f64; N]]) -> Vec<[f32; N]> {
    rows.iter().map(|r| r.map(|x| x as f32)).collect()
}

/// Records `result`, an episode `run_episode_with` ran on `env` with
/// `spec.record_trajectory` set (see the module docs). An infrastructure error has nothing to
/// record.
pub fn record_episode(
    env: &mut LiberoEnv,
    backbone: &dyn Backbone,
    calibrator: &dyn Calibrator,
    spec: &EpisodeSpec,
    result: &EpisodeResult,
    opts: RecordOptions,
) -> Result<Recording, WorkerError> {
    let t = result.trajectory.as_ref().ok_or_else(|| {
        WorkerError::Record("the episode ran without recording its trajectory".into())
    })?;
    if matches!(result.outcome, EpisodeOutcome::InfraError { .. }) {
        return Err(WorkerError::Record(
            "an infrastructure error has no episode to record".into(),
        ));
    }
    let stride = opts.stride.max(1);
    let mut timing = RecordTiming::default();

    // What the same actions do on the healthy robot.
    let t0 = Instant::now();
    let healthy = replay(
        env,
        spec.init,
        FaultSpec::NONE,
        result.wait_steps,
        &t.actions,
    )?;
    timing.replay_s += t0.elapsed().as_secs_f64();

    // The run again, rendered.
    let n = t.actions.len();
    let task = env.task().clone();
    let caption_head = [
        fit(&format!(
            "{} #{}: {}",
            task.id, spec.init, task.meta.language
        )),
        fit(&format!(
            "{} | {} + {}",
            spec.fault, result.backbone.name, result.calibrator
        )),
    ];
    let ending = match (&result.outcome, result.ended_stalled) {
        (EpisodeOutcome::Success, _) => format!("SUCCESS at step {}", result.steps),
        (_, Some(rule)) => format!("FAILURE: stalled ({rule}) at step {}", result.steps),
        _ => format!("FAILURE: step budget {} spent", result.max_steps),
    };
    let mut writer = VideoWriter::new(stride)?;
    let mut pending: Option<(Vec<u8>, u32)> = None;
    let t0 = Instant::now();
    start(env, spec.init, spec.fault, result.wait_steps)?;
    let mut render_s = 0.0;
    let mut encode_s = 0.0;
    let mut frame = |env: &mut LiberoEnv,
                     step: usize,
                     writer: &mut VideoWriter,
                     pending: &mut Option<(Vec<u8>, u32)>|
     -> Result<(), WorkerError> {
        let r0 = Instant::now();
        let images = env.camera_images()?;
        render_s += r0.elapsed().as_secs_f64();
        let e0 = Instant::now();
        let active = env.fault().is_some_and(|f| f.is_active());
        let residual = step
            .checked_sub(1)
            .map(|i| norm3(&t.actions[i], &t.base_actions[i]))
            .unwrap_or(0.0);
        let last = if step == n && n > 0 {
            ending.clone()
        } else {
            format!(
                "step {step}/{} | fault {} | |residual| {residual:.2}",
                result.max_steps,
                if active { "acting" } else { "off" },
            )
        };
        let mut caption = caption_head.to_vec();
        caption.push(fit(&last));
        let rgb = compose(&images.agentview, &images.wrist, &caption);
        if let Some((prev, at)) = pending.take() {
            writer.push(&prev, step as u32 - at)?;
        }
        *pending = Some((rgb, step as u32));
        encode_s += e0.elapsed().as_secs_f64();
        Ok(())
    };
    frame(env, 0, &mut writer, &mut pending)?;
    for (i, a) in t.actions.iter().enumerate() {
        env.step(a)?;
        if env.arm_q() != t.joint_pos[i] {
            return Err(WorkerError::Record(format!(
                "the replay departed from the run at step {}: the episode cannot be shown as it \
                 ran (is its env shared with another writer?)",
                i + 1
            )));
        }
        if (i + 1) % stride as usize == 0 || i + 1 == n {
            frame(env, i + 1, &mut writer, &mut pending)?;
        }
    }
    if let Some((last, _)) = pending.take() {
        // The final frame stays a second, so a viewer sees how it ended.
        writer.push(&last, 20)?;
    }
    let frames = writer.frames();
    let e0 = Instant::now();
    let video = writer.finish()?;
    encode_s += e0.elapsed().as_secs_f64();
    timing.replay_s += t0.elapsed().as_secs_f64() - render_s - encode_s;
    timing.render_s = render_s;
    timing.encode_s = encode_s;

    // The fault-free twin, closed loop.
    let mut twin = None;
    if opts.twin && spec.fault.kind != FaultKind::None {
        let t0 = Instant::now();
        let twin_spec = EpisodeSpec {
            fault: FaultSpec::NONE,
            record_trajectory: true,
            ..*spec
        };
        let r = run_episode_with(env, backbone, calibrator, &twin_spec);
        timing.twin_s = t0.elapsed().as_secs_f64();
        match (&r.outcome, r.trajectory) {
            (EpisodeOutcome::InfraError { reason }, _) => {
                tracing::warn!(%reason, "the fault-free twin failed; its path is left out")
            }
            (_, Some(tr)) => twin = Some((f32s(&tr.eef_pos), r.outcome.clone())),
            (_, None) => {}
        }
    }

    let trace = StepTrace {
        format: TRACE_FORMAT,
        task: task.id,
        init: spec.init as u32,
        fault: spec.fault,
        backbone: format!("{}@{}", result.backbone.name, result.backbone.version),
        calibrator: result.calibrator.clone(),
        outcome: result.outcome.clone(),
        wait_steps: result.wait_steps,
        max_steps: result.max_steps,
        action: f32s(&t.actions),
        base_action: f32s(&t.base_actions),
        q: f32s(&t.joint_pos),
        qd: f32s(&t.joint_vel),
        q_commanded: f32s(&healthy.q),
        qd_commanded: f32s(&healthy.qd),
        torque: f32s(&t.torque),
        constraint_torque: f32s(&t.constraint),
        fault_active: t.fault_active.clone(),
        eef: f32s(&t.eef_pos),
        eef_commanded: f32s(&healthy.eef),
        twin_eef: twin.as_ref().map(|(p, _)| p.clone()),
        twin_outcome: twin.map(|(_, o)| o),
    };
    Ok(Recording {
        video,
        frames,
        stride,
        trace,
        timing,
    })
}

/// How far a [`replay_trace`] came from the run it replays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceReplay {
    /// Steps replayed.
    pub steps: usize,
    /// The largest difference between a replayed and a traced arm joint position (rad).
    pub max_q_error: f64,
    /// Whether the replay met the task's goal at its last step.
    pub success: bool,
}

/// The largest [`TraceReplay::max_q_error`] a replay may reach: the trace stores actions and
/// joint positions as `f32`, so the replay runs the run's actions rounded to 7 digits and the
/// joints follow to about 1e-6 rad; 1e-3 rad (0.06°) moves the gripper well under a millimetre.
pub const TRACE_REPLAY_TOLERANCE: f64 = 1e-3;

/// Replays a stored trace's actions in `env` (which holds the trace's task) from its init state
/// under its fault, after its wait steps, calling `visit(i, env)` on the state each action `i`
/// is taken from (`i` in `0..trace.len()`). Every step is checked against the traced joint
/// positions (within [`TRACE_REPLAY_TOLERANCE`]) and the end against the traced outcome, so what
/// a visitor sees is the episode as it ran, whatever backbone ran it: no policy is called.
pub fn replay_trace(
    env: &mut LiberoEnv,
    trace: &StepTrace,
    mut visit: impl FnMut(usize, &mut LiberoEnv) -> Result<(), WorkerError>,
) -> Result<TraceReplay, WorkerError> {
    if env.task().id != trace.task {
        return Err(WorkerError::Record(format!(
            "a trace of {} replayed in an env of {}",
            trace.task,
            env.task().id
        )));
    }
    start(env, trace.init as usize, trace.fault, trace.wait_steps)?;
    let mut max_q_error = 0.0f64;
    for (i, a) in trace.action.iter().enumerate() {
        visit(i, env)?;
        let action: Action = a.map(f64::from);
        env.step(&action)?;
        let q = env.arm_q();
        let err = q
            .iter()
            .zip(&trace.q[i])
            .map(|(x, y)| (x - f64::from(*y)).abs())
            .fold(0.0, f64::max);
        max_q_error = max_q_error.max(err);
        if err > TRACE_REPLAY_TOLERANCE {
            return Err(WorkerError::Record(format!(
                "the replay of {} #{} under {} departed from its trace at step {} by {err:.2e} \
                 rad (tolerance {TRACE_REPLAY_TOLERANCE:e}): was it recorded with another scene \
                 pack or MuJoCo build?",
                trace.task,
                trace.init,
                trace.fault,
                i + 1
            )));
        }
    }
    let success = env.success();
    if success != (trace.outcome == EpisodeOutcome::Success) {
        return Err(WorkerError::Record(format!(
            "the replay of {} #{} under {} ended {} but the trace says {}",
            trace.task,
            trace.init,
            trace.fault,
            if success {
                "in success"
            } else {
                "without success"
            },
            trace.outcome.name()
        )));
    }
    Ok(TraceReplay {
        steps: trace.action.len(),
        max_q_error,
        success,
    })
}

/// States of an open-loop replay, step by step.
struct Replayed {
    q: Vec<[f64; 7]>,
    qd: Vec<[f64; 7]>,
    eef: Vec<[f64; 3]>,
}

/// `env` where an episode's first action is taken: reset to `init` under `fault`, then the
/// evaluator's `wait_steps`.
fn start(
    env: &mut LiberoEnv,
    init: usize,
    fault: FaultSpec,
    wait_steps: u32,
) -> Result<(), WorkerError> {
    env.reset(init, fault)?;
    for _ in 0..wait_steps {
        env.step(&WAIT_ACTION)?;
    }
    Ok(())
}

/// `actions` applied verbatim from `init` under `fault` after the evaluator's wait steps.
fn replay(
    env: &mut LiberoEnv,
    init: usize,
    fault: FaultSpec,
    wait_steps: u32,
    actions: &[Action],
) -> Result<Replayed, WorkerError> {
    start(env, init, fault, wait_steps)?;
    let mut out = Replayed {
        q: Vec::with_capacity(actions.len()),
        qd: Vec::with_capacity(actions.len()),
        eef: Vec::with_capacity(actions.len()),
    };
    for a in actions {
        env.step(a)?;
        out.q.push(env.arm_q());
        out.qd.push(env.arm_qd());
        out.eef.push(env.eef_pos());
    }
    Ok(out)
}

/// The translational residual's size.
fn norm3(a: &Action, b: &Action) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// `s` cut to one caption line.
fn fit(s: &str) -> String {
    let mut out: String = s.chars().take(CAPTION_CHARS - 1).collect();
    if s.chars().count() > CAPTION_CHARS - 1 {
        out.pop();
        out.push('~');
    }
    out
}

/// The trace as stored: gzip-compressed JSON.
pub fn trace_bytes(trace: &StepTrace) -> Vec<u8> {
    use std::io::Write as _;
    let json = serde_json::to_vec(trace).expect("BUG: a trace serialises");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&json).expect("BUG: writing to a Vec");
    gz.finish().expect("BUG: writing to a Vec")
}

/// A stored trace read back.
pub fn trace_from_bytes(bytes: &[u8]) -> Result<StepTrace, WorkerError> {
    let json = flate2::read::GzDecoder::new(bytes);
    serde_json::from_reader(json).map_err(|e| WorkerError::Record(format!("reading a trace: {e}")))
}
