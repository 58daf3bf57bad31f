//! `faultgrid calibrator …`: J-PARC's pipeline (`collect`, `train-encoder`, `train`), the
//! calibrator comparison (`eval`) and what the regime encoder sees (`embed`), each a function of
//! plain options.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;

use faultgrid_env::ScenePack;
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, FaultKind, FaultSpec, Suite, TeacherRule};

use crate::compare::{Outcome, comparison_markdown};
use crate::jparc::data::{CollectOptions, Dataset, TRAIN_JOINTS, collect};
use crate::jparc::embed::{EmbedOptions, embed};
use crate::jparc::train::{FitOptions, ResidualData, train_encoder, train_residual};
use crate::options::{TaskSelection, bar, write_jsonl};
use faultgrid_policy::backbone::ChunkConfig;
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::calibrator::jparc::model::{EncoderShape, JparcModel, ResidualShape};
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::pool::run_on_env;
use faultgrid_policy::registry::{self, BackboneOptions};

/// `collect`: where J-PARC's training rollouts come from and where the dataset goes.
#[derive(Debug, Clone)]
pub struct CollectCmdOptions {
    /// The tasks (ignored with `from_sweep`).
    pub tasks: TaskSelection,
    /// Backbone whose base actions are calibrated.
    pub backbone: BackboneSpec,
    /// Init states; keep evaluation init states out of it.
    pub inits: Range<usize>,
    /// Locked joints; empty: the study's training joints 0,2,4,5,6.
    pub joints: Vec<u8>,
    /// Demonstration tube radius τ_demo (m).
    pub tau: f64,
    /// The teacher's rule (the study's: [`TeacherRule::PAPER`]).
    pub teacher: TeacherRule,
    /// A DAgger round: the calibrator that drives after each successful teacher rollout.
    pub drive: Option<CalibratorSpec>,
    /// Threads, each with its own env.
    pub jobs: usize,
    /// Dataset directory.
    pub out: PathBuf,
    /// Assemble the dataset from a finished `jparc-teacher` sweep instead of running the
    /// rollouts here.
    pub from_sweep: Option<SweepSource>,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
}

/// A finished sweep on a running orchestrator.
#[derive(Debug, Clone)]
pub struct SweepSource {
    /// The orchestrator's API, e.g. `http://127.0.0.1:8080`.
    pub api: String,
    /// The sweep id.
    pub id: i64,
}

/// Model size presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The paper's: d 256, 4 layers, 8 heads, feed-forward 512.
    Paper,
    /// For CPU-only training: d 64, 2 layers, 4 heads, feed-forward 128 (worker/JPARC.md).
    Cpu,
}

impl Preset {
    /// Every preset, in the order `--help` lists them.
    pub const ALL: [Preset; 2] = [Preset::Paper, Preset::Cpu];

    /// The name `--preset` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Cpu => "cpu",
        }
    }

    /// What the preset is, one line (the variant's doc).
    pub fn description(self) -> &'static str {
        match self {
            Preset::Paper => "The paper's: d 256, 4 layers, 8 heads, feed-forward 512",
            Preset::Cpu => {
                "For CPU-only training: d 64, 2 layers, 4 heads, feed-forward 128 (worker/JPARC.md)"
            }
        }
    }
}

/// Named fault grids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grid {
    /// none; lock, range 0.05 and 0.03, friction 150 and 300 on each of the joints.
    Study,
    /// none and lock on each of the joints.
    Lock,
}

impl Grid {
    /// Every grid, in the order `--help` lists them.
    pub const ALL: [Grid; 2] = [Grid::Study, Grid::Lock];

    /// The name `--grid` takes.
    pub fn as_str(self) -> &'static str {
        match self {
            Grid::Study => "study",
            Grid::Lock => "lock",
        }
    }

    /// What the grid holds, one line (as `--help` says it).
    pub fn description(self) -> &'static str {
        match self {
            Grid::Study => {
                "none; lock, range 0.05 and 0.03, friction 150 and 300 on each of --joints"
            }
            Grid::Lock => "none and lock on each of --joints",
        }
    }
}

/// Parses the names of [`Preset::as_str`] / [`Grid::as_str`].
macro_rules! named_enum {
    ($t:ident, $what:literal) => {
        impl FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> std::result::Result<Self, String> {
                $t::ALL
                    .into_iter()
                    .find(|v| v.as_str() == s)
                    .ok_or_else(|| {
                        let names: Vec<_> = $t::ALL.iter().map(|v| v.as_str()).collect();
                        format!(
                            "unknown {} `{s}`: expected one of {}",
                            $what,
                            names.join(", ")
                        )
                    })
            }
        }

        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}
named_enum!(Preset, "preset");
named_enum!(Grid, "fault grid");

/// How both training stages fit; `None`s take the stage's and the preset's default.
#[derive(Debug, Clone)]
pub struct FitCmdOptions {
    /// Passes over the data; `None`: encoder 100 (paper) / 20 (cpu), calibrator 40.
    pub epochs: Option<usize>,
    /// Minibatch size; `None`: encoder 128, calibrator 16 (paper) / 64 (cpu).
    pub batch: Option<usize>,
    /// Peak AdamW learning rate (cosine-decayed to 5%).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Seed of the initialisation and the minibatch order.
    pub seed: u64,
    /// Model size.
    pub preset: Preset,
}

/// `train-encoder`: which dataset, and where the encoder checkpoint goes.
#[derive(Debug, Clone)]
pub struct TrainEncoderCmdOptions {
    /// Dataset directory from `collect`.
    pub data: PathBuf,
    /// Use every N-th step of each rollout as a window.
    pub stride: usize,
    /// Encoder checkpoint directory.
    pub out: PathBuf,
    /// How to fit.
    pub fit: FitCmdOptions,
}

/// `train`: which dataset and frozen encoder, which ablations, and where the checkpoint goes.
#[derive(Debug, Clone)]
pub struct TrainCmdOptions {
    /// Dataset directories from `collect`, trained on together ([`Dataset::merge`]).
    pub data: Vec<PathBuf>,
    /// Encoder checkpoint from `train-encoder` (frozen).
    pub encoder: PathBuf,
    /// Also train on the successful fault-free reference rollouts (zero targets).
    pub with_fault_free: bool,
    /// Ablation: leave the regime token out.
    pub no_regime: bool,
    /// Ablation: leave the history tokens out.
    pub no_history: bool,
    /// Checkpoint directory; `None`: `$FAULTGRID_JPARC`, else `~/.cache/faultgrid/jparc/default`.
    pub out: Option<PathBuf>,
    /// Train on these suites' rollouts of the dataset only; empty: all of it.
    pub only_suites: Vec<Suite>,
    /// DAgger rollouts: only their steps within this distance (m) of the teacher's waypoint.
    pub driven_within: Option<f64>,
    /// How to fit.
    pub fit: FitCmdOptions,
}

/// `eval`: which calibrators to compare on which backbone, tasks and faults.
#[derive(Debug, Clone)]
pub struct EvalCmdOptions {
    /// The tasks.
    pub tasks: TaskSelection,
    /// The backbone.
    pub backbone: BackboneSpec,
    /// The calibrators compared.
    pub calibrators: Vec<CalibratorSpec>,
    /// Init states.
    pub inits: Range<usize>,
    /// Fault grid, unless `faults` are given.
    pub grid: Grid,
    /// Explicit faults instead of `grid`.
    pub faults: Vec<FaultSpec>,
    /// Joints of the grid; empty: 0,2,4,5,6.
    pub joints: Vec<u8>,
    /// Threads, each with its own env.
    pub jobs: usize,
    /// Write every episode result here, one JSON object a line.
    pub out: Option<PathBuf>,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
}

/// `embed`: whose latents, along which rollouts, and where the projection goes.
#[derive(Debug, Clone)]
pub struct EmbedCmdOptions {
    /// A J-PARC checkpoint (from `train`) or an encoder checkpoint (from `train-encoder`);
    /// needed unless `replot`.
    pub checkpoint: Option<PathBuf>,
    /// The tasks.
    pub tasks: TaskSelection,
    /// Backbone driving the rollouts.
    pub backbone: BackboneSpec,
    /// Init states.
    pub inits: Range<usize>,
    /// Faulted joints; empty: all seven.
    pub joints: Vec<u8>,
    /// Friction scale of the friction panel (0: no friction panel).
    pub friction: f64,
    /// Explicit faults instead of none + lock + friction on each of `joints`.
    pub faults: Vec<FaultSpec>,
    /// Threads, each with its own env.
    pub jobs: usize,
    /// Also write every projected latent here (JSON, `schemas/json/embedding_report.json`).
    pub points: Option<PathBuf>,
    /// Read the report from an earlier run's `points` file instead of running rollouts.
    pub replot: Option<PathBuf>,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
}

/// The faults `embed` runs: `--faults`, else none + lock (+ friction) on each joint.
pub fn embed_faults(a: &EmbedCmdOptions) -> Vec<FaultSpec> {
    if !a.faults.is_empty() {
        return a.faults.clone();
    }
    let joints = if a.joints.is_empty() {
        (0..7).collect()
    } else {
        a.joints.clone()
    };
    let mut out = vec![FaultSpec::NONE];
    out.extend(joints.iter().map(|&j| FaultSpec::new(FaultKind::Lock, j)));
    if a.friction > 0.0 {
        out.extend(
            joints
                .iter()
                .map(|&j| FaultSpec::new(FaultKind::friction(a.friction), j)),
        );
    }
    out
}

/// `embed`'s computation: the rollouts, the latents and their projection (written to `points`
/// when given), or an earlier run's `points` file read back. Drawing is the figure crate's
/// (`faultgrid-plot`), which the binary hands the report to.
pub fn embed_cmd(a: &EmbedCmdOptions) -> Result<faultgrid_schemas::api::EmbeddingReport> {
    if let Some(path) = &a.replot {
        let bytes = std::fs::read(path).map_err(|source| WorkerError::Io {
            path: path.clone(),
            source,
        })?;
        return serde_json::from_slice(&bytes).map_err(|e| {
            WorkerError::CalibratorConfig(format!(
                "{}: not a `calibrator embed --points` file: {e}",
                path.display()
            ))
        });
    }
    let pack = ScenePack::open_default(a.pack.as_deref())?;
    let tasks = a.tasks.resolve(&pack)?;
    let checkpoint = a.checkpoint.as_ref().ok_or_else(|| {
        WorkerError::CalibratorConfig("embed needs a checkpoint, or a points file to replot".into())
    })?;
    let model = JparcModel::load(checkpoint)?;
    let backbone = registry::backbone(&a.backbone, &BackboneOptions::default())?;
    let opts = EmbedOptions {
        tasks,
        inits: a.inits.clone().collect(),
        faults: embed_faults(a),
        chunk: backbone.chunk().unwrap_or(ChunkConfig::STUDY),
        jobs: a.jobs,
    };
    let bar = bar(
        opts.tasks.len() * opts.inits.len() * opts.faults.len(),
        "rollouts",
    );
    let report = embed(&pack, &model, backbone.as_ref(), &opts, &bar)?;
    bar.finish_and_clear();
    if let Some(path) = &a.points {
        let json = serde_json::to_vec_pretty(&report).expect("BUG: reports serialise");
        crate::options::write_file(path, json)?;
    }
    Ok(report)
}

fn joints_or_default(j: &[u8]) -> Vec<u8> {
    if j.is_empty() {
        TRAIN_JOINTS.to_vec()
    } else {
        j.to_vec()
    }
}

/// `calibrator collect`: run the paired rollouts here (or assemble them from a sweep) and write
/// the dataset.
pub fn collect_cmd(a: &CollectCmdOptions) -> Result<()> {
    let ds = match &a.from_sweep {
        Some(sweep) => from_sweep(&sweep.api, sweep.id)?,
        None => {
            let pack = ScenePack::open_default(a.pack.as_deref())?;
            let tasks = a.tasks.resolve(&pack)?;
            let backbone = registry::backbone(&a.backbone, &BackboneOptions::default())?;
            let mut opts = CollectOptions::study(tasks, a.inits.clone().collect(), a.jobs);
            opts.joints = joints_or_default(&a.joints);
            opts.tau = a.tau;
            opts.rule = a.teacher;
            if let Some(spec) = &a.drive {
                let c: Arc<dyn Calibrator> = Arc::from(registry::calibrator(spec)?);
                let id = c.identity();
                opts.drive = Some((format!("{}@{}", id.name, id.checkpoint), c));
            }
            let bar = bar(opts.rollouts(), "rollouts");
            let ds = collect(&pack, backbone.as_ref(), &opts, &bar)?;
            bar.finish_and_clear();
            ds
        }
    };
    ds.save(&a.out)?;
    let refs = ds.meta.rollouts.iter().filter(|r| r.joint.is_none());
    let (nref, okref) = refs.fold((0, 0), |(n, k), r| (n + 1, k + usize::from(r.success)));
    let teach: Vec<_> = ds
        .meta
        .rollouts
        .iter()
        .filter(|r| r.joint.is_some() && !r.driven)
        .collect();
    println!(
        "{} rows; reference rollouts {okref}/{nref} successful; teacher rollouts {}/{} successful (kept); saved {}",
        ds.rows.len(),
        teach.iter().filter(|r| r.success).count(),
        teach.len(),
        a.out.display()
    );
    let mut by_joint: BTreeMap<u8, (usize, usize)> = BTreeMap::new();
    for r in &teach {
        let e = by_joint
            .entry(r.joint.expect("BUG: teacher rollouts have a joint"))
            .or_default();
        e.0 += 1;
        e.1 += usize::from(r.success);
    }
    for (j, (n, k)) in by_joint {
        println!("  lock:j{j}  teacher {k}/{n}");
    }
    let driven: Vec<_> = ds.driven().collect();
    if !driven.is_empty() {
        println!(
            "DAgger rollouts driven by {}: {}/{} successful (all trained on, labelled by the teacher)",
            ds.meta.drive.as_deref().unwrap_or("?"),
            driven.iter().filter(|r| r.success).count(),
            driven.len()
        );
    }
    Ok(())
}

/// The dataset of a finished `jparc-teacher` sweep, read page by page from its episodes.
pub fn from_sweep(api: &str, id: i64) -> Result<Dataset> {
    let api = api.trim_end_matches('/');
    let http = |why: String| {
        WorkerError::CalibratorConfig(format!(
            "reading sweep {id} from {api}: {why} (is `faultgrid serve` running there?)"
        ))
    };
    let client = faultgrid_client::Client::new(api, None);
    let query = faultgrid_client::EpisodeQuery {
        // Teacher attachments are large: small pages.
        limit: Some(20),
        ..Default::default()
    };
    let records = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| http(e.to_string()))?
        .block_on(client.all_episodes(id, &query))
        .map_err(|e| http(e.to_string()))?;
    let (mut episodes, mut backbone, mut pack) = (Vec::new(), String::new(), String::new());
    for e in records {
        let Some(att) = e
            .metrics
            .extensions
            .get(faultgrid_policy::collect::ATTACHMENT)
        else {
            continue; // not a teacher episode (or an infra error)
        };
        let joint = e
            .fault
            .parse::<FaultSpec>()
            .ok()
            .and_then(|f| f.joint)
            .ok_or_else(|| http(format!("episode {} has no locked joint", e.id)))?;
        backbone.clone_from(&e.provenance.backbone);
        pack.clone_from(&e.provenance.scene_pack);
        episodes.push((e.task.clone(), e.episode as usize, joint, att.clone()));
    }
    if episodes.is_empty() {
        return Err(http(
            "no jparc-teacher episodes: launch a sweep with calibrators = [\"jparc-teacher\"] and lock faults first".into(),
        ));
    }
    Dataset::from_episodes(backbone, pack, episodes)
}

fn fit_options(f: &FitCmdOptions, encoder: bool, stride: usize) -> FitOptions {
    let paper = f.preset == Preset::Paper;
    FitOptions {
        epochs: f.epochs.unwrap_or(match (encoder, paper) {
            (true, true) => 100,
            (true, false) => 20,
            (false, _) => 40,
        }),
        batch_size: f.batch.unwrap_or(match (encoder, paper) {
            (true, _) => 128,
            (false, true) => 16,
            (false, false) => 64,
        }),
        lr: f.lr,
        weight_decay: f.weight_decay,
        seed: f.seed,
        stride,
    }
}

/// `calibrator train-encoder`: train `g_ψ` on a dataset and write its checkpoint.
pub fn train_encoder_cmd(a: &TrainEncoderCmdOptions) -> Result<()> {
    let ds = Dataset::load(&a.data)?;
    let opts = fit_options(&a.fit, true, a.stride);
    let bar = bar(opts.epochs, "encoder epochs");
    let (mut model, tensors, report) = train_encoder(&ds, EncoderShape::PAPER, &opts, &bar)?;
    bar.finish_and_clear();
    model.save(&tensors, &a.out)?;
    let (det, joint) = report.accuracy.unwrap_or_default();
    println!(
        "encoder: {} windows, loss {:.4} -> {:.4}; fault detection {:.1}%, faulted joint {:.1}% (training windows); saved {} to {}",
        report.samples,
        report.initial_loss,
        report
            .epoch_loss
            .last()
            .copied()
            .unwrap_or(report.initial_loss),
        100.0 * det,
        100.0 * joint,
        &model.hash[..16.min(model.hash.len())],
        a.out.display()
    );
    Ok(())
}

/// `calibrator train`: train `f_θ` with the encoder frozen and write a deployable checkpoint.
pub fn train_cmd(a: &TrainCmdOptions) -> Result<()> {
    let (first, rest) = a.data.split_first().ok_or_else(|| {
        WorkerError::CalibratorConfig("calibrator train needs a dataset (--data)".into())
    })?;
    let mut ds = Dataset::load(first)?;
    for d in rest {
        ds.merge(Dataset::load(d)?)?;
    }
    if !a.only_suites.is_empty() {
        ds = ds.restrict(|task| {
            task.parse::<faultgrid_schemas::TaskId>()
                .is_ok_and(|t| a.only_suites.contains(&t.suite))
        });
        if ds.kept_teacher().next().is_none() {
            return Err(WorkerError::CalibratorConfig(format!(
                "{}: no successful teacher rollouts of {:?} in the dataset",
                first.display(),
                a.only_suites
            )));
        }
    }
    let encoder = JparcModel::load(&a.encoder)?;
    let tensors = candle_core::safetensors::load(
        a.encoder
            .join(faultgrid_policy::calibrator::jparc::model::WEIGHTS_FILE),
        &candle_core::Device::Cpu,
    )?;
    let mut shape = match a.fit.preset {
        Preset::Paper => ResidualShape::PAPER,
        Preset::Cpu => ResidualShape::CPU,
    };
    shape.use_regime = !a.no_regime;
    shape.use_history = !a.no_history;
    let opts = fit_options(&a.fit, false, 1);
    let bar = bar(opts.epochs, "calibrator epochs");
    let (mut model, all, report) = train_residual(
        &ds,
        &encoder,
        &tensors,
        shape,
        &ResidualData {
            with_fault_free: a.with_fault_free,
            driven_within: a.driven_within,
        },
        &opts,
        &bar,
    )?;
    bar.finish_and_clear();
    if !a.only_suites.is_empty() {
        let suites: Vec<&str> = a.only_suites.iter().map(|s| s.as_str()).collect();
        model.config.training["residual"]["only_suites"] = suites.into();
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(faultgrid_policy::calibrator::jparc::default_checkpoint_dir);
    model.save(&all, &out)?;
    println!(
        "calibrator: {} chunks, residual MSE {:.5} -> {:.5}; saved jparc {} to {} (use --calibrator jparc:{})",
        report.samples,
        report.initial_loss,
        report
            .epoch_loss
            .last()
            .copied()
            .unwrap_or(report.initial_loss),
        &model.hash[..16.min(model.hash.len())],
        out.display(),
        out.display()
    );
    Ok(())
}

/// The faults of an eval grid.
pub fn grid_faults(grid: Grid, joints: &[u8]) -> Vec<FaultSpec> {
    let mut out = vec![FaultSpec::NONE];
    for &j in joints {
        out.push(FaultSpec::new(FaultKind::Lock, j));
    }
    if grid == Grid::Study {
        for ratio in [0.05, 0.03] {
            for &j in joints {
                out.push(FaultSpec::new(FaultKind::Range { ratio }, j));
            }
        }
        for scale in [150.0, 300.0] {
            for &j in joints {
                out.push(FaultSpec::new(FaultKind::friction(scale), j));
            }
        }
    }
    out
}

/// Run the comparison and print the table; returns every result.
pub fn eval_cmd(a: &EvalCmdOptions) -> Result<Vec<EpisodeResult>> {
    let pack = ScenePack::open_default(a.pack.as_deref())?;
    let tasks = a.tasks.resolve(&pack)?;
    let backbone = registry::backbone(&a.backbone, &BackboneOptions::default())?;
    let chunk = backbone.chunk().unwrap_or(ChunkConfig::STUDY);
    let cals: Vec<Box<dyn Calibrator>> = a
        .calibrators
        .iter()
        .map(|c| registry::calibrator(c))
        .collect::<Result<_>>()?;
    let faults = if a.faults.is_empty() {
        grid_faults(a.grid, &joints_or_default(&a.joints))
    } else {
        a.faults.clone()
    };
    // (task, init, fault, calibrator); CIK skips friction as sweeps do.
    let mut jobs = Vec::new();
    for (t, task) in tasks.iter().enumerate() {
        let _ = task;
        for f in &faults {
            for (c, name) in a.calibrators.iter().enumerate() {
                if name.skip_reason(&f.kind).is_some() {
                    continue;
                }
                for init in a.inits.clone() {
                    jobs.push((t, init, *f, c));
                }
            }
        }
    }
    let bar = bar(jobs.len(), "episodes");
    let results = run_on_env(
        &pack,
        &jobs,
        |j| tasks[j.0],
        a.jobs,
        |e, &(_, init, fault, c)| {
            let r = run_episode_with(
                e,
                backbone.as_ref(),
                cals[c].as_ref(),
                &EpisodeSpec {
                    init,
                    fault,
                    chunk,
                    record_trajectory: false,
                    stop_stalled: None,
                },
            );
            bar.inc(1);
            Ok(r)
        },
    );
    bar.finish_and_clear();
    let results = results?;
    if let Some(path) = &a.out {
        write_jsonl(
            path,
            results.iter().zip(&jobs).map(|(r, (_, _, _, c))| {
                let mut v = serde_json::to_value(r).expect("BUG: results serialise");
                v["calibrator_spec"] = a.calibrators[*c].to_string().into();
                v
            }),
        )?;
    }
    let arms: Vec<String> = a.calibrators.iter().map(ToString::to_string).collect();
    let outcomes: Vec<Outcome> = results
        .iter()
        .zip(&jobs)
        .map(|(r, &(_, _, _, c))| Outcome::of(r, c))
        .collect();
    print!("{}", comparison_markdown(&arms, &faults, &outcomes)?);
    Ok(results)
}
