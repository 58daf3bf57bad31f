//! What the regime encoder sees: `g_ψ`'s latent `u` along rollouts under each fault, projected
//! onto the latents' first two principal components (the study's embedding figure, issue 8).
//!
//! The rollouts run the backbone with no calibrator; a pass-through [`Calibrator`] builds, at
//! every chunk boundary, the same joint-displacement window deployment feeds the encoder
//! ([`Context::build`] + [`Batch::push`]), and the windows are encoded in one batch afterwards.

use std::sync::{Arc, Mutex};

use candle_core::{Device, Tensor};
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::api::{EmbeddingPoint, EmbeddingReport};
use faultgrid_schemas::{FaultSpec, TaskId};
use indicatif::ProgressBar;

use faultgrid_policy::backbone::{Action, Backbone, ChunkConfig};
use faultgrid_policy::calibrator::jparc::model::JparcModel;
use faultgrid_policy::calibrator::jparc::tokens::{Batch, Context, HistoryStep, JOINTS, state_of};
use faultgrid_policy::calibrator::jparc::{HistoryCalibrate, Logged};
use faultgrid_policy::calibrator::{
    Calibrator, CalibratorEpisode, CalibratorIdentity, CalibratorStart,
};
use faultgrid_policy::episode::{EpisodeSpec, run_episode_with};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::pool::run_on_env;

/// Which rollouts to embed.
#[derive(Debug, Clone)]
pub struct EmbedOptions {
    /// Tasks.
    pub tasks: Vec<TaskId>,
    /// Init states.
    pub inits: Vec<usize>,
    /// Faults (each its own rollout per task and init).
    pub faults: Vec<FaultSpec>,
    /// The backbone's chunking.
    pub chunk: ChunkConfig,
    /// Threads.
    pub jobs: usize,
}

/// The windows one rollout gave: (step, normalised `Δq` window, `window × 7` values).
type Windows = Vec<(usize, Vec<f32>)>;

/// Runs the rollouts, encodes their windows with `model`'s encoder and projects the latents.
/// Rollouts that end in an infra error are an error (the figure would silently miss them).
pub fn embed(
    pack: &ScenePack,
    model: &JparcModel,
    backbone: &dyn Backbone,
    opts: &EmbedOptions,
    bar: &ProgressBar,
) -> Result<EmbeddingReport> {
    let window = model.config.encoder.window;
    let mut jobs = Vec::new();
    for &task in &opts.tasks {
        for &fault in &opts.faults {
            for &init in &opts.inits {
                jobs.push((task, init, fault));
            }
        }
    }
    let norm = &model.config.norm;
    let rollouts: Vec<Windows> = run_on_env(
        pack,
        &jobs,
        |j| j.0,
        opts.jobs,
        |env, &(task, init, fault)| {
            let recorder = Recorder {
                window,
                norm: norm.clone(),
                out: Arc::default(),
            };
            let r = run_episode_with(
                env,
                backbone,
                &recorder,
                &EpisodeSpec {
                    init,
                    fault,
                    chunk: opts.chunk,
                    record_trajectory: false,
                    stop_stalled: None,
                },
            );
            bar.inc(1);
            if r.outcome.is_infra_error() {
                return Err(WorkerError::CalibratorConfig(format!(
                    "{task} init {init} {fault}: {}",
                    r.error.map(|e| e.reason).unwrap_or_default()
                )));
            }
            let windows = std::mem::take(&mut *recorder.out.lock().expect("BUG: no panics"));
            Ok(windows)
        },
    )?;

    // Encode every window in slices of 8192.
    let flat: Vec<f32> = rollouts
        .iter()
        .flatten()
        .flat_map(|(_, w)| w.iter().copied())
        .collect();
    let n = flat.len() / (window * JOINTS);
    if n < 3 {
        return Err(WorkerError::CalibratorConfig(format!(
            "only {n} full joint-motion windows in these rollouts: give more tasks, inits or faults"
        )));
    }
    let dq = Tensor::from_slice(&flat, (n, window, JOINTS), &Device::Cpu)?;
    let mut latents: Vec<Vec<f64>> = Vec::with_capacity(n);
    let mut at = 0;
    while at < n {
        let len = 8192.min(n - at);
        let u = model.encoder.encode(&dq.narrow(0, at, len)?)?;
        for row in u.to_vec2::<f32>()? {
            latents.push(row.into_iter().map(f64::from).collect());
        }
        at += len;
    }
    let (xy, explained) = pca2(&latents);

    let mut points = Vec::with_capacity(n);
    let mut xy = xy.into_iter();
    for ((task, init, fault), windows) in jobs.iter().zip(&rollouts) {
        for (step, _) in windows {
            let [x, y] = xy.next().expect("BUG: one projection per window");
            points.push(EmbeddingPoint {
                fault: fault.to_string(),
                kind: fault.kind.name().into(),
                joint: fault.joint,
                task: task.to_string(),
                init: *init,
                step: *step,
                x,
                y,
            });
        }
    }
    Ok(EmbeddingReport {
        encoder: model.hash.clone(),
        backbone: {
            let id = backbone.identity();
            format!("{}@{}", id.name, id.version)
        },
        latent_dim: latents.first().map_or(0, Vec::len),
        explained,
        points,
    })
}

/// Projects `rows` (n × d) onto the first two principal components of their covariance; also
/// returns each component's share of the total variance. Deterministic: power iteration from a
/// fixed start, each component's sign chosen so that its largest entry is positive.
pub fn pca2(rows: &[Vec<f64>]) -> (Vec<[f64; 2]>, [f64; 2]) {
    let n = rows.len();
    let d = rows.first().map_or(0, Vec::len);
    if n == 0 || d == 0 {
        return (vec![[0.0, 0.0]; n], [0.0, 0.0]);
    }
    let mut mean = vec![0.0; d];
    for r in rows {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += v / n as f64;
        }
    }
    let mut cov = vec![0.0; d * d];
    for r in rows {
        for i in 0..d {
            let a = r[i] - mean[i];
            for j in 0..d {
                cov[i * d + j] += a * (r[j] - mean[j]) / n as f64;
            }
        }
    }
    let trace: f64 = (0..d).map(|i| cov[i * d + i]).sum();
    let mut comps: Vec<Vec<f64>> = Vec::new();
    let mut explained = [0.0; 2];
    for (c, share) in explained.iter_mut().enumerate() {
        let mut v: Vec<f64> = (0..d).map(|i| 1.0 + (i + c) as f64 * 1e-3).collect();
        let mut lambda = 0.0;
        for _ in 0..500 {
            // Deflate: keep v orthogonal to the components found.
            for p in &comps {
                let dot: f64 = v.iter().zip(p).map(|(a, b)| a * b).sum();
                for (x, y) in v.iter_mut().zip(p) {
                    *x -= dot * y;
                }
            }
            let w: Vec<f64> = (0..d)
                .map(|i| (0..d).map(|j| cov[i * d + j] * v[j]).sum())
                .collect();
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-300 {
                break;
            }
            lambda = norm;
            v = w.into_iter().map(|x| x / norm).collect();
        }
        let big = v
            .iter()
            .copied()
            .fold(0.0f64, |b, x| if x.abs() > b.abs() { x } else { b });
        if big < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        *share = if trace > 0.0 { lambda / trace } else { 0.0 };
        comps.push(v);
    }
    let xy = rows
        .iter()
        .map(|r| {
            std::array::from_fn(|c| {
                r.iter()
                    .zip(&mean)
                    .zip(&comps[c])
                    .map(|((v, m), p)| (v - m) * p)
                    .sum()
            })
        })
        .collect();
    (xy, explained)
}

/// A pass-through calibrator that keeps, at every chunk boundary with a full window behind it,
/// the normalised `Δq` window the encoder would see there.
struct Recorder {
    window: usize,
    norm: faultgrid_policy::calibrator::jparc::model::Normalisation,
    out: Arc<Mutex<Windows>>,
}

impl Calibrator for Recorder {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: "none".into(),
            checkpoint: "none".into(),
        }
    }

    fn start_episode(&self, _: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        Ok(Box::new(Logged::new(RecorderEpisode {
            window: self.window,
            norm: self.norm.clone(),
            out: Arc::clone(&self.out),
        })))
    }
}

struct RecorderEpisode {
    window: usize,
    norm: faultgrid_policy::calibrator::jparc::model::Normalisation,
    out: Arc<Mutex<Windows>>,
}

impl HistoryCalibrate for RecorderEpisode {
    fn calibrate(
        &mut self,
        past: &[HistoryStep],
        env: &LiberoEnv,
        base: &[Action],
        execute: usize,
    ) -> Result<Vec<Action>> {
        if past.len() >= self.window {
            let ctx = Context::build(past, state_of(env), base, 0, self.window, 1);
            let mut b = Batch::default();
            b.push(&ctx, &self.norm);
            self.out
                .lock()
                .expect("BUG: no panics while held")
                .push((past.len(), b.dq));
        }
        Ok(base[..execute].to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::pca2;

    #[test]
    fn pca_finds_the_directions_of_largest_spread() {
        // Points spread 10 along (1,1,0)/√2 and 1 along (1,−1,0)/√2, nothing along z.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let rows: Vec<Vec<f64>> = (0..40)
            .map(|i| {
                let a = 10.0 * ((i % 8) as f64 - 3.5);
                let b = (i / 8) as f64 - 2.0;
                vec![5.0 + s * (a + b), -3.0 + s * (a - b), 2.0]
            })
            .collect();
        let (xy, explained) = pca2(&rows);
        assert!(explained[0] > 0.95 && explained[1] > 0.0, "{explained:?}");
        assert!((explained[0] + explained[1] - 1.0).abs() < 1e-9);
        // The first coordinate recovers a (up to sign), the second b.
        for (i, p) in xy.iter().enumerate() {
            let a = 10.0 * ((i % 8) as f64 - 3.5);
            let b = (i / 8) as f64 - 2.0;
            assert!((p[0].abs() - a.abs()).abs() < 1e-6, "{i}: {p:?}");
            assert!((p[1].abs() - b.abs()).abs() < 1e-6, "{i}: {p:?}");
        }
    }
}
