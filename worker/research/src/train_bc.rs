//! `faultgrid backbone train-bc`: fault-free demonstrations from `scripted` (real episodes, as a
//! worker runs them; successful ones kept), then the `bc` policy trained on them and saved.

use std::ops::Range;
use std::path::PathBuf;

use faultgrid_env::ScenePack;
use faultgrid_schemas::{BackboneSpec, Suite};

use crate::bc::{DemoOptions, Demos, TrainOptions, collect_demos, train};
use crate::options::{TaskSelection, bar};
use faultgrid_policy::backbone::Backbone;
use faultgrid_policy::bc::{Bc, default_checkpoint_dir};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::registry::{self, BackboneOptions};

/// Where the demonstrations come from, how `bc` trains, and where it is saved.
#[derive(Debug, Clone)]
pub struct TrainBcOptions {
    /// The tasks to demonstrate (ignored with `demos`).
    pub tasks: TaskSelection,
    /// Demonstration episodes per task, cycling through `inits`; passes after the first are
    /// run with `noise`.
    pub episodes: usize,
    /// Init states demonstrations start from.
    pub inits: Range<usize>,
    /// Std of the Gaussian noise on the executed (not the recorded) arm actions of passes after
    /// the first.
    pub noise: f64,
    /// Passes over the training data.
    pub epochs: usize,
    /// Minibatch size.
    pub batch: usize,
    /// Peak AdamW learning rate (cosine-decayed to 5%).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Seed of the noise, the initialisation and the minibatch order.
    pub seed: u64,
    /// Collection threads, each with its own env.
    pub jobs: usize,
    /// Checkpoint directory; `None`: `$FAULTGRID_BC`, else `~/.cache/faultgrid/bc/default`.
    pub out: Option<PathBuf>,
    /// Also write the demonstrations (JSON) here.
    pub save_demos: Option<PathBuf>,
    /// Train on demonstrations written by `save_demos` instead of collecting.
    pub demos: Option<PathBuf>,
    /// DAgger rounds after the first training: each runs the episodes of the demonstrations
    /// (tasks, init states, noise) driven by the `bc` trained so far, labels them with the
    /// expert, adds them all and trains again from scratch. Round `k`'s driver is saved beside
    /// the checkpoint as `OUT-round{k}`.
    pub dagger_rounds: usize,
    /// Drive only these suites' tasks in the rounds (`None`: every task of the demonstrations).
    pub dagger_suites: Option<Vec<Suite>>,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
}

/// Where round `k`'s driver is saved: `OUT-round{k}` beside `out`.
pub fn round_dir(out: &std::path::Path, k: usize) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(format!("-round{k}"));
    out.with_file_name(name)
}

/// Collect (or read) demonstrations, train, save; returns the saved backbone.
pub fn train_bc(opts: &TrainBcOptions) -> Result<Bc> {
    let out = opts.out.clone().unwrap_or_else(default_checkpoint_dir);
    let demos = match &opts.demos {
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
            let pack = ScenePack::open_default(opts.pack.as_deref())?;
            let tasks = opts.tasks.resolve(&pack)?;
            let demo = DemoOptions {
                tasks,
                inits: opts.inits.clone().collect(),
                episodes_per_task: opts.episodes,
                noise: opts.noise,
                jobs: opts.jobs,
                seed: opts.seed,
                only: None,
            };
            let expert = registry::backbone(&BackboneSpec::Scripted, &BackboneOptions::default())?;
            let bar = bar(demo.tasks.len() * demo.episodes_per_task, "demo episodes");
            let demos = collect_demos(&pack, expert.as_ref(), None, &demo, &bar)?;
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
    if let Some(path) = &opts.save_demos {
        let text = serde_json::to_vec(&demos).expect("BUG: demonstrations serialise");
        crate::options::write_file(path, text)?;
    }
    let fit = TrainOptions {
        hidden: opts.hidden.clone(),
        epochs: opts.epochs,
        batch_size: opts.batch,
        lr: opts.lr,
        weight_decay: opts.weight_decay,
        seed: opts.seed,
        ..TrainOptions::default()
    };
    let mut suites: Vec<String> = demos
        .tasks
        .iter()
        .map(|t| t.suite.as_str().to_owned())
        .collect();
    suites.dedup();
    let fit_bar = || bar(fit.epochs, "epochs");
    let mut demos = demos;
    let b = fit_bar();
    let (mut policy, mut report) = train(&demos, &fit, suites.clone(), &b)?;
    b.finish_and_clear();
    if opts.dagger_rounds > 0 {
        let pack = ScenePack::open_default(opts.pack.as_deref())?;
        let expert = registry::backbone(&BackboneSpec::Scripted, &BackboneOptions::default())?;
        let demo = DemoOptions {
            tasks: demos.tasks.clone(),
            inits: demos.inits.clone(),
            episodes_per_task: demos.episodes_per_task,
            noise: demos.noise,
            jobs: opts.jobs,
            seed: demos.seed,
            only: opts.dagger_suites.as_ref().map(|suites| {
                demos
                    .tasks
                    .iter()
                    .filter(|t| suites.contains(&t.suite))
                    .copied()
                    .collect()
            }),
        };
        for k in 0..opts.dagger_rounds {
            let dir = round_dir(&out, k);
            policy.save(&dir)?;
            let driver = Bc::new(policy);
            let driven_tasks = demo.only.as_ref().map_or(demo.tasks.len(), Vec::len);
            let b = bar(
                driven_tasks * demo.episodes_per_task,
                &format!("DAgger round {}: driven episodes", k + 1),
            );
            let driven = collect_demos(&pack, expert.as_ref(), Some(&driver), &demo, &b)?;
            b.finish_and_clear();
            let r = &driven.rounds[0];
            println!(
                "DAgger round {}: {} tasks driven by {} (saved at {}): {} of {} episodes solved, {} samples",
                k + 1,
                driven_tasks,
                r.driver,
                dir.display(),
                r.solved(),
                r.episodes(),
                r.samples
            );
            for (t, run, solved) in &r.per_task {
                println!("  {:<18} {solved}/{run}", t.to_string());
            }
            demos.add_round(driven)?;
            let b = fit_bar();
            (policy, report) = train(&demos, &fit, suites.clone(), &b)?;
            b.finish_and_clear();
        }
        if let Some(path) = &opts.save_demos {
            let text = serde_json::to_vec(&demos).expect("BUG: demonstrations serialise");
            crate::options::write_file(path, text)?;
        }
    }
    policy.save(&out)?;
    let bc = Bc::new(policy);
    println!(
        "trained {} epochs: loss {:.4} -> {:.4}{}; saved {} to {}",
        fit.epochs,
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
