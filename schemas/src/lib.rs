//! faultgrid's stable boundary: every type here is written to a file, a database row or the wire,
//! so each one is a compatibility promise.
//!
//! # Layout
//! - [`fault`]: [`FaultSpec`], the joint fault injected into the robot body (`lock:j2`,
//!   `range:j0:0.05`, `friction:j1:300@0..40`), parsed from and printed as a string.
//! - [`component`]: [`BackboneSpec`] and [`CalibratorSpec`], what runs in a cell besides the
//!   env, parsed from and printed as a string (`bc:/ckpt`, `jparc:/ckpt`).
//! - [`task`]: [`TaskId`], a LIBERO task as `<suite>/<benchmark task index>`, and [`Suite`].
//! - [`sweep`]: [`SweepSpec`], the grid a sweep runs (TOML file or JSON body), and its rules.
//! - [`messages`]: worker ⇄ orchestrator messages ([`CellDescription`], claims, grants, episode
//!   reports, acks, heartbeats), the same over HTTP now and Zenoh later.
//! - [`metrics`]: [`EpisodeMetrics`], what an episode measured, typed on the wire.
//! - [`api`]: bodies of the orchestrator's HTTP API.
//! - [`stall`]: [`stall::StallRule`], when an episode counts as stalled, and the rules every
//!   episode measures.
//! - [`stats`]: the Wilson interval and the exact paired (McNemar) test that both the
//!   orchestrator's views and the research commands report; arithmetic, no types on the wire.
//! - [`json_schema`]: JSON Schema of all of the above, checked in under `schemas/json/`.
//!
//! Conventions: serde `snake_case`; new fields are `#[serde(default)]`; string forms round-trip
//! (`s.parse::<T>()?.to_string() == s` for canonical `s`).
//!
//! **Must not depend on** MuJoCo, SQLite, HTTP, Zenoh or any other faultgrid crate: every crate
//! depends on this one, and it stays a few serde types with their rules.
#![warn(missing_docs)]

/// Serialises a type as its `Display` string and deserialises it through its `FromStr`: the one
/// form every string-typed value of this crate has on the wire and in files.
macro_rules! serde_as_string {
    ($t:ty) => {
        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_str(self)
            }
        }

        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = <String as serde::Deserialize>::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}
pub(crate) use serde_as_string;

pub mod api;
pub mod component;
pub mod fault;
pub mod json_schema;
pub mod messages;
pub mod metrics;
pub mod pack;
pub mod record;
pub mod stall;
pub mod stats;
pub mod sweep;
pub mod task;

pub use component::{BackboneSpec, CalibratorSpec, ComponentError, TeacherRule};
pub use fault::{FaultKind, FaultSpec, FaultSpecError, Schedule};
pub use messages::{CellDescription, CellId, EpisodeOutcome, EpisodeReport};
pub use metrics::{EpisodeMetrics, Measurements};
pub use pack::{PackManifest, export_command};
pub use sweep::{SpecError, SpecIssue, SweepSpec};
pub use task::{Suite, TaskId, TaskIdError};
