//! J-PARC, the study's calibrator: infer the fault regime from recent joint motion, add a
//! residual to the translational part of each action.
//!
//! - [`model`]: the regime encoder `g_ψ` and the residual transformer `f_θ` (candle), and the
//!   checkpoint format;
//! - [`tokens`]: the state, history and action tokens, built identically in training and here;
//! - [`teacher`]: the thresholded teacher that makes the residual targets, and the step logger;
//! - [`infer`]: the deployment forward on flat buffers.
//!
//! The rollouts collection is made of are [`crate::collect`]; datasets, training and the
//! embedding figure are in `faultgrid-research`.
//!
//! Deployment ([`JParc`]): at each chunk boundary the networks see the current state, the last
//! `H` executed steps and the base chunk, and return `K × 3` residuals; each action's xyz gets
//! its residual, rotation and gripper stay, the result is clipped to [−1, 1], and the applied
//! difference goes into the history.

pub mod infer;
pub mod model;
pub mod teacher;
pub mod tokens;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::Tensor;
use faultgrid_env::LiberoEnv;

use self::infer::FastJparc;
use self::model::{JparcModel, ResidualInputs};
use self::tokens::{Batch, Context, ExecutionLog, HistoryStep, state_of};
use super::{Calibrator, CalibratorEpisode, CalibratorIdentity, CalibratorStart, clip};
use crate::backbone::Action;
use crate::error::Result;

/// Where `jparc` (no path) looks: `$FAULTGRID_JPARC`, else `~/.cache/faultgrid/jparc/default`.
pub fn default_checkpoint_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("FAULTGRID_JPARC") {
        return PathBuf::from(p);
    }
    let home = std::env::var_os("HOME").map_or_else(|| PathBuf::from("."), PathBuf::from);
    home.join(".cache/faultgrid/jparc/default")
}

/// A deployable J-PARC checkpoint.
#[derive(Debug, Clone)]
pub struct JParc {
    model: Arc<JparcModel>,
    fast: Arc<FastJparc>,
}

impl JParc {
    /// Its name.
    pub const NAME: &'static str = "jparc";

    /// Load the checkpoint in `dir` (it must hold a trained calibrator, not only an encoder).
    pub fn load(dir: &Path) -> Result<JParc> {
        let model = JparcModel::load(dir)?;
        model.residual(dir)?;
        JParc::new(model)
    }

    /// From a model in memory with a residual network (tests, evaluation right after training).
    pub fn new(model: JparcModel) -> Result<JParc> {
        let fast = FastJparc::new(&model)?;
        Ok(JParc {
            model: Arc::new(model),
            fast: Arc::new(fast),
        })
    }

    /// The model.
    pub fn model(&self) -> &JparcModel {
        &self.model
    }
}

/// Residuals `[K][3]` for each context, in raw action units.
pub fn predict(model: &JparcModel, contexts: &[Context]) -> Result<Vec<Vec<[f64; 3]>>> {
    let net = model
        .residual
        .as_ref()
        .expect("BUG: JParc::load checked for a residual network");
    let shape = net.shape();
    let window = model.config.encoder.window;
    let mut batch = Batch::default();
    for c in contexts {
        batch.push(c, &model.config.norm);
    }
    let inputs = inputs_of(model, &batch, shape.history, window, shape.chunk)?;
    let r: Vec<Vec<Vec<f32>>> = net.forward(&inputs)?.to_vec3()?;
    Ok(r.into_iter()
        .map(|chunk| {
            chunk
                .into_iter()
                .map(|v| [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])])
                .collect()
        })
        .collect())
}

/// The networks' inputs for a batch, the regime latent from the (frozen) encoder.
pub fn inputs_of(
    model: &JparcModel,
    batch: &Batch,
    history: usize,
    window: usize,
    chunk: usize,
) -> Result<ResidualInputs> {
    let (current, hist, history_mask, actions, dq) = batch.tensors(history, window, chunk)?;
    let regime: Tensor = model.encoder.encode(&dq)?;
    Ok(ResidualInputs {
        current,
        history: hist,
        history_mask,
        actions,
        regime,
    })
}

impl Calibrator for JParc {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: Self::NAME.into(),
            checkpoint: self.model.hash.clone(),
        }
    }

    fn start_episode(&self, _: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        Ok(Box::new(Logged::new(JParcEpisode {
            model: Arc::clone(&self.model),
            fast: Arc::clone(&self.fast),
            usage: Usage::default(),
        })))
    }
}

/// What an episode of a calibrator that reads the executed history does at a chunk boundary;
/// [`Logged`] keeps the history for it.
pub trait HistoryCalibrate: Send {
    /// [`CalibratorEpisode::calibrate`], with the episode's executed steps so far (oldest
    /// first).
    fn calibrate(
        &mut self,
        past: &[HistoryStep],
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>>;

    /// [`CalibratorEpisode::finish`]: what to attach at the verdict (nothing by default).
    fn finish(&mut self, success: bool) -> Vec<(String, serde_json::Value)> {
        let _ = success;
        Vec::new()
    }
}

/// A [`HistoryCalibrate`] episode with its [`ExecutionLog`]: the log takes the state before each
/// step and the actions after it, exactly as training builds its history.
pub struct Logged<C> {
    log: ExecutionLog,
    inner: C,
}

impl<C: HistoryCalibrate> Logged<C> {
    /// `inner` with an empty history.
    pub fn new(inner: C) -> Logged<C> {
        Logged {
            log: ExecutionLog::default(),
            inner,
        }
    }
}

impl<C: HistoryCalibrate> CalibratorEpisode for Logged<C> {
    fn calibrate(
        &mut self,
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>> {
        self.inner.calibrate(self.log.steps(), env, base, execute)
    }

    fn before_step(&mut self, env: &LiberoEnv, _: &Action, planned: Action) -> Result<Action> {
        self.log.before_step(env);
        Ok(planned)
    }

    fn after_step(&mut self, _: &LiberoEnv, base: &Action, executed: &Action) {
        self.log.after_step(base, executed);
    }

    fn finish(&mut self, success: bool) -> Vec<(String, serde_json::Value)> {
        self.inner.finish(success)
    }
}

struct JParcEpisode {
    model: Arc<JparcModel>,
    fast: Arc<FastJparc>,
    usage: Usage,
}

/// What J-PARC did over an episode (issue 15's per-chunk diagnostics, summed), attached to its
/// result as `jparc` by [`Usage::report`].
#[derive(Debug, Default, Clone)]
struct Usage {
    chunks: u32,
    actions: u32,
    residual: f64,
    base: f64,
    probability: f64,
    probed: u32,
    p_half: u32,
    gated: u32,
}

impl Usage {
    fn add(&mut self, base: &[Action], out: &[Action], p: Option<f32>, gated: bool) {
        for (a, o) in base.iter().zip(out) {
            self.residual += teacher::norm(std::array::from_fn(|i| o[i] - a[i]));
            self.base += teacher::norm([a[0], a[1], a[2]]);
        }
        self.actions += out.len() as u32;
        self.chunks += 1;
        if let Some(p) = p {
            self.probability += f64::from(p);
            self.probed += 1;
            self.p_half += u32::from(p >= 0.5);
        }
        self.gated += u32::from(gated);
    }

    /// The attachment: `chunks`, `actions`; `mean_residual_norm`, the mean over the queued
    /// actions of `‖a_out,xyz − a_base,xyz‖` (the residual as applied, after the clip: the
    /// history's `δ`), beside `mean_base_norm`, the mean `‖a_base,xyz‖`; `mean_fault_probability`
    /// over the chunks and `chunks_p_at_least_half` (absent without a fault head);
    /// `gated_chunks`, those the checkpoint's gate zeroed.
    fn report(&self) -> serde_json::Value {
        let per = |x: f64, n: u32| if n == 0 { 0.0 } else { x / f64::from(n) };
        let mut v = serde_json::json!({
            "chunks": self.chunks,
            "actions": self.actions,
            "mean_residual_norm": per(self.residual, self.actions),
            "mean_base_norm": per(self.base, self.actions),
            "gated_chunks": self.gated,
        });
        if self.probed > 0 {
            v["mean_fault_probability"] = per(self.probability, self.probed).into();
            v["chunks_p_at_least_half"] = self.p_half.into();
        }
        v
    }
}

impl HistoryCalibrate for JParcEpisode {
    fn calibrate(
        &mut self,
        past: &[HistoryStep],
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>> {
        let shape = self
            .model
            .residual
            .as_ref()
            .expect("BUG: JParc::load checked for a residual network")
            .shape();
        let ctx = Context::build(
            past,
            state_of(env),
            base,
            shape.history,
            self.model.config.encoder.window,
            shape.chunk,
        );
        let mut batch = Batch::default();
        batch.push(&ctx, &self.model.config.norm);
        let gated = self.fast.forward_gated(&batch);
        let r = &gated.residuals;
        let out = base[..execute]
            .iter()
            .enumerate()
            .map(|(k, a)| {
                let mut out = *a;
                if let Some(r) = r.get(k) {
                    for i in 0..3 {
                        out[i] += f64::from(r[i]);
                    }
                }
                clip(out)
            })
            .collect::<Vec<Action>>();
        self.usage
            .add(&base[..execute], &out, gated.fault_probability, gated.gated);
        Ok(out)
    }

    fn finish(&mut self, _: bool) -> Vec<(String, serde_json::Value)> {
        vec![(JParc::NAME.to_owned(), self.usage.report())]
    }
}

#[cfg(test)]
mod tests {
    use super::Usage;

    #[test]
    fn usage_reports_means_per_action_and_per_chunk() {
        let mut u = Usage::default();
        let a = |x: f64, y: f64| [x, y, 0.0, 0.5, 0.5, 0.5, 1.0];
        // Chunk 1: two actions, residuals 0.3 and 0 (norms of base 0.5 and 1.0), p = 0.8.
        u.add(
            &[a(0.3, 0.4), a(1.0, 0.0)],
            &[a(0.6, 0.4), a(1.0, 0.0)],
            Some(0.8),
            false,
        );
        // Chunk 2: one action, gated, p = 0.25.
        u.add(&[a(0.0, 0.5)], &[a(0.0, 0.5)], Some(0.25), true);
        let r = u.report();
        assert_eq!(
            (r["chunks"].as_u64(), r["actions"].as_u64()),
            (Some(2), Some(3))
        );
        assert!(
            (r["mean_residual_norm"].as_f64().unwrap() - 0.1).abs() < 1e-12,
            "{r}"
        );
        assert!(
            (r["mean_base_norm"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-12,
            "{r}"
        );
        assert!(
            (r["mean_fault_probability"].as_f64().unwrap() - 0.525).abs() < 1e-7,
            "{r}"
        );
        assert_eq!(
            (
                r["chunks_p_at_least_half"].as_u64(),
                r["gated_chunks"].as_u64()
            ),
            (Some(1), Some(1))
        );
        let mut none = Usage::default();
        none.add(&[a(0.1, 0.0)], &[a(0.1, 0.0)], None, false);
        assert!(none.report().get("mean_fault_probability").is_none());
    }
}
