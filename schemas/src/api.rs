//! HTTP API bodies of the orchestrator (`/api/...`), shared by the server and the CLI client.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::messages::{CellId, EpisodeOutcome, Provenance};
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

/// A results axis for `group_by`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// LIBERO suite.
    Suite,
    /// Task (`<suite>/<index>`).
    Task,
    /// Fault kind: none, lock, range, range-stiff, friction.
    Fault,
    /// Fault level (range ratio or friction scale; null for none and lock).
    Level,
    /// Faulted joint (null for the fault-free cell).
    Joint,
    /// Backbone.
    Backbone,
    /// Calibrator.
    Calibrator,
    /// Fault accumulation: the step at which the fault was released (its schedule `@0..N`, from
    /// a spec's `release_at`); null for a fault that lasts the whole episode.
    ReleaseAt,
}

impl Axis {
    /// Every axis, in table order.
    pub const ALL: [Axis; 8] = [
        Axis::Suite,
        Axis::Task,
        Axis::Fault,
        Axis::Level,
        Axis::Joint,
        Axis::Backbone,
        Axis::Calibrator,
        Axis::ReleaseAt,
    ];

    /// The axis's name in `group_by` and in result rows.
    pub fn as_str(self) -> &'static str {
        match self {
            Axis::Suite => "suite",
            Axis::Task => "task",
            Axis::Fault => "fault",
            Axis::Level => "level",
            Axis::Joint => "joint",
            Axis::Backbone => "backbone",
            Axis::Calibrator => "calibrator",
            Axis::ReleaseAt => "release_at",
        }
    }

    /// Parses a comma-separated `group_by` list (empty string: no grouping). Duplicates are an error.
    pub fn parse_list(s: &str) -> Result<Vec<Axis>, AxisError> {
        let mut axes = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let axis: Axis = part.parse()?;
            if axes.contains(&axis) {
                return Err(AxisError(format!("`{part}` is listed twice")));
            }
            axes.push(axis);
        }
        Ok(axes)
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A `group_by` value that is not a list of axes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad group_by: {0}; axes are suite, task, fault, level, joint, backbone, calibrator, release_at"
)]
pub struct AxisError(pub String);

impl FromStr for Axis {
    type Err = AxisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Axis::ALL
            .into_iter()
            .find(|a| a.as_str() == s)
            .ok_or_else(|| AxisError(format!("unknown axis `{s}`")))
    }
}

/// `GET /api/sweeps/{id}/results`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ResultsTable {
    /// The sweep.
    pub sweep_id: i64,
    /// The axes rows are grouped by, in the order asked.
    pub group_by: Vec<Axis>,
    /// One row per group, ordered by the group's values.
    pub rows: Vec<ResultRow>,
}

/// Success statistics of one group of cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ResultRow {
    /// The group's value on each `group_by` axis (`null` for a fault-free cell's joint and level).
    pub group: BTreeMap<String, serde_json::Value>,
    /// Recorded episodes (successes + task failures; infrastructure errors excluded).
    pub n: u64,
    /// Successes.
    pub successes: u64,
    /// `successes / n`; null when `n = 0`.
    pub rate: Option<f64>,
    /// Lower end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_low: Option<f64>,
    /// Upper end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_high: Option<f64>,
    /// Infrastructure errors logged in the group (retried, never counted in `n`).
    pub infra_errors: u64,
    /// The mean over the group's cells of each cell's own rate (cells without episodes left
    /// out): what the study's tables average. Equal to `rate` when every cell has the same `n`;
    /// under a stopping rule cells stop at different counts, and this, not the pooled `rate`, is
    /// the group's unbiased summary. Absent when no cell has episodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_mean_rate: Option<f64>,
    /// The group's faulted episodes against their fault-free twins' episodes of the same init
    /// states; absent for a group of fault-free cells or one with no pairs yet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus_fault_free: Option<PairedDifference>,
}

/// A group's faulted episodes paired with the fault-free episodes of the same task, backbone,
/// calibrator and init state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PairedDifference {
    /// Pairs: episodes recorded in both the faulted cell and its fault-free twin.
    pub pairs: u64,
    /// Pairs the fault-free episode solved and the faulted one did not.
    pub only_fault_free: u64,
    /// Pairs the faulted episode solved and the fault-free one did not.
    pub only_faulted: u64,
    /// Faulted success rate minus fault-free on the pairs.
    pub delta: f64,
    /// Newcombe's 95% interval for `delta` from paired data.
    pub ci95_low: f64,
    /// Its upper end.
    pub ci95_high: f64,
    /// The exact McNemar test's two-sided p-value (no difference between the two).
    pub p_value: f64,
}

/// One recorded episode (or, with `outcome=infra_error`, one logged infrastructure error).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeRecord {
    /// Pagination cursor of this record.
    pub id: i64,
    /// The cell.
    pub cell_id: CellId,
    /// Task.
    pub task: String,
    /// Fault string.
    pub fault: String,
    /// Backbone.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// Episode index.
    pub episode: u32,
    /// Outcome.
    pub outcome: EpisodeOutcome,
    /// Control steps.
    pub steps: u32,
    /// Wall seconds on the worker.
    pub wall_time_s: f64,
    /// Worker.
    pub worker: String,
    /// Lease it was reported under.
    pub lease_id: i64,
    /// Provenance as reported.
    pub provenance: Provenance,
    /// Metrics as reported.
    pub metrics: crate::metrics::EpisodeMetrics,
    /// When it was stored, Unix ms.
    pub recorded_at_ms: i64,
}

/// Filters and cursor of `GET /api/sweeps/{id}/episodes`, as its query string carries them: the
/// client writes one, the server reads the same type. `None` leaves a filter out; the server
/// checks the values and answers 400 for a bad one.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpisodeQuery {
    /// `success`, `task_failure` or `infra_error` (the latter lists logged errors).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<String>,
    /// Suite name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub suite: Option<String>,
    /// Task id `<suite>/<index>`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Fault kind (`none`, `lock`, `range`, `friction`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Joint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint: Option<u8>,
    /// Backbone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backbone: Option<String>,
    /// Calibrator.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibrator: Option<String>,
    /// Cell id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cell: Option<String>,
    /// Worker.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    /// Fault level (`level=0.5`); `Some(None)` (`level=none`) is the cells without one (none,
    /// lock).
    #[serde(skip_serializing_if = "Option::is_none", with = "none_or")]
    pub level: Option<Option<f64>>,
    /// Release step (`release_at=20`); `Some(None)` (`release_at=none`) is the faults that last
    /// the whole episode.
    #[serde(skip_serializing_if = "Option::is_none", with = "none_or")]
    pub release_at: Option<Option<u32>>,
    /// Records with id greater than this (a page's `next_after`) [default: 0, from the start].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub after: Option<i64>,
    /// Page size, 1..=[`EpisodeQuery::MAX_LIMIT`] [default: [`EpisodeQuery::DEFAULT_LIMIT`]].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limit: Option<u32>,
}

impl EpisodeQuery {
    /// The parameters whose values are integers (`release_at` also takes `none`).
    pub const INTEGERS: &[&str] = &["joint", "release_at", "after", "limit"];

    /// Page size when the query gives none.
    pub const DEFAULT_LIMIT: u32 = 100;
    /// Largest page.
    pub const MAX_LIMIT: u32 = 1000;

    /// Records after this id.
    pub fn after(&self) -> i64 {
        self.after.unwrap_or(0)
    }

    /// The page size.
    pub fn limit(&self) -> u32 {
        self.limit.unwrap_or(Self::DEFAULT_LIMIT)
    }
}

/// An optional filter whose "no value" is spelled `none` in the query string: absent is
/// `None`, `none` is `Some(None)`, a value is `Some(Some(v))`.
mod none_or {
    use std::fmt::Display;
    use std::str::FromStr;

    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<T: Display, S: Serializer>(
        v: &Option<Option<T>>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        // Display of f64 is the shortest form that parses back to the same value.
        match v {
            Some(Some(v)) => s.collect_str(v),
            Some(None) | None => s.serialize_str("none"),
        }
    }

    pub fn deserialize<'de, T: FromStr, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<Option<T>>, D::Error> {
        let text = String::deserialize(d)?;
        if text == "none" {
            return Ok(Some(None));
        }
        text.parse().map(|v| Some(Some(v))).map_err(|_| {
            serde::de::Error::custom(format!(
                "bad value `{text}`: expected a number, or `none` for the cells without one"
            ))
        })
    }
}

/// `GET /api/sweeps/{id}/episodes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodePage {
    /// Records in id order.
    pub episodes: Vec<EpisodeRecord>,
    /// Pass as `after` for the next page; null on the last page.
    pub next_after: Option<i64>,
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

/// `faultgrid calibrator embed`: the regime encoder's latents `u` on rollouts under each fault,
/// projected onto their first two principal components (the study's embedding figure).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddingReport {
    /// Hash of the checkpoint whose encoder made the latents.
    pub encoder: String,
    /// Backbone identity that drove the rollouts (no calibrator).
    pub backbone: String,
    /// Latent dimension d_u.
    pub latent_dim: usize,
    /// Share of the latents' variance along each of the two components.
    pub explained: [f64; 2],
    /// One per chunk boundary of every rollout.
    pub points: Vec<EmbeddingPoint>,
}

/// One latent, projected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddingPoint {
    /// The rollout's fault, e.g. `lock:j2`, `friction:j4:300`, `none`.
    pub fault: String,
    /// The fault's kind: `none`, `lock`, `range`, `friction`.
    pub kind: String,
    /// The faulted joint (`None` fault-free).
    pub joint: Option<u8>,
    /// Task.
    pub task: String,
    /// Init state.
    pub init: usize,
    /// Control step (from the first action) at which the latent was taken.
    pub step: usize,
    /// First principal component.
    pub x: f64,
    /// Second principal component.
    pub y: f64,
}

/// `GET /api/sweeps/{id}/sensitivity`: usage-weighted end-effector sensitivity per joint (the
/// study's appendix B) next to the success of a whole-episode lock of that joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensitivityReport {
    /// The sweep.
    pub sweep_id: i64,
    /// One per (backbone, calibrator) of the sweep with a fault-free cell; the study's is the
    /// base policy's (`calibrator = "none"`).
    pub groups: Vec<SensitivityGroup>,
}

/// The sensitivity of one policy (backbone + calibrator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensitivityGroup {
    /// Backbone.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// Successful fault-free episodes the averages are over (|D|).
    pub episodes: u64,
    /// Successful fault-free episodes left out because their worker did not record the
    /// sensitivity metrics (`joint_span`, `probe_jacobian_norm`): recorded by an older worker.
    pub episodes_without_metrics: u64,
    /// Joints 0..=6.
    pub joints: Vec<JointSensitivity>,
}

/// One joint's sensitivity and lock success.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointSensitivity {
    /// 0-based arm joint.
    pub joint: u8,
    /// ū_j: mean over episodes of the joint's range used divided by its limit span.
    pub usage: f64,
    /// κ̄_j: mean over episodes of the per-step maximum, over the gripper probe sites, of the
    /// translational Jacobian column norm ‖J_s[:, j]‖ (m/rad).
    pub kappa: f64,
    /// S(j) = ū_j κ̄_j.
    pub sensitivity: f64,
    /// S(j) / max_k S(k); 0 when every S is 0.
    pub normalised: f64,
    /// Success of the cells that lock this joint for the whole episode, for this policy; absent
    /// when the sweep has none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lock: Option<RateSummary>,
}

/// A success rate with its count and Wilson 95% interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RateSummary {
    /// Recorded episodes.
    pub n: u64,
    /// Successes.
    pub successes: u64,
    /// `successes / n`; null when `n = 0`.
    pub rate: Option<f64>,
    /// Lower end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_low: Option<f64>,
    /// Upper end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_high: Option<f64>,
}

impl From<&ResultRow> for RateSummary {
    fn from(r: &ResultRow) -> Self {
        RateSummary {
            n: r.n,
            successes: r.successes,
            rate: r.rate,
            ci95_low: r.ci95_low,
            ci95_high: r.ci95_high,
        }
    }
}

/// A figure of `GET /api/sweeps/{id}/figures/{kind}` and `faultgrid results plot --kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum FigureKind {
    /// Success rate per joint × fault level, one panel per backbone and calibrator.
    Heatmap,
    /// Success rate against friction scale, one line per joint (and policy), fault-free at 1.
    FrictionCurve,
    /// Success rate against the step a lock was released at (`release_at`), fault-free at 0.
    Accumulation,
    /// Normalised usage-weighted sensitivity per joint beside lock success per joint.
    Sensitivity,
}

impl FigureKind {
    /// Every kind.
    pub const ALL: [FigureKind; 4] = [
        FigureKind::Heatmap,
        FigureKind::FrictionCurve,
        FigureKind::Accumulation,
        FigureKind::Sensitivity,
    ];

    /// The kind's name in URLs and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            FigureKind::Heatmap => "heatmap",
            FigureKind::FrictionCurve => "friction-curve",
            FigureKind::Accumulation => "accumulation",
            FigureKind::Sensitivity => "sensitivity",
        }
    }
}

impl fmt::Display for FigureKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for FigureKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FigureKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown figure `{s}`: expected heatmap, friction-curve, accumulation or sensitivity"
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the client writes (reqwest's `.query`) and the server reads (axum's `Query`): both
    /// are `serde_urlencoded`.
    #[test]
    fn the_episode_query_string_names_every_filter_and_reads_back_the_same() {
        assert_eq!(
            serde_urlencoded::to_string(EpisodeQuery::default()).unwrap(),
            ""
        );
        let q = EpisodeQuery {
            outcome: Some("success".into()),
            suite: Some("libero_goal".into()),
            task: Some("libero_goal/1".into()),
            fault: Some("friction".into()),
            joint: Some(3),
            backbone: Some("scripted".into()),
            calibrator: Some("jparc:/ckpt a".into()),
            cell: Some("abc".into()),
            worker: Some("w1".into()),
            level: Some(Some(0.1)),
            release_at: Some(None),
            after: Some(42),
            limit: Some(7),
        };
        let text = serde_urlencoded::to_string(&q).unwrap();
        assert_eq!(
            text,
            "outcome=success&suite=libero_goal&task=libero_goal%2F1&fault=friction&joint=3&\
             backbone=scripted&calibrator=jparc%3A%2Fckpt+a&cell=abc&worker=w1&level=0.1&\
             release_at=none&after=42&limit=7"
        );
        assert_eq!(
            serde_urlencoded::from_str::<EpisodeQuery>(&text).unwrap(),
            q
        );
        let q = EpisodeQuery {
            level: Some(None),
            release_at: Some(Some(40)),
            ..EpisodeQuery::default()
        };
        let text = serde_urlencoded::to_string(&q).unwrap();
        assert_eq!(text, "level=none&release_at=40");
        assert_eq!(
            serde_urlencoded::from_str::<EpisodeQuery>(&text).unwrap(),
            q
        );
        assert_eq!((q.after(), q.limit()), (0, EpisodeQuery::DEFAULT_LIMIT));
    }

    #[test]
    fn a_bad_episode_filter_value_says_what_it_expected() {
        let err = serde_urlencoded::from_str::<EpisodeQuery>("level=high").unwrap_err();
        assert!(err.to_string().contains("bad value `high`"), "{err}");
        assert!(serde_urlencoded::from_str::<EpisodeQuery>("joint=x").is_err());
    }
}
