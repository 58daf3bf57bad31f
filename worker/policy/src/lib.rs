//! The policy runtime: what runs inside one LIBERO episode. Backbones (policies) propose action
//! chunks, calibrators correct them for the body the robot has now, and the episode runner
//! drives both in the native env exactly as LIBERO's evaluators run an episode.
//!
//! # Layout
//! - [`backbone`]: the [`Backbone`] trait every policy implements (a shareable policy that opens
//!   one [`BackboneEpisode`] per episode and returns action chunks), [`ChunkConfig`], [`Action`].
//! - [`calibrator`]: the [`calibrator::Calibrator`] trait between backbone and env, `none`, the
//!   CIK baseline ([`calibrator::cik`]) and J-PARC's deployment ([`calibrator::jparc`]: networks,
//!   tokens, the fast forward, the teacher and its rollouts).
//! - [`collect`]: J-PARC's data-collection episodes (the backbone's fault-free reference, the
//!   teacher's locked rollout toward it) and their rows as an episode attachment.
//! - [`registry`]: every backbone and calibrator by the name specs and command lines use; the
//!   only module that knows them all.
//! - [`episode`]: [`run_episode`] / [`run_episode_with`], one episode as LIBERO's evaluators run
//!   it (wait steps, step budget, chunking), returning a serialisable [`EpisodeResult`].
//! - [`scripted`]: the privileged-state expert, re-planning from object poses every chunk.
//! - [`bc`]: the behaviour-cloned MLP's inference: its features and its checkpoint.
//! - [`remote`]: clients for remote VLA policy servers (openpi WebSocket, OpenVLA-OFT REST) and
//!   the evaluators' image preprocessing.
//! - [`pool`]: many episodes on this machine's threads, envs kept per task.
//! - [`probe`]: the per-episode Jacobian measurement behind the study's end-effector
//!   sensitivity.
//! - [`stall`]: the stall watch, which of the stall rules hold along an episode.
//! - [`checkpoint`]: the `config.json` + `model.safetensors` directory `bc` and J-PARC share.
//! - [`rng`]: the seeded random source.
//! - [`error`]: the crate's one error type, [`WorkerError`].
//!
//! # Must not depend on
//! Zenoh, SQLite, HTTP to the orchestrator, or any training code: a worker links this crate and
//! nothing of `faultgrid-research`.
#![warn(missing_docs)]

pub mod backbone;
pub mod bc;
pub mod calibrator;
pub mod checkpoint;
pub mod collect;
pub mod episode;
pub mod error;
pub mod pool;
pub mod probe;
pub mod record;
pub mod registry;
pub mod remote;
pub mod rng;
pub mod scripted;
pub mod stall;

pub use backbone::{Action, Backbone, BackboneEpisode, BackboneIdentity, ChunkConfig};
pub use episode::{EpisodeResult, EpisodeSpec, run_episode, run_episode_with};
pub use error::{Result, WorkerError};
