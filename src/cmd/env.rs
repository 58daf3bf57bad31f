//! `faultgrid env …`: single episodes and open-loop replays in the native LIBERO env.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use faultgrid_env::{ScenePack, mujoco_version, replay};
use faultgrid_research::env_run::{EnvRunOptions, env_run};
use faultgrid_schemas::{FaultSpec, TaskId};
use serde::Deserialize;

use super::{PackArgs, RunArgs};

/// `faultgrid env …`.
#[derive(Subcommand)]
pub enum EnvCommand {
    /// Apply a recorded action sequence verbatim and write the trajectory (debugging, parity).
    ///
    /// FILE is JSON `{"actions": [[dx, dy, dz, droll, dpitch, dyaw, gripper], ...]}`; actions are
    /// applied as given, with no evaluator wait steps. OUT gets `qpos` (full qpos after each
    /// action), `eef_pos` (grip site) and `success` (after each action).
    ///
    /// Example: faultgrid env replay --task libero_spatial/3 --init 17 --fault friction:j1:300
    /// --actions actions.json --out out.json
    Replay(ReplayArgs),
    /// List the tasks in the scene pack, with their instructions and content hashes.
    Tasks(PackArgs),
    /// Replay LIBERO's recorded reference actions under several faults and tabulate how far
    /// each fault pushes the end effector and the faulted joint from the healthy run.
    Compare(CompareArgs),
    /// Run one episode exactly as a worker runs it (wait steps, step budget, chunking) and print
    /// its outcome as JSON (`success`, `steps`, `outcome`).
    ///
    /// Example: faultgrid env run --task libero_object/4 --init 42 --backbone scripted
    /// --fault lock:j2 --out episode.json
    Run(EnvRunArgs),
}

/// Which episode: task, init state and fault (`env run`, `env replay`).
#[derive(Args)]
pub struct EpisodeArgs {
    /// `<suite>/<task index>`, e.g. libero_spatial/3 (LIBERO task order 0).
    #[arg(long)]
    task: TaskId,
    /// Init state index (0..49 for the four suites).
    #[arg(long, default_value_t = 0)]
    init: usize,
    /// Joint fault: none, lock:jK, range:jK:RATIO, friction:jK:SCALE[:key=value…], with an
    /// optional schedule @START..END in control steps (joints are 0-based, j0..j6).
    #[arg(long, default_value = "none")]
    fault: FaultSpec,
}

/// `env run`.
#[derive(Args)]
pub struct EnvRunArgs {
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Write the full episode result (metrics, timings, identity) as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Include every action, eef position and joint position in --out.
    #[arg(long)]
    trajectory: bool,
    /// Record the episode as a worker does for a sweep with `record`: replay it, render both
    /// cameras with a caption and write an H.264 MP4 here. With a built-in backbone the same
    /// task, init state, fault and calibrator give the same frames as the sweep's recording.
    #[arg(long, value_name = "FILE.mp4")]
    video: Option<PathBuf>,
    /// Write the episode's step trace (JSON, schemas/json/step_trace.json) here; `.gz` compresses.
    #[arg(long, value_name = "FILE.json")]
    trace: Option<PathBuf>,
    /// With --video: a frame every this many control steps (1..=100).
    #[arg(long, default_value_t = faultgrid_schemas::record::DEFAULT_STRIDE,
          value_parser = clap::value_parser!(u32).range(1..=100))]
    record_stride: u32,
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    pack: PackArgs,
}

impl From<EnvRunArgs> for EnvRunOptions {
    fn from(a: EnvRunArgs) -> Self {
        EnvRunOptions {
            task: a.episode.task,
            init: a.episode.init,
            fault: a.episode.fault,
            out: a.out,
            trajectory: a.trajectory,
            video: a.video,
            trace: a.trace,
            record_stride: a.record_stride,
            run: a.run.into(),
            pack: a.pack.pack,
        }
    }
}

/// `env compare`.
#[derive(Args)]
pub struct CompareArgs {
    /// Tasks, comma-separated `<suite>/<index>` [default: every task in the pack].
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<TaskId>,
    /// Faults to compare with the healthy robot.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "lock:j0,lock:j1,lock:j3,range:j1:0.05,friction:j1:300,friction:j4:300"
    )]
    faults: Vec<FaultSpec>,
    #[command(flatten)]
    pack: PackArgs,
}

/// `env replay`.
#[derive(Args)]
pub struct ReplayArgs {
    #[command(flatten)]
    episode: EpisodeArgs,
    /// JSON file with an "actions" list of 7-vectors.
    #[arg(long)]
    actions: PathBuf,
    /// Where to write the trajectory JSON.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    pack: PackArgs,
}

#[derive(Deserialize)]
struct ActionsFile {
    actions: Vec<Vec<f64>>,
}

/// Runs an `env` command.
pub fn run(cmd: EnvCommand) -> anyhow::Result<()> {
    match cmd {
        EnvCommand::Replay(args) => replay_cmd(args),
        EnvCommand::Compare(args) => compare_cmd(args),
        EnvCommand::Run(args) => {
            // Infra errors are reported in the JSON and also make the exit status non-zero.
            let r = env_run(&args.into())?;
            if r.outcome.is_infra_error() {
                bail!(
                    "episode could not be run: {}",
                    r.error.map(|e| e.reason).unwrap_or_default()
                );
            }
            Ok(())
        }
        EnvCommand::Tasks(args) => {
            let pack = args.open()?;
            println!(
                "scene pack {} (hash {}, what workers on it announce and `serve --scene-pack` takes)",
                pack.root().display(),
                pack.manifest().pack_hash
            );
            for (name, t) in &pack.manifest().tasks {
                println!("{name:<18} {}  {}", &t.hash[..12], t.language);
            }
            Ok(())
        }
    }
}

fn replay_cmd(args: ReplayArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.actions)
        .with_context(|| format!("reading actions file {}", args.actions.display()))?;
    let file: ActionsFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected JSON {{\"actions\": [[7 numbers], ...]}}",
            args.actions.display()
        )
    })?;
    let mut actions = Vec::with_capacity(file.actions.len());
    for (i, a) in file.actions.iter().enumerate() {
        let Ok(a) = <[f64; 7]>::try_from(a.as_slice()) else {
            bail!(
                "{}: action {i} has {} numbers, expected 7",
                args.actions.display(),
                a.len()
            );
        };
        actions.push(a);
    }
    let pack = args.pack.open()?;
    let out = replay::replay(
        &pack,
        args.episode.task,
        args.episode.init,
        args.episode.fault,
        &actions,
    )?;
    std::fs::write(&args.out, serde_json::to_string(&out)?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "replayed {} actions on {} (init {}, fault {}): success {} -> {}",
        actions.len(),
        args.episode.task,
        args.episode.init,
        args.episode.fault,
        out.success.iter().any(|&s| s),
        args.out.display()
    );
    Ok(())
}

fn compare_cmd(args: CompareArgs) -> anyhow::Result<()> {
    let pack: ScenePack = args.pack.open()?;
    let tasks = if args.tasks.is_empty() {
        pack.tasks()
    } else {
        args.tasks
    };
    pack.require(&tasks)?;
    println!(
        "MuJoCo {}, scene pack {}",
        mujoco_version(),
        &pack.manifest().pack_hash[..16]
    );
    println!(
        "{:<18} {:<22} {:>14} {:>16}",
        "task", "fault", "eef shift (cm)", "joint travel"
    );
    for e in replay::compare(&pack, &tasks, &args.faults)? {
        println!(
            "{:<18} {:<22} {:>14.2} {:>7.3} / {:.3} rad",
            e.task.to_string(),
            e.fault.to_string(),
            100.0 * e.eef_shift_m,
            e.joint_travel,
            e.healthy_joint_travel
        );
    }
    Ok(())
}
