//! Command-line entry points of the worker crate: `faultgrid env run` (one episode, as a worker
//! runs it), `faultgrid backbone eval` (fault-free success of a backbone over a suite) and
//! `faultgrid backbone train-bc` (demonstrations from `scripted`, then a `bc` checkpoint).

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use clap::{Args, Subcommand};
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, FaultSpec, Suite, TaskId};
use indicatif::{ProgressBar, ProgressStyle};

use crate::bc::{DemoOptions, Demos, TrainOptions, collect_demos, train};
use faultgrid_policy::backbone::{self, Backbone, ChunkConfig};
use faultgrid_policy::bc::{Bc, default_checkpoint_dir};
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::pool::run_on_env;
use faultgrid_policy::registry::{self, BackboneOptions};

/// Options every episode-running command shares.
#[derive(Args, Debug, Clone)]
pub struct RunOptions {
    /// Backbone (policy) to run: `scripted`, `bc` (the default checkpoint), `bc:PATH`,
    /// `openpi:ws://HOST:PORT` (pi0/pi0.5 server) or `openvla-oft:http://HOST:PORT` (OFT's
    /// deploy.py).
    #[arg(long, default_value = "scripted")]
    pub backbone: BackboneSpec,
    /// Calibrator between backbone and robot: `none`, `cik` (oracle constrained IK; lock and
    /// range faults), `jparc` (the default checkpoint, $FAULTGRID_JPARC or
    /// ~/.cache/faultgrid/jparc/default) or `jparc:PATH`.
    #[arg(long, default_value = "none")]
    pub calibrator: CalibratorSpec,
    /// Actions per policy query.
    #[arg(long, default_value_t = 8)]
    pub chunk: usize,
    /// Actions executed before the next query (1..=chunk) [default: 8; remote backbones: their
    /// evaluator's, openpi 5 of each chunk, OFT all 8].
    #[arg(long, alias = "replan")]
    pub replan_steps: Option<usize>,
    /// Remote backbones: seconds to wait for each policy query before the episode becomes an
    /// infrastructure error.
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Remote backbones: the environment variable holding the openpi API key.
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key, e.g. libero_spatial_no_noops.
    #[arg(long)]
    pub unnorm_key: Option<String>,
    /// Scene pack directory [default: $FAULTGRID_PACK, else ~/.cache/faultgrid/pack].
    #[arg(long, env = "FAULTGRID_PACK")]
    pub pack: Option<PathBuf>,
}

impl RunOptions {
    fn check(&self) -> Result<Resolved> {
        let calibrator = registry::calibrator(&self.calibrator)?;
        let options = BackboneOptions {
            timeout_s: self.timeout_s,
            replan_steps: self.replan_steps,
            api_key: registry::api_key(self.api_key_env.as_deref())?,
            unnorm_key: self.unnorm_key.clone(),
        };
        let backbone = registry::backbone(&self.backbone, &options)?;
        let chunk = match backbone.chunk() {
            Some(c) => c,
            None => ChunkConfig::new(self.chunk, self.replan_steps.unwrap_or(8))?,
        };
        Ok((backbone, calibrator, chunk))
    }
}

/// A run's backbone, calibrator and chunking, as the options name them.
type Resolved = (
    Box<dyn backbone::Backbone>,
    Box<dyn Calibrator>,
    ChunkConfig,
);

/// `faultgrid env run`: one episode exactly as a worker runs it.
#[derive(Args, Debug, Clone)]
pub struct EnvRunArgs {
    /// `<suite>/<task index>`, e.g. libero_object/4.
    #[arg(long)]
    pub task: TaskId,
    /// Init state index (0..49).
    #[arg(long, default_value_t = 0)]
    pub init: usize,
    /// Joint fault (none, lock:jK, range:jK:RATIO, friction:jK:SCALE, with @START..END).
    #[arg(long, default_value = "none")]
    pub fault: FaultSpec,
    /// Write the full episode result (metrics, timings, identity) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Include every action, eef position and joint position in --out.
    #[arg(long)]
    pub trajectory: bool,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub run: RunOptions,
}

/// Run one episode; prints `{"success", "steps", "outcome", ...}` on stdout.
pub fn env_run(args: &EnvRunArgs) -> Result<EpisodeResult> {
    let (backbone, calibrator, chunk) = args.run.check()?;
    let pack = ScenePack::open_default(args.run.pack.as_deref())?;
    let mut env = LiberoEnv::new(pack.load_task(args.task)?)?;
    let result = run_episode_with(
        &mut env,
        backbone.as_ref(),
        calibrator.as_ref(),
        &EpisodeSpec {
            init: args.init,
            fault: args.fault,
            chunk,
            record_trajectory: args.trajectory,
        },
    );
    let summary = serde_json::json!({
        "task": result.task,
        "init": result.init,
        "fault": result.fault,
        "backbone": result.backbone.version,
        "calibrator": result.calibrator,
        "success": result.success,
        "steps": result.steps,
        "outcome": result.outcome.name(),
        "error": result.error.as_ref().map(|e| &e.reason),
    });
    println!("{summary}");
    if let Some(path) = &args.out {
        let text = serde_json::to_string_pretty(&result).expect("BUG: results serialise");
        std::fs::write(path, text).map_err(|source| WorkerError::Io {
            path: path.clone(),
            source,
        })?;
    }
    Ok(result)
}

/// `faultgrid backbone …`.
#[derive(Subcommand, Debug, Clone)]
pub enum BackboneCommand {
    /// Fault-free (or faulted) success of a backbone over a suite's tasks: a per-task table.
    ///
    /// Example: faultgrid backbone eval --suite libero_spatial --backbone scripted --episodes 50
    Eval(EvalArgs),
    /// Collect fault-free demonstrations from `scripted` (real episodes, as a worker runs them;
    /// successful ones kept) and train the `bc` policy on them; writes `model.safetensors` and
    /// `config.json`.
    ///
    /// Example: faultgrid backbone train-bc --suites libero_spatial,libero_object --episodes 50
    TrainBc(TrainBcArgs),
}

/// `faultgrid backbone train-bc`.
#[derive(Args, Debug, Clone)]
pub struct TrainBcArgs {
    /// Suites to train on (every exported task of each).
    #[arg(long, value_delimiter = ',', required_unless_present_any = ["tasks", "demos"])]
    pub suites: Vec<Suite>,
    /// Or explicit tasks, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<TaskId>,
    /// Demonstration episodes per task (cycling through --inits; passes after the first are
    /// run with --noise).
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Init states demonstrations start from, `A..B`; the default leaves 0..25 unseen for
    /// evaluation.
    #[arg(long, default_value = "25..50", value_parser = parse_range)]
    pub inits: std::ops::Range<usize>,
    /// Std of the Gaussian noise added to the executed arm actions (not the recorded labels) on
    /// passes after the first over the init states.
    #[arg(long, default_value_t = 0.1)]
    pub noise: f64,
    /// Passes over the training data.
    #[arg(long, default_value_t = 100)]
    pub epochs: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Peak AdamW learning rate (cosine-decayed to 5%).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 1e-4)]
    pub weight_decay: f64,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_value = "256,256,256")]
    pub hidden: Vec<usize>,
    /// Seed of the noise, the initialisation and the minibatch order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Collection threads (each with its own env).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Checkpoint directory [default: $FAULTGRID_BC, else ~/.cache/faultgrid/bc/default].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the demonstrations (JSON) here, to retrain without re-collecting.
    #[arg(long)]
    pub save_demos: Option<PathBuf>,
    /// Train on demonstrations written by --save-demos instead of collecting.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// Scene pack directory [default: $FAULTGRID_PACK, else ~/.cache/faultgrid/pack].
    #[arg(long, env = "FAULTGRID_PACK")]
    pub pack: Option<PathBuf>,
}

pub(crate) fn parse_range(s: &str) -> std::result::Result<std::ops::Range<usize>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}`: expected A..B, e.g. 25..50"))?;
    let num = |x: &str| {
        x.trim()
            .parse::<usize>()
            .map_err(|e| format!("`{s}`: {x:?} is not an init index ({e})"))
    };
    let (a, b) = (num(a)?, num(b)?);
    if a >= b {
        return Err(format!("`{s}`: empty range"));
    }
    Ok(a..b)
}

/// `faultgrid backbone eval`.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Suites to evaluate (every exported task of each).
    #[arg(long, value_delimiter = ',', required_unless_present = "tasks")]
    pub suite: Vec<Suite>,
    /// Or explicit tasks, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<TaskId>,
    /// Episodes per task: init states 0..N.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Fault for every episode.
    #[arg(long, default_value = "none")]
    pub fault: FaultSpec,
    /// Worker threads (each with its own env).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Write every episode result here, one JSON object a line.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the table as Markdown.
    #[arg(long)]
    pub markdown: bool,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub run: RunOptions,
}

/// The tasks of `suites` in the pack, after `tasks`.
pub(crate) fn resolve_tasks(
    pack: &ScenePack,
    suites: &[Suite],
    tasks: &[TaskId],
) -> Result<Vec<TaskId>> {
    let mut out = tasks.to_vec();
    for suite in suites {
        let found: Vec<TaskId> = pack
            .tasks()
            .into_iter()
            .filter(|t| t.suite == *suite)
            .collect();
        if found.is_empty() {
            return Err(WorkerError::NoTasks(suite.as_str().into()));
        }
        out.extend(found);
    }
    Ok(out)
}

pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} (eta {{eta}}) {{msg}}"
        ))
        .expect("BUG: the template is valid"),
    );
    bar
}

/// Collect (or read) demonstrations, train, save; returns the saved backbone.
pub fn train_bc(args: &TrainBcArgs) -> Result<Bc> {
    let out = args.out.clone().unwrap_or_else(default_checkpoint_dir);
    let demos = match &args.demos {
        Some(path) => {
            let text = std::fs::read(path).map_err(|source| WorkerError::Io {
                path: path.clone(),
                source,
            })?;
            serde_json::from_slice::<Demos>(&text).map_err(|e| WorkerError::BcCorrupt {
                path: path.clone(),
                why: e.to_string(),
            })?
        }
        None => {
            let pack = ScenePack::open_default(args.pack.as_deref())?;
            let tasks = resolve_tasks(&pack, &args.suites, &args.tasks)?;
            let opts = DemoOptions {
                tasks,
                inits: args.inits.clone().collect(),
                episodes_per_task: args.episodes,
                noise: args.noise,
                jobs: args.jobs,
                seed: args.seed,
            };
            let expert = registry::backbone(&BackboneSpec::Scripted, &BackboneOptions::default())?;
            let bar = bar(opts.tasks.len() * opts.episodes_per_task, "demo episodes");
            let demos = collect_demos(&pack, expert.as_ref(), &opts, &bar)?;
            bar.finish_and_clear();
            demos
        }
    };
    println!(
        "demonstrations: {} of {} episodes successful, {} samples ({})",
        demos.kept(),
        demos.episodes(),
        demos.samples.len(),
        demos.expert
    );
    for (t, run, kept) in &demos.per_task {
        println!("  {:<18} {kept}/{run}", t.to_string());
    }
    if let Some(path) = &args.save_demos {
        let text = serde_json::to_vec(&demos).expect("BUG: demonstrations serialise");
        std::fs::write(path, text).map_err(|source| WorkerError::Io {
            path: path.clone(),
            source,
        })?;
    }
    let opts = TrainOptions {
        hidden: args.hidden.clone(),
        epochs: args.epochs,
        batch_size: args.batch,
        lr: args.lr,
        weight_decay: args.weight_decay,
        seed: args.seed,
        ..TrainOptions::default()
    };
    let mut suites: Vec<String> = demos
        .tasks
        .iter()
        .map(|t| t.suite.as_str().to_owned())
        .collect();
    suites.dedup();
    let bar = bar(opts.epochs, "epochs");
    let (mut policy, report) = train(&demos, &opts, suites, &bar)?;
    bar.finish_and_clear();
    policy.save(&out)?;
    let bc = Bc::new(policy);
    println!(
        "trained {} epochs: loss {:.4} -> {:.4}{}; saved {} to {}",
        opts.epochs,
        report.initial_loss,
        report
            .epoch_loss
            .last()
            .copied()
            .unwrap_or(report.initial_loss),
        report
            .val_loss
            .last()
            .map_or(String::new(), |v| format!(" (validation {v:.4})")),
        bc.identity().version,
        out.display()
    );
    Ok(bc)
}

/// Write one JSON value a line to `path`.
pub(crate) fn write_jsonl(
    path: &std::path::Path,
    rows: impl Iterator<Item = serde_json::Value>,
) -> Result<()> {
    let io = |source| WorkerError::Io {
        path: path.to_owned(),
        source,
    };
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    for v in rows {
        writeln!(f, "{v}").map_err(io)?;
    }
    f.flush().map_err(io)
}

/// Per-task tally.
#[derive(Debug, Clone, Default)]
pub struct TaskTally {
    /// Episodes run.
    pub episodes: usize,
    /// Successes.
    pub successes: usize,
    /// Infrastructure errors.
    pub infra: usize,
    /// Sum of steps over successful episodes.
    pub success_steps: u64,
}

/// Evaluate and print the table; returns every result in (task, init) order.
pub fn eval(args: &EvalArgs) -> Result<Vec<EpisodeResult>> {
    let (backbone, calibrator, chunk) = args.run.check()?;
    let pack = ScenePack::open_default(args.run.pack.as_deref())?;
    let tasks = resolve_tasks(&pack, &args.suite, &args.tasks)?;
    let jobs: Vec<(TaskId, usize)> = tasks
        .iter()
        .flat_map(|t| (0..args.episodes).map(move |i| (*t, i)))
        .collect();
    let bar = bar(jobs.len(), "episodes");
    let wins = AtomicUsize::new(0);
    let results = run_on_env(
        &pack,
        &jobs,
        |&(t, _)| t,
        args.jobs,
        |e, &(_, init)| {
            let r = run_episode_with(
                e,
                backbone.as_ref(),
                calibrator.as_ref(),
                &EpisodeSpec {
                    init,
                    fault: args.fault,
                    chunk,
                    record_trajectory: false,
                },
            );
            if r.success {
                wins.fetch_add(1, Ordering::Relaxed);
            }
            bar.inc(1);
            let done = bar.position() as usize;
            bar.set_message(format!(
                "{:.1}% success",
                100.0 * wins.load(Ordering::Relaxed) as f64 / done as f64
            ));
            Ok(r)
        },
    );
    bar.finish_and_clear();
    let results = results?;
    if let Some(path) = &args.out {
        write_jsonl(
            path,
            results
                .iter()
                .map(|r| serde_json::to_value(r).expect("BUG: results serialise")),
        )?;
    }
    print_table(&results, &pack, args.markdown);
    Ok(results)
}

fn print_table(results: &[EpisodeResult], pack: &ScenePack, markdown: bool) {
    let mut tasks: Vec<(String, TaskTally)> = Vec::new();
    for r in results {
        if tasks.last().is_none_or(|(t, _)| *t != r.task) {
            tasks.push((r.task.clone(), TaskTally::default()));
        }
        let t = &mut tasks.last_mut().expect("BUG: pushed above").1;
        t.episodes += 1;
        if r.success {
            t.successes += 1;
            t.success_steps += u64::from(r.steps);
        }
        if r.outcome.is_infra_error() {
            t.infra += 1;
        }
    }
    let language = |t: &str| {
        pack.manifest()
            .tasks
            .get(t)
            .map_or(String::new(), |m| m.language.clone())
    };
    let rate = |t: &TaskTally| 100.0 * t.successes as f64 / t.episodes.max(1) as f64;
    let mean = |t: &TaskTally| t.success_steps as f64 / t.successes.max(1) as f64;
    if markdown {
        println!("| task | success | rate | mean steps (successes) | infra errors | instruction |");
        println!("|---|---|---|---|---|---|");
    } else {
        println!(
            "{:<18} {:>9} {:>7} {:>11} {:>6}  instruction",
            "task", "success", "rate", "mean steps", "infra"
        );
    }
    let mut suites: std::collections::BTreeMap<String, TaskTally> = Default::default();
    for (task, t) in &tasks {
        let suite = task.split('/').next().unwrap_or_default().to_owned();
        let s = suites.entry(suite).or_default();
        s.episodes += t.episodes;
        s.successes += t.successes;
        s.infra += t.infra;
        s.success_steps += t.success_steps;
        let line = [
            task.clone(),
            format!("{}/{}", t.successes, t.episodes),
            format!("{:.0}%", rate(t)),
            format!("{:.0}", mean(t)),
            t.infra.to_string(),
            language(task),
        ];
        if markdown {
            println!("| {} |", line.join(" | "));
        } else {
            println!(
                "{:<18} {:>9} {:>7} {:>11} {:>6}  {}",
                line[0], line[1], line[2], line[3], line[4], line[5]
            );
        }
    }
    for (suite, s) in &suites {
        let line = [
            format!("**{suite}**"),
            format!("{}/{}", s.successes, s.episodes),
            format!("{:.1}%", rate(s)),
            format!("{:.0}", mean(s)),
            s.infra.to_string(),
            String::new(),
        ];
        if markdown {
            println!("| {} |", line.join(" | "));
        } else {
            println!(
                "{:<18} {:>9} {:>7} {:>11} {:>6}",
                suite, line[1], line[2], line[3], line[4]
            );
        }
    }
}
