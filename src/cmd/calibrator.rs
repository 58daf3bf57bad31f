//! `faultgrid calibrator …`: J-PARC's pipeline (collect, train-encoder, train), the calibrator
//! comparison (eval) and the encoder's embedding figure (embed).

use std::ops::Range;
use std::path::PathBuf;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Args, Subcommand};
use faultgrid_policy::calibrator::jparc::teacher::TAU_DEMO;
use faultgrid_research::calibrator_cmds::{
    CollectCmdOptions, EmbedCmdOptions, EvalCmdOptions, FitCmdOptions, Grid, Preset, SweepSource,
    TrainCmdOptions, TrainEncoderCmdOptions, collect_cmd, embed_cmd, eval_cmd, train_cmd,
    train_encoder_cmd,
};
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, FaultSpec, TeacherRule};

use super::{JobsArgs, PackArgs, TaskArgs, parse_range};

/// `faultgrid calibrator …`: J-PARC's pipeline and the calibrator comparison.
#[derive(Subcommand, Debug, Clone)]
pub enum CalibratorCommand {
    /// Collect J-PARC training data: per task and init state a fault-free reference rollout of
    /// the backbone, then per training joint a locked-joint rollout driven by the thresholded
    /// teacher (τ = 0.02 m). Writes dataset.json + rows.safetensors.
    ///
    /// Example: faultgrid calibrator collect --suites libero_spatial --backbone bc --inits 25..45 --out data/spatial
    Collect(CollectArgs),
    /// Train the regime encoder g_ψ (MLP + GRU over joint-displacement windows; BCE on
    /// faulted-or-not + CE on which joint) and fit the input normalisation.
    ///
    /// Example: faultgrid calibrator train-encoder --data data/spatial --out ckpt/spatial-encoder
    TrainEncoder(TrainEncoderArgs),
    /// Train the residual calibrator f_θ (transformer over state, history, action and regime
    /// tokens) on the successful teacher rollouts, g_ψ frozen; writes a deployable checkpoint
    /// (`--calibrator jparc:DIR`).
    ///
    /// Example: faultgrid calibrator train --data data/spatial --encoder ckpt/spatial-encoder --preset cpu --out ckpt/spatial
    Train(TrainArgs),
    /// Compare calibrators on a backbone over a fault grid: success per (fault, calibrator),
    /// base vs CIK vs J-PARC side by side.
    ///
    /// Example: faultgrid calibrator eval --suites libero_spatial --backbone bc --inits 0..10 --calibrators none,cik,jparc:ckpt/spatial --grid study
    Eval(CalEvalArgs),
    /// Compare runs already made: read the --out files of `calibrator eval` or `backbone eval`
    /// (one JSON result a line) and print the table `calibrator eval` prints, across them.
    /// Columns are the arms (calibrator, or backbone for `backbone eval` files) in the order
    /// they first appear; the first is the base. Below the success table (Wilson 95% intervals,
    /// each fault family's average over its joints), every other arm is paired against the
    /// base on the same episodes (task, init state, fault): the change in points, the
    /// discordant pairs, and the exact McNemar p. An episode given twice for one arm is refused.
    ///
    /// Example: faultgrid calibrator compare none.jsonl jparc.jsonl jparc-gated.jsonl
    Compare(CompareArgs),
    /// Show what the regime encoder sees: its latents at every chunk boundary of rollouts under
    /// each fault (no calibrator), projected onto their first two principal components and
    /// coloured by faulted joint, one panel per fault kind. Writes the figure (.svg or .png)
    /// and, with --points, every projected latent as JSON.
    ///
    /// Example: faultgrid calibrator embed --checkpoint ckpt/spatial --suites libero_spatial --inits 0..3 --out embedding.svg
    Embed(EmbedArgs),
    /// What a collected dataset asks the residual to learn, from its rows alone (nothing is run):
    /// per locked joint, for all locks and for the fault-free references, the share of steps
    /// with a non-zero teacher target, its mean size against the base action's, the share of
    /// corrected actions at the ±1 clip, and the grip site's distance to the reference waypoint
    /// (median / p90: how much of the tube's "deviation" is lag). With --encoder, also what the
    /// regime encoder says on every window (fault probability moving and still, the locked
    /// joint named).
    ///
    /// Example: faultgrid calibrator diagnose --data data/spatial --encoder ckpt/spatial
    Diagnose(DiagnoseArgs),
    /// Copy a trained checkpoint with deployment switches beyond the paper set, leaving the
    /// weights byte for byte: `--gate P` adds the residual only at chunks where the encoder's
    /// fault probability (its BCE head) is at least P, so the healthy robot runs the base
    /// policy untouched; `--scale S` multiplies the residual by S. A switch not given keeps the
    /// source checkpoint's. The copy is a new checkpoint (its own hash, so its cells are its
    /// own); the paper's J-PARC is the ungated, unscaled original.
    ///
    /// Example: faultgrid calibrator configure --checkpoint ckpt/spatial --gate 0.9 --out ckpt/spatial-gated
    Configure(ConfigureArgs),
}

/// `calibrator configure`.
#[derive(Args, Debug, Clone)]
pub struct ConfigureArgs {
    /// The trained J-PARC checkpoint (from `calibrator train`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Fault-probability threshold in [0, 1], or `none` for the paper's always-on residual
    /// [default: the source checkpoint's].
    #[arg(long, value_parser = parse_gate, required_unless_present = "scale")]
    gate: Option<Gate>,
    /// Multiply the residual by this (after the gate, before the ±1 clip); 1 is the paper's
    /// [default: the source checkpoint's].
    #[arg(long)]
    scale: Option<f64>,
    /// Where the configured copy goes (created).
    #[arg(long)]
    out: PathBuf,
}

/// A `--gate` value: a threshold, or none.
#[derive(Debug, Clone, Copy)]
struct Gate(Option<f64>);

fn parse_gate(s: &str) -> Result<Gate, String> {
    if s == "none" {
        return Ok(Gate(None));
    }
    s.parse::<f64>()
        .map(|g| Gate(Some(g)))
        .map_err(|_| format!("`{s}`: expected a probability such as 0.9, or `none`"))
}

/// `calibrator compare`.
#[derive(Args, Debug, Clone)]
pub struct CompareArgs {
    /// Result files (`--out` of `calibrator eval` or `backbone eval`); the first arm met is the
    /// base.
    #[arg(required = true)]
    results: Vec<PathBuf>,
}

/// `calibrator diagnose`.
#[derive(Args, Debug, Clone)]
pub struct DiagnoseArgs {
    /// A dataset directory (from `calibrator collect`).
    #[arg(long)]
    data: PathBuf,
    /// Also run this encoder (a J-PARC or encoder-only checkpoint) over every window of the
    /// dataset and report, per group, how often it says "faulted" where the arm moves and
    /// where it stands still, and how often it names the locked joint. On a dataset collected
    /// from init states the encoder did not train on, that is its held-out recall.
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// The deployment gate the encoder's figures are read against [default: the checkpoint's
    /// gate, else 0.9].
    #[arg(long, requires = "encoder")]
    gate: Option<f64>,
    /// Print one JSON object per group instead of the Markdown table.
    #[arg(long)]
    json: bool,
}

/// `calibrator collect`.
#[derive(Args, Debug, Clone)]
#[command(mut_arg("suites", |a| a.required_unless_present_any(["tasks", "from_sweep"])))]
pub struct CollectArgs {
    #[command(flatten)]
    tasks: TaskArgs,
    /// Backbone whose base actions are calibrated (`bc`, `scripted`, `bc:PATH`, a remote one).
    #[arg(long, default_value = "bc")]
    backbone: BackboneSpec,
    /// Init states, `A..B` (keep evaluation init states out of it).
    #[arg(long, default_value = "25..50", value_parser = parse_range)]
    inits: Range<usize>,
    /// Locked joints [default: the study's training joints 0,2,4,5,6].
    #[arg(long, value_delimiter = ',')]
    joints: Vec<u8>,
    /// Demonstration tube radius τ_demo (m).
    #[arg(long, default_value_t = TAU_DEMO)]
    tau: f64,
    /// The teacher's rule: `paper` (the study's Eq. 4, redirecting with α toward waypoint
    /// i+1), or options beyond it joined by `,`: `speed` (redirect at the base action's speed
    /// instead of α, which saturates the clip) and `window=N` (compare with the nearest of the
    /// waypoints i+1−N ..= i+1+N, so running behind the reference is not a deviation). The rule
    /// goes into dataset.json and the checkpoints trained on it. A sweep names it as
    /// `jparc-teacher:RULE`.
    #[arg(long, default_value = "paper", conflicts_with = "from_sweep")]
    teacher: TeacherRule,
    /// A DAgger round (beyond the study): after each successful teacher rollout, roll out this
    /// calibrator (e.g. `jparc:ckpt-g`, trained on an earlier collection) from the same init
    /// state under the same lock, and label every step with what the teacher would have done
    /// there. `calibrator train` on the result trains on the teacher's rollouts and these
    /// (`r* = a_teacher − a_base` at the states the calibrator reached); the round is recorded in
    /// dataset.json and the checkpoint.
    #[arg(long, conflicts_with = "from_sweep")]
    drive: Option<CalibratorSpec>,
    #[command(flatten)]
    jobs: JobsArgs,
    /// Dataset directory.
    #[arg(long)]
    out: PathBuf,
    /// Instead of running the rollouts here, assemble the dataset from a finished sweep whose
    /// calibrator is `jparc-teacher` (its workers ran them, anywhere): the sweep id.
    #[arg(long, requires = "api")]
    from_sweep: Option<i64>,
    /// The orchestrator holding --from-sweep, e.g. http://127.0.0.1:8080.
    #[arg(long, env = "FAULTGRID_API")]
    api: Option<String>,
    #[command(flatten)]
    pack: PackArgs,
}

impl From<CollectArgs> for CollectCmdOptions {
    fn from(a: CollectArgs) -> Self {
        let from_sweep = a.from_sweep.map(|id| SweepSource {
            api: a.api.expect("BUG: clap requires --api with --from-sweep"),
            id,
        });
        CollectCmdOptions {
            tasks: a.tasks.into(),
            backbone: a.backbone,
            inits: a.inits,
            joints: a.joints,
            tau: a.tau,
            teacher: a.teacher,
            drive: a.drive,
            jobs: a.jobs.jobs,
            out: a.out,
            from_sweep,
            pack: a.pack.pack,
        }
    }
}

/// `--preset`: the library's presets, listed with what each is.
fn preset_parser() -> impl TypedValueParser<Value = Preset> {
    PossibleValuesParser::new(
        Preset::ALL.map(|p| PossibleValue::new(p.as_str()).help(p.description())),
    )
    .map(|s| s.parse().expect("BUG: clap checked it is a preset"))
}

/// `--grid`: the library's named grids, listed with what each holds.
fn grid_parser() -> impl TypedValueParser<Value = Grid> {
    PossibleValuesParser::new(
        Grid::ALL.map(|g| PossibleValue::new(g.as_str()).help(g.description())),
    )
    .map(|s| s.parse().expect("BUG: clap checked it is a grid"))
}

/// Options both training stages share.
#[derive(Args, Debug, Clone)]
pub struct FitArgs {
    /// Passes over the data [default: encoder 100 (paper) / 20 (cpu); calibrator 40 / 40].
    #[arg(long)]
    epochs: Option<usize>,
    /// Minibatch size [default: encoder 128; calibrator 16 (paper) / 64 (cpu)].
    #[arg(long)]
    batch: Option<usize>,
    /// Peak AdamW learning rate (cosine-decayed to 5%).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    weight_decay: f64,
    /// Seed of the initialisation and the minibatch order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model size: the paper's, or the smaller `cpu` preset for CPU-only training (the
    /// transformer at d 64, 2 layers; ≈ 12× fewer multiply-adds; worker/JPARC.md).
    #[arg(long, value_parser = preset_parser(), default_value = "paper")]
    preset: Preset,
}

impl From<FitArgs> for FitCmdOptions {
    fn from(a: FitArgs) -> Self {
        FitCmdOptions {
            epochs: a.epochs,
            batch: a.batch,
            lr: a.lr,
            weight_decay: a.weight_decay,
            seed: a.seed,
            preset: a.preset,
        }
    }
}

/// `calibrator train-encoder`.
#[derive(Args, Debug, Clone)]
pub struct TrainEncoderArgs {
    /// Dataset directory from `collect`.
    #[arg(long)]
    data: PathBuf,
    /// Use every N-th step of each rollout as a window.
    #[arg(long, default_value_t = 2)]
    stride: usize,
    /// Encoder checkpoint directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    fit: FitArgs,
}

impl From<TrainEncoderArgs> for TrainEncoderCmdOptions {
    fn from(a: TrainEncoderArgs) -> Self {
        TrainEncoderCmdOptions {
            data: a.data,
            stride: a.stride,
            out: a.out,
            fit: a.fit.into(),
        }
    }
}

/// `calibrator train`.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// Dataset directory from `collect`; repeat it to train on several together (a DAgger
    /// round's beside the collection it followed: rollouts both hold are taken once).
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Encoder checkpoint from `train-encoder` (frozen).
    #[arg(long)]
    encoder: PathBuf,
    /// Also train on the successful fault-free reference rollouts (zero targets). The study
    /// trains on locked-joint rollouts only.
    #[arg(long)]
    with_fault_free: bool,
    /// Ablation: leave the regime token out.
    #[arg(long)]
    no_regime: bool,
    /// Ablation: leave the history tokens out.
    #[arg(long)]
    no_history: bool,
    /// Checkpoint directory [default: $FAULTGRID_JPARC, else ~/.cache/faultgrid/jparc/default].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Train on these suites' rollouts of the dataset only (comma-separated), e.g. to compare
    /// teachers on one suite of a larger collection.
    #[arg(long, value_delimiter = ',')]
    only_suites: Vec<faultgrid_schemas::Suite>,
    /// Of a DAgger round's driven rollouts (`collect --drive`), train only on the steps whose grip
    /// site is within this distance (m) of the teacher's waypoint: farther off, the teacher's
    /// label is a saturated pull toward a waypoint the calibrator has left behind (worker/JPARC.md,
    /// "A DAgger round"). Recorded in the checkpoint. Default: every driven step.
    #[arg(long)]
    driven_within: Option<f64>,
    #[command(flatten)]
    fit: FitArgs,
}

impl From<TrainArgs> for TrainCmdOptions {
    fn from(a: TrainArgs) -> Self {
        TrainCmdOptions {
            data: a.data,
            encoder: a.encoder,
            with_fault_free: a.with_fault_free,
            no_regime: a.no_regime,
            no_history: a.no_history,
            out: a.out,
            only_suites: a.only_suites,
            driven_within: a.driven_within,
            fit: a.fit.into(),
        }
    }
}

/// `calibrator eval`.
#[derive(Args, Debug, Clone)]
#[command(mut_arg("suites", |a| a.required_unless_present("tasks")))]
pub struct CalEvalArgs {
    #[command(flatten)]
    tasks: TaskArgs,
    /// Backbone.
    #[arg(long, default_value = "bc")]
    backbone: BackboneSpec,
    /// Calibrators, comma-separated: none, cik, jparc, jparc:PATH.
    #[arg(long, value_delimiter = ',', default_value = "none,cik,jparc")]
    calibrators: Vec<CalibratorSpec>,
    /// Init states, `A..B`.
    #[arg(long, default_value = "0..10", value_parser = parse_range)]
    inits: Range<usize>,
    /// Fault grid (or give --faults).
    #[arg(long, value_parser = grid_parser(), default_value = "study")]
    grid: Grid,
    /// Explicit faults instead of --grid, comma-separated (lock:j0,friction:j2:300,...).
    #[arg(long, value_delimiter = ',')]
    faults: Vec<FaultSpec>,
    /// Joints of the grid [default: 0,2,4,5,6].
    #[arg(long, value_delimiter = ',')]
    joints: Vec<u8>,
    #[command(flatten)]
    jobs: JobsArgs,
    /// Write every episode result here, one JSON object a line.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    pack: PackArgs,
}

impl From<CalEvalArgs> for EvalCmdOptions {
    fn from(a: CalEvalArgs) -> Self {
        EvalCmdOptions {
            tasks: a.tasks.into(),
            backbone: a.backbone,
            calibrators: a.calibrators,
            inits: a.inits,
            grid: a.grid,
            faults: a.faults,
            joints: a.joints,
            jobs: a.jobs.jobs,
            out: a.out,
            pack: a.pack.pack,
        }
    }
}

/// `calibrator embed`.
#[derive(Args, Debug, Clone)]
#[command(mut_arg("suites", |a| a.required_unless_present_any(["tasks", "replot"])))]
pub struct EmbedArgs {
    /// A J-PARC checkpoint (from `train`) or an encoder checkpoint (from `train-encoder`).
    #[arg(long, required_unless_present = "replot")]
    checkpoint: Option<PathBuf>,
    #[command(flatten)]
    tasks: TaskArgs,
    /// Backbone driving the rollouts.
    #[arg(long, default_value = "bc")]
    backbone: BackboneSpec,
    /// Init states, `A..B`.
    #[arg(long, default_value = "0..3", value_parser = parse_range)]
    inits: Range<usize>,
    /// Faulted joints [default: 0..=6, all seven: the encoder was trained on locks of
    /// 0,2,4,5,6, so j1 and j3 show what it makes of joints it never saw].
    #[arg(long, value_delimiter = ',')]
    joints: Vec<u8>,
    /// Friction scale of the friction panel (0: no friction panel).
    #[arg(long, default_value_t = 300.0)]
    friction: f64,
    /// Explicit faults instead of none + lock + friction on each of --joints.
    #[arg(long, value_delimiter = ',')]
    faults: Vec<FaultSpec>,
    #[command(flatten)]
    jobs: JobsArgs,
    /// The figure: FILE.svg or FILE.png (the binary draws it; see `faultgrid calibrator embed`).
    #[arg(long)]
    out: PathBuf,
    /// Also write every projected latent here (JSON, `schemas/json/embedding_report.json`).
    #[arg(long)]
    points: Option<PathBuf>,
    /// Redraw the figure from an earlier run's --points file instead of running rollouts.
    #[arg(long, conflicts_with_all = ["checkpoint", "points"])]
    replot: Option<PathBuf>,
    #[command(flatten)]
    pack: PackArgs,
}

impl EmbedArgs {
    /// The computation's options; the figure's path stays with the binary, which draws it.
    fn options(&self) -> EmbedCmdOptions {
        EmbedCmdOptions {
            checkpoint: self.checkpoint.clone(),
            tasks: self.tasks.clone().into(),
            backbone: self.backbone.clone(),
            inits: self.inits.clone(),
            joints: self.joints.clone(),
            friction: self.friction,
            faults: self.faults.clone(),
            jobs: self.jobs.jobs,
            points: self.points.clone(),
            replot: self.replot.clone(),
            pack: self.pack.pack.clone(),
        }
    }
}

/// Runs a `calibrator` command.
pub fn run(cmd: CalibratorCommand) -> anyhow::Result<()> {
    match cmd {
        CalibratorCommand::Collect(a) => collect_cmd(&a.into())?,
        CalibratorCommand::TrainEncoder(a) => train_encoder_cmd(&a.into())?,
        CalibratorCommand::Train(a) => train_cmd(&a.into())?,
        CalibratorCommand::Eval(a) => eval_cmd(&a.into()).map(drop)?,
        CalibratorCommand::Compare(a) => {
            print!(
                "{}",
                faultgrid_research::compare::compare_files(&a.results)?
            );
        }
        CalibratorCommand::Embed(a) => embed(&a)?,
        CalibratorCommand::Diagnose(a) => diagnose(&a)?,
        CalibratorCommand::Configure(a) => {
            use faultgrid_policy::calibrator::jparc::model::JparcModel;
            let mut set = JparcModel::load(&a.checkpoint)?.config.deployment();
            if let Some(g) = a.gate {
                set.gate = g.0;
            }
            if let Some(s) = a.scale {
                set.scale = Some(s);
            }
            let hash = JparcModel::configure(&a.checkpoint, &a.out, set)?;
            println!(
                "{}: jparc checkpoint {} (gate {}, residual scale {})",
                a.out.display(),
                &hash[..16],
                set.gate.map_or("none".to_owned(), |g| g.to_string()),
                set.scale.unwrap_or(1.0)
            );
        }
    }
    Ok(())
}

fn diagnose(a: &DiagnoseArgs) -> anyhow::Result<()> {
    use faultgrid_research::jparc::diagnose;
    let ds = faultgrid_research::jparc::data::Dataset::load(&a.data)?;
    let stats = diagnose::target_stats(&ds);
    let recall = match &a.encoder {
        None => None,
        Some(dir) => {
            let model = faultgrid_policy::calibrator::jparc::model::JparcModel::load(dir)?;
            let gate = a.gate.or(model.config.gate).unwrap_or(0.9);
            Some((
                dir,
                model.hash.clone(),
                gate,
                diagnose::encoder_recall(&ds, &model, gate)?,
            ))
        }
    };
    if a.json {
        for t in &stats {
            println!("{}", serde_json::to_string(t)?);
        }
        for t in recall.iter().flat_map(|r| &r.3) {
            println!("{}", serde_json::to_string(t)?);
        }
    } else {
        println!(
            "dataset {} (backbone {}, τ = {} m)\n",
            a.data.display(),
            ds.meta.backbone,
            ds.meta.tau
        );
        print!("{}", diagnose::markdown(&stats));
        if let Some((dir, hash, gate, r)) = &recall {
            println!(
                "\nencoder {} ({}), on every window; still: no joint moved over {} rad in a step\n",
                dir.display(),
                &hash[..16.min(hash.len())],
                diagnose::STILL
            );
            print!("{}", diagnose::recall_markdown(r, *gate));
        }
    }
    Ok(())
}

/// `calibrator embed`: the research crate computes the projected latents, the figure crate
/// draws them; this joins the two so that research needs no figure code.
fn embed(a: &EmbedArgs) -> anyhow::Result<()> {
    use faultgrid_plot as plot;
    let format = plot::Format::of_path(&a.out)?;
    let report = embed_cmd(&a.options())?;
    let svg = plot::embedding(&report)?;
    let bytes = match format {
        plot::Format::Svg => svg.into_bytes(),
        plot::Format::Png => plot::to_png(&svg)?,
    };
    std::fs::write(&a.out, &bytes)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", a.out.display()))?;
    println!(
        "wrote {} ({} latents of {} rollouts; PC1 {:.0}%, PC2 {:.0}% of variance)",
        a.out.display(),
        report.points.len(),
        report
            .points
            .iter()
            .map(|p| (&p.task, p.init, &p.fault))
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        report.explained[0] * 100.0,
        report.explained[1] * 100.0
    );
    Ok(())
}
