//! Recorded episodes (issue 18): which episodes a sweep records ([`RecordPolicy`], the spec's
//! `record`), what a recording is made of ([`MediaRef`]: an MP4 of both LIBERO cameras and a
//! [`StepTrace`]), and the upload that carries one to the orchestrator ([`MediaUpload`]).
//!
//! Recording never changes an outcome: it is not part of a cell's content address, and a
//! worker renders a kept episode afterwards by replaying its actions in the same env (the env is
//! deterministic, so the frames are those of the run). Media are content-addressed by the SHA-256
//! of their bytes.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::fault::FaultSpec;
use crate::messages::EpisodeOutcome;
use crate::task::TaskId;

/// The frame stride a sweep records at unless it says otherwise: every 4th control step (5 frames
/// per second of LIBERO's 20 Hz control), plus the first and the last frame.
pub const DEFAULT_STRIDE: u32 = 4;

/// The largest `record_stride` a spec may ask for.
pub const MAX_STRIDE: u32 = 100;

/// [`RecordPolicy`]'s string form as a JSON Schema pattern.
pub const RECORD_POLICY_PATTERN: &str = "^(none|failures|all|sample:[1-9][0-9]{0,5})$";

/// Which of a sweep's episodes are recorded (video and step trace).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum RecordPolicy {
    /// None (the default): outcomes and metrics only.
    #[default]
    None,
    /// Every task failure (an infrastructure error is never recorded: it is run again).
    Failures,
    /// Every episode.
    All,
    /// The first K episodes of every cell (indices `0..K`: a prefix, so an adaptive sweep that
    /// stops a cell early still has them, and the same K picks the same episodes in every sweep).
    Sample(u32),
}

impl RecordPolicy {
    /// Whether a worker should keep the recording of `episode` once it ended with `outcome`.
    pub fn keeps(&self, episode: u32, outcome: &EpisodeOutcome) -> bool {
        match (self, outcome) {
            (_, EpisodeOutcome::InfraError { .. }) | (RecordPolicy::None, _) => false,
            (RecordPolicy::Failures, o) => *o == EpisodeOutcome::TaskFailure,
            (RecordPolicy::All, _) => true,
            (RecordPolicy::Sample(k), _) => episode < *k,
        }
    }

    /// Whether `episode` may be kept, before its outcome is known (so a worker records its
    /// actions only when it may need them).
    pub fn may_keep(&self, episode: u32) -> bool {
        match self {
            RecordPolicy::None => false,
            RecordPolicy::Failures | RecordPolicy::All => true,
            RecordPolicy::Sample(k) => episode < *k,
        }
    }

    /// `record = "none"`.
    pub fn is_none(&self) -> bool {
        *self == RecordPolicy::None
    }
}

/// A malformed [`RecordPolicy`] string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("record {given:?}: expected none, failures, all or sample:K (K ≥ 1 episodes per cell)")]
pub struct RecordPolicyError {
    given: String,
}

impl FromStr for RecordPolicy {
    type Err = RecordPolicyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || RecordPolicyError { given: s.into() };
        Ok(match s {
            "none" => RecordPolicy::None,
            "failures" => RecordPolicy::Failures,
            "all" => RecordPolicy::All,
            _ => {
                let k = s.strip_prefix("sample:").ok_or_else(err)?;
                if k.starts_with('0') || !k.bytes().all(|b| b.is_ascii_digit()) || k.len() > 6 {
                    return Err(err());
                }
                RecordPolicy::Sample(k.parse().map_err(|_| err())?)
            }
        })
    }
}

impl fmt::Display for RecordPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RecordPolicy::None => f.write_str("none"),
            RecordPolicy::Failures => f.write_str("failures"),
            RecordPolicy::All => f.write_str("all"),
            RecordPolicy::Sample(k) => write!(f, "sample:{k}"),
        }
    }
}

crate::serde_as_string!(RecordPolicy);

impl JsonSchema for RecordPolicy {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "RecordPolicy".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "Which episodes are recorded: `none`, `failures`, `all` or `sample:K` (the first K of every cell).",
            "type": "string",
            "pattern": RECORD_POLICY_PATTERN,
        })
    }
}

/// A media address: the SHA-256 of the bytes as 64 lowercase hex digits (checked when parsed, so
/// a malformed one is refused with the body's other errors).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MediaAddress(String);

impl MediaAddress {
    /// The address of `bytes`.
    pub fn of(bytes: &[u8]) -> MediaAddress {
        use sha2::Digest as _;
        MediaAddress(hex::encode(sha2::Sha256::digest(bytes)))
    }

    /// The hex digits.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl FromStr for MediaAddress {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
            Ok(MediaAddress(s.to_owned()))
        } else {
            Err(format!(
                "media address {s:?}: expected a SHA-256 as 64 lowercase hex digits"
            ))
        }
    }
}

impl fmt::Display for MediaAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

crate::serde_as_string!(MediaAddress);

/// [`MediaAddress`]'s form as a JSON Schema pattern.
pub const MEDIA_ADDRESS_PATTERN: &str = "^[0-9a-f]{64}$";

impl JsonSchema for MediaAddress {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "MediaAddress".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "A media address: the SHA-256 of the bytes, 64 lowercase hex digits.",
            "type": "string",
            "pattern": MEDIA_ADDRESS_PATTERN,
        })
    }
}

/// What a grant asks a worker to record: the policy and the frame stride of the newest running
/// sweep containing the cell that records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RecordRequest {
    /// Which episodes.
    pub policy: RecordPolicy,
    /// A frame every `stride` control steps (1..=[`MAX_STRIDE`]).
    #[schemars(range(min = 1, max = 100))]
    pub stride: u32,
}

/// What a piece of media is.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum MediaKind {
    /// H.264 in MP4: both cameras side by side, the task, fault, step and calibrator captioned.
    Video,
    /// The [`StepTrace`] as gzip-compressed JSON.
    Trace,
}

impl MediaKind {
    /// The HTTP content type of the stored bytes.
    pub fn content_type(&self) -> &'static str {
        match self {
            MediaKind::Video => "video/mp4",
            MediaKind::Trace => "application/json",
        }
    }

    /// The stored bytes' content encoding, if any.
    pub fn content_encoding(&self) -> Option<&'static str> {
        match self {
            MediaKind::Video => None,
            MediaKind::Trace => Some("gzip"),
        }
    }

    /// `video` or `trace`.
    pub fn as_str(&self) -> &'static str {
        match self {
            MediaKind::Video => "video",
            MediaKind::Trace => "trace",
        }
    }
}

impl FromStr for MediaKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "video" => Ok(MediaKind::Video),
            "trace" => Ok(MediaKind::Trace),
            _ => Err(format!("media kind {s:?}: expected video or trace")),
        }
    }
}

/// One stored piece of an episode's recording, as a report names it and an episode row links it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MediaRef {
    /// Video or trace.
    pub kind: MediaKind,
    /// SHA-256 of the bytes: the content address.
    pub sha256: MediaAddress,
    /// Size in bytes.
    pub bytes: u64,
    /// Video frames (0 for a trace).
    pub frames: u32,
    /// Control steps between frames (0 for a trace).
    pub stride: u32,
}

/// The bytes of one piece of media, sent by a worker before the report that names it
/// (`<ns>/rpc/media`, or `POST /api/worker/media`). Idempotent: the same bytes twice are stored
/// once.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MediaUpload {
    /// The worker sending it.
    #[schemars(length(min = 1))]
    pub worker: String,
    /// The lease the recorded episode ran under (must be the worker's).
    pub lease_id: i64,
    /// What it is.
    pub kind: MediaKind,
    /// SHA-256 of the decoded bytes (checked).
    pub sha256: MediaAddress,
    /// The bytes, base64 (standard alphabet, padded).
    pub data: String,
}

/// The orchestrator stored (or already had) the upload.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MediaAck {
    /// The stored content address.
    pub sha256: MediaAddress,
    /// Whether these bytes were new.
    pub new: bool,
}

/// Version of the [`StepTrace`] layout.
pub const TRACE_FORMAT: u32 = 1;

/// An episode step by step, for the dashboard's plots and for analysis: one entry per control step
/// (wait steps excluded), each the state after that step's action.
///
/// "Commanded" is what the same actions do on the healthy robot: the run's executed actions
/// replayed open loop with no fault, from the same init state. Under LIBERO's operational-space
/// controller a joint is never given a target position, so this is the motion the commands asked
/// of each joint; where it departs from the realised motion, the fault is at work. The twin is the
/// fault-free episode of the same cell row on the same init state, closed loop (the backbone and
/// calibrator reacting to a healthy robot): the path a paired comparison compares with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StepTrace {
    /// [`TRACE_FORMAT`].
    pub format: u32,
    /// The task.
    pub task: TaskId,
    /// Init state (= episode index).
    pub init: u32,
    /// The fault and its schedule.
    pub fault: FaultSpec,
    /// Backbone identity (`name@version`).
    pub backbone: String,
    /// Calibrator name.
    pub calibrator: String,
    /// How the episode ended.
    pub outcome: EpisodeOutcome,
    /// Wait steps run before the policy acted (not in the arrays).
    pub wait_steps: u32,
    /// The suite's step budget.
    pub max_steps: u32,
    /// The action executed (after the calibrator), per step.
    pub action: Vec<[f32; 7]>,
    /// The backbone's action before the calibrator; `action − base_action` is the residual.
    pub base_action: Vec<[f32; 7]>,
    /// Arm joint positions (rad).
    pub q: Vec<[f32; 7]>,
    /// Arm joint velocities (rad/s).
    pub qd: Vec<[f32; 7]>,
    /// Joint positions the same actions give the healthy robot.
    pub q_commanded: Vec<[f32; 7]>,
    /// Joint velocities the same actions give the healthy robot.
    pub qd_commanded: Vec<[f32; 7]>,
    /// Torque the controller commanded per arm joint (N·m).
    pub torque: Vec<[f32; 7]>,
    /// Constraint force on each arm joint (N·m): a lock's or a limit's reaction, and contacts.
    pub constraint_torque: Vec<[f32; 7]>,
    /// Whether the fault was acting at each step (its schedule).
    pub fault_active: Vec<bool>,
    /// Grip-site position (m).
    pub eef: Vec<[f32; 3]>,
    /// Grip-site position the same actions give the healthy robot.
    pub eef_commanded: Vec<[f32; 3]>,
    /// The fault-free twin's grip-site path (absent for a fault-free episode, which is its own
    /// twin).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin_eef: Option<Vec<[f32; 3]>>,
    /// How the twin ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin_outcome: Option<EpisodeOutcome>,
}

impl StepTrace {
    /// Control steps traced.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether no step was traced.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// The calibrator's residual per step (`action − base_action`).
    pub fn residual(&self) -> Vec<[f32; 7]> {
        self.action
            .iter()
            .zip(&self.base_action)
            .map(|(a, b)| std::array::from_fn(|i| a[i] - b[i]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policies_round_trip_keep_what_they_say_and_reject_the_rest() {
        for p in ["none", "failures", "all", "sample:3", "sample:50"] {
            assert_eq!(p.parse::<RecordPolicy>().unwrap().to_string(), p);
        }
        for bad in [
            "",
            "fail",
            "sample:",
            "sample:0",
            "sample:03",
            "sample:-1",
            "ALL",
        ] {
            let e = bad.parse::<RecordPolicy>().unwrap_err().to_string();
            assert!(e.contains("sample:K"), "{bad}: {e}");
        }
        let infra = EpisodeOutcome::InfraError { reason: "x".into() };
        let (ok, fail) = (EpisodeOutcome::Success, EpisodeOutcome::TaskFailure);
        assert!(RecordPolicy::Failures.keeps(7, &fail));
        assert!(!RecordPolicy::Failures.keeps(7, &ok));
        assert!(!RecordPolicy::All.keeps(0, &infra));
        assert!(RecordPolicy::All.keeps(9, &ok));
        assert!(RecordPolicy::Sample(2).keeps(1, &ok) && !RecordPolicy::Sample(2).keeps(2, &fail));
        assert!(!RecordPolicy::None.may_keep(0) && !RecordPolicy::Sample(2).may_keep(2));
        assert!(RecordPolicy::Failures.may_keep(40));
    }
}
