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
//!
//! Beyond the study ([`TeacherRule`], issue 15): `speed` redirects at the base action's speed
//! instead of Eq. 4's `α`, and `window=N` compares with the nearest of waypoints `i+1..=i+1+N`
//! (redirecting toward that one), so running behind the reference on its path is not a
//! deviation. The study's rule is [`TeacherRule::PAPER`], the default.

use std::sync::{Arc, Mutex};

use faultgrid_env::LiberoEnv;
use faultgrid_schemas::TeacherRule;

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
    teacher_xyz_with(TeacherRule::PAPER, base_xyz, x, ref_cur, ref_next, tau, eps)
}

/// [`teacher_xyz`] under `rule`: with `keep_speed`, outside the tube the redirect has the base
/// action's length, `‖base_xyz‖ (ref_next − x) / ‖ref_next − x‖`; otherwise it is Eq. 4.
pub fn teacher_xyz_with(
    rule: TeacherRule,
    base_xyz: [f64; 3],
    x: [f64; 3],
    ref_cur: [f64; 3],
    ref_next: [f64; 3],
    tau: f64,
    eps: f64,
) -> [f64; 3] {
    let to_ref = sub(ref_next, x);
    let d = norm(to_ref);
    if d <= tau {
        return base_xyz;
    }
    let speed = norm(base_xyz);
    if rule.keep_speed {
        return to_ref.map(|v| speed * v / d);
    }
    let alpha = speed / norm(sub(ref_next, ref_cur)).max(eps);
    to_ref.map(|v| alpha * v)
}

/// The reference waypoints the teacher compares `x` with before step `i`, `(x^ref_{j−1},
/// x^ref_j)`: `j = i + 1` (the study), or with `window > 0` the `j` in
/// `i+1−window ..= i+1+window` (within `1..T`) nearest to `x`, the first of equals, so a rollout
/// running behind or ahead of the reference on its path is compared with where it is on it.
/// `None` once `i + 1` is past the reference's end (the synchronised replan supplies the
/// waypoint then).
pub fn waypoint(
    reference: &[[f64; 3]],
    i: usize,
    x: [f64; 3],
    window: u32,
) -> Option<([f64; 3], [f64; 3])> {
    if i + 1 >= reference.len() {
        return None;
    }
    let w = window as usize;
    let (first, last) = (
        (i + 1).saturating_sub(w).max(1),
        (i + 1 + w).min(reference.len() - 1),
    );
    let mut j = i + 1;
    for k in first..=last {
        if norm(sub(reference[k], x)) < norm(sub(reference[j], x)) {
            j = k;
        }
    }
    Some((reference[j - 1], reference[j]))
}

/// One logged step of a rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRow {
    /// The backbone's action.
    pub base: Action,
    /// What ran.
    pub exec: Action,
    /// The action the residual is trained toward: `exec` wherever the teacher (or nobody)
    /// drove; in a DAgger rollout ([`Logger::drive`]), what the teacher would have run where the
    /// driving calibrator ran `exec`.
    pub label: Action,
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
    /// A calibrator that drives instead of the teacher (a DAgger round, issue 15): its actions
    /// run, the teacher's are only logged as each row's `label`. `None`: the teacher drives.
    pub drive: Option<Arc<dyn Calibrator>>,
}

/// What the teacher needs.
pub struct TeacherSetup {
    /// `x^ref_0..T`.
    pub reference: Vec<[f64; 3]>,
    /// A fault-free env of the same task for synchronised replans (reset with `none`).
    pub twin: Arc<Mutex<LiberoEnv>>,
    /// `τ_demo`.
    pub tau: f64,
    /// How deviations become targets.
    pub rule: TeacherRule,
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

    fn start_episode(&self, start: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        let drive = self
            .drive
            .as_ref()
            .map(|d| d.start_episode(start))
            .transpose()?;
        let teacher = self.teacher.as_ref().map(|t| TeacherRun {
            reference: t.reference.clone(),
            twin: Arc::clone(&t.twin),
            tau: t.tau,
            rule: t.rule,
        });
        Ok(Box::new(LoggerEpisode {
            sink: Arc::clone(&self.sink),
            teacher,
            drive,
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
    rule: TeacherRule,
}

struct LoggerEpisode {
    sink: Sink,
    teacher: Option<TeacherRun>,
    drive: Option<Box<dyn CalibratorEpisode>>,
    step: usize,
    chunk: Option<Vec<Action>>,
    pending: Option<Pending>,
}

/// What `before_step` saw, for `after_step`'s row.
struct Pending {
    state: [f64; STATE_DIM],
    eef: [f64; 3],
    reference: [f64; 3],
    /// The teacher's action (the base action where no teacher runs).
    teacher: Action,
}

impl CalibratorEpisode for LoggerEpisode {
    fn calibrate(
        &mut self,
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>> {
        self.chunk = Some(base.to_vec());
        match self.drive.as_mut() {
            Some(d) => d.calibrate(env, base, execute),
            None => Ok(base[..execute].to_vec()),
        }
    }

    fn before_step(&mut self, env: &LiberoEnv, base: &Action, planned: Action) -> Result<Action> {
        let x = env.eef_pos();
        let state = state_of(env);
        // The teacher works from the base action (what `planned` is unless a calibrator drives).
        let mut out = *base;
        let mut reference = x;
        if let Some(t) = self.teacher.as_mut() {
            let i = self.step;
            let (cur, next) = match waypoint(&t.reference, i, x, t.rule.window) {
                Some(pair) => pair,
                None => {
                    let mut twin = t.twin.lock().expect("BUG: no panics while held");
                    twin.sync_from(env)?;
                    twin.step(base)?;
                    (x, twin.eef_pos())
                }
            };
            reference = next;
            let base_xyz = [base[0], base[1], base[2]];
            let xyz = teacher_xyz_with(t.rule, base_xyz, x, cur, next, t.tau, EPS);
            out[..3].copy_from_slice(&xyz);
            out = clip(out);
        }
        let run = match self.drive.as_mut() {
            Some(d) => d.before_step(env, base, planned)?,
            None if self.teacher.is_some() => out,
            None => planned,
        };
        self.pending = Some(Pending {
            state,
            eef: x,
            reference,
            teacher: out,
        });
        Ok(run)
    }

    fn after_step(&mut self, env: &LiberoEnv, base: &Action, executed: &Action) {
        if let Some(d) = self.drive.as_mut() {
            d.after_step(env, base, executed);
        }
        let Pending {
            state,
            eef,
            reference,
            teacher,
        } = self.pending.take().expect("BUG: before_step ran");
        // Without a driver what ran is the teacher's action (or the base's): the label is it,
        // bit for bit, as in every dataset collected before DAgger rounds.
        let label = if self.drive.is_some() {
            teacher
        } else {
            *executed
        };
        self.sink
            .lock()
            .expect("BUG: no panics while held")
            .push(StepRow {
                base: *base,
                exec: *executed,
                label,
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

    #[test]
    fn keep_speed_redirects_at_the_base_actions_length() {
        let speed = TeacherRule {
            keep_speed: true,
            window: 0,
        };
        let base = [0.3, 0.0, 0.4]; // ‖a_base‖ = 0.5
        let (x, cur, next) = ([0.0; 3], [0.05, 0.0, 0.0], [0.0, 0.06, 0.0]);
        let got = teacher_xyz_with(speed, base, x, cur, next, TAU_DEMO, EPS);
        assert!(
            (got[1] - 0.5).abs() < 1e-12 && got[0] == 0.0 && got[2] == 0.0,
            "{got:?}"
        );
        // Inside the tube the base stands, as in Eq. 4; the paper rule is Eq. 4 exactly.
        let near = [0.0, 0.01, 0.0];
        assert_eq!(
            teacher_xyz_with(speed, base, x, cur, near, TAU_DEMO, EPS),
            base
        );
        assert_eq!(
            teacher_xyz_with(TeacherRule::PAPER, base, x, cur, next, TAU_DEMO, EPS),
            teacher_xyz(base, x, cur, next, TAU_DEMO, EPS)
        );
    }

    #[test]
    fn a_window_picks_the_nearest_waypoint_around_the_next() {
        let r: Vec<[f64; 3]> = (0..8).map(|k| [0.01 * k as f64, 0.0, 0.0]).collect();
        // The grip site lags at waypoint 1 before step 3: the study compares with waypoint 4.
        let x = [0.011, 0.0, 0.0];
        assert_eq!(waypoint(&r, 3, x, 0), Some((r[3], r[4])));
        // A window of 3 reaches back to waypoint 1, where it is.
        assert_eq!(waypoint(&r, 3, x, 3), Some((r[0], r[1])));
        // A window of 1 reaches 3..=5: 3 is the nearest of those.
        assert_eq!(waypoint(&r, 3, x, 1), Some((r[2], r[3])));
        // Ahead of the reference, it finds the waypoint it is at.
        let ahead = [0.052, 0.0, 0.0];
        assert_eq!(waypoint(&r, 1, ahead, 8), Some((r[4], r[5])));
        // Never before waypoint 1 nor past the end; past the end there is none.
        assert_eq!(waypoint(&r, 0, [-1.0, 0.0, 0.0], 8), Some((r[0], r[1])));
        assert_eq!(waypoint(&r, 6, [1.0, 0.0, 0.0], 8), Some((r[6], r[7])));
        assert_eq!(waypoint(&r, 7, x, 8), None);
    }
}
