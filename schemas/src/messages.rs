//! Worker ⇄ orchestrator messages: cells, job claims and grants, episode reports and their acks,
//! heartbeats. Transport-independent: HTTP carries them as JSON bodies today, Zenoh queries and
//! publications carry the same JSON later.
//!
//! A worker's life: [`WorkerAnnounce`] (optional), then [`ClaimRequest`] → [`ClaimGrant`] with one
//! [`JobGrant`] per job; it runs the granted episodes of each job's [`CellDescription`], sends
//! [`EpisodeReport`]s (one by one or as a [`ReportBatch`]) and gets a [`ReportAck`] for each; it
//! keeps its leases alive with [`Heartbeat`] → [`HeartbeatAck`]; on shutdown it may hand back
//! unfinished leases with [`LeaseRelease`]. A report that was acked `recorded` or `duplicate` is
//! safe in the store: the worker may forget it.

use std::fmt;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::component::CalibratorSpec;
use crate::fault::FaultSpec;
use crate::metrics::EpisodeMetrics;
use crate::stall::StallRule;
use crate::sweep::BackboneTable;
use crate::task::TaskId;

/// Version of this message set; bumped on an incompatible change. The orchestrator refuses the
/// announce of a worker that speaks an older one, so an old worker never runs a cell whose meaning
/// it does not know.
///
/// - 1: the first.
/// - 2: a `range` fault narrows the joint's limits only (the study's definition); workers of
///   protocol 1 run it with the stiff limit that is `range-stiff` now (issue 15).
pub const PROTOCOL_VERSION: u32 = 2;

/// How a cell's episode index becomes an initial state and a seed. Part of every cell's content
/// address, so changing the rule changes every cell id (and nothing is silently reused).
///
/// Episode `i` starts from the task's init state `i`; every random source of the episode (env,
/// policy sampling, calibrator) is seeded with `seed + i` (wrapping), so episodes are independent of
/// which worker runs them and in which order.
pub const SEED_RULE: &str = "v1:init_state=i;seed=cell.seed+i";

/// A cell's content address: lowercase hex SHA-256 of [`CellDescription::canonical`].
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(transparent)]
pub struct CellId(pub String);

impl fmt::Display for CellId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Everything that determines a cell's episode outcomes, and nothing else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CellDescription {
    /// The LIBERO task (`<suite>/<index>`).
    pub task: TaskId,
    /// The joint fault as its canonical string (`none`, `lock:j2`, `range:j0:0.05`, `friction:j1:300`).
    pub fault: FaultSpec,
    /// The policy backbone, e.g. `scripted`.
    pub backbone: String,
    /// The backbone's configuration identity (`default` unless the spec names one).
    pub backbone_config: String,
    /// The calibrator (`none`, `cik`, `jparc:PATH`, …), on the wire as its string form.
    pub calibrator: CalibratorSpec,
    /// The calibrator checkpoint's hash (`default` unless the spec names one).
    pub calibrator_checkpoint: String,
    /// Base seed; episode `i` uses `seed + i` (see [`SEED_RULE`]).
    pub seed: u64,
    /// The seed rule the cell was expanded under; always [`SEED_RULE`] for cells made by this version.
    pub seed_rule: String,
    /// Hash of the scene pack the episodes must run on.
    pub scene_pack: String,
    /// Opt-in early termination (the spec's `stop_stalled`): an episode ends as a task failure
    /// once this stall rule holds. Part of the address only when set, so every cell made without
    /// it keeps its id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_stalled: Option<StallRule>,
}

impl CellDescription {
    /// The text that is hashed into the cell's id: one `key=value` line per field, in a fixed order,
    /// under a versioned header. (Not JSON, so that no serializer's key order or float printing can
    /// change an id.)
    pub fn canonical(&self) -> String {
        let mut text = format!(
            "faultgrid-cell/v1\ntask={}\nfault={}\nbackbone={}\nbackbone_config={}\ncalibrator={}\ncalibrator_checkpoint={}\nseed={}\nseed_rule={}\nscene_pack={}\n",
            self.task,
            self.fault,
            self.backbone,
            self.backbone_config,
            self.calibrator,
            self.calibrator_checkpoint,
            self.seed,
            self.seed_rule,
            self.scene_pack,
        );
        if let Some(rule) = self.stop_stalled {
            text.push_str(&format!("stop_stalled={rule}\n"));
        }
        text
    }

    /// The cell's content address.
    pub fn id(&self) -> CellId {
        CellId(hex::encode(Sha256::digest(self.canonical().as_bytes())))
    }

    /// The seed of episode `episode` under [`SEED_RULE`].
    pub fn episode_seed(&self, episode: u32) -> u64 {
        self.seed.wrapping_add(u64::from(episode))
    }
}

/// A worker says who it is and what it can run (sent on connect; Zenoh: with its liveliness token).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct WorkerAnnounce {
    /// Stable, unique worker name, e.g. `host-a/1234`.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// Backbones it can run; empty means any.
    #[serde(default)]
    pub backbones: Vec<String>,
    /// Environment slots (episodes it runs at once).
    #[serde(default)]
    pub env_slots: u32,
    /// The worker's faultgrid version.
    #[serde(default)]
    pub version: String,
    /// [`PROTOCOL_VERSION`] the worker speaks.
    #[serde(default)]
    pub protocol: u32,
}

/// A worker asks for up to `max_jobs` jobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ClaimRequest {
    /// Who claims.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// At most this many jobs (1..=256).
    pub max_jobs: u32,
    /// Only jobs of these backbones; empty means any.
    #[serde(default)]
    pub backbones: Vec<String>,
    /// The scene packs this worker runs on: its pack's hash and each of its tasks' own hashes.
    /// Only cells addressed with one of them (or with `unknown-pack`) are granted, so a worker on
    /// another pack is never handed work whose reports would be refused. Empty (older workers)
    /// means any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene_packs: Vec<String>,
}

/// The jobs granted to a claim; empty when nothing is runnable now (ask again later).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ClaimGrant {
    /// One per job, earliest episodes first.
    pub jobs: Vec<JobGrant>,
}

/// One job, leased to one worker until `lease_expires_at_ms` unless renewed by [`Heartbeat`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JobGrant {
    /// The job (a shard of one cell's episodes).
    pub job_id: i64,
    /// The lease to quote in every report and heartbeat for this job.
    pub lease_id: i64,
    /// When the lease lapses (Unix ms, orchestrator clock) unless renewed.
    pub lease_expires_at_ms: i64,
    /// How long a renewal extends it, in ms: heartbeat well within this.
    pub lease_ttl_ms: u64,
    /// The cell's content address; quote it in reports.
    pub cell_id: CellId,
    /// What to run.
    pub cell: CellDescription,
    /// The episode indices to run, ascending: the job's episodes not yet recorded.
    pub episodes: Vec<u32>,
    /// How to reach the cell's backbone: the `[backbone.NAME]` table of the newest running sweep
    /// that contains the cell (url, timeout, ...), when its spec has one. Not part of the cell's
    /// content address. A worker's own `--backbone NAME=KIND:URL` overrides it; absent from older
    /// orchestrators' grants.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backbone: Option<BackboneTable>,
    /// Which of these episodes to record, from the newest running sweep containing the cell that
    /// records; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<crate::record::RecordRequest>,
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EpisodeOutcome {
    /// The task's goal predicate held.
    Success,
    /// The episode ran to its step limit (or the policy gave up) without success.
    TaskFailure,
    /// The episode could not be run or finished (exception, simulator error, lost model server):
    /// never counted as a task failure; the episode is queued again.
    InfraError {
        /// What went wrong, for the operator.
        reason: String,
    },
}

impl EpisodeOutcome {
    /// Whether the task was solved.
    pub fn is_success(&self) -> bool {
        matches!(self, EpisodeOutcome::Success)
    }

    /// Whether the episode could not be run to a verdict (not a measurement).
    pub fn is_infra_error(&self) -> bool {
        matches!(self, EpisodeOutcome::InfraError { .. })
    }

    /// `success`, `task_failure` or `infra_error`, as stored and filtered on.
    pub fn name(&self) -> &'static str {
        match self {
            EpisodeOutcome::Success => "success",
            EpisodeOutcome::TaskFailure => "task_failure",
            EpisodeOutcome::InfraError { .. } => "infra_error",
        }
    }
}

/// What exactly produced an episode result.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Provenance {
    /// Hash of the scene pack the episode ran on.
    pub scene_pack: String,
    /// MuJoCo version, e.g. `3.3.0`.
    pub mujoco_version: String,
    /// Backbone identity (name and config or weights hash).
    pub backbone: String,
    /// Calibrator identity.
    pub calibrator: String,
    /// Calibrator checkpoint hash (`default` or `none` when there is none).
    #[serde(default)]
    pub calibrator_checkpoint: String,
}

/// The result of one episode of a leased job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeReport {
    /// The lease the episode was granted under.
    pub lease_id: i64,
    /// The cell (must be the lease's job's cell).
    pub cell_id: CellId,
    /// The episode index (must be one the lease granted).
    pub episode: u32,
    /// How it ended.
    pub outcome: EpisodeOutcome,
    /// Control steps executed (wait steps included).
    pub steps: u32,
    /// Wall-clock seconds the episode took on the worker.
    pub wall_time_s: f64,
    /// Who ran it.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// What produced it.
    pub provenance: Provenance,
    /// What the episode measured (empty for an infra error), stored as given.
    #[serde(default)]
    pub metrics: EpisodeMetrics,
    /// The episode's recording, uploaded before this report ([`crate::record::MediaUpload`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub media: Vec<crate::record::MediaRef>,
}

/// Several reports in one message (one store transaction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReportBatch {
    /// The reports, any leases, any order.
    pub reports: Vec<EpisodeReport>,
}

/// What the orchestrator did with one report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum AckStatus {
    /// Stored: this is the episode's result.
    Recorded,
    /// The episode was already recorded (a retransmission, or another lease finished it first):
    /// nothing changed.
    Duplicate,
    /// An infrastructure error was logged; the episode will be run again.
    Requeued,
    /// Not stored: the report does not match its lease (unknown lease, wrong cell, episode not
    /// granted). Resending it will not help.
    Rejected {
        /// Why.
        reason: String,
    },
}

/// The answer to one [`EpisodeReport`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ReportAck {
    /// The report's lease.
    pub lease_id: i64,
    /// The report's episode.
    pub episode: u32,
    /// What happened.
    #[serde(flatten)]
    pub status: AckStatus,
}

/// The answer to a [`ReportBatch`]: one ack per report, in order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ReportBatchAck {
    /// Acks in the batch's order.
    pub acks: Vec<ReportAck>,
}

/// A worker renews its leases (and says it is alive).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Heartbeat {
    /// Who.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// The leases it is still working on.
    #[serde(default)]
    pub leases: Vec<i64>,
}

/// The answer to a [`Heartbeat`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct HeartbeatAck {
    /// Leases extended by `lease_ttl_ms` from now.
    pub renewed: Vec<i64>,
    /// Leases that are no longer this worker's (expired, finished, released or unknown): their
    /// job may already run elsewhere. Results for them are still accepted while not recorded.
    pub lost: Vec<i64>,
    /// The lease length, in ms.
    pub lease_ttl_ms: u64,
}

/// A worker hands back leases it will not finish (e.g. draining on SIGTERM); their jobs return
/// to the queue at once, without counting as a failed attempt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LeaseRelease {
    /// Who.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// The leases handed back; empty means all of the worker's.
    #[serde(default)]
    pub leases: Vec<i64>,
}

/// The answer to a [`LeaseRelease`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ReleaseAck {
    /// Leases released (their jobs re-queued).
    pub released: Vec<i64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> CellDescription {
        CellDescription {
            task: "libero_spatial/3".parse().unwrap(),
            fault: "lock:j2".parse().unwrap(),
            backbone: "scripted".into(),
            backbone_config: "default".into(),
            calibrator: CalibratorSpec::None,
            calibrator_checkpoint: "default".into(),
            seed: 0,
            seed_rule: SEED_RULE.into(),
            scene_pack: "unknown-pack".into(),
            stop_stalled: None,
        }
    }

    #[test]
    fn cell_id_is_stable_and_covers_every_field() {
        let base = cell();
        // Pinned: changing the canonical form changes every stored cell id.
        assert_eq!(
            base.id().0,
            "1df1594949ea755167b96b67a32b14a95cd2785d890f106f294bd7ccc73882e8"
        );
        assert_eq!(base.id(), cell().id());
        let variants: [fn(&mut CellDescription); 10] = [
            |c| c.task = "libero_spatial/4".parse().unwrap(),
            |c| c.fault = "lock:j3".parse().unwrap(),
            |c| c.backbone = "pi05".into(),
            |c| c.backbone_config = "cfg2".into(),
            |c| c.calibrator = CalibratorSpec::Cik,
            |c| c.calibrator_checkpoint = "abc".into(),
            |c| c.seed = 1,
            |c| c.seed_rule = "v2".into(),
            |c| c.scene_pack = "pack2".into(),
            |c| c.stop_stalled = Some("w60-r10mm".parse().unwrap()),
        ];
        for change in variants {
            let mut c = cell();
            change(&mut c);
            assert_ne!(c.id(), base.id(), "{}", c.canonical());
        }
    }

    #[test]
    fn outcome_is_internally_tagged() {
        let o: EpisodeOutcome =
            serde_json::from_str(r#"{"kind":"infra_error","reason":"segfault"}"#).unwrap();
        assert_eq!(
            o,
            EpisodeOutcome::InfraError {
                reason: "segfault".into()
            }
        );
        assert_eq!(
            serde_json::to_string(&EpisodeOutcome::Success).unwrap(),
            r#"{"kind":"success"}"#
        );
        let ack = ReportAck {
            lease_id: 1,
            episode: 2,
            status: AckStatus::Rejected { reason: "x".into() },
        };
        assert_eq!(
            serde_json::to_string(&ack).unwrap(),
            r#"{"lease_id":1,"episode":2,"status":"rejected","reason":"x"}"#
        );
    }
}
