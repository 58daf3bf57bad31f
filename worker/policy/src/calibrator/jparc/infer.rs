//! J-PARC's deployment forward pass for one chunk, without a tensor library.
//!
//! Training and checkpoints use candle ([`super::model`]); at deployment every chunk is one
//! batch-1 forward of ~16 tokens, where candle spends most of its time allocating and
//! dispatching ~300 small ops. This is the same computation on flat `f32` buffers: weights are
//! transposed once at load into `[in][out]` row-major, every matrix product goes through the
//! `gemm` crate (the kernels candle itself uses, with run-time AVX2/FMA dispatch) on one thread,
//! and bias, activation, residual and normalisation are fused loops. A test holds it to candle's
//! output (`fast_path_matches_candle`).

use candle_core::Tensor;

use super::model::JparcModel;
use super::tokens::{ACTION_DIM, Batch, HIST_DIM, JOINTS, STATE_DIM};
use crate::error::{Result, WorkerError};

/// `y[n][out] = x[n][in] · w + b` with `w` stored `[in][out]`.
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inp: usize,
    out: usize,
}

impl Dense {
    fn from(name: &str, tensors: &Tensors) -> Result<Dense> {
        let w = tensors.get(&format!("{name}.weight"))?;
        let (out, inp) = w.dims2()?;
        let w: Vec<Vec<f32>> = w.to_vec2()?;
        let mut wt = vec![0.0f32; inp * out];
        for (o, row) in w.iter().enumerate() {
            for (i, v) in row.iter().enumerate() {
                wt[i * out + o] = *v;
            }
        }
        Ok(Dense {
            w: wt,
            b: tensors.get(&format!("{name}.bias"))?.to_vec1()?,
            inp,
            out,
        })
    }

    /// `y = x · w + b` for `n` rows.
    fn apply(&self, x: &[f32], n: usize, y: &mut Vec<f32>) {
        y.clear();
        for _ in 0..n {
            y.extend_from_slice(&self.b);
        }
        matmul_acc(x, &self.w, y, n, self.inp, self.out);
    }
}

/// `c[m][n] += a[m][k] · b[k][n]`, all row-major and contiguous.
fn matmul_acc(a: &[f32], b: &[f32], c: &mut [f32], m: usize, k: usize, n: usize) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // SAFETY: the three buffers are live, contiguous, row-major and at least as long as the
    // dimensions say (checked above); `c` does not alias `a` or `b` (distinct borrows).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            true,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Tensor lookup by name with the checkpoint's own error.
struct Tensors<'a>(&'a dyn Fn(&str) -> Option<Tensor>);

impl Tensors<'_> {
    fn get(&self, name: &str) -> Result<Tensor> {
        (self.0)(name).ok_or_else(|| {
            WorkerError::CalibratorConfig(format!("tensor `{name}` missing from the model"))
        })
    }
}

#[derive(Debug, Clone)]
struct Norm {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    fn from(name: &str, t: &Tensors) -> Result<Norm> {
        Ok(Norm {
            w: t.get(&format!("{name}.weight"))?.to_vec1()?,
            b: t.get(&format!("{name}.bias"))?.to_vec1()?,
        })
    }

    /// In place, per row of `d`: `(x − mean) / sqrt(var + 1e-5) · w + b`.
    fn apply(&self, x: &mut [f32], d: usize) {
        for row in x.chunks_mut(d) {
            let mean = row.iter().sum::<f32>() / d as f32;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let inv = 1.0 / (var + 1e-5).sqrt();
            for ((v, w), b) in row.iter_mut().zip(&self.w).zip(&self.b) {
                *v = (*v - mean) * inv * w + b;
            }
        }
    }
}

#[derive(Debug, Clone)]
struct Layer {
    in_proj: Dense,
    out_proj: Dense,
    linear1: Dense,
    linear2: Dense,
    norm1: Norm,
    norm2: Norm,
}

/// The fast forward pass of a loaded model.
#[derive(Debug, Clone)]
pub struct FastJparc {
    mlp1: Dense,
    mlp2: Dense,
    w_ih: Dense,
    w_hh: Dense,
    gru_hidden: usize,
    current: Dense,
    history: Dense,
    action: Dense,
    regime: Dense,
    slot: Vec<f32>,
    layers: Vec<Layer>,
    head: Dense,
    d: usize,
    heads: usize,
    hist: usize,
    chunk: usize,
    use_history: bool,
    use_regime: bool,
    /// The checkpoint's gate ([`super::model::JparcConfig::gate`]).
    gate: Option<f64>,
    /// The checkpoint's residual scale ([`super::model::JparcConfig::residual_scale`]).
    scale: Option<f32>,
    /// The encoder's fault head (BCE), which the gate and the episode diagnostics read; every
    /// checkpoint of this format has it.
    fault_head: Option<Dense>,
}

/// The encoder's fault probability `σ(logit)` of its BCE head, in the f32 the deployment gate
/// compares (`calibrator diagnose --encoder` reads the gate through the same function).
pub fn fault_probability(logit: f32) -> f32 {
    1.0 / (1.0 + (-logit).exp())
}

/// One gated forward ([`FastJparc::forward_gated`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Gated {
    /// Residuals `[K][3]`: zero when `gated`.
    pub residuals: Vec<[f32; 3]>,
    /// The encoder's fault probability (`None` only for a checkpoint without a fault head).
    pub fault_probability: Option<f32>,
    /// Whether the checkpoint's gate held the residual back.
    pub gated: bool,
}

impl FastJparc {
    /// From a model with a residual network (its [`JparcModel::tensors`]).
    pub fn new(model: &JparcModel) -> Result<FastJparc> {
        let lookup = |n: &str| model.tensors.get(n).cloned();
        let t = Tensors(&lookup);
        let shape = model.config.residual.ok_or_else(|| {
            WorkerError::CalibratorConfig("an encoder-only model has no calibrator".into())
        })?;
        let d = |n: &str| Dense::from(n, &t);
        // The GRU's weights are `weight_ih_l0` / `bias_ih_l0`: renamed lookups.
        let gru = |kind: &str| -> Result<Dense> {
            let w = t.get(&format!("encoder.gru.weight_{kind}_l0"))?;
            let b = t.get(&format!("encoder.gru.bias_{kind}_l0"))?;
            let alias = |n: &str| match n {
                "g.weight" => Some(w.clone()),
                "g.bias" => Some(b.clone()),
                _ => None,
            };
            Dense::from("g", &Tensors(&alias))
        };
        let layers = (0..shape.layers)
            .map(|i| {
                let p = format!("residual.layers.{i}");
                Ok(Layer {
                    in_proj: d(&format!("{p}.self_attn.in_proj"))?,
                    out_proj: d(&format!("{p}.self_attn.out_proj"))?,
                    linear1: d(&format!("{p}.linear1"))?,
                    linear2: d(&format!("{p}.linear2"))?,
                    norm1: Norm::from(&format!("{p}.norm1"), &t)?,
                    norm2: Norm::from(&format!("{p}.norm2"), &t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(FastJparc {
            mlp1: d("encoder.mlp.0")?,
            mlp2: d("encoder.mlp.2")?,
            w_ih: gru("ih")?,
            w_hh: gru("hh")?,
            gru_hidden: model.config.encoder.gru_hidden,
            current: d("residual.current_proj")?,
            history: d("residual.history_proj")?,
            action: d("residual.action_proj")?,
            regime: d("residual.regime_proj")?,
            slot: t.get("residual.slot_embedding")?.flatten_all()?.to_vec1()?,
            layers,
            head: d("residual.head")?,
            d: shape.d_model,
            heads: shape.heads,
            hist: shape.history,
            chunk: shape.chunk,
            use_history: shape.use_history,
            use_regime: shape.use_regime,
            gate: model.config.gate,
            scale: model.config.residual_scale.map(|s| s as f32),
            fault_head: match model.config.gate {
                // A gate cannot work without the head: a missing one is an error here.
                Some(_) => Some(d("encoder.fault_head")?),
                None => d("encoder.fault_head").ok(),
            },
        })
    }

    /// [`FastJparc::forward`] behind the checkpoint's deployment switches: zero residuals where
    /// the encoder's fault probability is below its gate
    /// ([`super::model::JparcConfig::gate`]), the others times its scale
    /// ([`super::model::JparcConfig::residual_scale`]). The window is encoded once, for the
    /// probability and the regime token alike.
    pub fn forward_gated(&self, batch: &Batch) -> Gated {
        let mut g = self.forward_behind_gate(batch);
        if let Some(s) = self.scale {
            g.residuals.iter_mut().flatten().for_each(|v| *v *= s);
        }
        g
    }

    fn forward_behind_gate(&self, batch: &Batch) -> Gated {
        let Some(head) = &self.fault_head else {
            return Gated {
                residuals: self.forward(batch),
                fault_probability: None,
                gated: false,
            };
        };
        let u = self.encode(&batch.dq);
        let mut logit = Vec::new();
        head.apply(&u, 1, &mut logit);
        let p = fault_probability(logit[0]);
        let gated = self.gate.is_some_and(|g| f64::from(p) < g);
        Gated {
            residuals: if gated {
                vec![[0.0; 3]; self.chunk]
            } else {
                self.forward_with(batch, Some(&u))
            },
            fault_probability: Some(p),
            gated,
        }
    }

    /// `u` for one normalised window `[window][7]`.
    fn encode(&self, dq: &[f32]) -> Vec<f32> {
        let steps = dq.len() / JOINTS;
        let (mut a, mut e, mut gi) = (Vec::new(), Vec::new(), Vec::new());
        self.mlp1.apply(dq, steps, &mut a);
        a.iter_mut().for_each(|v| *v = v.max(0.0));
        self.mlp2.apply(&a, steps, &mut e);
        e.iter_mut().for_each(|v| *v = v.max(0.0));
        self.w_ih.apply(&e, steps, &mut gi);
        let hd = self.gru_hidden;
        let mut h = vec![0.0f32; hd];
        let mut gh = Vec::new();
        let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
        for s in 0..steps {
            self.w_hh.apply(&h, 1, &mut gh);
            let x = &gi[s * 3 * hd..(s + 1) * 3 * hd];
            for j in 0..hd {
                let r = sig(x[j] + gh[j]);
                let z = sig(x[hd + j] + gh[hd + j]);
                let n = (x[2 * hd + j] + r * gh[2 * hd + j]).tanh();
                h[j] = (1.0 - z) * n + z * h[j];
            }
        }
        h
    }

    /// Residuals `[K][3]` for one context in `batch` (its only row).
    pub fn forward(&self, batch: &Batch) -> Vec<[f32; 3]> {
        self.forward_with(batch, None)
    }

    /// [`FastJparc::forward`] with the window's `u` when the caller has it already.
    fn forward_with(&self, batch: &Batch, encoded: Option<&[f32]>) -> Vec<[f32; 3]> {
        debug_assert_eq!(batch.len, 1);
        let d = self.d;
        let (h, k) = (self.hist, self.chunk);
        // Tokens and their slots.
        let mut tokens: Vec<f32> = Vec::with_capacity((h + k + 2) * d);
        let mut slots: Vec<usize> = Vec::with_capacity(h + k + 2);
        let mut masked: Vec<bool> = Vec::with_capacity(h + k + 2);
        let mut buf = Vec::new();
        self.current.apply(&batch.current[..STATE_DIM], 1, &mut buf);
        tokens.extend_from_slice(&buf);
        slots.push(0);
        masked.push(false);
        if self.use_history {
            self.history
                .apply(&batch.history[..h * HIST_DIM], h, &mut buf);
            tokens.extend_from_slice(&buf);
            slots.extend(1..=h);
            masked.extend(batch.history_mask[..h].iter().map(|m| *m < 0.5));
        }
        self.action
            .apply(&batch.actions[..k * ACTION_DIM], k, &mut buf);
        tokens.extend_from_slice(&buf);
        slots.extend(1 + h..1 + h + k);
        masked.extend(std::iter::repeat_n(false, k));
        if self.use_regime {
            let u = match encoded {
                Some(u) => u.to_vec(),
                None => self.encode(&batch.dq),
            };
            self.regime.apply(&u, 1, &mut buf);
            tokens.extend_from_slice(&buf);
            slots.push(1 + h + k);
            masked.push(false);
        }
        let n = slots.len();
        for (t, &s) in slots.iter().enumerate() {
            for (v, e) in tokens[t * d..(t + 1) * d]
                .iter_mut()
                .zip(&self.slot[s * d..(s + 1) * d])
            {
                *v += e;
            }
        }
        let dh = d / self.heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let (mut qkv, mut att, mut proj, mut ff, mut ff2) = (
            Vec::new(),
            vec![0.0f32; n * d],
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        let mut scores = vec![0.0f32; n];
        for l in &self.layers {
            l.in_proj.apply(&tokens, n, &mut qkv);
            att.iter_mut().for_each(|v| *v = 0.0);
            for hd in 0..self.heads {
                let (qo, ko, vo) = (hd * dh, d + hd * dh, 2 * d + hd * dh);
                for i in 0..n {
                    let q = &qkv[i * 3 * d + qo..i * 3 * d + qo + dh];
                    let mut max = f32::NEG_INFINITY;
                    for j in 0..n {
                        scores[j] = if masked[j] {
                            f32::NEG_INFINITY
                        } else {
                            let kk = &qkv[j * 3 * d + ko..j * 3 * d + ko + dh];
                            q.iter().zip(kk).map(|(a, b)| a * b).sum::<f32>() * scale
                        };
                        max = max.max(scores[j]);
                    }
                    let mut sum = 0.0;
                    for s in scores.iter_mut() {
                        *s = (*s - max).exp();
                        sum += *s;
                    }
                    let out = &mut att[i * d + hd * dh..i * d + hd * dh + dh];
                    for (j, s) in scores.iter().enumerate() {
                        let w = s / sum;
                        if w == 0.0 {
                            continue;
                        }
                        let vv = &qkv[j * 3 * d + vo..j * 3 * d + vo + dh];
                        for (o, v) in out.iter_mut().zip(vv) {
                            *o += w * v;
                        }
                    }
                }
            }
            l.out_proj.apply(&att, n, &mut proj);
            for (t, p) in tokens.iter_mut().zip(&proj) {
                *t += p;
            }
            l.norm1.apply(&mut tokens, d);
            l.linear1.apply(&tokens, n, &mut ff);
            ff.iter_mut().for_each(|v| *v = v.max(0.0));
            l.linear2.apply(&ff, n, &mut ff2);
            for (t, p) in tokens.iter_mut().zip(&ff2) {
                *t += p;
            }
            l.norm2.apply(&mut tokens, d);
        }
        let first = 1 + if self.use_history { h } else { 0 };
        self.head
            .apply(&tokens[first * d..(first + k) * d], k, &mut buf);
        buf.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
}
