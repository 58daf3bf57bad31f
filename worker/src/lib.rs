//! The `faultgrid worker` process: it joins the bus, claims jobs from the orchestrator, runs
//! their episodes on the policy runtime ([`faultgrid_policy`]) in N env slots and reports every
//! episode until it is acknowledged.
//!
//! # Layout
//! - [`service`]: the process (configuration, slots, heartbeats, reports, drain on SIGTERM).
//!
//! # Must not depend on
//! SQLite or HTTP to the orchestrator (everything goes over the bus as `schemas::messages`), any
//! training code (`faultgrid-research`), or `clap`: the binary parses `faultgrid worker`'s flags
//! and hands [`service::run_process`] plain [`service::WorkerOptions`].
#![warn(missing_docs)]

pub mod service;
