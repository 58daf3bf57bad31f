//! `faultgrid env run`: one episode exactly as a worker runs it (wait steps, step budget,
//! chunking), its outcome printed as JSON.

use std::path::PathBuf;

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};

use crate::options::RunOptions;
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::error::Result;

/// One episode: where, under which fault, run by what.
#[derive(Debug, Clone)]
pub struct EnvRunOptions {
    /// The task.
    pub task: TaskId,
    /// Its init state index.
    pub init: usize,
    /// The joint fault.
    pub fault: FaultSpec,
    /// Write the full episode result (metrics, timings, identity) as JSON here.
    pub out: Option<PathBuf>,
    /// Include every action, eef position and joint position in `out`.
    pub trajectory: bool,
    /// Backbone, calibrator and chunking.
    pub run: RunOptions,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
}

/// Run one episode; prints `{"success", "steps", "outcome", ...}` on stdout and returns the
/// result (an infrastructure error is a result, not an `Err`).
pub fn env_run(opts: &EnvRunOptions) -> Result<EpisodeResult> {
    let (backbone, calibrator, chunk) = opts.run.resolve()?;
    let pack = ScenePack::open_default(opts.pack.as_deref())?;
    let mut env = LiberoEnv::new(pack.load_task(opts.task)?)?;
    let result = run_episode_with(
        &mut env,
        backbone.as_ref(),
        calibrator.as_ref(),
        &EpisodeSpec {
            init: opts.init,
            fault: opts.fault,
            chunk,
            record_trajectory: opts.trajectory,
            stop_stalled: None,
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
    if let Some(path) = &opts.out {
        let text = serde_json::to_string_pretty(&result).expect("BUG: results serialise");
        crate::options::write_file(path, text)?;
    }
    Ok(result)
}
