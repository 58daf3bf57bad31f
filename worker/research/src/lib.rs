//! Research pipelines on the policy runtime: everything that trains, collects or analyses rather
//! than runs one episode.
//!
//! # Layout
//! - [`bc`]: demonstrations from `scripted` and the training loop of the `bc` policy.
//! - [`jparc`]: J-PARC's data ([`jparc::data`]: paired reference / teacher rollouts and the
//!   dataset files), its two training stages ([`jparc::train`]) and the encoder's latents along
//!   rollouts ([`jparc::embed`]).
//! - The commands, each a function of plain options that the `faultgrid` binary builds from its
//!   flags (and that tests can build): [`env_run`] (`faultgrid env run`), [`eval`] (`faultgrid
//!   backbone eval`), [`train_bc`] (`faultgrid backbone train-bc`) and [`calibrator_cmds`]
//!   (`faultgrid calibrator collect|train-encoder|train|eval|embed`).
//! - [`export`]: `faultgrid results export` (Parquet, and LeRobot datasets rendered by replaying
//!   stored traces).
//! - [`compare`]: the comparison table `calibrator eval` prints and `calibrator compare` prints
//!   from result files: success with Wilson intervals, family averages, paired McNemar tests.
//! - [`options`]: what they share: [`options::RunOptions`] (backbone, calibrator, chunking) and
//!   [`options::TaskSelection`] (suites and tasks).
//!
//! # Must not depend on
//! Zenoh, SQLite or the worker service: these pipelines run on this machine's threads
//! ([`faultgrid_policy::pool`]) or read a finished sweep through the orchestrator's HTTP API.
//! Nor `clap`: parsing the command line is the binary's (`src/cmd/`).
#![warn(missing_docs)]

pub mod bc;
pub mod calibrator_cmds;
pub mod compare;
pub mod env_run;
pub mod eval;
pub mod export;
pub mod jparc;
pub mod options;
pub mod train_bc;
