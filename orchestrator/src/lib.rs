//! faultgrid's orchestrator: turns sweep specs into jobs, keeps every episode result in SQLite
//! exactly once, and answers questions about them over HTTP.
//!
//! # Layout
//! - [`grid`]: pure expansion of a [`SweepSpec`](faultgrid_schemas::SweepSpec) into
//!   content-addressed cells and episode shards.
//! - [`store`]: the SQLite file (WAL, `synchronous = NORMAL`), its migrations (`/migrations`) and
//!   connection pools. SQL text lives in `orchestrator/queries/*.sql`.
//! - [`scheduler`]: [`Scheduler`], the transport-independent API: `launch`, `set_sweep_state`,
//!   and the worker protocol `claim`, `report_batch`, `heartbeat`, `release`, `expire_leases`.
//! - [`views`]: the read side (status and progress, grouped results, episode pages, workers).
//! - [`stats`]: Wilson intervals.
//! - [`analysis`]: the study's analyses (usage-weighted end-effector sensitivity per joint).
//! - [`plot`]: the figures (heatmap, friction curve, fault accumulation, sensitivity) as SVG
//!   with their numbers in `data-*` attributes, and PNG.
//! - [`api`]: the axum router: one module per resource, one error type for the edge; it also
//!   serves the web dashboard (`dashboards/`, compiled in).
//! - [`server`]: [`server::run`] serves the API on a listener until a shutdown future resolves,
//!   with the lease reaper beside it, then drains.
//! - [`cli`]: clap types and `run` for `serve`, `sweep ...` and `results ...`; [`client`] is the
//!   HTTP client they use.
//! - [`clock`]: injectable time, so lease expiry is tested without sleeping.
#![warn(missing_docs)]

pub mod analysis;
pub mod api;
pub mod bus;
pub mod cli;
pub mod client;
pub mod clock;
pub mod error;
pub mod grid;
pub mod plot;
pub mod scheduler;
pub mod server;
pub mod stats;
pub mod store;
pub mod views;

pub use error::{Error, Result};
pub use scheduler::{Scheduler, SchedulerConfig, SweepAction};
pub use store::Store;
