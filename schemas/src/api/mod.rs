//! HTTP API bodies of the orchestrator (`/api/...`), shared by the server and the CLI client.
//!
//! This module: launches, sweep status (with adaptive stopping's cells), workers, health and the
//! error body. [`results`]: grouped results and episode pages. [`analysis`]: the study's analyses
//! and figure kinds. Everything is re-exported here, so `faultgrid_schemas::api::X` names every
//! type.

mod analysis;
mod results;

pub use analysis::*;
pub use results::*;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::sweep::SpecIssue;

/// `201` answer to `POST /api/sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LaunchResponse {
    /// The new sweep's id.
    pub id: i64,
    /// Its name.
    pub name: String,
    /// Cells in the sweep's grid (skipped cells not included).
    pub cells: u64,
    /// Cells never seen before: their episodes will run.
    pub new_cells: u64,
    /// Cells shared with earlier sweeps: their recorded episodes are reused.
    pub reused_cells: u64,
    /// Cells left out because a calibrator does not apply to a fault kind.
    pub skipped_cells: u64,
    /// Why, grouped.
    pub skipped: Vec<SkippedCells>,
    /// Jobs created for this launch (shards of new episodes).
    pub jobs: u64,
    /// Episodes in the sweep: `cells × episodes`.
    pub episodes: u64,
    /// Of those, already recorded by earlier sweeps.
    pub episodes_reused: u64,
}

/// `200` answer to `POST /api/sweeps/plan` (`sweep launch --dry-run`): what launching the spec
/// would make, nothing written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LaunchPlan {
    /// The spec's name.
    pub name: String,
    /// Cells in the grid (skipped cells not included).
    pub cells: u64,
    /// Cells left out because a calibrator does not apply to a fault kind.
    pub skipped_cells: u64,
    /// Why, grouped.
    pub skipped: Vec<SkippedCells>,
    /// Episodes in the sweep: `cells × episodes`.
    pub episodes: u64,
    /// Jobs a launch would create at most (fewer where earlier sweeps planned the cells).
    pub jobs_at_most: u64,
    /// The most episodes this orchestrator accepts in one launch (`serve
    /// --max-launch-episodes`).
    pub max_launch_episodes: u64,
    /// Whether a launch would be accepted by size.
    pub within_limit: bool,
}

/// Cells skipped for one (calibrator, fault kind).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SkippedCells {
    /// The calibrator.
    pub calibrator: String,
    /// The fault kind it does not apply to.
    pub fault: String,
    /// How many cells.
    pub cells: u64,
    /// Why.
    pub reason: String,
}

/// A sweep's lifecycle state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SweepState {
    /// Its jobs are handed to workers.
    Running,
    /// No new jobs are handed out; leased ones may still report. `resume` continues.
    Paused,
    /// Stopped for good; recorded episodes stay.
    Cancelled,
    /// Every episode is recorded, or every remaining job failed its attempts (see `jobs_failed`;
    /// `resume` retries those).
    Finished,
}

impl SweepState {
    /// The state's name.
    pub fn as_str(self) -> &'static str {
        match self {
            SweepState::Running => "running",
            SweepState::Paused => "paused",
            SweepState::Cancelled => "cancelled",
            SweepState::Finished => "finished",
        }
    }
}

/// Counts of a sweep's episodes and jobs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Progress {
    /// `cells × episodes`; under a stopping rule, each stopped cell counts the episodes it
    /// stopped at and each open one the rule's `max`.
    pub episodes_total: u64,
    /// Episodes with a recorded outcome (success or task failure).
    pub recorded: u64,
    /// Recorded successes.
    pub successes: u64,
    /// Recorded task failures.
    pub task_failures: u64,
    /// Infrastructure errors logged (each retried; not outcomes).
    pub infra_errors: u64,
    /// Jobs of the sweep.
    pub jobs_total: u64,
    /// Waiting for a worker.
    pub jobs_queued: u64,
    /// Leased to a worker.
    pub jobs_leased: u64,
    /// Every episode recorded.
    pub jobs_done: u64,
    /// Gave up after repeated infrastructure errors or lapsed leases; `resume` retries them.
    pub jobs_failed: u64,
}

/// `GET /api/sweeps/{id}` and the answer to pause/resume/cancel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepStatus {
    /// Id.
    pub id: i64,
    /// Name.
    pub name: String,
    /// State.
    pub state: SweepState,
    /// Cells in the grid.
    pub cells: u64,
    /// Episodes per cell.
    pub episodes_per_cell: u32,
    /// Scene pack hash the cells were addressed with.
    pub scene_pack: String,
    /// Launch time, Unix ms.
    pub created_at_ms: i64,
    /// Last state change, Unix ms.
    pub updated_at_ms: i64,
    /// Counts.
    pub progress: Progress,
    /// The sweep's backbones whose cells are not handed out because they kept failing (see
    /// [`PausedBackbone`]); `resume` clears them. Absent when there are none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub paused_backbones: Vec<PausedBackbone>,
    /// Episodes recorded per second over the last [`RATE_WINDOW_MS`] (orchestrator clock; the
    /// window is shorter for a sweep launched less than that ago). Absent in answers from an
    /// orchestrator that predates it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes_per_s: Option<f64>,
    /// Seconds until every episode is recorded at `episodes_per_s`; absent when nothing is left,
    /// or nothing was recorded in the window (stalled, paused, no workers). Under a stopping rule
    /// an upper bound: open cells count all of `max`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
    /// Adaptive stopping, for a sweep whose `episodes` is a stopping rule: the rule, and how many
    /// cells are open and stopped, by reason. Absent for a plain episode count.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopping: Option<StoppingStatus>,
}

/// [`SweepStatus::stopping`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StoppingStatus {
    /// The spec's rule.
    pub rule: crate::sweep::StoppingRule,
    /// Cells still open: the scheduler hands out their next episodes.
    pub open: u64,
    /// Stopped cells per reason, in [`crate::sweep::StopReason::ALL`]'s order (reasons with no
    /// cell left out).
    pub stopped: Vec<StopCount>,
    /// Episodes the stops left unrun: `max` minus where each cell stopped, summed.
    pub episodes_saved: u64,
}

/// One reason's stopped cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StopCount {
    /// Why they stopped.
    pub reason: crate::sweep::StopReason,
    /// How many cells.
    pub cells: u64,
    /// Episodes their stops left unrun.
    pub episodes_saved: u64,
}

/// `GET /api/sweeps/{id}/cells`: every cell of a sweep with its counts and, under a stopping
/// rule, where and why it stopped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CellStates {
    /// In the order of the cells' content addresses.
    pub cells: Vec<CellState>,
}

/// One cell of [`CellStates`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CellState {
    /// The content address.
    pub cell: String,
    /// `<suite>/<index>`.
    pub task: String,
    /// Canonical fault string.
    pub fault: String,
    /// Backbone name.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// The sweep's recorded episodes of the cell (below its stop, when stopped).
    pub n: u64,
    /// Of which successes.
    pub successes: u64,
    /// The last episode count the stopping rule looked at (0 for a plain count).
    pub looked: u32,
    /// Where and why the stopping rule stopped it; absent while open.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<crate::sweep::Stop>,
}

/// The window over which [`SweepStatus::episodes_per_s`] and [`WorkerStatus::episodes_per_s`]
/// count recorded episodes.
pub const RATE_WINDOW_MS: i64 = 60_000;

/// A backbone paused after `consecutive_failures` infrastructure errors in a row (no success or
/// task failure in between): its cells are not handed out, in any sweep, until a sweep that uses
/// it is resumed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PausedBackbone {
    /// The backbone name, as in the spec's `backbones`.
    pub backbone: String,
    /// When it was paused, Unix ms.
    pub since_ms: i64,
    /// Infrastructure errors in a row when it was paused.
    pub consecutive_failures: u64,
    /// The last error's reason, e.g. `policy server ws://gpu:8000 unreachable: ...`.
    pub last_reason: String,
}

/// `GET /api/sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SweepList {
    /// Newest first.
    pub sweeps: Vec<SweepStatus>,
}

/// One worker as the orchestrator has seen it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct WorkerStatus {
    /// Its name.
    pub worker: String,
    /// First claim or announce, Unix ms.
    pub first_seen_ms: i64,
    /// Last claim, report or heartbeat, Unix ms.
    pub last_seen_ms: i64,
    /// Leases it holds now.
    pub active_leases: u64,
    /// Episodes it recorded.
    pub episodes_recorded: u64,
    /// Infrastructure errors it reported.
    pub infra_errors: u64,
    /// Seen within the lease length (every connected worker claims, reports or heartbeats far
    /// more often than that, idle or not), and its Zenoh liveliness token has not disappeared
    /// since.
    #[serde(default)]
    pub connected: bool,
    /// Backbones it said it runs (empty: any, or it never announced).
    #[serde(default)]
    pub backbones: Vec<String>,
    /// Environment slots it said it has (0: never announced).
    #[serde(default)]
    pub env_slots: u32,
    /// Episodes it recorded per second over the last [`RATE_WINDOW_MS`].
    #[serde(default)]
    pub episodes_per_s: f64,
    /// What it runs now: one entry per active lease.
    #[serde(default)]
    pub running: Vec<RunningLease>,
}

/// One active lease: a worker running episodes of one cell.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RunningLease {
    /// The lease.
    pub lease_id: i64,
    /// Task.
    pub task: String,
    /// Fault string.
    pub fault: String,
    /// Backbone.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// Episodes granted under the lease.
    pub episodes: u32,
    /// Of which reported.
    pub reported: u32,
    /// When the lease lapses unless renewed, Unix ms.
    pub expires_at_ms: i64,
}

/// `GET /api/workers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct WorkerList {
    /// Most recently seen first.
    pub workers: Vec<WorkerStatus>,
}

/// `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Health {
    /// `ok` when the store answers.
    pub status: String,
}

/// Every error answer: `{"error": {"code": ..., "message": ..., "issues": [...]}}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ApiError {
    /// The error.
    pub error: ApiErrorBody,
}

/// The body of an [`ApiError`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ApiErrorBody {
    /// Stable machine-readable code: `bad_request`, `invalid_spec`, `unauthorized`, `not_found`,
    /// `method_not_allowed`, `conflict`, `payload_too_large`, `unsupported_media_type`, `no_data`
    /// (a figure or analysis needs cells the sweep lacks), `unavailable` (a figure cannot be
    /// rendered on this host), `internal`.
    pub code: String,
    /// What went wrong and what to do next.
    pub message: String,
    /// For `invalid_spec`: each broken rule.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub issues: Vec<SpecIssue>,
}
