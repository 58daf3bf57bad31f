//! `faultgrid env …`: single episodes in the native LIBERO env.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use faultgrid_env::{LiberoEnv, ScenePack, mujoco_version};
use faultgrid_schemas::{FaultSpec, TaskId};
use serde::{Deserialize, Serialize};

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
    Run(faultgrid_worker::cli::EnvRunArgs),
}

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

#[derive(Args)]
pub struct PackArgs {
    /// Scene pack directory [default: $FAULTGRID_PACK, else ~/.cache/faultgrid/pack from `make setup`].
    #[arg(long, env = "FAULTGRID_PACK")]
    pack: Option<PathBuf>,
}

#[derive(Args)]
pub struct ReplayArgs {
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

#[derive(Serialize)]
struct ReplayOut {
    task: String,
    init: usize,
    fault: FaultSpec,
    task_hash: String,
    mujoco_version: String,
    qpos: Vec<Vec<f64>>,
    eef_pos: Vec<[f64; 3]>,
    success: Vec<bool>,
}

pub fn run(cmd: EnvCommand) -> anyhow::Result<()> {
    match cmd {
        EnvCommand::Replay(args) => replay(args),
        EnvCommand::Compare(args) => compare(args),
        EnvCommand::Run(args) => {
            // Infra errors are reported in the JSON and also make the exit status non-zero.
            let r = faultgrid_worker::cli::env_run(&args)?;
            if r.outcome == faultgrid_worker::EpisodeOutcome::InfraError {
                bail!(
                    "episode could not be run: {}",
                    r.error.map(|e| e.reason).unwrap_or_default()
                );
            }
            Ok(())
        }
        EnvCommand::Tasks(args) => {
            let pack = ScenePack::open_default(args.pack.as_deref())?;
            println!(
                "scene pack {} (hash {})",
                pack.root().display(),
                &pack.manifest().pack_hash[..16]
            );
            for (name, t) in &pack.manifest().tasks {
                println!("{name:<18} {}  {}", &t.hash[..12], t.language);
            }
            Ok(())
        }
    }
}

fn replay(args: ReplayArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.actions)
        .with_context(|| format!("reading actions file {}", args.actions.display()))?;
    let file: ActionsFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected JSON {{\"actions\": [[7 numbers], ...]}}",
            args.actions.display()
        )
    })?;
    for (i, a) in file.actions.iter().enumerate() {
        if a.len() != 7 {
            bail!(
                "{}: action {i} has {} numbers, expected 7",
                args.actions.display(),
                a.len()
            );
        }
    }
    let pack = ScenePack::open_default(args.pack.pack.as_deref())?;
    let task = pack.load_task(args.task)?;
    let task_hash = task.hash.clone();
    let mut env = LiberoEnv::new(task)?;
    env.reset(args.init, args.fault)?;
    let mut out = ReplayOut {
        task: args.task.to_string(),
        init: args.init,
        fault: args.fault,
        task_hash,
        mujoco_version: mujoco_version(),
        qpos: Vec::with_capacity(file.actions.len()),
        eef_pos: Vec::with_capacity(file.actions.len()),
        success: Vec::with_capacity(file.actions.len()),
    };
    for (i, a) in file.actions.iter().enumerate() {
        let r = env.step(a).with_context(|| format!("action {i}"))?;
        out.qpos.push(env.qpos().to_vec());
        out.eef_pos.push(env.eef_pos());
        out.success.push(r.success);
    }
    std::fs::write(&args.out, serde_json::to_string(&out)?)
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "replayed {} actions on {} (init {}, fault {}): success {} -> {}",
        file.actions.len(),
        args.task,
        args.init,
        args.fault,
        out.success.iter().any(|&s| s),
        args.out.display()
    );
    Ok(())
}

fn compare(args: CompareArgs) -> anyhow::Result<()> {
    let pack = ScenePack::open_default(args.pack.pack.as_deref())?;
    let tasks = if args.tasks.is_empty() {
        pack.tasks()
    } else {
        args.tasks
    };
    println!(
        "MuJoCo {}, scene pack {}",
        mujoco_version(),
        &pack.manifest().pack_hash[..16]
    );
    println!(
        "{:<18} {:<22} {:>14} {:>16}",
        "task", "fault", "eef shift (cm)", "joint travel"
    );
    for task in tasks {
        let reference = pack.load_reference(task)?;
        let r = &reference.rollouts[0];
        let mut env = LiberoEnv::new(pack.load_task(task)?)?;
        type Trace = (Vec<[f64; 3]>, Vec<[f64; 7]>);
        let mut run = |fault: FaultSpec| -> anyhow::Result<Trace> {
            env.reset(r.init, fault)?;
            let (mut eef, mut q) = (Vec::new(), Vec::new());
            for a in &r.actions {
                env.step(a)?;
                eef.push(env.eef_pos());
                q.push(env.arm_q());
            }
            Ok((eef, q))
        };
        let (eef0, q0) = run(FaultSpec::NONE)?;
        for &fault in &args.faults {
            let (eef, q) = run(fault)?;
            let shift = eef
                .iter()
                .zip(&eef0)
                .map(|(a, b)| {
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            let j = fault.joint.unwrap_or(0) as usize;
            let travel =
                |q: &[[f64; 7]]| q.iter().map(|x| (x[j] - q[0][j]).abs()).fold(0.0, f64::max);
            println!(
                "{:<18} {:<22} {:>14.2} {:>7.3} / {:.3} rad",
                task.to_string(),
                fault.to_string(),
                100.0 * shift,
                travel(&q),
                travel(&q0)
            );
        }
    }
    Ok(())
}
