//! Demonstrations and training for `bc`.
//!
//! **Demonstrations** are real episodes run by [`run_episode`] exactly as a worker runs them
//! (wait steps, step budget, 8-step chunks), fault-free, driven by the `scripted` expert through
//! a recording wrapper ([`Recorder`]): at every query it stores the policy's features and the
//! chunk the expert planned, then hands the chunk to the runner. Only successful episodes are
//! kept. With `noise > 0`, every pass over the init states after the first adds Gaussian noise to
//! the *executed* arm actions (never to the recorded labels, never to the gripper): the expert
//! re-plans from where the arm really went, so the data shows how to recover from small
//! deviations (DART-style noise injection; the robot is still healthy).
//!
//! **DAgger rounds** (beyond plain cloning): [`collect_demos`] with a `driver` runs the episodes
//! with the driver (a `bc` trained on the demonstrations so far) executing its own chunks, and
//! records at every query the chunk the expert plans from the state the driver reached. Every
//! driven episode is kept, successful or not (the expert's label is what to do from there), so
//! the data covers the states the clone really visits: where the expert's choice is two-valued
//! (which wall of a bowl to pinch), the label follows the side the clone's hand is already on.
//!
//! **Training** minimises the MSE between the network's output and the expert's normalised
//! chunk with AdamW on shuffled minibatches, the learning rate cosine-decayed to 5% of its peak.
//! Everything random (initialisation, minibatch order, noise) comes from one seed, so the same
//! demonstrations and options give the same weights.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Linear, Optimizer, ParamsAdamW};
use faultgrid_env::ScenePack;
use faultgrid_schemas::{EpisodeOutcome, FaultSpec, TaskId};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use faultgrid_policy::backbone::{
    Action, Backbone, BackboneEpisode, BackboneIdentity, ChunkConfig, EpisodeStart, Query,
};
use faultgrid_policy::bc::features::{FeatureExtractor, OBS_LAYOUT, ObsLayout};
use faultgrid_policy::bc::policy::{
    ACTION_DIM, BcConfig, BcPolicy, CONFIG_FORMAT, DaggerRecord, Normalisation, ObservationConfig,
    TrainingRecord, forward,
};
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::pool::run_on_env;
use faultgrid_policy::rng::Rng;

/// Which demonstrations to collect.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Tasks (the policy's one-hot, in this order).
    pub tasks: Vec<TaskId>,
    /// Init states to start from, cycled through.
    pub inits: Vec<usize>,
    /// Episodes per task.
    pub episodes_per_task: usize,
    /// Std of the executed-action noise on passes after the first (0: every pass clean).
    pub noise: f64,
    /// Threads, each with its own env.
    pub jobs: usize,
    /// Seed of the noise.
    pub seed: u64,
    /// Run only these tasks' episodes (`None`: all of `tasks`); the policy's one-hot stays
    /// `tasks`'. A DAgger round restricted to the suites where the clone trails the expert.
    pub only: Option<Vec<TaskId>>,
}

/// One training sample: what the policy saw and what the expert planned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Index of the demonstration episode (for the train/validation split).
    pub episode: usize,
    /// The features ([`ObsLayout`] of the demo set).
    pub features: Vec<f64>,
    /// The expert's chunk.
    pub chunk: Vec<Action>,
}

/// A collected demonstration set.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Demos {
    /// [`OBS_LAYOUT`] at collection time.
    pub layout: String,
    /// The tasks of the one-hot.
    pub tasks: Vec<TaskId>,
    /// The expert's identity (`name@version`).
    pub expert: String,
    /// Init states used.
    pub inits: Vec<usize>,
    /// Episodes run per task.
    pub episodes_per_task: usize,
    /// Executed-action noise std.
    pub noise: f64,
    /// Noise seed.
    pub seed: u64,
    /// Per task: episodes run and successful episodes kept.
    pub per_task: Vec<(TaskId, usize, usize)>,
    /// Samples of the kept episodes, in (task, episode) order; the rounds' after them.
    pub samples: Vec<Sample>,
    /// DAgger rounds added ([`Demos::add_round`]), in order. Left out when empty, so a plain
    /// demonstration set keeps its bytes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rounds: Vec<DaggerRound>,
}

/// One DAgger round of a demonstration set: episodes driven by a `bc`, labelled by the expert.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerRound {
    /// The driver's identity (`bc@bc-v1-…`).
    pub driver: String,
    /// Per task: driven episodes run (all kept) and how many the driver solved.
    pub per_task: Vec<(TaskId, usize, usize)>,
    /// Samples the round added.
    pub samples: usize,
}

impl DaggerRound {
    /// Driven episodes kept.
    pub fn episodes(&self) -> usize {
        self.per_task.iter().map(|t| t.1).sum()
    }

    /// Of those, the ones the driver solved.
    pub fn solved(&self) -> usize {
        self.per_task.iter().map(|t| t.2).sum()
    }
}

impl Demos {
    /// Episodes run.
    pub fn episodes(&self) -> usize {
        self.per_task.iter().map(|t| t.1).sum()
    }

    /// Successful episodes kept.
    pub fn kept(&self) -> usize {
        self.per_task.iter().map(|t| t.2).sum()
    }

    /// Appends a driven collection (from [`collect_demos`] with a driver) as the next DAgger
    /// round: all its samples, their episodes numbered after this set's (the validation split
    /// stays by episode). Refuses a collection of other tasks, layout or expert.
    pub fn add_round(&mut self, driven: Demos) -> Result<()> {
        let Some(round) = driven.rounds.first() else {
            return Err(WorkerError::Unsupported {
                backbone: "bc".into(),
                task: "training".into(),
                why: "a DAgger round needs a driven collection".into(),
            });
        };
        if driven.tasks != self.tasks
            || driven.layout != self.layout
            || driven.expert != self.expert
        {
            return Err(WorkerError::Unsupported {
                backbone: "bc".into(),
                task: "training".into(),
                why: format!(
                    "a DAgger round of other tasks, layout or expert ({}) than the demonstrations ({})",
                    driven.expert, self.expert
                ),
            });
        }
        let offset = self
            .samples
            .iter()
            .map(|s| s.episode + 1)
            .max()
            .unwrap_or(0);
        self.rounds.push(DaggerRound {
            samples: driven.samples.len(),
            ..round.clone()
        });
        self.samples
            .extend(driven.samples.into_iter().map(|s| Sample {
                episode: s.episode + offset,
                ..s
            }));
        Ok(())
    }
}

type Sink = Arc<Mutex<Vec<(Vec<f64>, Vec<Action>)>>>;

/// Wraps the expert for one episode: records (features, expert chunk) at every query and
/// returns the chunk with the executed-action noise added; with a driver, the driver's chunk is
/// what runs (noise added) and the expert's is only recorded.
struct Recorder<'a> {
    expert: &'a dyn Backbone,
    driver: Option<&'a dyn Backbone>,
    layout: &'a ObsLayout,
    sink: Sink,
    noise: f64,
    seed: u64,
}

impl Backbone for Recorder<'_> {
    fn identity(&self) -> BackboneIdentity {
        self.expert.identity()
    }

    fn uses_privileged_state(&self) -> bool {
        true
    }

    fn start_episode(&self, start: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>> {
        let env = start
            .env
            .ok_or_else(|| WorkerError::NeedsPrivilegedState("recorder".into()))?;
        Ok(Box::new(RecorderEpisode {
            inner: self.expert.start_episode(start)?,
            driver: self.driver.map(|d| d.start_episode(start)).transpose()?,
            features: FeatureExtractor::new(self.layout, env)?,
            sink: Arc::clone(&self.sink),
            noise: self.noise,
            rng: Rng::new(self.seed),
        }))
    }
}

struct RecorderEpisode {
    inner: Box<dyn BackboneEpisode>,
    driver: Option<Box<dyn BackboneEpisode>>,
    features: FeatureExtractor,
    sink: Sink,
    noise: f64,
    rng: Rng,
}

impl BackboneEpisode for RecorderEpisode {
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>> {
        let env = query.privileged("recorder")?;
        let f = self.features.features(query.observation, env);
        let label = self.inner.next_chunk(query)?;
        let chunk = match &mut self.driver {
            Some(d) => d.next_chunk(query)?,
            None => label.clone(),
        };
        self.sink
            .lock()
            .expect("BUG: no panics while held")
            .push((f, label));
        if self.noise == 0.0 {
            return Ok(chunk);
        }
        Ok(chunk
            .into_iter()
            .map(|mut a| {
                for x in &mut a[..ACTION_DIM - 1] {
                    *x = (*x + self.noise * self.rng.normal()).clamp(-1.0, 1.0);
                }
                a
            })
            .collect())
    }
}

/// Run the demonstration episodes (`opts.jobs` threads, one env each) and keep the successful
/// ones' samples. With a `driver`, the driver runs every episode and the expert labels it
/// (a DAgger round, [`Demos::rounds`]): every episode without an infrastructure error is kept.
/// `bar` advances once per episode.
pub fn collect_demos(
    pack: &ScenePack,
    expert: &dyn Backbone,
    driver: Option<&dyn Backbone>,
    opts: &DemoOptions,
    bar: &ProgressBar,
) -> Result<Demos> {
    if opts.inits.is_empty() || opts.tasks.is_empty() {
        return Err(WorkerError::Unsupported {
            backbone: "bc".into(),
            task: "training".into(),
            why: "no tasks or no init states to collect demonstrations from".into(),
        });
    }
    let layout = ObsLayout {
        tasks: opts.tasks.clone(),
    };
    let jobs: Vec<(usize, usize)> = (0..opts.tasks.len())
        .filter(|&t| {
            opts.only
                .as_ref()
                .is_none_or(|only| only.contains(&opts.tasks[t]))
        })
        .flat_map(|t| (0..opts.episodes_per_task).map(move |k| (t, k)))
        .collect();
    let kept = AtomicUsize::new(0);
    let results = run_on_env(
        pack,
        &jobs,
        |&(t, _)| opts.tasks[t],
        opts.jobs,
        |e, &(t, k)| {
            let pass = k / opts.inits.len();
            let sink: Sink = Arc::default();
            let recorder = Recorder {
                expert,
                driver,
                layout: &layout,
                sink: Arc::clone(&sink),
                noise: if pass == 0 { 0.0 } else { opts.noise },
                seed: opts
                    .seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add((t * 100_003 + k) as u64),
            };
            let r = run_episode(
                e,
                &recorder,
                &EpisodeSpec {
                    init: opts.inits[k % opts.inits.len()],
                    fault: FaultSpec::NONE,
                    chunk: ChunkConfig::STUDY,
                    record_trajectory: false,
                    stop_stalled: None,
                },
            );
            drop(recorder);
            let samples = Arc::try_unwrap(sink)
                .expect("BUG: the episode that shared the sink is over")
                .into_inner()
                .expect("BUG: no panics while held");
            if r.success {
                kept.fetch_add(1, Ordering::Relaxed);
            }
            bar.inc(1);
            bar.set_message(format!(
                "{} successful {}",
                kept.load(Ordering::Relaxed),
                if driver.is_some() {
                    "driven episodes"
                } else {
                    "demonstrations kept"
                }
            ));
            let keep = match driver {
                Some(_) => !matches!(r.outcome, EpisodeOutcome::InfraError { .. }),
                None => r.success,
            };
            Ok((keep, r.success, samples))
        },
    )?;
    let id = expert.identity();
    let mut demos = Demos {
        layout: OBS_LAYOUT.into(),
        tasks: opts.tasks.clone(),
        expert: format!("{}@{}", id.name, id.version),
        inits: opts.inits.clone(),
        episodes_per_task: opts.episodes_per_task,
        noise: opts.noise,
        seed: opts.seed,
        per_task: opts.tasks.iter().map(|t| (*t, 0, 0)).collect(),
        samples: Vec::new(),
        rounds: Vec::new(),
    };
    let mut solved: Vec<(TaskId, usize, usize)> = opts.tasks.iter().map(|t| (*t, 0, 0)).collect();
    for (&(t, k), (keep, success, samples)) in jobs.iter().zip(results) {
        // Numbered as in a collection of every task, whatever `only` left out.
        let i = t * opts.episodes_per_task + k;
        demos.per_task[t].1 += 1;
        solved[t].1 += usize::from(keep);
        solved[t].2 += usize::from(keep && success);
        if keep {
            demos.per_task[t].2 += 1;
            demos
                .samples
                .extend(samples.into_iter().map(|(features, chunk)| Sample {
                    episode: i,
                    features,
                    chunk,
                }));
        }
    }
    if let Some(d) = driver {
        let id = d.identity();
        demos.rounds.push(DaggerRound {
            driver: format!("{}@{}", id.name, id.version),
            per_task: solved
                .into_iter()
                .filter(|t| opts.only.as_ref().is_none_or(|o| o.contains(&t.0)))
                .collect(),
            samples: demos.samples.len(),
        });
    }
    Ok(demos)
}

/// How to fit the network.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Passes over the training split.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Initialisation and minibatch-order seed.
    pub seed: u64,
    /// One episode in this many goes to the validation split (0: none).
    pub val_every: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            hidden: vec![256, 256, 256],
            epochs: 100,
            batch_size: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            seed: 0,
            val_every: 20,
        }
    }
}

/// Loss curve of one training run.
#[derive(Debug, Clone, Default)]
pub struct TrainReport {
    /// Mean normalised MSE on the training split before the first step.
    pub initial_loss: f64,
    /// The same after each epoch.
    pub epoch_loss: Vec<f64>,
    /// Mean normalised MSE on the validation split after each epoch (empty without one).
    pub val_loss: Vec<f64>,
}

/// Mean and floored std per column.
pub(crate) fn moments(rows: &[&[f64]], dim: usize, floor: f64) -> (Vec<f64>, Vec<f64>) {
    let n = rows.len().max(1) as f64;
    let mut mean = vec![0.0; dim];
    for r in rows {
        for (m, v) in mean.iter_mut().zip(r.iter()) {
            *m += v / n;
        }
    }
    let mut var = vec![0.0; dim];
    for r in rows {
        for ((s, v), m) in var.iter_mut().zip(r.iter()).zip(&mean) {
            *s += (v - m) * (v - m) / n;
        }
    }
    let std = var
        .into_iter()
        .map(|v| {
            if v.sqrt() < 1e-9 {
                1.0
            } else {
                v.sqrt().max(floor)
            }
        })
        .collect();
    (mean, std)
}

/// Normalised `[n, dim]` f32 tensor of `rows`.
fn normalised(rows: &[&[f64]], mean: &[f64], std: &[f64]) -> Result<Tensor> {
    let dim = mean.len();
    let mut flat = Vec::with_capacity(rows.len() * dim);
    for r in rows {
        flat.extend(
            r.iter()
                .zip(mean.iter().zip(std))
                .map(|(v, (m, s))| ((v - m) / s) as f32),
        );
    }
    Ok(Tensor::from_vec(flat, (rows.len(), dim), &Device::Cpu)?)
}

/// Smallest std a feature is divided by (m, rad or unitless): a feature that barely varies in
/// the demonstrations must not turn into a huge input when it varies at run time.
const OBS_STD_FLOOR: f64 = 0.01;
/// Smallest std an action component is scaled by.
const ACT_STD_FLOOR: f64 = 0.05;

/// Fit a policy to `demos`. `bar` advances once per epoch and shows the loss.
pub fn train(
    demos: &Demos,
    opts: &TrainOptions,
    suites: Vec<String>,
    bar: &ProgressBar,
) -> Result<(BcPolicy, TrainReport)> {
    let layout = ObsLayout {
        tasks: demos.tasks.clone(),
    };
    if demos.layout != OBS_LAYOUT {
        return Err(WorkerError::BcLayout {
            path: "demonstrations".into(),
            why: format!(
                "collected with observation layout `{}`, this build computes `{OBS_LAYOUT}`",
                demos.layout
            ),
        });
    }
    let chunk_len = ChunkConfig::STUDY.chunk_len;
    let in_dim = layout.dim();
    let out_dim = chunk_len * ACTION_DIM;
    let flat: Vec<Vec<f64>> = demos
        .samples
        .iter()
        .map(|s| s.chunk.iter().flatten().copied().collect())
        .collect();
    let (mut tr, mut va) = (Vec::new(), Vec::new());
    for (i, s) in demos.samples.iter().enumerate() {
        if s.features.len() != in_dim || flat[i].len() != out_dim {
            return Err(WorkerError::BcLayout {
                path: "demonstrations".into(),
                why: format!(
                    "sample {i} has {} features and {} action values, expected {in_dim} and {out_dim}",
                    s.features.len(),
                    flat[i].len()
                ),
            });
        }
        if opts.val_every > 0 && s.episode % opts.val_every == opts.val_every - 1 {
            va.push(i);
        } else {
            tr.push(i);
        }
    }
    if tr.is_empty() {
        return Err(WorkerError::Unsupported {
            backbone: "bc".into(),
            task: "training".into(),
            why: "no successful demonstration to train on".into(),
        });
    }
    let feats = |idx: &[usize]| -> Vec<&[f64]> {
        idx.iter()
            .map(|&i| demos.samples[i].features.as_slice())
            .collect()
    };
    let acts = |idx: &[usize]| -> Vec<&[f64]> { idx.iter().map(|&i| flat[i].as_slice()).collect() };
    let (obs_mean, obs_std) = moments(&feats(&tr), in_dim, OBS_STD_FLOOR);
    let (act_mean, act_std) = moments(&acts(&tr), out_dim, ACT_STD_FLOOR);
    let x_tr = normalised(&feats(&tr), &obs_mean, &obs_std)?;
    let y_tr = normalised(&acts(&tr), &act_mean, &act_std)?;
    let val = if va.is_empty() {
        None
    } else {
        Some((
            normalised(&feats(&va), &obs_mean, &obs_std)?,
            normalised(&acts(&va), &act_mean, &act_std)?,
        ))
    };

    // PyTorch's default Linear initialisation, U(−1/√in, 1/√in), from our own seeded generator
    // (candle cannot seed its CPU generator).
    let mut rng = Rng::new(opts.seed);
    let mut vars = Vec::new();
    let mut layers = Vec::new();
    let mut prev = in_dim;
    for &h in opts.hidden.iter().chain([out_dim].iter()) {
        let bound = 1.0 / (prev as f64).sqrt();
        let mut draw = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| ((2.0 * rng.uniform() - 1.0) * bound) as f32)
                .collect()
        };
        let w = Var::from_tensor(&Tensor::from_vec(draw(h * prev), (h, prev), &Device::Cpu)?)?;
        let b = Var::from_tensor(&Tensor::from_vec(draw(h), h, &Device::Cpu)?)?;
        layers.push(Linear::new(
            w.as_tensor().clone(),
            Some(b.as_tensor().clone()),
        ));
        vars.push(w);
        vars.push(b);
        prev = h;
    }
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: opts.lr,
            weight_decay: opts.weight_decay,
            ..ParamsAdamW::default()
        },
    )?;
    let mse = |layers: &[Linear], x: &Tensor, y: &Tensor| -> Result<f64> {
        // In slices, so evaluating a large split does not hold one huge activation.
        let n = x.dim(0)?;
        let mut total = 0.0;
        let mut at = 0;
        while at < n {
            let len = 4096.min(n - at);
            let d = (forward(layers, &x.narrow(0, at, len)?)? - y.narrow(0, at, len)?)?;
            total += f64::from(
                d.sqr()?
                    .sum_all()?
                    .to_dtype(DType::F32)?
                    .to_scalar::<f32>()?,
            );
            at += len;
        }
        Ok(total / (n * out_dim) as f64)
    };
    let mut report = TrainReport {
        initial_loss: mse(&layers, &x_tr, &y_tr)?,
        ..TrainReport::default()
    };
    let n = tr.len();
    let batch = opts.batch_size.clamp(1, n);
    let mut order: Vec<u32> = (0..n as u32).collect();
    for epoch in 0..opts.epochs {
        let progress = epoch as f64 / opts.epochs.max(1) as f64;
        let lr = opts.lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()));
        opt.set_learning_rate(lr);
        rng.shuffle(&mut order);
        for idx in order.chunks(batch) {
            let idx = Tensor::from_slice(idx, idx.len(), &Device::Cpu)?;
            let x = x_tr.index_select(&idx, 0)?;
            let y = y_tr.index_select(&idx, 0)?;
            let loss = (forward(&layers, &x)? - y)?.sqr()?.mean_all()?;
            opt.backward_step(&loss)?;
        }
        let l = mse(&layers, &x_tr, &y_tr)?;
        report.epoch_loss.push(l);
        let mut msg = format!("loss {l:.4} (start {:.4})", report.initial_loss);
        if let Some((x, y)) = &val {
            let v = mse(&layers, x, y)?;
            report.val_loss.push(v);
            msg.push_str(&format!(", validation {v:.4}"));
        }
        bar.set_message(msg);
        bar.inc(1);
    }
    let layers: Vec<Linear> = layers
        .iter()
        .map(|l| {
            let b = l.bias().expect("BUG: built with a bias").detach();
            Linear::new(l.weight().detach(), Some(b))
        })
        .collect();
    let config = BcConfig {
        format: CONFIG_FORMAT,
        observation: ObservationConfig {
            layout: OBS_LAYOUT.into(),
            tasks: layout.tasks.iter().map(ToString::to_string).collect(),
            features: layout.names(),
        },
        hidden: opts.hidden.clone(),
        chunk_len,
        action_dim: ACTION_DIM,
        norm: Normalisation {
            obs_mean,
            obs_std,
            act_mean,
            act_std,
        },
        training: TrainingRecord {
            suites,
            expert: demos.expert.clone(),
            inits: demos.inits.clone(),
            episodes_per_task: demos.episodes_per_task,
            noise: demos.noise,
            episodes: demos.episodes(),
            kept: demos.kept(),
            samples: tr.len(),
            val_samples: va.len(),
            seed: opts.seed,
            epochs: opts.epochs,
            batch_size: batch,
            lr: opts.lr,
            weight_decay: opts.weight_decay,
            initial_loss: report.initial_loss,
            final_loss: report
                .epoch_loss
                .last()
                .copied()
                .unwrap_or(report.initial_loss),
            val_loss: report.val_loss.last().copied(),
            dagger: demos
                .rounds
                .iter()
                .map(|r| DaggerRecord {
                    driver: r.driver.clone(),
                    episodes: r.episodes(),
                    solved: r.solved(),
                    samples: r.samples,
                })
                .collect(),
        },
    };
    Ok((BcPolicy::trained(config, layout, layers), report))
}
