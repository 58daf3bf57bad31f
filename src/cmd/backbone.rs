//! `faultgrid backbone …`: evaluate the built-in backbones, train `bc`.

use std::ops::Range;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use faultgrid_research::eval::{EvalOptions, eval};
use faultgrid_research::train_bc::{TrainBcOptions, train_bc};
use faultgrid_schemas::{FaultSpec, Suite};

use super::{JobsArgs, PackArgs, RunArgs, TaskArgs, parse_range};

/// `faultgrid backbone …`.
#[derive(Subcommand, Debug, Clone)]
pub enum BackboneCommand {
    /// Fault-free (or faulted) success of a backbone over a suite's tasks: a per-task table.
    ///
    /// Example: faultgrid backbone eval --suites libero_spatial --backbone scripted --episodes 50
    Eval(EvalArgs),
    /// Collect fault-free demonstrations from `scripted` (real episodes, as a worker runs them;
    /// successful ones kept) and train the `bc` policy on them; writes `model.safetensors` and
    /// `config.json`.
    ///
    /// Example: faultgrid backbone train-bc --suites libero_spatial,libero_object --episodes 50
    TrainBc(TrainBcArgs),
}

/// `backbone eval`.
#[derive(Args, Debug, Clone)]
#[command(
    mut_arg("suites", |a| a.required_unless_present("tasks")),
    mut_arg("jobs", |a| a.default_value("1"))
)]
pub struct EvalArgs {
    #[command(flatten)]
    tasks: TaskArgs,
    /// Episodes per task: init states 0..N.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Fault for every episode.
    #[arg(long, default_value = "none")]
    fault: FaultSpec,
    /// End an episode as a task failure once it has stalled: `w<steps>-r<mm>mm`, e.g. w60-r10mm
    /// (60 control steps with the grip site within 10 mm, the hand and fingers still, no goal
    /// atom changing). Off by default: failing episodes run to the budget, as LIBERO's
    /// evaluators run them. docs/BENCH.md has each rule's measured false-stop rate.
    #[arg(long, value_name = "RULE")]
    stop_stalled: Option<faultgrid_schemas::stall::StallRule>,
    #[command(flatten)]
    jobs: JobsArgs,
    /// Write every episode result here, one JSON object a line.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the table as Markdown.
    #[arg(long)]
    markdown: bool,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    pack: PackArgs,
}

impl From<EvalArgs> for EvalOptions {
    fn from(a: EvalArgs) -> Self {
        EvalOptions {
            tasks: a.tasks.into(),
            episodes: a.episodes,
            fault: a.fault,
            stop_stalled: a.stop_stalled,
            jobs: a.jobs.jobs,
            out: a.out,
            markdown: a.markdown,
            run: a.run.into(),
            pack: a.pack.pack,
        }
    }
}

/// `backbone train-bc`.
#[derive(Args, Debug, Clone)]
#[command(mut_arg("suites", |a| a.required_unless_present_any(["tasks", "demos"])))]
pub struct TrainBcArgs {
    #[command(flatten)]
    tasks: TaskArgs,
    /// Demonstration episodes per task (cycling through --inits; passes after the first are
    /// run with --noise).
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Init states demonstrations start from, `A..B`; the default leaves 0..25 unseen for
    /// evaluation.
    #[arg(long, default_value = "25..50", value_parser = parse_range)]
    inits: Range<usize>,
    /// Std of the Gaussian noise added to the executed arm actions (not the recorded labels) on
    /// passes after the first over the init states.
    #[arg(long, default_value_t = 0.1)]
    noise: f64,
    /// Passes over the training data.
    #[arg(long, default_value_t = 100)]
    epochs: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Peak AdamW learning rate (cosine-decayed to 5%).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    weight_decay: f64,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_value = "256,256,256")]
    hidden: Vec<usize>,
    /// Seed of the noise, the initialisation and the minibatch order.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    jobs: JobsArgs,
    /// Checkpoint directory [default: $FAULTGRID_BC, else ~/.cache/faultgrid/bc/default].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write the demonstrations (JSON) here, to retrain without re-collecting.
    #[arg(long)]
    save_demos: Option<PathBuf>,
    /// Train on demonstrations written by --save-demos instead of collecting.
    #[arg(long)]
    demos: Option<PathBuf>,
    /// DAgger rounds after the first training (beyond plain cloning): each runs the
    /// demonstration episodes again, driven by the `bc` trained so far, labels every step with
    /// what the expert would do from there, keeps them all and retrains on everything. Each
    /// round's driver is saved beside the checkpoint as OUT-round0, OUT-round1, ...; with
    /// --save-demos, the rounds are saved with the demonstrations once they are done.
    #[arg(long, default_value_t = 0)]
    dagger_rounds: usize,
    /// Drive only these suites' tasks in the DAgger rounds (comma-separated) [default: every
    /// task of the demonstrations]: where the expert labels states it would not reach itself
    /// worse than the clone already does (libero_goal/3 and /5, where `bc` beats `scripted`),
    /// a round there costs more than it teaches (worker/BC.md).
    #[arg(long, value_delimiter = ',', requires = "dagger_rounds")]
    dagger_suites: Option<Vec<Suite>>,
    #[command(flatten)]
    pack: PackArgs,
}

impl From<TrainBcArgs> for TrainBcOptions {
    fn from(a: TrainBcArgs) -> Self {
        TrainBcOptions {
            tasks: a.tasks.into(),
            episodes: a.episodes,
            inits: a.inits,
            noise: a.noise,
            epochs: a.epochs,
            batch: a.batch,
            lr: a.lr,
            weight_decay: a.weight_decay,
            hidden: a.hidden,
            seed: a.seed,
            jobs: a.jobs.jobs,
            out: a.out,
            save_demos: a.save_demos,
            demos: a.demos,
            dagger_rounds: a.dagger_rounds,
            dagger_suites: a.dagger_suites,
            pack: a.pack.pack,
        }
    }
}

/// Runs a `backbone` command.
pub fn run(cmd: BackboneCommand) -> anyhow::Result<()> {
    match cmd {
        BackboneCommand::Eval(a) => eval(&a.into()).map(drop)?,
        BackboneCommand::TrainBc(a) => train_bc(&a.into()).map(drop)?,
    }
    Ok(())
}
