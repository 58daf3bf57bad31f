//! The `bc` network and its checkpoint: an MLP from normalised features to a normalised action
//! chunk, saved as `model.safetensors` (the weights) beside `config.json` ([`BcConfig`]:
//! architecture, observation layout, normalisation, training record).
//!
//! Loading checks everything against this code before a single action is produced: both files
//! present, the config parses and has this [`CONFIG_FORMAT`], its observation layout and feature
//! names are the ones [`crate::bc::features`] computes, the normalisation vectors have the right
//! lengths, and every tensor exists with the shape the config implies. The checkpoint's identity
//! is the SHA-256 of both files, so a result names the exact weights that produced it.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{Linear, Module};
use serde::{Deserialize, Serialize};

use super::features::{OBS_LAYOUT, ObsLayout};
use crate::backbone::Action;
use crate::checkpoint;
use crate::checkpoint::checkpoint_hash;
use crate::error::{Result, WorkerError};

/// Version of [`BcConfig`] and of the weight naming; bumped when either changes meaning.
pub const CONFIG_FORMAT: u32 = 1;
/// The config's file name inside a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// The weights' file name inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Components of one action.
pub const ACTION_DIM: usize = 7;

/// `config.json`: everything needed to rebuild and validate the policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    /// [`CONFIG_FORMAT`].
    pub format: u32,
    /// The feature layout the network was trained on.
    pub observation: ObservationConfig,
    /// Hidden layer widths (ReLU after each).
    pub hidden: Vec<usize>,
    /// Actions per chunk the network outputs.
    pub chunk_len: usize,
    /// Components per action ([`ACTION_DIM`]).
    pub action_dim: usize,
    /// Input and output normalisation.
    pub norm: Normalisation,
    /// How the checkpoint was made.
    pub training: TrainingRecord,
}

/// The observation layout a checkpoint expects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationConfig {
    /// [`OBS_LAYOUT`] at training time.
    pub layout: String,
    /// The tasks of the task one-hot, in order (`<suite>/<index>`).
    pub tasks: Vec<String>,
    /// Every feature's name, in order.
    pub features: Vec<String>,
}

/// Per-dimension affine normalisation: `(x − mean) / std`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Feature means.
    pub obs_mean: Vec<f64>,
    /// Feature standard deviations (floored, never 0).
    pub obs_std: Vec<f64>,
    /// Action-chunk means, `chunk_len × action_dim`, step-major.
    pub act_mean: Vec<f64>,
    /// Action-chunk standard deviations (floored, never 0).
    pub act_std: Vec<f64>,
}

/// Where the training data came from and how the network was fitted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainingRecord {
    /// Suites the tasks were drawn from.
    pub suites: Vec<String>,
    /// The expert's identity (`name@version`).
    pub expert: String,
    /// Init states demonstrations started from.
    pub inits: Vec<usize>,
    /// Demonstration episodes run per task.
    pub episodes_per_task: usize,
    /// Std of the Gaussian noise added to executed (not recorded) arm actions.
    pub noise: f64,
    /// Demonstration episodes run.
    pub episodes: usize,
    /// Successful episodes kept.
    pub kept: usize,
    /// (observation, chunk) samples trained on (training split).
    pub samples: usize,
    /// Samples held out for the validation loss.
    pub val_samples: usize,
    /// Seed of the noise, the initialisation and the minibatch order.
    pub seed: u64,
    /// Passes over the training split.
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Peak AdamW learning rate (cosine-decayed).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Mean normalised MSE over the training split before the first step.
    pub initial_loss: f64,
    /// The same after the last epoch.
    pub final_loss: f64,
    /// Mean normalised MSE on the held-out split after the last epoch.
    pub val_loss: Option<f64>,
    /// DAgger rounds trained on besides the demonstrations (`train-bc --dagger-rounds`), in
    /// order. Left out when empty, so a checkpoint without them keeps its bytes and hash.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dagger: Vec<DaggerRecord>,
}

/// One DAgger round a checkpoint was trained on: episodes a `bc` drove, the expert labelled.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DaggerRecord {
    /// The driver (`bc@bc-v1-…`).
    pub driver: String,
    /// Driven episodes kept (all but infrastructure errors).
    pub episodes: usize,
    /// Of those, the ones the driver solved.
    pub solved: usize,
    /// Samples they added.
    pub samples: usize,
}

/// A loaded (or freshly trained) policy.
#[derive(Debug, Clone)]
pub struct BcPolicy {
    config: BcConfig,
    layout: ObsLayout,
    layers: Vec<Linear>,
    hash: String,
}

/// Tensor name of layer `i`'s weight (`[out, in]`, PyTorch order) or bias (`[out]`).
pub fn tensor_name(i: usize, bias: bool) -> String {
    format!("layers.{i}.{}", if bias { "bias" } else { "weight" })
}

impl BcConfig {
    /// Layer shapes `(in, out)` implied by the config.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut dims = Vec::new();
        let mut prev = self.observation.features.len();
        for &h in self
            .hidden
            .iter()
            .chain([self.chunk_len * self.action_dim].iter())
        {
            dims.push((prev, h));
            prev = h;
        }
        dims
    }

    /// The layout this config describes, checked against the code's.
    fn layout(&self, path: &Path) -> Result<ObsLayout> {
        let mismatch = |why: String| WorkerError::BcLayout {
            path: path.to_owned(),
            why,
        };
        if self.observation.layout != OBS_LAYOUT {
            return Err(mismatch(format!(
                "observation layout `{}`, this build computes `{OBS_LAYOUT}`",
                self.observation.layout
            )));
        }
        let tasks = self
            .observation
            .tasks
            .iter()
            .map(|t| {
                t.parse()
                    .map_err(|e| mismatch(format!("task `{t}` in observation.tasks: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let layout = ObsLayout { tasks };
        let names = layout.names();
        if names != self.observation.features {
            let at = names
                .iter()
                .zip(&self.observation.features)
                .position(|(a, b)| a != b)
                .unwrap_or(names.len().min(self.observation.features.len()));
            return Err(mismatch(format!(
                "observation.features differ from layout `{OBS_LAYOUT}` at feature {at} \
                 (config: {:?}, code: {:?}; {} vs {} features)",
                self.observation.features.get(at),
                names.get(at),
                self.observation.features.len(),
                names.len()
            )));
        }
        let n = names.len();
        let a = self.chunk_len * self.action_dim;
        let norm = &self.norm;
        for (what, v, want) in [
            ("norm.obs_mean", &norm.obs_mean, n),
            ("norm.obs_std", &norm.obs_std, n),
            ("norm.act_mean", &norm.act_mean, a),
            ("norm.act_std", &norm.act_std, a),
        ] {
            if v.len() != want {
                return Err(mismatch(format!(
                    "{what} has {} values, expected {want}",
                    v.len()
                )));
            }
        }
        if norm
            .obs_std
            .iter()
            .chain(&norm.act_std)
            .any(|s| s.is_nan() || *s <= 0.0)
        {
            return Err(mismatch("a normalisation std is not positive".into()));
        }
        Ok(layout)
    }
}

impl BcPolicy {
    /// Build from a config and layer tensors (`(weight [out, in], bias [out])` per layer),
    /// validating shapes. `path` names the checkpoint in errors.
    pub(crate) fn from_parts(
        config: BcConfig,
        tensors: &HashMap<String, Tensor>,
        hash: String,
        path: &Path,
    ) -> Result<BcPolicy> {
        if config.format != CONFIG_FORMAT {
            return Err(WorkerError::BcLayout {
                path: path.join(CONFIG_FILE),
                why: format!(
                    "config format {}, this build reads format {CONFIG_FORMAT}",
                    config.format
                ),
            });
        }
        if config.action_dim != ACTION_DIM || config.chunk_len == 0 {
            return Err(WorkerError::BcLayout {
                path: path.join(CONFIG_FILE),
                why: format!(
                    "chunks of {} actions of {} components; need ≥ 1 of {ACTION_DIM}",
                    config.chunk_len, config.action_dim
                ),
            });
        }
        let layout = config.layout(&path.join(CONFIG_FILE))?;
        let dims = config.layer_dims();
        let weights = path.join(WEIGHTS_FILE);
        let mut layers = Vec::with_capacity(dims.len());
        for (i, &(din, dout)) in dims.iter().enumerate() {
            let get = |bias: bool, want: &[usize]| -> Result<Tensor> {
                let name = tensor_name(i, bias);
                let t = tensors.get(&name).ok_or_else(|| WorkerError::BcShape {
                    path: weights.clone(),
                    tensor: name.clone(),
                    expected: format!("{want:?}"),
                    found: "no such tensor".into(),
                })?;
                if t.dims() != want || t.dtype() != DType::F32 {
                    return Err(WorkerError::BcShape {
                        path: weights.clone(),
                        tensor: name,
                        expected: format!("{want:?} f32"),
                        found: format!("{:?} {:?}", t.dims(), t.dtype()),
                    });
                }
                Ok(t.clone())
            };
            layers.push(Linear::new(
                get(false, &[dout, din])?,
                Some(get(true, &[dout])?),
            ));
        }
        if tensors.len() != 2 * dims.len() {
            let mut extra: Vec<&String> = tensors
                .keys()
                .filter(|k| {
                    !(0..dims.len())
                        .any(|i| **k == tensor_name(i, false) || **k == tensor_name(i, true))
                })
                .collect();
            extra.sort();
            return Err(WorkerError::BcShape {
                path: weights,
                tensor: format!("{extra:?}"),
                expected: format!(
                    "only the {} tensors of {} layers",
                    2 * dims.len(),
                    dims.len()
                ),
                found: "extra tensors".into(),
            });
        }
        Ok(BcPolicy {
            config,
            layout,
            layers,
            hash,
        })
    }

    /// Load and validate the checkpoint in `dir`.
    pub fn load(dir: &Path) -> Result<BcPolicy> {
        let (config_path, weights_path) = (dir.join(CONFIG_FILE), dir.join(WEIGHTS_FILE));
        let (config_bytes, weight_bytes) =
            checkpoint::read(dir, |dir, missing| WorkerError::BcMissing { dir, missing })?;
        let config: BcConfig =
            serde_json::from_slice(&config_bytes).map_err(|e| WorkerError::BcCorrupt {
                path: config_path.clone(),
                why: e.to_string(),
            })?;
        let tensors =
            candle_core::safetensors::load_buffer(&weight_bytes, &Device::Cpu).map_err(|e| {
                WorkerError::BcCorrupt {
                    path: weights_path.clone(),
                    why: e.to_string(),
                }
            })?;
        let hash = checkpoint_hash(&config_bytes, &weight_bytes);
        BcPolicy::from_parts(config, &tensors, hash, dir)
    }

    /// Write `config.json` and `model.safetensors` into `dir` (created if needed), each through a
    /// temporary file and a rename, and set this policy's hash to the written files'.
    pub fn save(&mut self, dir: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (i, l) in self.layers.iter().enumerate() {
            tensors.insert(tensor_name(i, false), l.weight().clone());
            let b = l.bias().expect("BUG: every layer is built with a bias");
            tensors.insert(tensor_name(i, true), b.clone());
        }
        let config_bytes =
            serde_json::to_vec_pretty(&self.config).expect("BUG: the config serialises");
        self.hash = checkpoint::write(dir, &config_bytes, &tensors)?;
        Ok(())
    }

    /// The config.
    pub fn config(&self) -> &BcConfig {
        &self.config
    }

    /// The feature layout (training tasks).
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// SHA-256 (hex) of `config.json` followed by `model.safetensors` as last saved or loaded.
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// The network on a batch of normalised features `[n, features]` → normalised chunks
    /// `[n, chunk_len × 7]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        forward(&self.layers, x)
    }

    /// The action chunk for one raw feature vector. Pure function of the inputs: the same
    /// features give bit-identical actions.
    pub fn act(&self, features: &[f64]) -> Result<Vec<Action>> {
        let n = &self.config.norm;
        let x: Vec<f32> = features
            .iter()
            .zip(n.obs_mean.iter().zip(&n.obs_std))
            .map(|(v, (m, s))| ((v - m) / s) as f32)
            .collect();
        let x = Tensor::from_vec(x, (1, features.len()), &Device::Cpu)?;
        let y: Vec<f32> = self.forward(&x)?.flatten_all()?.to_vec1()?;
        Ok(denormalise(&y, n, self.config.chunk_len))
    }
}

/// The MLP: ReLU between layers, none after the last.
pub fn forward(layers: &[Linear], x: &Tensor) -> Result<Tensor> {
    let mut h = x.clone();
    for (i, l) in layers.iter().enumerate() {
        h = l.forward(&h)?;
        if i + 1 < layers.len() {
            h = h.relu()?;
        }
    }
    Ok(h)
}

/// Normalised network output → executable actions: arm components clamped to [−1, 1]; the
/// gripper snapped to the expert's three commands (−1 open, 0 hold, +1 close), since the env's
/// gripper integrates the command's sign and a small non-zero regression output would move it.
fn denormalise(y: &[f32], n: &Normalisation, chunk_len: usize) -> Vec<Action> {
    (0..chunk_len)
        .map(|s| {
            std::array::from_fn(|k| {
                let i = s * ACTION_DIM + k;
                let v = f64::from(y[i]) * n.act_std[i] + n.act_mean[i];
                if k == ACTION_DIM - 1 {
                    if v > 0.5 {
                        1.0
                    } else if v < -0.5 {
                        -1.0
                    } else {
                        0.0
                    }
                } else {
                    v.clamp(-1.0, 1.0)
                }
            })
        })
        .collect()
}

impl BcPolicy {
    /// A policy from freshly trained layers (hash empty until [`BcPolicy::save`]).
    pub fn trained(config: BcConfig, layout: ObsLayout, layers: Vec<Linear>) -> BcPolicy {
        BcPolicy {
            config,
            layout,
            layers,
            hash: String::new(),
        }
    }
}
