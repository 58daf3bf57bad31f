//! `faultgrid backbone eval`: the success of a backbone over a suite's tasks (fault-free, or
//! under one fault), as a per-task table.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use faultgrid_env::ScenePack;
use faultgrid_schemas::{FaultSpec, TaskId};

use crate::options::{RunOptions, TaskSelection, bar, write_jsonl};
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::error::Result;
use faultgrid_policy::pool::run_on_env;

/// What `eval` runs and where its results go.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The tasks.
    pub tasks: TaskSelection,
    /// Episodes per task: init states `0..episodes`.
    pub episodes: usize,
    /// The fault of every episode.
    pub fault: FaultSpec,
    /// End each episode as a task failure once this stall rule holds (`None`: run to the budget).
    pub stop_stalled: Option<faultgrid_schemas::stall::StallRule>,
    /// Threads, each with its own env.
    pub jobs: usize,
    /// Write every episode result here, one JSON object a line.
    pub out: Option<PathBuf>,
    /// Print the table as Markdown.
    pub markdown: bool,
    /// Backbone, calibrator and chunking.
    pub run: RunOptions,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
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
pub fn eval(opts: &EvalOptions) -> Result<Vec<EpisodeResult>> {
    let (backbone, calibrator, chunk) = opts.run.resolve()?;
    let pack = ScenePack::open_default(opts.pack.as_deref())?;
    let tasks = opts.tasks.resolve(&pack)?;
    let jobs: Vec<(TaskId, usize)> = tasks
        .iter()
        .flat_map(|t| (0..opts.episodes).map(move |i| (*t, i)))
        .collect();
    let bar = bar(jobs.len(), "episodes");
    let wins = AtomicUsize::new(0);
    let results = run_on_env(
        &pack,
        &jobs,
        |&(t, _)| t,
        opts.jobs,
        |e, &(_, init)| {
            let r = run_episode_with(
                e,
                backbone.as_ref(),
                calibrator.as_ref(),
                &EpisodeSpec {
                    init,
                    fault: opts.fault,
                    chunk,
                    record_trajectory: false,
                    stop_stalled: opts.stop_stalled,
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
    if let Some(path) = &opts.out {
        write_jsonl(
            path,
            results
                .iter()
                .map(|r| serde_json::to_value(r).expect("BUG: results serialise")),
        )?;
    }
    print_table(&results, &pack, opts.markdown);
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
