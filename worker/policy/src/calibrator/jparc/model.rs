//! J-PARC's two networks in candle, and their checkpoint.
//!
//! - [`RegimeEncoder`] `g_ψ`: a per-step MLP (7 → hidden 64 → embed 128, ReLU) over the
//!   joint-displacement window `Δq_{t−H:t}`, a GRU (hidden 128), `u_t` = its last hidden state
//!   (`d_u = 128`); two heads for pre-training: fault logit (BCE) and faulted-joint logits (CE).
//! - [`ResidualNet`] `f_θ`: a transformer encoder (post-norm layers as PyTorch's
//!   `nn.TransformerEncoderLayer`, ReLU, no dropout) over `1 + H + K + 1` tokens: the current
//!   state token `c_t`, `H` history tokens `[a_base, c, δ_hist]`, `K` base-action tokens and the
//!   regime token `u_t`, each projected to `d` by its own linear map, plus a learned slot
//!   embedding. A linear head on the `K` action-token outputs gives the `K × 3` residuals.
//!   Missing history (the first steps of an episode) is masked out of attention; the ablation
//!   switches drop the regime token or the history tokens from the sequence.
//!
//! Tensor names follow PyTorch's `state_dict` for the same modules (`weight_ih_l0`, `linear1`,
//! `norm1`, ...), so the PyTorch reference in the bench loads the same weights.
//!
//! A checkpoint is a directory with `config.json` ([`JparcConfig`]) and `model.safetensors`
//! (`encoder.*` and, after `train`, `residual.*`); its identity is the SHA-256 of both files.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{D, DType, Device, Module, Tensor};
use candle_nn::rnn::{GRU, GRUConfig, RNN};
use candle_nn::{LayerNorm, Linear, VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use super::tokens::{ACTION_DIM, HIST_DIM, JOINTS, STATE_DIM};
use crate::checkpoint;
use crate::checkpoint::checkpoint_hash;
use crate::error::{Result, WorkerError};
use crate::rng::Rng;

/// Bumped when the config or tensor layout changes meaning.
pub const CONFIG_FORMAT: u32 = 1;
pub use crate::checkpoint::{CONFIG_FILE, WEIGHTS_FILE};

/// The regime encoder's shape (the paper's by default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncoderShape {
    /// Steps in the joint-displacement window (`H`).
    pub window: usize,
    /// Per-step MLP hidden width.
    pub mlp_hidden: usize,
    /// Per-step embedding width (the GRU's input).
    pub embed: usize,
    /// GRU hidden width = `d_u`.
    pub gru_hidden: usize,
}

impl EncoderShape {
    /// The paper's encoder: window 6, MLP hidden 64, embed 128, GRU hidden 128.
    pub const PAPER: EncoderShape = EncoderShape {
        window: 6,
        mlp_hidden: 64,
        embed: 128,
        gru_hidden: 128,
    };
}

/// The residual calibrator's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResidualShape {
    /// Token width `d`.
    pub d_model: usize,
    /// Encoder layers.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// History tokens `H`.
    pub history: usize,
    /// Base-action tokens `K` (the chunk length).
    pub chunk: usize,
    /// Whether the regime token is in the sequence (ablation switch).
    pub use_regime: bool,
    /// Whether the history tokens are in the sequence (ablation switch).
    pub use_history: bool,
}

impl ResidualShape {
    /// The paper's calibrator: d 256, 4 layers, 8 heads, feed-forward 512, H 6, K 8.
    pub const PAPER: ResidualShape = ResidualShape {
        d_model: 256,
        layers: 4,
        heads: 8,
        ff: 512,
        history: 6,
        chunk: 8,
        use_regime: true,
        use_history: true,
    };

    /// The CPU preset (see `worker/JPARC.md`): d 64, 2 layers, 4 heads, feed-forward 128; same
    /// tokens. About 20× fewer multiply-adds per chunk than the paper's.
    pub const CPU: ResidualShape = ResidualShape {
        d_model: 64,
        layers: 2,
        heads: 4,
        ff: 128,
        ..ResidualShape::PAPER
    };

    /// Slots in the full sequence: current, history, actions, regime.
    pub fn slots(&self) -> usize {
        1 + self.history + self.chunk + 1
    }
}

/// Input normalisation, fitted on the training data and stored with the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Per-component mean of the state token `c = [s, q, q̇]`.
    pub state_mean: Vec<f64>,
    /// Per-component standard deviation of `c` (floored).
    pub state_std: Vec<f64>,
    /// Per-joint standard deviation of one step's `Δq` (floored).
    pub dq_std: Vec<f64>,
}

impl Normalisation {
    /// No normalisation (zero mean, unit scale): fresh networks and tests.
    pub fn identity() -> Normalisation {
        Normalisation {
            state_mean: vec![0.0; STATE_DIM],
            state_std: vec![1.0; STATE_DIM],
            dq_std: vec![1.0; JOINTS],
        }
    }
}

/// What a checkpoint holds and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JparcConfig {
    /// [`CONFIG_FORMAT`].
    pub format: u32,
    /// `encoder` (after `train-encoder`) or `calibrator` (after `train`: deployable).
    pub stage: String,
    /// The encoder's shape.
    pub encoder: EncoderShape,
    /// The calibrator's shape (`None` in an encoder-only checkpoint).
    pub residual: Option<ResidualShape>,
    /// Input normalisation.
    pub norm: Normalisation,
    /// How it was trained (free-form record: data, epochs, losses).
    #[serde(default)]
    pub training: serde_json::Value,
    /// A deployment switch beyond the paper (`calibrator configure --gate P`): the residual is
    /// added only at chunks where the encoder's fault probability (its BCE head,
    /// `sigmoid(fault_logit)`, which the paper trains but does not deploy) is at least `P`;
    /// below it the base chunk runs unchanged. `None`, the paper's J-PARC, always adds it. Left
    /// out of `config.json` when `None`, so a checkpoint without it keeps its bytes and hash.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<f64>,
    /// A deployment switch beyond the paper (`calibrator configure --scale S`): the residual is
    /// multiplied by `S` before it is added (after the gate; the ±1 clip still applies). A
    /// residual fitted by MSE to the teacher's sparse, saturated corrections averages them
    /// down; `S > 1` asks how much of the gap that explains. `None` (the paper's, and what
    /// `--scale 1` writes) is left out of `config.json`, so a checkpoint without it keeps its
    /// bytes and hash.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_scale: Option<f64>,
}

/// The deployment switches of a checkpoint ([`JparcConfig::gate`],
/// [`JparcConfig::residual_scale`]), as `calibrator configure` sets them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Deployment {
    /// The gate, `None` for the paper's always-on residual.
    pub gate: Option<f64>,
    /// The residual's scale, `None` for the paper's 1.
    pub scale: Option<f64>,
}

impl JparcConfig {
    /// Its deployment switches.
    pub fn deployment(&self) -> Deployment {
        Deployment {
            gate: self.gate,
            scale: self.residual_scale,
        }
    }
}

impl JparcConfig {
    /// A deployable config of the paper's encoder and `residual`, identity normalisation and no
    /// training record: for fresh networks in tests and benches.
    pub fn untrained(residual: ResidualShape) -> JparcConfig {
        JparcConfig {
            format: CONFIG_FORMAT,
            stage: "calibrator".into(),
            encoder: EncoderShape::PAPER,
            residual: Some(residual),
            norm: Normalisation::identity(),
            training: serde_json::Value::Null,
            gate: None,
            residual_scale: None,
        }
    }
}

/// `g_ψ`.
#[derive(Debug, Clone)]
pub struct RegimeEncoder {
    mlp1: Linear,
    mlp2: Linear,
    gru: GRU,
    fault_head: Linear,
    joint_head: Linear,
    shape: EncoderShape,
}

impl RegimeEncoder {
    /// Build (or load) under `vb` (prefix `encoder`).
    pub fn new(shape: EncoderShape, vb: VarBuilder) -> Result<RegimeEncoder> {
        Ok(RegimeEncoder {
            mlp1: candle_nn::linear(JOINTS, shape.mlp_hidden, vb.pp("mlp.0"))?,
            mlp2: candle_nn::linear(shape.mlp_hidden, shape.embed, vb.pp("mlp.2"))?,
            gru: candle_nn::rnn::gru(
                shape.embed,
                shape.gru_hidden,
                GRUConfig::default(),
                vb.pp("gru"),
            )?,
            fault_head: candle_nn::linear(shape.gru_hidden, 1, vb.pp("fault_head"))?,
            joint_head: candle_nn::linear(shape.gru_hidden, JOINTS, vb.pp("joint_head"))?,
            shape,
        })
    }

    /// `u_t` for a batch of normalised windows `[B, window, 7]` → `[B, d_u]`.
    pub fn encode(&self, dq: &Tensor) -> Result<Tensor> {
        let e = self.mlp2.forward(&self.mlp1.forward(dq)?.relu()?)?.relu()?;
        let states = self.gru.seq(&e)?;
        let last = states
            .last()
            .expect("BUG: the window has at least one step");
        Ok(last.h().clone())
    }

    /// The pre-training heads on `u`: fault logit `[B]` and joint logits `[B, 7]`.
    pub fn heads(&self, u: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((
            self.fault_head.forward(u)?.squeeze(1)?,
            self.joint_head.forward(u)?,
        ))
    }

    /// The shape.
    pub fn shape(&self) -> EncoderShape {
        self.shape
    }
}

/// One post-norm transformer encoder layer.
#[derive(Debug, Clone)]
struct Layer {
    in_proj: Linear,
    out_proj: Linear,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    heads: usize,
}

impl Layer {
    fn new(s: &ResidualShape, vb: VarBuilder) -> Result<Layer> {
        let d = s.d_model;
        let ln = |vb: VarBuilder| -> Result<LayerNorm> { Ok(candle_nn::layer_norm(d, 1e-5, vb)?) };
        Ok(Layer {
            in_proj: candle_nn::linear(d, 3 * d, vb.pp("self_attn.in_proj"))?,
            out_proj: candle_nn::linear(d, d, vb.pp("self_attn.out_proj"))?,
            linear1: candle_nn::linear(d, s.ff, vb.pp("linear1"))?,
            linear2: candle_nn::linear(s.ff, d, vb.pp("linear2"))?,
            norm1: ln(vb.pp("norm1"))?,
            norm2: ln(vb.pp("norm2"))?,
            heads: s.heads,
        })
    }

    /// `x [B, S, d]`, `bias [B, 1, 1, S]` (0 or −1e9 per key).
    fn forward(&self, x: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        let (b, s, d) = x.dims3()?;
        let dh = d / self.heads;
        let qkv = self
            .in_proj
            .forward(x)?
            .reshape((b, s, 3, self.heads, dh))?
            .permute((2, 0, 3, 1, 4))?; // [3, B, h, S, dh]
        let q = qkv.get(0)?.contiguous()?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let mut scores = (q.matmul(&k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
        if let Some(bias) = bias {
            scores = scores.broadcast_add(bias)?;
        }
        let att = candle_nn::ops::softmax_last_dim(&scores)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.reshape((b, s, d))?;
        let x = self.norm1.forward(&(x + self.out_proj.forward(&o)?)?)?;
        let f = self.linear2.forward(&self.linear1.forward(&x)?.relu()?)?;
        Ok(self.norm2.forward(&(x + f)?)?)
    }
}

/// The calibrator's inputs for a batch, already normalised (see [`super::tokens`]).
#[derive(Debug, Clone)]
pub struct ResidualInputs {
    /// `[B, STATE_DIM]`.
    pub current: Tensor,
    /// `[B, H, HIST_DIM]`.
    pub history: Tensor,
    /// `[B, H]`: 1 where a history slot holds a step, 0 where the episode had not started.
    pub history_mask: Tensor,
    /// `[B, K, 7]`.
    pub actions: Tensor,
    /// `[B, d_u]` from the frozen encoder.
    pub regime: Tensor,
}

/// `f_θ`.
#[derive(Debug, Clone)]
pub struct ResidualNet {
    current: Linear,
    history: Linear,
    action: Linear,
    regime: Linear,
    slot: Tensor,
    layers: Vec<Layer>,
    head: Linear,
    shape: ResidualShape,
}

impl ResidualNet {
    /// Build (or load) under `vb` (prefix `residual`); `d_u` is the encoder's latent width.
    pub fn new(shape: ResidualShape, d_u: usize, vb: VarBuilder) -> Result<ResidualNet> {
        let d = shape.d_model;
        if shape.heads == 0 || !d.is_multiple_of(shape.heads) {
            return Err(WorkerError::CalibratorConfig(format!(
                "d_model {d} is not a multiple of {} heads",
                shape.heads
            )));
        }
        Ok(ResidualNet {
            current: candle_nn::linear(STATE_DIM, d, vb.pp("current_proj"))?,
            history: candle_nn::linear(HIST_DIM, d, vb.pp("history_proj"))?,
            action: candle_nn::linear(ACTION_DIM, d, vb.pp("action_proj"))?,
            regime: candle_nn::linear(d_u, d, vb.pp("regime_proj"))?,
            slot: vb.get_with_hints(
                (shape.slots(), d),
                "slot_embedding",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            layers: (0..shape.layers)
                .map(|i| Layer::new(&shape, vb.pp(format!("layers.{i}"))))
                .collect::<Result<_>>()?,
            head: candle_nn::linear(d, 3, vb.pp("head"))?,
            shape,
        })
    }

    /// Residuals `[B, K, 3]`.
    pub fn forward(&self, x: &ResidualInputs) -> Result<Tensor> {
        let s = &self.shape;
        let b = x.current.dim(0)?;
        let (h, k) = (s.history, s.chunk);
        let mut parts = vec![self.current.forward(&x.current)?.unsqueeze(1)?];
        let mut slots: Vec<u32> = vec![0];
        let mut mask_parts = vec![Tensor::ones((b, 1), DType::F32, &Device::Cpu)?];
        if s.use_history {
            parts.push(self.history.forward(&x.history)?);
            slots.extend((1..=h as u32).collect::<Vec<_>>());
            mask_parts.push(x.history_mask.clone());
        }
        parts.push(self.action.forward(&x.actions)?);
        slots.extend((1 + h as u32..1 + (h + k) as u32).collect::<Vec<_>>());
        mask_parts.push(Tensor::ones((b, k), DType::F32, &Device::Cpu)?);
        if s.use_regime {
            parts.push(self.regime.forward(&x.regime)?.unsqueeze(1)?);
            slots.push((1 + h + k) as u32);
            mask_parts.push(Tensor::ones((b, 1), DType::F32, &Device::Cpu)?);
        }
        let n = slots.len();
        let idx = Tensor::from_vec(slots, n, &Device::Cpu)?;
        let mut t = Tensor::cat(&parts, 1)?.broadcast_add(&self.slot.index_select(&idx, 0)?)?;
        // Keys that are missing history get −1e9 before the softmax; no bias when all exist.
        let mask = Tensor::cat(&mask_parts, 1)?;
        let bias = if s.use_history {
            Some(((mask - 1.0)? * 1e9)?.reshape((b, 1, 1, n))?)
        } else {
            None
        };
        for l in &self.layers {
            t = l.forward(&t, bias.as_ref())?;
        }
        let first_action = 1 + if s.use_history { h } else { 0 };
        Ok(self.head.forward(&t.narrow(1, first_action, k)?)?)
    }

    /// The shape.
    pub fn shape(&self) -> ResidualShape {
        self.shape
    }
}

/// A loaded or trained J-PARC checkpoint.
#[derive(Debug, Clone)]
pub struct JparcModel {
    /// Its config.
    pub config: JparcConfig,
    /// `g_ψ`.
    pub encoder: RegimeEncoder,
    /// `f_θ` (absent in an encoder-only checkpoint).
    pub residual: Option<ResidualNet>,
    /// SHA-256 of the two files as last loaded or saved (empty before the first save).
    pub hash: String,
    /// Every tensor by name (what [`JparcModel::save`] writes; the fast inference path reads
    /// its weights here).
    pub tensors: HashMap<String, Tensor>,
}

impl JparcModel {
    /// The variables of `varmap` as named tensors (for [`JparcModel::save`]).
    pub fn tensors_of(varmap: &VarMap) -> HashMap<String, Tensor> {
        varmap
            .data()
            .lock()
            .expect("BUG: no panics while held")
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect()
    }

    /// Fresh networks with seeded initialisation (PyTorch's defaults: linear and GRU weights
    /// and biases U(−1/√fan_in, 1/√fan_in), layer norms 1 and 0, slot embeddings N(0, 0.02)),
    /// registered in `varmap` for training.
    pub fn fresh(config: JparcConfig, varmap: &VarMap, seed: u64) -> Result<JparcModel> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        let encoder = RegimeEncoder::new(config.encoder, vb.pp("encoder"))?;
        let residual = config
            .residual
            .map(|s| ResidualNet::new(s, config.encoder.gru_hidden, vb.pp("residual")))
            .transpose()?;
        seed_vars(varmap, seed)?;
        Ok(JparcModel {
            config,
            encoder,
            residual,
            hash: String::new(),
            tensors: JparcModel::tensors_of(varmap),
        })
    }

    /// Networks from named tensors (a checkpoint's), every tensor checked against the config's
    /// shapes.
    pub fn from_tensors(
        config: JparcConfig,
        tensors: HashMap<String, Tensor>,
        hash: String,
        path: &Path,
    ) -> Result<JparcModel> {
        let shape_err = |e: candle_core::Error| WorkerError::CalibratorCorrupt {
            path: path.to_owned(),
            why: format!("weights do not fit config.json: {e}"),
        };
        let vb = VarBuilder::from_tensors(tensors.clone(), DType::F32, &Device::Cpu);
        let encoder =
            RegimeEncoder::new(config.encoder, vb.pp("encoder")).map_err(|e| match e {
                WorkerError::Tensor(e) => shape_err(e),
                e => e,
            })?;
        let residual = config
            .residual
            .map(|s| ResidualNet::new(s, config.encoder.gru_hidden, vb.pp("residual")))
            .transpose()
            .map_err(|e| match e {
                WorkerError::Tensor(e) => shape_err(e),
                e => e,
            })?;
        Ok(JparcModel {
            config,
            encoder,
            residual,
            hash,
            tensors,
        })
    }

    /// Load and validate the checkpoint in `dir`.
    pub fn load(dir: &Path) -> Result<JparcModel> {
        let (config_bytes, weight_bytes) = Self::read(dir)?;
        Self::from_bytes(dir, &config_bytes, &weight_bytes)
    }

    /// The bytes of the checkpoint in `dir`, or the error naming the pipeline that makes it.
    fn read(dir: &Path) -> Result<(Vec<u8>, Vec<u8>)> {
        checkpoint::read(dir, |dir, missing| WorkerError::CalibratorMissing {
            dir,
            missing,
        })
    }

    /// [`JparcModel::load`] on a checkpoint's bytes, read from `dir`.
    fn from_bytes(dir: &Path, config_bytes: &[u8], weight_bytes: &[u8]) -> Result<JparcModel> {
        let (config_path, weights_path) = (dir.join(CONFIG_FILE), dir.join(WEIGHTS_FILE));
        let config: JparcConfig =
            serde_json::from_slice(config_bytes).map_err(|e| WorkerError::CalibratorCorrupt {
                path: config_path.clone(),
                why: e.to_string(),
            })?;
        if config.format != CONFIG_FORMAT {
            return Err(WorkerError::CalibratorCorrupt {
                path: config_path,
                why: format!(
                    "config format {} (this build reads {CONFIG_FORMAT})",
                    config.format
                ),
            });
        }
        if config.norm.state_mean.len() != STATE_DIM
            || config.norm.state_std.len() != STATE_DIM
            || config.norm.dq_std.len() != JOINTS
        {
            return Err(WorkerError::CalibratorCorrupt {
                path: config_path,
                why: format!(
                    "normalisation has {}/{}/{} entries, expected {STATE_DIM}/{STATE_DIM}/{JOINTS}",
                    config.norm.state_mean.len(),
                    config.norm.state_std.len(),
                    config.norm.dq_std.len()
                ),
            });
        }
        let tensors =
            candle_core::safetensors::load_buffer(weight_bytes, &Device::Cpu).map_err(|e| {
                WorkerError::CalibratorCorrupt {
                    path: weights_path.clone(),
                    why: e.to_string(),
                }
            })?;
        let hash = checkpoint_hash(config_bytes, weight_bytes);
        JparcModel::from_tensors(config, tensors, hash, &weights_path)
    }

    /// Write `config.json` and `model.safetensors` (the given named tensors) into `dir`, each
    /// through a temporary file and a rename; sets [`JparcModel::hash`].
    pub fn save(&mut self, tensors: &HashMap<String, Tensor>, dir: &Path) -> Result<()> {
        let config_bytes =
            serde_json::to_vec_pretty(&self.config).expect("BUG: the config serialises");
        self.hash = checkpoint::write(dir, &config_bytes, tensors)?;
        Ok(())
    }

    /// Copies the deployable checkpoint in `from` to `to` with its deployment switches
    /// ([`JparcConfig::gate`], [`JparcConfig::residual_scale`]) set to `set` (a scale of 1 is
    /// written as none): the weights byte for byte, the config with nothing else changed.
    /// Returns the new checkpoint's hash (the source's own when `set` is what it already had).
    pub fn configure(from: &Path, to: &Path, set: Deployment) -> Result<String> {
        if let Some(g) = set.gate
            && !(0.0..=1.0).contains(&g)
        {
            return Err(WorkerError::CalibratorConfig(format!(
                "gate {g}: a fault probability threshold is in [0, 1] (the study's probe used 0.9)"
            )));
        }
        if let Some(s) = set.scale
            && !(s.is_finite() && s > 0.0)
        {
            return Err(WorkerError::CalibratorConfig(format!(
                "scale {s}: the residual's scale is a positive number (1 is the paper's)"
            )));
        }
        let (config_bytes, weight_bytes) = Self::read(from)?;
        let mut model = Self::from_bytes(from, &config_bytes, &weight_bytes)?;
        model.residual(&from.join(CONFIG_FILE))?;
        model.config.gate = set.gate;
        model.config.residual_scale = set.scale.filter(|s| *s != 1.0);
        let config_bytes =
            serde_json::to_vec_pretty(&model.config).expect("BUG: the config serialises");
        checkpoint::write_bytes(to, &config_bytes, &weight_bytes)
    }

    /// The residual network, or the error for an encoder-only checkpoint.
    pub fn residual(&self, path: &Path) -> Result<&ResidualNet> {
        self.residual
            .as_ref()
            .ok_or_else(|| WorkerError::CalibratorCorrupt {
                path: path.to_owned(),
                why: "an encoder-only checkpoint (from `train-encoder`): train the calibrator \
                      on it with `faultgrid calibrator train --encoder DIR`"
                    .into(),
            })
    }
}

/// Overwrite every variable in `varmap` with seeded PyTorch-default values (candle cannot seed
/// its CPU generator). Names are visited in sorted order so the result depends only on `seed`.
pub fn seed_vars(varmap: &VarMap, seed: u64) -> Result<()> {
    let mut rng = Rng::new(seed);
    let data = varmap.data().lock().expect("BUG: no panics while held");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    // Fan-in of each module, from its weight (biases share their module's bound).
    let fan_in = |module: &str| -> Option<usize> {
        data.iter()
            .find(|(n, _)| {
                n.strip_prefix(module)
                    .is_some_and(|r| r == ".weight" || r == ".weight_hh_l0")
            })
            .and_then(|(n, v)| {
                let dims = v.dims();
                if n.ends_with("weight_hh_l0") {
                    Some(dims[1]) // GRU: U(−1/√hidden, 1/√hidden) for all its tensors
                } else {
                    dims.get(1).copied()
                }
            })
    };
    for name in names {
        let var = &data[name];
        let n = var.elem_count();
        let (module, leaf) = name.rsplit_once('.').unwrap_or(("", name.as_str()));
        let values: Vec<f32> = if module.ends_with("norm1") || module.ends_with("norm2") {
            vec![if leaf == "weight" { 1.0 } else { 0.0 }; n]
        } else if leaf == "slot_embedding" {
            (0..n).map(|_| (0.02 * rng.normal()) as f32).collect()
        } else {
            let fan = fan_in(module).unwrap_or(1).max(1);
            let bound = 1.0 / (fan as f64).sqrt();
            (0..n)
                .map(|_| ((2.0 * rng.uniform() - 1.0) * bound) as f32)
                .collect()
        };
        var.set(&Tensor::from_vec(values, var.shape(), &Device::Cpu)?)?;
    }
    Ok(())
}

/// Mean over the batch of a masked squared residual norm: `Σ mask·‖r − r*‖² / Σ mask`.
pub fn masked_mse(pred: &Tensor, target: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let sq = (pred - target)?.sqr()?.sum(D::Minus1)?; // [B, K]
    let n = mask.sum_all()?.clamp(1.0, f64::INFINITY)?;
    Ok((sq * mask)?.sum_all()?.broadcast_div(&n)?)
}
