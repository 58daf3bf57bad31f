//! LIBERO tasks in native MuJoCo, stepped exactly as robosuite 1.4.0 steps them, with joint faults.
//!
//! # Layout
//! - [`pack`]: the exported scene pack (scene XML, init states, task metadata, LIBERO's reference
//!   rollouts and predicate probes) and its manifest hashes.
//! - [`sim`]: a thin, allocation-free layer over the MuJoCo C API.
//! - [`controller`]: robosuite's OSC_POSE controller and the Panda gripper, quirks included.
//! - [`predicates`]: LIBERO's goal checks (On, In, Open, Close, TurnOn, TurnOff).
//! - [`faults`]: lock, range (study or stiff limit) and friction faults applied to the model, with schedules.
//! - [`render`]: MuJoCo's offscreen renderer in a headless EGL context (the LIBERO cameras).
//! - [`replay`]: recorded actions applied open loop: `env replay` and `env compare`.
//! - [`env`]: [`LiberoEnv`], which ties them together: reset to an init state, step 7-D actions,
//!   observe, check success.
//!
//! No Python runs here: everything LIBERO decides at run time (fixture poses, controller state at
//! reset, predicate thresholds) was recorded by the exporter.
//!
//! **Must not depend on** any policy, calibrator or transport: the env only knows tasks, faults
//! and actions (`schemas` for the fault and task types).
#![warn(missing_docs)]

pub mod controller;
pub mod env;
pub mod error;
pub mod faults;
pub mod npy;
pub mod pack;
pub mod predicates;
pub mod render;
pub mod replay;
pub mod sim;

pub use env::{CameraImages, LiberoEnv, Observation, StepResult};
pub use error::{EnvError, Result};
pub use pack::{ScenePack, TaskData};
pub use render::Image;
pub use sim::mujoco_version;
