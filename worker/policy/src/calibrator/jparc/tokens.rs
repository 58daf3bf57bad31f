//! J-PARC's tokens, built the same way in training and deployment.
//!
//! Per executed step `i` the history keeps `h_i = [a_base_i, c_i, δ_i]`: the backbone's action,
//! the state token `c_i = [s_i, q_i, q̇_i]` *before* the step (`s` = grip-site position,
//! axis-angle, two finger positions: the 8 floats openpi and OFT send; then the 7 arm joint
//! positions and velocities) and `δ_i = a_exec,xyz − a_base,xyz`. At a chunk boundary `t` the
//! calibrator sees `c_t`, the last `H` history entries (masked where the episode had not
//! started), the `K` base actions, and the regime latent of the window
//! `Δq_{t−H:t} = (q_{i+1} − q_i)_{i = t−H..t−1}` (zeros before the first step).

use candle_core::{DType, Device, Tensor};

use super::model::Normalisation;
use crate::backbone::Action;
use crate::error::Result;
use faultgrid_env::LiberoEnv;

/// `c = [s (8), q (7), q̇ (7)]`.
pub const STATE_DIM: usize = 22;
/// A 7-D action.
pub const ACTION_DIM: usize = 7;
/// `h = [a_base (7), c (22), δ (3)]`.
pub const HIST_DIM: usize = ACTION_DIM + STATE_DIM + 3;
/// Arm joints.
pub const JOINTS: usize = 7;

/// The state token of `env` now.
pub fn state_of(env: &LiberoEnv) -> [f64; STATE_DIM] {
    let o = env.observation();
    let mut c = [0.0; STATE_DIM];
    c[..8].copy_from_slice(&o.policy_state());
    c[8..15].copy_from_slice(&o.joint_pos);
    c[15..].copy_from_slice(&o.joint_vel);
    c
}

/// The arm joint positions inside a state token.
pub fn q_of(c: &[f64; STATE_DIM]) -> [f64; JOINTS] {
    c[8..15].try_into().expect("BUG: 7 joint positions")
}

/// One executed step, as the history keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HistoryStep {
    /// The backbone's action.
    pub base: Action,
    /// The state token before the step.
    pub state: [f64; STATE_DIM],
    /// `a_exec,xyz − a_base,xyz`.
    pub delta: [f64; 3],
}

impl HistoryStep {
    /// From the backbone's and the executed action.
    pub fn new(base: Action, executed: &Action, state: [f64; STATE_DIM]) -> HistoryStep {
        HistoryStep {
            base,
            state,
            delta: std::array::from_fn(|k| executed[k] - base[k]),
        }
    }
}

/// An episode's execution history as a calibrator keeps it: the state token before each step
/// (taken in `before_step`) paired with the base and the executed action (`after_step`). Deployment
/// and the `embed` recorder both keep it, so both see the history exactly as training does.
#[derive(Debug, Default)]
pub struct ExecutionLog {
    past: Vec<HistoryStep>,
    pending: Option<[f64; STATE_DIM]>,
}

impl ExecutionLog {
    /// The executed steps, oldest first.
    pub fn steps(&self) -> &[HistoryStep] {
        &self.past
    }

    /// Before a step: remember the state the step starts from.
    pub fn before_step(&mut self, env: &LiberoEnv) {
        self.pending = Some(state_of(env));
    }

    /// After a step: record it with the state `before_step` saw.
    pub fn after_step(&mut self, base: &Action, executed: &Action) {
        let state = self.pending.take().expect("BUG: before_step ran");
        self.past.push(HistoryStep::new(*base, executed, state));
    }
}

/// One calibrator query in raw units: everything the networks see at a chunk boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct Context {
    /// `c_t`.
    pub current: [f64; STATE_DIM],
    /// The last `H` steps, oldest first; `None` before the episode's first step.
    pub history: Vec<Option<HistoryStep>>,
    /// `Δq` for the last `window` steps, oldest first (zeros before the first step).
    pub dq: Vec<[f64; JOINTS]>,
    /// The `K` base actions (padded by repeating the last when a chunk is shorter).
    pub actions: Vec<Action>,
}

impl Context {
    /// The context at a chunk boundary from the episode's past steps (all of them, oldest
    /// first), the current state and the base chunk.
    pub fn build(
        past: &[HistoryStep],
        current: [f64; STATE_DIM],
        base: &[Action],
        history: usize,
        window: usize,
        chunk: usize,
    ) -> Context {
        let hist = (0..history)
            .map(|s| {
                let back = history - s; // 1..=H steps ago
                past.len().checked_sub(back).map(|i| past[i])
            })
            .collect();
        // q_i for the last window+1 states: past states, then the current one.
        let q_at = |back: usize| -> Option<[f64; JOINTS]> {
            // back = 0 → current; back = b → b steps ago (state before that step).
            if back == 0 {
                Some(q_of(&current))
            } else {
                past.len().checked_sub(back).map(|i| q_of(&past[i].state))
            }
        };
        let dq = (0..window)
            .map(|s| {
                let back = window - s; // Δq from `back` steps ago to `back−1` steps ago
                match (q_at(back), q_at(back - 1)) {
                    (Some(a), Some(b)) => std::array::from_fn(|j| b[j] - a[j]),
                    _ => [0.0; JOINTS],
                }
            })
            .collect();
        let last = *base.last().expect("BUG: a chunk has at least one action");
        let actions = (0..chunk).map(|k| *base.get(k).unwrap_or(&last)).collect();
        Context {
            current,
            history: hist,
            dq,
            actions,
        }
    }
}

/// Normalised inputs for a batch of contexts, as flat f32 buffers (see
/// [`super::model::ResidualInputs`] for shapes).
#[derive(Debug, Default, Clone)]
pub struct Batch {
    /// `[B, STATE_DIM]`.
    pub current: Vec<f32>,
    /// `[B, H, HIST_DIM]`.
    pub history: Vec<f32>,
    /// `[B, H]`.
    pub history_mask: Vec<f32>,
    /// `[B, K, 7]`.
    pub actions: Vec<f32>,
    /// `[B, window, 7]`.
    pub dq: Vec<f32>,
    /// Contexts added.
    pub len: usize,
}

impl Batch {
    /// Append one context.
    pub fn push(&mut self, c: &Context, norm: &Normalisation) {
        let state = |s: &[f64; STATE_DIM], out: &mut Vec<f32>| {
            for ((v, m), sd) in s.iter().zip(&norm.state_mean).zip(&norm.state_std) {
                out.push(((v - m) / sd) as f32);
            }
        };
        state(&c.current, &mut self.current);
        for h in &c.history {
            match h {
                Some(h) => {
                    self.history.extend(h.base.iter().map(|&v| v as f32));
                    state(&h.state, &mut self.history);
                    self.history.extend(h.delta.iter().map(|&v| v as f32));
                    self.history_mask.push(1.0);
                }
                None => {
                    self.history.extend([0.0f32; HIST_DIM]);
                    self.history_mask.push(0.0);
                }
            }
        }
        for a in &c.actions {
            self.actions.extend(a.iter().map(|&v| v as f32));
        }
        for d in &c.dq {
            self.dq
                .extend((0..JOINTS).map(|j| (d[j] / norm.dq_std[j]) as f32));
        }
        self.len += 1;
    }

    /// The tensors: (current, history, history mask, actions, dq window).
    pub fn tensors(
        &self,
        history: usize,
        window: usize,
        chunk: usize,
    ) -> Result<(Tensor, Tensor, Tensor, Tensor, Tensor)> {
        let b = self.len;
        let cpu = &Device::Cpu;
        let t = |v: &Vec<f32>, shape: &[usize]| Tensor::from_slice(v, shape, cpu);
        Ok((
            t(&self.current, &[b, STATE_DIM])?,
            t(&self.history, &[b, history, HIST_DIM])?,
            t(&self.history_mask, &[b, history])?.to_dtype(DType::F32)?,
            t(&self.actions, &[b, chunk, ACTION_DIM])?,
            t(&self.dq, &[b, window, JOINTS])?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(q0: f64, base: f64, exec: f64) -> HistoryStep {
        let mut state = [0.0; STATE_DIM];
        state[8..15].copy_from_slice(&[q0; 7]);
        HistoryStep::new([base; 7], &[exec; 7], state)
    }

    #[test]
    fn context_masks_missing_history_and_differences_joints() {
        let past = vec![step(0.0, 0.1, 0.3), step(0.5, 0.2, 0.2)];
        let mut current = [0.0; STATE_DIM];
        current[8..15].copy_from_slice(&[2.0; 7]);
        let base = vec![[0.5; 7]; 3];
        let c = Context::build(&past, current, &base, 4, 3, 5);
        assert_eq!(c.history.len(), 4);
        assert!(c.history[0].is_none() && c.history[1].is_none());
        assert_eq!(c.history[2], Some(past[0]));
        assert!((c.history[2].unwrap().delta[0] - 0.2).abs() < 1e-12);
        assert_eq!(c.history[3], Some(past[1]));
        // Window of 3: before the first step (zero), 0 → 0.5, 0.5 → 2.0.
        assert_eq!(c.dq[0], [0.0; 7]);
        assert_eq!(c.dq[1], [0.5; 7]);
        assert_eq!(c.dq[2], [1.5; 7]);
        // A 3-action chunk padded to K = 5 with its last action.
        assert_eq!(c.actions.len(), 5);
        assert_eq!(c.actions[4], [0.5; 7]);
        let mut b = Batch::default();
        b.push(&c, &Normalisation::identity());
        assert_eq!(b.history_mask, vec![0.0, 0.0, 1.0, 1.0]);
        assert_eq!(b.history.len(), 4 * HIST_DIM);
        assert_eq!(b.dq.len(), 3 * JOINTS);
    }
}
