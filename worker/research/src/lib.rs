//! Research pipelines on the policy runtime: everything that trains, collects or analyses rather
//! than runs one episode.
//!
//! # Layout
//! - [`bc`]: demonstrations from `scripted` and the training loop of the `bc` policy.
//! - [`jparc`]: J-PARC's data ([`jparc::data`]: paired reference / teacher rollouts and the
//!   dataset files), its two training stages ([`jparc::train`]) and the encoder's latents along
//!   rollouts ([`jparc::embed`]).
//! - [`cli`]: `faultgrid env run`, `faultgrid backbone eval` and `train-bc`.
//! - [`calibrator_cli`]: `faultgrid calibrator collect|train-encoder|train|eval|embed`.
//!
//! # Must not depend on
//! Zenoh, SQLite or the worker service: these pipelines run on this machine's threads
//! ([`faultgrid_policy::pool`]) or read a finished sweep through the orchestrator's HTTP API.
#![warn(missing_docs)]

pub mod bc;
pub mod calibrator_cli;
pub mod cli;
pub mod jparc;
