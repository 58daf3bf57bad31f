//! The env crate's one error type.

use std::path::PathBuf;

use faultgrid_schemas::pack::MissingTasks;

/// Everything that can go wrong loading or running a LIBERO task.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// No pack at the path, or the pack lacks a manifest.
    #[error(
        "no scene pack at {path}: run `make setup` (exports the test tasks) or `make setup-all` (all 40), \
         or point --pack / FAULTGRID_PACK at an exported pack"
    )]
    PackMissing {
        /// Where we looked.
        path: PathBuf,
    },
    /// The pack exists but was not exported for these tasks.
    #[error("{0} (from a faultgrid checkout; `make setup-all` exports all 40 tasks)")]
    TasksNotInPack(MissingTasks),
    /// A pack file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A pack file is malformed.
    #[error("malformed pack file {path}: {why}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// MuJoCo rejected the scene.
    #[error("MuJoCo could not load {path}: {why}")]
    ModelLoad {
        /// The scene file.
        path: PathBuf,
        /// MuJoCo's message.
        why: String,
    },
    /// A name the task metadata refers to is not in the model.
    #[error(
        "the scene has no {kind} named `{name}` (pack and exporter out of step? re-export the pack)"
    )]
    UnknownName {
        /// body, site, joint, geom or actuator.
        kind: &'static str,
        /// The name.
        name: String,
    },
    /// The init state index is past the task's init states.
    #[error("init state {index} is out of range: {task} has init states 0..{}", count - 1)]
    InitOutOfRange {
        /// The task.
        task: String,
        /// The index asked for.
        index: usize,
        /// How many there are.
        count: usize,
    },
    /// An action is not a finite 7-vector.
    #[error(
        "bad action {0:?}: expected 7 finite numbers [dx, dy, dz, droll, dpitch, dyaw, gripper]"
    )]
    BadAction(Vec<f64>),
    /// A fault names a joint the robot does not have.
    #[error("fault on joint j{0}: the Panda has arm joints j0..j6")]
    BadFaultJoint(u8),
    /// Offscreen rendering is unavailable or failed (the message names what to install).
    #[error("camera rendering: {0}")]
    Render(String),
    /// A replayed action sequence failed at one of its actions.
    #[error("action {step}: {reason}")]
    Replay {
        /// Index of the action.
        step: usize,
        /// What went wrong.
        reason: String,
    },
    /// A MuJoCo step produced non-finite state.
    #[error("simulation diverged at control step {step}: MuJoCo state is not finite")]
    Diverged {
        /// The control step.
        step: u32,
    },
}

/// Result alias for the env crate.
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
