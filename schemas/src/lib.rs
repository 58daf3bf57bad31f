//! faultgrid's stable boundary: every type here is written to a file, a database row or the wire,
//! so each one is a compatibility promise.
//!
//! # Layout
//! - [`fault`]: [`FaultSpec`], the joint fault injected into the robot body (`lock:j2`,
//!   `range:j0:0.05`, `friction:j1:300@0..40`), parsed from and printed as a string.
//! - [`task`]: [`TaskId`], a LIBERO task as `<suite>/<benchmark task index>`, and [`Suite`].
//!
//! Conventions: serde `snake_case`; new fields are `#[serde(default)]`; string forms round-trip
//! (`s.parse::<T>()?.to_string() == s` for canonical `s`).
#![warn(missing_docs)]

pub mod fault;
pub mod task;

pub use fault::{FaultKind, FaultSpec, FaultSpecError, Schedule};
pub use task::{Suite, TaskId, TaskIdError};
