//! The worker side of faultgrid: policies ("backbones") and the episode runner that drives them
//! in the native LIBERO env.
//!
//! # Layout
//! - [`backbone`]: the [`Backbone`] trait every policy implements (a shareable policy that opens
//!   one [`BackboneEpisode`] per episode and returns action chunks), [`ChunkConfig`], and the
//!   registry of built-in backbones by name ([`backbone::by_name`]).
//! - [`episode`]: [`run_episode`], one episode exactly as LIBERO's evaluators run it (wait steps,
//!   step budget, chunking), returning a serialisable [`EpisodeResult`].
//! - [`pool`]: many episodes on this machine's threads, envs kept per task.
//! - [`remote`]: clients for remote VLA policy servers (openpi WebSocket, OpenVLA-OFT REST) and
//!   the evaluators' image preprocessing.
//! - [`scripted`]: the privileged-state expert, re-planning from object poses every chunk.
//! - [`bc`]: a small MLP behaviour-cloned from `scripted` (a learned stand-in for a VLA): its
//!   features, its safetensors checkpoint, demonstration collection and training.
//! - [`calibrator`]: what sits between backbone and env: the [`calibrator::Calibrator`] trait,
//!   `none`, the CIK baseline and J-PARC (networks, teacher, data, training).
//! - [`checkpoint`]: the `config.json` + `model.safetensors` directory `bc` and J-PARC share.
//! - [`cli`]: `faultgrid env run`, `faultgrid backbone eval` and `train-bc` (argument structs and their
//!   `run` functions; the binary only wires them in).
//! - [`probe`]: the per-episode Jacobian measurement behind the study's end-effector
//!   sensitivity (gripper probe sites, column norms per arm joint).
//! - [`error`]: the crate's one error type, [`WorkerError`].
#![warn(missing_docs)]

pub mod backbone;
pub mod bc;
pub mod calibrator;
pub mod checkpoint;
pub mod cli;
pub mod episode;
pub mod error;
pub mod pool;
pub mod probe;
pub mod remote;
pub mod scripted;
pub mod service;

pub use backbone::{Action, Backbone, BackboneEpisode, BackboneIdentity, ChunkConfig};
pub use episode::{EpisodeOutcome, EpisodeResult, EpisodeSpec, run_episode, run_episode_with};
pub use error::{Result, WorkerError};
