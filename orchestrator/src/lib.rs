//! faultgrid's orchestrator: turns sweep specs into jobs, keeps every episode result in SQLite
//! exactly once, and answers questions about them over HTTP.
//!
//! # Layout
//! - [`grid`]: pure expansion of a [`SweepSpec`](faultgrid_schemas::SweepSpec) into
//!   content-addressed cells and episode shards.
//! - [`store`]: the SQLite file (WAL, `synchronous = NORMAL`), its migrations (`/migrations`) and
//!   connection pools. SQL text lives in `orchestrator/queries/*.sql`.
//! - [`scheduler`]: [`Scheduler`], the write side and transport-independent API: `launch`,
//!   `set_sweep_state`, and the worker protocol `announce`, `claim`, `report_batch`,
//!   `heartbeat`, `release`, `worker_left`, `expire_leases`.
//! - [`views`]: [`Views`], the read side (status and progress, grouped results, episode pages,
//!   workers, store counts, figures), on the store's reader pool.
//! - [`stats`]: Wilson intervals (re-exported from `faultgrid_schemas::stats`).
//! - [`analysis`]: the study's analyses (usage-weighted end-effector sensitivity per joint), as
//!   [`Views::sensitivity`].
//! - The figures themselves are drawn by the `faultgrid-plot` crate (`dashboards/plot/`) from
//!   the API types; [`Views::figure`] feeds it.
//! - [`api`]: the axum router: one module per resource, one error type for the edge; it also
//!   serves the web dashboard (`dashboards/`, compiled in).
//! - [`server`]: [`server::run`] serves the API on a listener until a shutdown future resolves,
//!   with the lease reaper beside it, then drains.
//! - [`serve`]: [`serve::serve`], the `faultgrid serve` process (store, scheduler, HTTP API and
//!   bus until SIGTERM) from plain [`serve::ServeOptions`].
//! - [`commands`]: the client commands `faultgrid sweep …` and `faultgrid results …` as functions
//!   of an [`commands::ApiEndpoint`]; the HTTP client they use is the `faultgrid-client` crate
//!   (`orchestrator/client/`).
//! - [`diff`]: `sweep diff`: two arms paired per cell and fault family, Holm-corrected, with a
//!   verdict a CI job can gate on.
//! - [`clock`]: injectable time, so lease expiry is tested without sleeping.
//!
//! **Must not depend on** the env, the policy runtime or the worker: it schedules and stores, and
//! reaches workers only through `schemas::messages` over the bus (`bus.rs`) or HTTP
//! (`api/worker.rs`). Nor on `clap`: the command line is the `faultgrid` binary's (`src/cmd/`),
//! which turns flags into the plain options these functions take.
#![warn(missing_docs)]

pub mod analysis;
pub mod api;
pub mod bus;
pub mod clock;
pub mod commands;
pub mod diff;
pub mod error;
pub mod grid;
pub mod media;
pub mod scheduler;
pub mod serve;
pub mod server;
pub use faultgrid_schemas::stats;
pub mod store;
pub mod views;

pub use error::{Error, Result};
pub use scheduler::{Readdressed, Scheduler, SchedulerConfig, SweepAction};
pub use store::Store;
pub use views::Views;
