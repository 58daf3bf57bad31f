//! `faultgrid env run`: one episode exactly as a worker runs it (wait steps, step budget,
//! chunking), its outcome printed as JSON.

use std::path::PathBuf;

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};

use crate::options::RunOptions;
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::error::Result;
use faultgrid_policy::record::{RecordOptions, record_episode, trace_bytes};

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
    /// Record the episode's video (MP4) here.
    pub video: Option<PathBuf>,
    /// Write its step trace (JSON; gzip when the name ends in `.gz`) here.
    pub trace: Option<PathBuf>,
    /// Video frame stride.
    pub record_stride: u32,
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
    let recording = opts.video.is_some() || opts.trace.is_some();
    let spec = EpisodeSpec {
        init: opts.init,
        fault: opts.fault,
        chunk,
        record_trajectory: opts.trajectory || recording,
        stop_stalled: None,
    };
    let mut result = run_episode_with(&mut env, backbone.as_ref(), calibrator.as_ref(), &spec);
    if recording && !result.outcome.is_infra_error() {
        let rec = record_episode(
            &mut env,
            backbone.as_ref(),
            calibrator.as_ref(),
            &spec,
            &result,
            RecordOptions {
                stride: opts.record_stride,
                twin: true,
            },
        )?;
        if let Some(path) = &opts.video {
            crate::options::write_file(path, rec.video)?;
            eprintln!(
                "wrote {} ({} frames, one every {} control steps)",
                path.display(),
                rec.frames,
                rec.stride
            );
        }
        if let Some(path) = &opts.trace {
            let bytes = if path.extension().is_some_and(|e| e == "gz") {
                trace_bytes(&rec.trace)
            } else {
                serde_json::to_vec_pretty(&rec.trace).expect("BUG: a trace serialises")
            };
            crate::options::write_file(path, bytes)?;
            eprintln!("wrote {} ({} steps)", path.display(), rec.trace.len());
        }
    }
    if !opts.trajectory {
        result.trajectory = None;
    }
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
