//! Training J-PARC's two stages on a collected [`Dataset`].
//!
//! 1. [`train_encoder`]: `g_ψ` on the joint-displacement windows of every rollout (reference
//!    rollouts labelled fault-free, teacher rollouts labelled with their locked joint):
//!    `BCE(faulted) + CE(joint | faulted)`. It also fits the input normalisation both stages use.
//! 2. [`train_residual`]: `f_θ` on every chunk of the successful teacher rollouts (and of the
//!    DAgger rollouts, if the dataset has them), the encoder frozen: masked MSE between the
//!    predicted residuals and `r* = a_label,xyz − a_base,xyz` (`a_label = a_exec` where the
//!    teacher drove: the study's target).
//!
//! Both are seeded ([`faultgrid_policy::rng::Rng`] for initialisation and shuffling) and report the
//! loss per epoch through the progress bar.

use std::collections::HashMap;

use candle_core::{D, DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use indicatif::ProgressBar;
use serde::Serialize;

use super::data::Dataset;
use crate::bc::moments;
use faultgrid_policy::calibrator::jparc::model::{
    CONFIG_FORMAT, EncoderShape, JparcConfig, JparcModel, Normalisation, RegimeEncoder,
    ResidualInputs, ResidualNet, ResidualShape, masked_mse, seed_vars,
};
use faultgrid_policy::calibrator::jparc::tokens::{
    Batch, Context, HistoryStep, JOINTS, STATE_DIM, q_of,
};
use faultgrid_policy::calibrator::jparc::{inputs_of, teacher};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::rng::Rng;

/// How to fit one stage.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FitOptions {
    /// Passes over the data.
    pub epochs: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// AdamW learning rate (cosine-decayed to 5%).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Initialisation and shuffling seed.
    pub seed: u64,
    /// Use every `stride`-th step as an encoder window (1 = all).
    pub stride: usize,
}

/// Losses per epoch.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FitReport {
    /// Samples trained on.
    pub samples: usize,
    /// Loss before the first step.
    pub initial_loss: f64,
    /// Loss after each epoch (on the training samples).
    pub epoch_loss: Vec<f64>,
    /// For the encoder: fault-detection accuracy and faulted-joint accuracy after training.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accuracy: Option<(f64, f64)>,
}

/// The normalisation of `ds`: state token moments over every row, and one step's `Δq` scale.
pub fn fit_normalisation(ds: &Dataset) -> Normalisation {
    let states: Vec<&[f64]> = ds.rows.iter().map(|r| &r.state[..]).collect();
    let (state_mean, state_std) = moments(&states, STATE_DIM, 1e-3);
    let mut dqs = Vec::new();
    for ro in &ds.meta.rollouts {
        for i in ro.rows[0] + 1..ro.rows[1] {
            let (a, b) = (q_of(&ds.rows[i - 1].state), q_of(&ds.rows[i].state));
            dqs.push((0..JOINTS).map(|j| b[j] - a[j]).collect::<Vec<_>>());
        }
    }
    // Δq is centred by construction (the window starts and ends anywhere): scale only.
    let dq_std = {
        let mut s2 = [0.0; JOINTS];
        for d in &dqs {
            for j in 0..JOINTS {
                s2[j] += d[j] * d[j];
            }
        }
        let n = dqs.len().max(1) as f64;
        s2.iter().map(|v| (v / n).sqrt().max(1e-5)).collect()
    };
    Normalisation {
        state_mean,
        state_std,
        dq_std,
    }
}

fn history_of(ds: &Dataset, start: usize, t: usize) -> Vec<HistoryStep> {
    ds.rows[start..t]
        .iter()
        .map(|r| HistoryStep::new(r.base, &r.exec, r.state))
        .collect()
}

/// The encoder's inputs and labels over a dataset: every `stride`-th step of every rollout.
pub(crate) struct Windows {
    /// The windows' `Δq`, normalised (only `dq` of the batch is filled for the encoder's use).
    pub batch: Batch,
    /// 1 for a locked-joint rollout's window, 0 for a fault-free one.
    pub faulted: Vec<f32>,
    /// The locked joint (0 for fault-free windows).
    pub joint: Vec<u32>,
    /// The largest `|Δq|` in the window over joints and steps (rad per control step).
    pub motion: Vec<f64>,
}

/// [`Windows`] of `ds` as `norm` normalises them, `window` steps long.
pub(crate) fn windows(ds: &Dataset, norm: &Normalisation, window: usize, stride: usize) -> Windows {
    let mut w = Windows {
        batch: Batch::default(),
        faulted: Vec::new(),
        joint: Vec::new(),
        motion: Vec::new(),
    };
    for ro in &ds.meta.rollouts {
        let [a, b] = ro.rows;
        for t in (a..b).step_by(stride.max(1)) {
            let past = history_of(ds, a, t);
            let ctx = Context::build(&past, ds.rows[t].state, &[ds.rows[t].base], 0, window, 1);
            w.motion
                .push(ctx.dq.iter().flatten().fold(0.0, |m, v| v.abs().max(m)));
            w.batch.push(&ctx, norm);
            w.faulted.push(if ro.joint.is_some() { 1.0 } else { 0.0 });
            w.joint.push(u32::from(ro.joint.unwrap_or(0)));
        }
    }
    w
}

/// The encoder's fault logit and most likely joint for each window of `dq` (`[N, window, 7]`),
/// in batches.
pub(crate) fn encoder_outputs(enc: &RegimeEncoder, dq: &Tensor) -> Result<(Vec<f32>, Vec<u32>)> {
    let n = dq.dim(0)?;
    let (mut logit, mut joint) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut at = 0;
    while at < n {
        let len = 8192.min(n - at);
        let (fl, jl) = enc.heads(&enc.encode(&dq.narrow(0, at, len)?)?)?;
        logit.extend(fl.to_vec1::<f32>()?);
        joint.extend(jl.argmax(D::Minus1)?.to_vec1::<u32>()?);
        at += len;
    }
    Ok((logit, joint))
}

/// One training stage's optimisation: the full loss before the first step, then AdamW over every
/// variable for `opts.epochs` cosine-decayed epochs of shuffled minibatches; after each epoch the
/// full loss goes into the report and the progress bar. Both stages (encoder, residual) run it.
struct Stage<'a> {
    opts: &'a FitOptions,
    /// Training samples (minibatches index `0..samples`).
    samples: usize,
    /// Seed of the minibatch order.
    order_seed: u64,
    /// Digits of the loss in the bar's message.
    digits: usize,
}

impl Stage<'_> {
    fn fit(
        &self,
        varmap: &VarMap,
        bar: &ProgressBar,
        full_loss: &dyn Fn() -> Result<f64>,
        mut batch_loss: impl FnMut(&Tensor) -> Result<Tensor>,
    ) -> Result<FitReport> {
        let (opts, n, d) = (self.opts, self.samples, self.digits);
        let mut report = FitReport {
            samples: n,
            initial_loss: full_loss()?,
            ..FitReport::default()
        };
        let mut opt = AdamW::new(
            varmap.all_vars(),
            ParamsAdamW {
                lr: opts.lr,
                weight_decay: opts.weight_decay,
                ..ParamsAdamW::default()
            },
        )?;
        let mut rng = Rng::new(self.order_seed);
        let mut order: Vec<u32> = (0..n as u32).collect();
        for epoch in 0..opts.epochs {
            opt.set_learning_rate(cosine_lr(opts.lr, epoch, opts.epochs));
            rng.shuffle(&mut order);
            for idx in order.chunks(opts.batch_size.clamp(1, n)) {
                let idx = Tensor::from_slice(idx, idx.len(), &Device::Cpu)?;
                opt.backward_step(&batch_loss(&idx)?)?;
            }
            let l = full_loss()?;
            if !l.is_finite() {
                return Err(WorkerError::CalibratorConfig(format!(
                    "training diverged in epoch {} of {}: the loss is {l} (it started at {:.4}); \
                     nothing was saved. Lower --lr, or check the dataset for non-finite values",
                    epoch + 1,
                    opts.epochs,
                    report.initial_loss
                )));
            }
            report.epoch_loss.push(l);
            bar.set_message(format!("loss {l:.d$} (start {:.d$})", report.initial_loss));
            bar.inc(1);
        }
        Ok(report)
    }
}

/// Binary cross-entropy of logits `z` against targets `y` in {0, 1}, mean over elements, in the
/// stable form `max(z, 0) − z·y + ln(1 + e^−|z|)`. candle's `binary_cross_entropy_with_logit`
/// takes the log of `sigmoid(z)`, which is exactly 1 in f32 from `z ≈ 17`: a confident encoder
/// then gets `0 · ln 0 = NaN` (seen on the 25-init four-suite collection, issue 15).
pub(crate) fn bce_with_logits(z: &Tensor, y: &Tensor) -> Result<Tensor> {
    let soft = z.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?;
    Ok(((z.relu()? - (z * y)?)? + soft)?.mean_all()?)
}

fn cosine_lr(base: f64, epoch: usize, epochs: usize) -> f64 {
    let p = epoch as f64 / epochs.max(1) as f64;
    base * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

/// Stage 1: the regime encoder (and the normalisation). Returns an encoder-only checkpoint's
/// model (save it with its tensors) and the report.
pub fn train_encoder(
    ds: &Dataset,
    shape: EncoderShape,
    opts: &FitOptions,
    bar: &ProgressBar,
) -> Result<(JparcModel, HashMap<String, Tensor>, FitReport)> {
    let norm = fit_normalisation(ds);
    let Windows {
        batch,
        faulted,
        joint,
        ..
    } = windows(ds, &norm, shape.window, opts.stride);
    let n = batch.len;
    if n == 0 || !faulted.contains(&1.0) || !faulted.contains(&0.0) {
        return Err(WorkerError::CalibratorConfig(
            "the encoder needs both fault-free and locked-joint rollouts in the dataset".into(),
        ));
    }
    let cpu = &Device::Cpu;
    let dq = Tensor::from_slice(&batch.dq, (n, shape.window, JOINTS), cpu)?;
    let y_fault = Tensor::from_slice(&faulted, n, cpu)?;
    let y_joint = Tensor::from_slice(&joint, n, cpu)?;

    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, cpu);
    let enc = RegimeEncoder::new(shape, vb.pp("encoder"))?;
    seed_vars(&varmap, opts.seed)?;
    let loss_of = |x: &Tensor, yf: &Tensor, yj: &Tensor| -> Result<Tensor> {
        let u = enc.encode(x)?;
        let (fl, jl) = enc.heads(&u)?;
        let bce = bce_with_logits(&fl, yf)?;
        // CE on the faulted samples only.
        let logp = candle_nn::ops::log_softmax(&jl, D::Minus1)?;
        let picked = logp.gather(&yj.unsqueeze(1)?, 1)?.squeeze(1)?;
        let count = yf.sum_all()?.clamp(1.0, f64::INFINITY)?;
        let ce = (picked * yf)?.sum_all()?.neg()?.broadcast_div(&count)?;
        Ok((bce + ce)?)
    };
    let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
    let full_loss = || -> Result<f64> {
        let mut total = 0.0;
        let mut at = 0;
        while at < n {
            let len = 8192.min(n - at);
            let l = loss_of(
                &dq.narrow(0, at, len)?,
                &y_fault.narrow(0, at, len)?,
                &y_joint.narrow(0, at, len)?,
            )?;
            total += scalar(&l)? * len as f64;
            at += len;
        }
        Ok(total / n as f64)
    };
    let stage = Stage {
        opts,
        samples: n,
        order_seed: opts.seed ^ 0xE1C0,
        digits: 4,
    };
    let mut report = stage.fit(&varmap, bar, &full_loss, |idx| {
        loss_of(
            &dq.index_select(idx, 0)?,
            &y_fault.index_select(idx, 0)?,
            &y_joint.index_select(idx, 0)?,
        )
    })?;
    // Accuracy on the training windows.
    let (pf, pj) = encoder_outputs(&enc, &dq)?;
    let det = pf
        .iter()
        .zip(&faulted)
        .filter(|(p, y)| (**p > 0.0) == (**y > 0.5))
        .count() as f64
        / n as f64;
    let (mut hit, mut tot) = (0usize, 0usize);
    for i in 0..n {
        if faulted[i] > 0.5 {
            tot += 1;
            hit += usize::from(pj[i] == joint[i]);
        }
    }
    report.accuracy = Some((det, hit as f64 / tot.max(1) as f64));
    let tensors = JparcModel::tensors_of(&varmap);
    let config = JparcConfig {
        format: CONFIG_FORMAT,
        stage: "encoder".into(),
        encoder: shape,
        residual: None,
        norm,
        gate: None,
        residual_scale: None,
        training: serde_json::json!({
            "dataset_backbone": ds.meta.backbone,
            "scene_pack": ds.meta.scene_pack,
            "rollouts": ds.meta.rollouts.len(),
            "encoder": {"options": opts, "report": report},
        }),
    };
    let model = JparcModel {
        config,
        encoder: enc,
        residual: None,
        hash: String::new(),
        tensors: tensors.clone(),
    };
    Ok((model, tensors, report))
}

/// One residual training sample.
struct Sample {
    ctx: Context,
    target: Vec<[f32; 3]>,
    mask: Vec<f32>,
}

/// Which rows of a dataset the residual trains on, beyond the successful teacher rollouts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ResidualData {
    /// Also the successful fault-free reference rollouts (zero targets).
    pub with_fault_free: bool,
    /// Of the DAgger rollouts, only the steps whose grip site is within this distance (m) of the
    /// teacher's waypoint; `None`: every step. Farther off, the label is a saturated pull toward
    /// a waypoint the driver has left behind (worker/JPARC.md).
    pub driven_within: Option<f64>,
}

/// Stage 2: the residual calibrator on the successful teacher rollouts (plus, as `data` says,
/// the successful reference rollouts, whose targets are zero, and the DAgger rollouts' steps),
/// `encoder`'s tensors frozen. Returns the deployable model and all its tensors.
pub fn train_residual(
    ds: &Dataset,
    encoder: &JparcModel,
    encoder_tensors: &HashMap<String, Tensor>,
    shape: ResidualShape,
    data: &ResidualData,
    opts: &FitOptions,
    bar: &ProgressBar,
) -> Result<(JparcModel, HashMap<String, Tensor>, FitReport)> {
    let with_fault_free = data.with_fault_free;
    let norm = encoder.config.norm.clone();
    let window = encoder.config.encoder.window;
    let (h, k) = (shape.history, shape.chunk);
    let mut samples = Vec::new();
    for ro in ds
        .meta
        .rollouts
        .iter()
        .filter(|r| r.driven || (r.success && (r.joint.is_some() || with_fault_free)))
    {
        let [a, b] = ro.rows;
        let [c0, c1] = ro.chunks;
        for c in c0..c1 {
            let t = ds.chunk_row[c];
            let end = if c + 1 < c1 { ds.chunk_row[c + 1] } else { b };
            let base = ds.rows[t]
                .chunk
                .as_ref()
                .expect("BUG: chunk rows hold a chunk");
            let mut target = vec![[0.0f32; 3]; k];
            let mut mask = vec![0.0f32; k];
            for (kk, i) in (t..end).enumerate().take(k) {
                let r = &ds.rows[i];
                if let (true, Some(d)) = (ro.driven, data.driven_within)
                    && teacher::norm(std::array::from_fn(|x| r.eef[x] - r.reference[x])) > d
                {
                    continue;
                }
                target[kk] = std::array::from_fn(|x| (r.label[x] - r.base[x]) as f32);
                mask[kk] = 1.0;
            }
            if mask.iter().all(|&m| m == 0.0) {
                continue; // before the context is built: nothing of this chunk is trained on
            }
            let past = history_of(ds, a, t);
            let ctx = Context::build(&past, ds.rows[t].state, base, h, window, k);
            samples.push(Sample { ctx, target, mask });
        }
    }
    if samples.is_empty() {
        return Err(WorkerError::CalibratorConfig(
            "no successful teacher rollout in the dataset: collect on more init states or tasks"
                .into(),
        ));
    }
    let n = samples.len();
    let cpu = &Device::Cpu;
    // The frozen encoder's latents, once.
    let mut all = Batch::default();
    for s in &samples {
        all.push(&s.ctx, &norm);
    }
    let inputs = inputs_of(encoder, &all, h, window, k)?;
    let regime = inputs.regime.detach();
    let target = Tensor::from_vec(
        samples
            .iter()
            .flat_map(|s| s.target.iter().flatten().copied())
            .collect::<Vec<f32>>(),
        (n, k, 3),
        cpu,
    )?;
    let mask = Tensor::from_vec(
        samples
            .iter()
            .flat_map(|s| s.mask.iter().copied())
            .collect::<Vec<f32>>(),
        (n, k),
        cpu,
    )?;

    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, cpu);
    let net = ResidualNet::new(shape, encoder.config.encoder.gru_hidden, vb.pp("residual"))?;
    seed_vars(&varmap, opts.seed)?;
    let pick = |idx: &Tensor| -> Result<(ResidualInputs, Tensor, Tensor)> {
        Ok((
            ResidualInputs {
                current: inputs.current.index_select(idx, 0)?,
                history: inputs.history.index_select(idx, 0)?,
                history_mask: inputs.history_mask.index_select(idx, 0)?,
                actions: inputs.actions.index_select(idx, 0)?,
                regime: regime.index_select(idx, 0)?,
            },
            target.index_select(idx, 0)?,
            mask.index_select(idx, 0)?,
        ))
    };
    let full_loss = || -> Result<f64> {
        let (mut total, mut weight) = (0.0, 0.0);
        let mut at = 0;
        while at < n {
            let len = 2048.min(n - at);
            let idx = Tensor::arange(at as u32, (at + len) as u32, cpu)?;
            let (x, y, m) = pick(&idx)?;
            let w = f64::from(m.sum_all()?.to_scalar::<f32>()?);
            let l = masked_mse(&net.forward(&x)?, &y, &m)?;
            total += f64::from(l.to_scalar::<f32>()?) * w;
            weight += w;
            at += len;
        }
        Ok(total / weight.max(1.0))
    };
    let stage = Stage {
        opts,
        samples: n,
        order_seed: opts.seed ^ 0x4E51,
        digits: 5,
    };
    let report = stage.fit(&varmap, bar, &full_loss, |idx| {
        let (x, y, m) = pick(idx)?;
        masked_mse(&net.forward(&x)?, &y, &m)
    })?;
    let mut tensors = JparcModel::tensors_of(&varmap);
    tensors.extend(
        encoder_tensors
            .iter()
            .filter(|(n, _)| n.starts_with("encoder."))
            .map(|(n, t)| (n.clone(), t.clone())),
    );
    let mut training = encoder.config.training.clone();
    training["residual"] = serde_json::json!({
        "options": opts,
        "report": report,
        "with_fault_free": with_fault_free,
        "encoder_checkpoint": encoder.hash,
        "teacher_rollouts_kept": ds.kept_teacher().count(),
        "tau": ds.meta.tau,
    });
    if !ds.meta.teacher.is_paper() {
        // Only beyond the study, so the study's checkpoints keep their bytes and hashes.
        training["residual"]["teacher"] = ds.meta.teacher.to_string().into();
    }
    let driven = ds.driven().count();
    if driven > 0 {
        // A DAgger round; absent otherwise, for the same reason.
        training["residual"]["dagger"] = serde_json::json!({
            "drive": ds.meta.drive,
            "driven_rollouts": driven,
        });
        if let Some(d) = data.driven_within {
            training["residual"]["dagger"]["driven_within"] = d.into();
        }
    }
    let config = JparcConfig {
        format: CONFIG_FORMAT,
        stage: "calibrator".into(),
        encoder: encoder.config.encoder,
        residual: Some(shape),
        norm,
        training,
        gate: None,
        residual_scale: None,
    };
    let model = JparcModel {
        config,
        encoder: encoder.encoder.clone(),
        residual: Some(net),
        hash: String::new(),
        tensors: tensors.clone(),
    };
    Ok((model, tensors, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stable_bce_is_the_textbook_one_where_that_is_finite_and_finite_where_it_is_not() {
        let cpu = &Device::Cpu;
        let z = Tensor::new(&[-3.0f32, -0.5, 0.0, 0.7, 4.0], cpu).unwrap();
        let y = Tensor::new(&[0.0f32, 1.0, 1.0, 0.0, 1.0], cpu).unwrap();
        let ours = bce_with_logits(&z, &y).unwrap().to_scalar::<f32>().unwrap();
        let textbook = candle_nn::loss::binary_cross_entropy_with_logit(&z, &y)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!((ours - textbook).abs() < 1e-6, "{ours} vs {textbook}");
        // Confident and right: loss ≈ 0; confident and wrong: loss ≈ |z|. candle's is NaN here.
        let z = Tensor::new(&[40.0f32, -40.0], cpu).unwrap();
        let right = Tensor::new(&[1.0f32, 0.0], cpu).unwrap();
        let wrong = Tensor::new(&[0.0f32, 1.0], cpu).unwrap();
        let l = |y: &Tensor| bce_with_logits(&z, y).unwrap().to_scalar::<f32>().unwrap();
        assert!(l(&right).abs() < 1e-6, "{}", l(&right));
        assert!((l(&wrong) - 40.0).abs() < 1e-4, "{}", l(&wrong));
        let naive = candle_nn::loss::binary_cross_entropy_with_logit(&z, &right)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(!naive.is_finite(), "candle's form is {naive} here");
    }
}
