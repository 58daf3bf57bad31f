//! What an episode measured: [`Measurements`] (the runtime's record of one rollout) and
//! [`EpisodeMetrics`], the typed `metrics` of an [`crate::EpisodeReport`] and of every stored
//! episode.
//!
//! On the wire `metrics` is one flat JSON object, as it always was: the measurement fields, the
//! run's bookkeeping (`task_hash`, `replans`, `policy_s`, `env_s`, `max_steps`) and any
//! calibrator attachment (e.g. the J-PARC teacher's rollouts, [`EpisodeMetrics::extensions`]) side
//! by side. Every part is optional: an infra-error report carries `{}`, and rows recorded by older
//! workers lack the fields added since.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::stall::StallRule;

/// Measurements over one episode (control steps only; wait steps excluded).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Measurements {
    /// Each goal atom's value at the end.
    pub atoms: Vec<bool>,
    /// Per goal atom, how far it is from holding at the end: horizontal distance (m) from the
    /// object to its target's centre for On/In, joint distance (rad or m) past the threshold
    /// still to go for Open/Close/TurnOn/TurnOff (0 once it holds).
    pub goal_residual: Vec<f64>,
    /// Lowest position of each arm joint (rad).
    pub joint_min: [f64; 7],
    /// Highest position of each arm joint (rad).
    pub joint_max: [f64; 7],
    /// `joint_max − joint_min` per joint: how much of each joint the episode used.
    pub joint_range_used: [f64; 7],
    /// Length of the grip site's path (m).
    pub eef_path_m: f64,
    /// Grip-site position at the end.
    pub final_eef_pos: [f64; 3],
    /// `q_max − q_min` of each arm joint's limits on the healthy robot (rad): what
    /// `joint_range_used` is a fraction of in the study's joint usage. Absent in rows recorded
    /// before the sensitivity analysis existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_span: Option<[f64; 7]>,
    /// Per arm joint, the mean over control steps of the largest translational Jacobian column
    /// norm over the gripper's probe sites (m/rad). Absent like `joint_span`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe_jacobian_norm: Option<[f64; 7]>,
    /// For each of [`crate::stall::STALL_PROBES`] that held at some control step, the first such
    /// step: where that rule would have ended the episode. A rule that never held is absent.
    /// Absent (`None`) in rows recorded before issue 17.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(schema_with = "crate::stall::stalled_at_schema")]
    pub stalled_at: Option<BTreeMap<StallRule, u32>>,
}

/// The `metrics` of an episode report and of a stored episode.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[schemars(transform = measurements_come_together)]
pub struct EpisodeMetrics {
    /// What the rollout measured; `None` in infra-error reports (nothing ran to the end).
    #[serde(flatten, default, deserialize_with = "all_or_none")]
    pub measurements: Option<Measurements>,
    /// Content hash of the task's scene (the pack's per-task hash) the episode ran on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_hash: Option<String>,
    /// Policy queries the episode made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replans: Option<u32>,
    /// Seconds spent in the backbone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_s: Option<f64>,
    /// Seconds spent in `env.step`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_s: Option<f64>,
    /// The suite's step budget the episode ran under.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<u32>,
    /// The stall rule that ended the episode early (the cell's `stop_stalled`), at the report's
    /// `steps`; absent for an episode that ran to success or to its budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(schema_with = "crate::stall::optional_rule_schema")]
    pub ended_stalled: Option<StallRule>,
    /// Anything else, stored as given: a calibrator's attachments (the J-PARC teacher's
    /// `jparc_teacher` rollouts) and fields this version does not know.
    #[serde(flatten)]
    pub extensions: BTreeMap<String, serde_json::Value>,
}

/// The fields of [`Measurements`] that an episode that ran always has: one of them brings all.
const TOGETHER: [&str; 7] = [
    "atoms",
    "goal_residual",
    "joint_min",
    "joint_max",
    "joint_range_used",
    "eef_path_m",
    "final_eef_pos",
];

/// `EpisodeMetrics::measurements`: [`TOGETHER`] all or none (and `joint_span` or
/// `probe_jacobian_norm`, even as `null`, only with them). A flattened `Option` alone would read
/// a malformed or partial set as `None` and drop what was sent.
fn all_or_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Measurements>, D::Error> {
    use serde::de::Error as _;
    /// Present (`Some`, even as `Some(None)` for `null`) or absent (`None`).
    fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(
        d: D,
    ) -> Result<Option<Option<T>>, D::Error> {
        Option::<T>::deserialize(d).map(Some)
    }
    /// Every field optional, each with its own type: a wrong type is an error, an absent one
    /// is not.
    #[derive(Deserialize)]
    struct Sent {
        atoms: Option<Vec<bool>>,
        goal_residual: Option<Vec<f64>>,
        joint_min: Option<[f64; 7]>,
        joint_max: Option<[f64; 7]>,
        joint_range_used: Option<[f64; 7]>,
        eef_path_m: Option<f64>,
        final_eef_pos: Option<[f64; 3]>,
        #[serde(default, deserialize_with = "present")]
        joint_span: Option<Option<[f64; 7]>>,
        #[serde(default, deserialize_with = "present")]
        probe_jacobian_norm: Option<Option<[f64; 7]>>,
        #[serde(default, deserialize_with = "present")]
        stalled_at: Option<Option<BTreeMap<StallRule, u32>>>,
    }
    let s = Sent::deserialize(d)?;
    match (
        s.atoms,
        s.goal_residual,
        s.joint_min,
        s.joint_max,
        s.joint_range_used,
        s.eef_path_m,
        s.final_eef_pos,
    ) {
        (
            Some(atoms),
            Some(goal_residual),
            Some(joint_min),
            Some(joint_max),
            Some(joint_range_used),
            Some(eef_path_m),
            Some(final_eef_pos),
        ) => Ok(Some(Measurements {
            atoms,
            goal_residual,
            joint_min,
            joint_max,
            joint_range_used,
            eef_path_m,
            final_eef_pos,
            joint_span: s.joint_span.flatten(),
            probe_jacobian_norm: s.probe_jacobian_norm.flatten(),
            stalled_at: s.stalled_at.flatten(),
        })),
        (None, None, None, None, None, None, None)
            if s.joint_span.is_none()
                && s.probe_jacobian_norm.is_none()
                && s.stalled_at.is_none() =>
        {
            Ok(None)
        }
        _ => Err(D::Error::custom(format!(
            "measurements are all or nothing: {} come together (joint_span, \
             probe_jacobian_norm and stalled_at only with them)",
            TOGETHER.join(", ")
        ))),
    }
}

/// [`all_or_none`] in the schema: each measurement field requires [`TOGETHER`].
fn measurements_come_together(schema: &mut schemars::Schema) {
    let dependent: serde_json::Map<String, serde_json::Value> = TOGETHER
        .iter()
        .chain(&["joint_span", "probe_jacobian_norm", "stalled_at"])
        .map(|field| {
            let others: Vec<&str> = TOGETHER.iter().copied().filter(|o| o != field).collect();
            ((*field).to_owned(), serde_json::json!(others))
        })
        .collect();
    schema.insert("dependentRequired".into(), dependent.into());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured() -> serde_json::Value {
        serde_json::json!({
            "atoms": [true, false],
            "goal_residual": [0.0, 0.02],
            "joint_min": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "joint_max": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
            "joint_range_used": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
            "eef_path_m": 0.8,
            "final_eef_pos": [0.1, 0.2, 0.3],
            "joint_span": [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
            "probe_jacobian_norm": [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
            "stalled_at": {"w20-r5mm": 140, "w100-r20mm": 190},
            "task_hash": "abc",
            "replans": 18,
            "policy_s": 0.5,
            "env_s": 1.5,
            "max_steps": 300,
            "jparc_teacher": {"format": 1},
        })
    }

    #[test]
    fn malformed_or_partial_measurements_are_refused_not_dropped() {
        let mut bad = measured();
        bad["probe_jacobian_norm"] = serde_json::json!({});
        let e = serde_json::from_value::<EpisodeMetrics>(bad).unwrap_err();
        assert!(e.to_string().contains("invalid type: map"), "{e}");
        let mut partial = measured();
        partial.as_object_mut().unwrap().remove("eef_path_m");
        let e = serde_json::from_value::<EpisodeMetrics>(partial).unwrap_err();
        assert!(e.to_string().contains("all or nothing"), "{e}");
        let alone = serde_json::from_str::<EpisodeMetrics>(r#"{"joint_span": null}"#);
        assert!(
            alone.is_err(),
            "joint_span comes only with the measurements"
        );
        let none: EpisodeMetrics = serde_json::from_str(r#"{"replans": 3}"#).unwrap();
        assert_eq!(none.measurements, None);
    }

    #[test]
    fn a_worker_report_parses_into_its_parts_and_serialises_back_to_the_same_object() {
        let m: EpisodeMetrics = serde_json::from_value(measured()).unwrap();
        let got = m.measurements.as_ref().expect("measurements parse");
        assert_eq!(got.atoms, [true, false]);
        assert_eq!(got.joint_span, Some([2.0; 7]));
        assert_eq!(m.replans, Some(18));
        assert_eq!(m.max_steps, Some(300));
        assert_eq!(
            m.extensions.keys().collect::<Vec<_>>(),
            ["jparc_teacher"],
            "only the attachment is left over"
        );
        assert_eq!(serde_json::to_value(&m).unwrap(), measured());
    }

    #[test]
    fn an_infra_error_report_is_the_empty_object() {
        let m: EpisodeMetrics = serde_json::from_str("{}").unwrap();
        assert_eq!(m, EpisodeMetrics::default());
        assert_eq!(serde_json::to_string(&m).unwrap(), "{}");
    }

    #[test]
    fn rows_of_older_workers_parse_without_the_newer_fields() {
        let mut old = measured();
        let o = old.as_object_mut().unwrap();
        o.remove("joint_span");
        o.remove("probe_jacobian_norm");
        o.remove("stalled_at");
        let m: EpisodeMetrics = serde_json::from_value(old).unwrap();
        let got = m.measurements.expect("older measurements still parse");
        assert_eq!((got.joint_span, got.probe_jacobian_norm), (None, None));
        assert!(m.extensions.contains_key("jparc_teacher"));
    }

    #[test]
    fn unknown_metrics_are_kept_as_extensions() {
        let text = r#"{"final_ee_error_m": 0.012, "replans": 18}"#;
        let m: EpisodeMetrics = serde_json::from_str(text).unwrap();
        assert_eq!(m.measurements, None, "no measurement fields");
        assert_eq!(m.replans, Some(18));
        assert_eq!(m.extensions["final_ee_error_m"], serde_json::json!(0.012));
    }
}
