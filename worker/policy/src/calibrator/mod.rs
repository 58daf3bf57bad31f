//! Calibrators: what sits between a backbone and the env and corrects its actions for the body
//! the robot has now.
//!
//! A [`Calibrator`] is long-lived and shareable (a checkpoint, a configuration); per episode it
//! opens a [`CalibratorEpisode`] that owns the episode's state (the execution history). The
//! episode runner calls it three ways:
//! - [`CalibratorEpisode::calibrate`] once per backbone query, with the whole base chunk and the
//!   number of actions that will be executed: it returns the actions to queue (J-PARC predicts its
//!   residual chunk here);
//! - [`CalibratorEpisode::before_step`] just before each queued action is executed, with the
//!   base action it came from: it may revise it from the state at that instant (CIK does; the
//!   J-PARC teacher does);
//! - [`CalibratorEpisode::after_step`] after each step, with the base action and the action that
//!   was actually executed, so the history it keeps is the history that happened.
//!
//! Every corrected action is clipped to [−1, 1] by the calibrator (the env clips again).
//!
//! Calibrators are built by name in [`crate::registry`]: `none`, `cik` (oracle fault
//! identification: it reads the cell's fault), `jparc` (the default checkpoint,
//! [`jparc::default_checkpoint_dir`]) and `jparc:PATH`.

pub mod cik;
pub mod jparc;

use faultgrid_env::{LiberoEnv, TaskData};
use faultgrid_schemas::FaultSpec;
use serde::{Deserialize, Serialize};

use crate::backbone::{Action, Backbone, ChunkConfig};
use crate::error::Result;

/// Which calibrator produced a result, recorded with every episode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibratorIdentity {
    /// `none`, `cik`, `jparc`.
    pub name: String,
    /// The checkpoint's hash (`none` for calibrators without one, CIK's code version for CIK).
    pub checkpoint: String,
}

/// What a calibrator learns when an episode starts.
pub struct CalibratorStart<'a> {
    /// The task.
    pub task: &'a TaskData,
    /// The episode's init state.
    pub init: usize,
    /// The cell's fault. Only oracle calibrators ([`Calibrator::uses_oracle_fault`]) may read
    /// it; J-PARC never does (it infers the regime from joint motion).
    pub fault: FaultSpec,
    /// The chunking the runner uses.
    pub chunk: ChunkConfig,
    /// The env right after `reset` and the wait steps.
    pub env: &'a LiberoEnv,
    /// The episode's backbone (the J-PARC teacher rolls it out fault-free for its reference).
    pub backbone: &'a dyn Backbone,
}

/// A calibrator. Object-safe: the runner holds `&dyn Calibrator`.
pub trait Calibrator: Send + Sync {
    /// Name and checkpoint, recorded with every result.
    fn identity(&self) -> CalibratorIdentity;

    /// Whether it is told the cell's fault (CIK's oracle identification). Results of such a
    /// calibrator are an upper bound, not a deployable method.
    fn uses_oracle_fault(&self) -> bool {
        false
    }

    /// Fresh per-episode state, called once after `reset` and the wait steps.
    fn start_episode(&self, start: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>>;
}

/// The per-episode half of a calibrator.
pub trait CalibratorEpisode: Send {
    /// A new base chunk from the backbone: returns the `execute` actions to queue (the first
    /// `execute` of `base`, corrected).
    fn calibrate(
        &mut self,
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>>;

    /// Just before a queued action runs: the action to execute instead of `planned`. `base` is
    /// the backbone's action it was made from.
    fn before_step(&mut self, env: &LiberoEnv, base: &Action, planned: Action) -> Result<Action> {
        let _ = (env, base);
        Ok(planned)
    }

    /// After the step: `base` was the backbone's action, `executed` what ran.
    fn after_step(&mut self, env: &LiberoEnv, base: &Action, executed: &Action) {
        let _ = (env, base, executed);
    }

    /// When the episode has run to its verdict (`success`): named data to attach to the result
    /// (the J-PARC teacher's logged rollouts). Most calibrators attach nothing.
    fn finish(&mut self, success: bool) -> Vec<(String, serde_json::Value)> {
        let _ = success;
        Vec::new()
    }
}

/// `inner`'s episode, step for step, with what `finish` returns attached at the verdict: the
/// shape of a calibrator that only records (the J-PARC teacher).
pub struct WithFinish<F> {
    inner: Box<dyn CalibratorEpisode>,
    finish: F,
}

impl<F> WithFinish<F>
where
    F: FnMut(bool) -> Vec<(String, serde_json::Value)> + Send,
{
    /// `inner`, finished by `finish(success)`.
    pub fn new(inner: Box<dyn CalibratorEpisode>, finish: F) -> WithFinish<F> {
        WithFinish { inner, finish }
    }
}

impl<F> CalibratorEpisode for WithFinish<F>
where
    F: FnMut(bool) -> Vec<(String, serde_json::Value)> + Send,
{
    fn calibrate(
        &mut self,
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>> {
        self.inner.calibrate(env, base, execute)
    }

    fn before_step(&mut self, env: &LiberoEnv, base: &Action, planned: Action) -> Result<Action> {
        self.inner.before_step(env, base, planned)
    }

    fn after_step(&mut self, env: &LiberoEnv, base: &Action, executed: &Action) {
        self.inner.after_step(env, base, executed);
    }

    fn finish(&mut self, success: bool) -> Vec<(String, serde_json::Value)> {
        let mut out = self.inner.finish(success);
        out.extend((self.finish)(success));
        out
    }
}

/// The base policy's actions, untouched.
pub struct NoCalibrator;

impl NoCalibrator {
    /// Its name.
    pub const NAME: &'static str = "none";
}

impl Calibrator for NoCalibrator {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: Self::NAME.into(),
            checkpoint: "none".into(),
        }
    }

    fn start_episode(&self, _: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        Ok(Box::new(Passthrough))
    }
}

struct Passthrough;

impl CalibratorEpisode for Passthrough {
    fn calibrate(&mut self, _: &LiberoEnv, base: &[Action], execute: usize) -> Result<Vec<Action>> {
        Ok(base[..execute].to_vec())
    }
}

/// Clip every component of an action to [−1, 1], as the study clips corrected actions.
pub fn clip(a: Action) -> Action {
    a.map(|v| v.clamp(-1.0, 1.0))
}
