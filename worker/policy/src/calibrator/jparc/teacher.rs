//! The thresholded teacher (reference-guided residual targets, Sec. 3.2 of the study) and the
//! step logger that records rollouts for training.
//!
//! A fault-free reference rollout gives grip-site positions `x^ref_0..T` (before each step,
//! then after the last). While a locked-joint rollout from the same init state runs, before
//! step `i` the teacher compares the grip site `x_i` with the next reference waypoint:
//! `d_i = ‖x_i − x^ref_{i+1}‖`. Inside the tube (`d_i ≤ τ`) it keeps the base action; outside it
//! redirects translation toward the waypoint, `a*_xyz = α_i (x^ref_{i+1} − x_i)` with
//! `α_i = ‖a_base,xyz‖ / max(‖x^ref_{i+1} − x^ref_i‖, ε)`; rotation and gripper stay the base
//! action's. When the reference is exhausted (`i + 1 > T`), a synchronised fault-free replan
//! supplies the waypoint: a fault-free twin of the env is synchronised to the faulted state
//! ([`LiberoEnv::sync_from`]) and steps the base action; `x^ref_i = x_i` and `x^ref_{i+1}` is
//! where the twin's grip site went.

use std::sync::{Arc, Mutex};

use faultgrid_env::LiberoEnv;

use super::tokens::{STATE_DIM, state_of};
use crate::backbone::Action;
use crate::calibrator::{Calibrator, CalibratorEpisode, CalibratorIdentity, CalibratorStart, clip};
use crate::error::Result;

/// The demonstration tube's radius `τ_demo` (m).
pub const TAU_DEMO: f64 = 0.02;
/// The `ε` floor on the reference step length (m).
pub const EPS: f64 = 1e-4;

/// The Euclidean norm of a 3-vector.
pub fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The teacher's translational command for one step (Eq. 4): `base_xyz` when `x` is within
/// `tau` of `ref_next`, else `α (ref_next − x)` with `α = ‖base_xyz‖ / max(‖ref_next − ref_cur‖, eps)`.
pub fn teacher_xyz(
    base_xyz: [f64; 3],
    x: [f64; 3],
    ref_cur: [f64; 3],
    ref_next: [f64; 3],
    tau: f64,
    eps: f64,
) -> [f64; 3] {
    let to_ref = sub(ref_next, x);
    if norm(to_ref) <= tau {
        return base_xyz;
    }
    let alpha = norm(base_xyz) / norm(sub(ref_next, ref_cur)).max(eps);
    to_ref.map(|v| alpha * v)
}

/// One logged step of a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// The backbone's action.
    pub base: Action,
    /// What ran.
    pub exec: Action,
    /// The state token `c_i` before the step.
    pub state: [f64; STATE_DIM],
    /// Grip site before the step (`x_i`).
    pub eef: [f64; 3],
    /// The reference waypoint the teacher compared against (`x^ref_{i+1}`; `x_i` when no
    /// teacher ran).
    pub reference: [f64; 3],
    /// At a chunk's first step: the whole base chunk the backbone returned.
    pub chunk: Option<Vec<Action>>,
}

/// Where a logger puts its rows.
pub type Sink = Arc<Mutex<Vec<StepRow>>>;

/// A calibrator that logs every step and, with a reference, acts as the teacher. Used by
/// `faultgrid calibrator collect`; one per rollout.
pub struct Logger {
    /// Where rows go.
    pub sink: Sink,
    /// The teacher, for locked-joint rollouts; `None` logs a plain (reference) rollout.
    pub teacher: Option<TeacherSetup>,
}

/// What the teacher needs.
pub struct TeacherSetup {
    /// `x^ref_0..T`.
    pub reference: Vec<[f64; 3]>,
    /// A fault-free env of the same task for synchronised replans (reset with `none`).
    pub twin: Arc<Mutex<LiberoEnv>>,
    /// `τ_demo`.
    pub tau: f64,
}

impl Calibrator for Logger {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: if self.teacher.is_some() {
                "jparc-teacher".into()
            } else {
                "none".into()
            },
            checkpoint: "none".into(),
        }
    }

    fn start_episode(&self, _: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        let teacher = self.teacher.as_ref().map(|t| TeacherRun {
            reference: t.reference.clone(),
            twin: Arc::clone(&t.twin),
            tau: t.tau,
        });
        Ok(Box::new(LoggerEpisode {
            sink: Arc::clone(&self.sink),
            teacher,
            step: 0,
            chunk: None,
            pending: None,
        }))
    }
}

struct TeacherRun {
    reference: Vec<[f64; 3]>,
    twin: Arc<Mutex<LiberoEnv>>,
    tau: f64,
}

struct LoggerEpisode {
    sink: Sink,
    teacher: Option<TeacherRun>,
    step: usize,
    chunk: Option<Vec<Action>>,
    pending: Option<([f64; STATE_DIM], [f64; 3], [f64; 3])>,
}

impl CalibratorEpisode for LoggerEpisode {
    fn calibrate(&mut self, _: &LiberoEnv, base: &[Action], execute: usize) -> Result<Vec<Action>> {
        self.chunk = Some(base.to_vec());
        Ok(base[..execute].to_vec())
    }

    fn before_step(&mut self, env: &LiberoEnv, base: &Action, planned: Action) -> Result<Action> {
        let x = env.eef_pos();
        let state = state_of(env);
        let mut out = planned;
        let mut reference = x;
        if let Some(t) = self.teacher.as_mut() {
            let i = self.step;
            let (cur, next) = if i + 1 < t.reference.len() {
                (t.reference[i], t.reference[i + 1])
            } else {
                let mut twin = t.twin.lock().expect("BUG: no panics while held");
                twin.sync_from(env)?;
                twin.step(base)?;
                (x, twin.eef_pos())
            };
            reference = next;
            let xyz = teacher_xyz([base[0], base[1], base[2]], x, cur, next, t.tau, EPS);
            out[..3].copy_from_slice(&xyz);
            out = clip(out);
        }
        self.pending = Some((state, x, reference));
        Ok(out)
    }

    fn after_step(&mut self, _: &LiberoEnv, base: &Action, executed: &Action) {
        let (state, eef, reference) = self.pending.take().expect("BUG: before_step ran");
        self.sink
            .lock()
            .expect("BUG: no panics while held")
            .push(StepRow {
                base: *base,
                exec: *executed,
                state,
                eef,
                reference,
                chunk: self.chunk.take(),
            });
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_the_tube_the_base_action_stands() {
        let base = [0.3, -0.2, 0.1];
        let got = teacher_xyz(base, [0.0; 3], [0.0; 3], [0.015, 0.0, 0.0], TAU_DEMO, EPS);
        assert_eq!(got, base);
        // Exactly on the boundary is still inside (d ≤ τ).
        let got = teacher_xyz(base, [0.0; 3], [0.0; 3], [0.0, 0.02, 0.0], TAU_DEMO, EPS);
        assert_eq!(got, base);
    }

    #[test]
    fn outside_the_tube_translation_is_redirected_and_alpha_scaled() {
        let base = [0.3, 0.0, 0.4]; // ‖a_base‖ = 0.5
        let x = [0.0, 0.0, 0.0];
        let ref_cur = [0.05, 0.0, 0.0];
        let ref_next = [0.06, 0.0, 0.0]; // ‖ref step‖ = 0.01 → α = 50; d = 0.06 > τ
        let got = teacher_xyz(base, x, ref_cur, ref_next, TAU_DEMO, EPS);
        let want = [50.0 * 0.06, 0.0, 0.0];
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
        }
        // Points at the waypoint.
        assert!(got[0] > 0.0 && got[1] == 0.0 && got[2] == 0.0);
    }

    #[test]
    fn a_stalled_reference_uses_the_eps_floor() {
        let base = [0.0, 0.1, 0.0];
        let r = [0.0, 0.1, 0.0];
        let got = teacher_xyz(base, [0.0; 3], r, r, TAU_DEMO, EPS);
        // α = 0.1 / ε
        assert!((got[1] - 0.1 / EPS * 0.1).abs() < 1e-9, "{got:?}");
    }
}
