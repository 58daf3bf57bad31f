//! JSON Schema (draft 2020-12) of every file and wire type, generated from the Rust types.
//!
//! The generated documents are checked in under `schemas/json/` (one file per root type, named by
//! [`documents`]); `tests/json_schema_files.rs` fails when they drift from the types, and
//! `FAULTGRID_BLESS=1 cargo test -p faultgrid-schemas` rewrites them.
//!
//! [`Suite`], [`TaskId`], [`FaultSpec`], [`CalibratorSpec`] and [`BackboneSpec`] are (de)serialised
//! by hand as strings, so their schemas
//! are written here rather than derived.

use std::borrow::Cow;

use schemars::{JsonSchema, Schema, SchemaGenerator, json_schema};
use serde_json::Value;

use crate::api;
use crate::component::{BackboneSpec, CalibratorSpec};
use crate::fault::FaultSpec;
use crate::messages;
use crate::record;
use crate::sweep;
use crate::task::{Suite, TaskId};

impl JsonSchema for Suite {
    fn schema_name() -> Cow<'static, str> {
        "Suite".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        let names: Vec<&str> = Suite::ALL.iter().map(|s| s.as_str()).collect();
        json_schema!({ "description": "A LIBERO benchmark suite.", "type": "string", "enum": names })
    }
}

impl JsonSchema for TaskId {
    fn schema_name() -> Cow<'static, str> {
        "TaskId".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "A LIBERO task as `<suite>/<0-based index>`, e.g. `libero_spatial/3`.",
            "type": "string",
            "pattern": "^(libero_spatial|libero_object|libero_goal|libero_10|libero_90)/[0-9]+$"
        })
    }
}

impl JsonSchema for FaultSpec {
    fn schema_name() -> Cow<'static, str> {
        "FaultSpec".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "A joint fault as its canonical string: `none`, `lock:jK`, `range:jK:RATIO`, `friction:jK:SCALE[:key=value...]`, optionally followed by a schedule `@START..[END]`.",
            "type": "string",
            "pattern": "^(none|lock:j[0-6]|range:j[0-6]:[^:@]+|friction:j[0-6]:[^@]+)(@[0-9]+\\.\\.[0-9]*)?$"
        })
    }
}

impl JsonSchema for CalibratorSpec {
    fn schema_name() -> Cow<'static, str> {
        "CalibratorSpec".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "A calibrator as its string form: `none`, `cik`, `jparc` (the default checkpoint), `jparc:PATH`, `jparc-teacher` (the study's teacher) or `jparc-teacher:RULE` (`speed`, `window=N` with N from 1 to 999, or both joined by `,`).",
            "type": "string",
            "pattern": "^(none|cik|jparc|jparc:.*\\S.*|jparc-teacher|jparc-teacher:(paper|speed|window=[1-9][0-9]{0,2}|speed,window=[1-9][0-9]{0,2}|window=[1-9][0-9]{0,2},speed))$"
        })
    }
}

impl JsonSchema for BackboneSpec {
    fn schema_name() -> Cow<'static, str> {
        "BackboneSpec".into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "A backbone as its string form: `scripted`, `bc` (the default checkpoint), `bc:PATH`, `openpi:ws://HOST:PORT` or `openvla-oft:http://HOST:PORT`.",
            "type": "string",
            "pattern": "^(scripted|bc|bc:.+|openpi:ws://.+|openvla-oft:http://.+)$"
        })
    }
}

/// The schema document of `T`.
pub fn schema_of<T: JsonSchema>() -> Schema {
    schemars::schema_for!(T)
}

/// Every checked-in schema document: file name under `schemas/json/` and the document.
pub fn documents() -> Vec<(&'static str, Schema)> {
    vec![
        ("sweep_spec.json", schema_of::<sweep::SweepSpec>()),
        (
            "cell_description.json",
            schema_of::<messages::CellDescription>(),
        ),
        (
            "worker_announce.json",
            schema_of::<messages::WorkerAnnounce>(),
        ),
        ("claim_request.json", schema_of::<messages::ClaimRequest>()),
        ("claim_grant.json", schema_of::<messages::ClaimGrant>()),
        (
            "episode_report.json",
            schema_of::<messages::EpisodeReport>(),
        ),
        ("report_batch.json", schema_of::<messages::ReportBatch>()),
        ("report_ack.json", schema_of::<messages::ReportAck>()),
        (
            "report_batch_ack.json",
            schema_of::<messages::ReportBatchAck>(),
        ),
        ("heartbeat.json", schema_of::<messages::Heartbeat>()),
        ("heartbeat_ack.json", schema_of::<messages::HeartbeatAck>()),
        ("lease_release.json", schema_of::<messages::LeaseRelease>()),
        ("release_ack.json", schema_of::<messages::ReleaseAck>()),
        ("media_upload.json", schema_of::<record::MediaUpload>()),
        ("media_ack.json", schema_of::<record::MediaAck>()),
        ("step_trace.json", schema_of::<record::StepTrace>()),
        (
            "api_launch_response.json",
            schema_of::<api::LaunchResponse>(),
        ),
        ("api_sweep_status.json", schema_of::<api::SweepStatus>()),
        ("api_sweep_list.json", schema_of::<api::SweepList>()),
        ("api_results_table.json", schema_of::<api::ResultsTable>()),
        ("api_episode_page.json", schema_of::<api::EpisodePage>()),
        ("api_cell_states.json", schema_of::<api::CellStates>()),
        ("api_worker_list.json", schema_of::<api::WorkerList>()),
        (
            "api_sensitivity_report.json",
            schema_of::<api::SensitivityReport>(),
        ),
        ("embedding_report.json", schema_of::<api::EmbeddingReport>()),
        ("api_health.json", schema_of::<api::Health>()),
        ("api_error.json", schema_of::<api::ApiError>()),
    ]
}

/// Adds the `minimum` and `maximum` that an integer schema's `format` implies, everywhere in
/// `schema` (schemars writes `uint32` with `minimum: 0` only), so a client generated from the
/// document never sends a number the server's type refuses. Bounds already there are kept.
pub fn bound_integers(schema: &mut Value) {
    match schema {
        Value::Object(map) => {
            let bounds: Option<(Value, Value)> = match map.get("format").and_then(Value::as_str) {
                Some("uint8") => Some((0.into(), u8::MAX.into())),
                Some("uint16") => Some((0.into(), u16::MAX.into())),
                Some("uint32") => Some((0.into(), u32::MAX.into())),
                Some("uint64" | "uint") => Some((0.into(), u64::MAX.into())),
                Some("int8") => Some((i8::MIN.into(), i8::MAX.into())),
                Some("int16") => Some((i16::MIN.into(), i16::MAX.into())),
                Some("int32") => Some((i32::MIN.into(), i32::MAX.into())),
                Some("int64" | "int") => Some((i64::MIN.into(), i64::MAX.into())),
                _ => None,
            };
            if let Some((min, max)) = bounds {
                map.entry("minimum").or_insert(min);
                map.entry("maximum").or_insert(max);
            }
            map.values_mut().for_each(bound_integers);
        }
        Value::Array(items) => items.iter_mut().for_each(bound_integers),
        _ => {}
    }
}

/// Rewrites every integral float (`2893.0`) in `value` that `document` (a schema with its own
/// `$defs` or `components`) declares `integer` as that integer, and says whether it changed any.
/// JSON Schema counts `2893.0` as an integer, so a client may send one; serde's integer types
/// refuse it. Numbers the schema calls `number`, and free-form values, are left as they are.
pub fn integral_floats_as_integers(value: &mut Value, document: &Value) -> bool {
    integral_floats_under(value, document, document, 0)
}

/// 2^53: every integer up to it is exactly one f64.
const MAX_EXACT: f64 = 9_007_199_254_740_992.0;

/// The integer an integral number written as a float (`3.0`, `4e2`) stands for, up to 2^53;
/// beyond that a float is no longer one integer (`-9223372036854775809` reads as -2^63).
pub fn integral(f: f64) -> Option<i64> {
    (f.fract() == 0.0 && f.abs() <= MAX_EXACT).then_some(f as i64)
}

fn integral_floats_under(value: &mut Value, schema: &Value, document: &Value, depth: u32) -> bool {
    let Value::Object(s) = schema else {
        return false; // `true`, `false`: no type to follow
    };
    if depth > 64 {
        return false;
    }
    let mut changed = false;
    if let Some(target) = s
        .get("$ref")
        .and_then(Value::as_str)
        .and_then(|r| r.strip_prefix('#'))
        .and_then(|pointer| document.pointer(pointer))
    {
        changed |= integral_floats_under(value, target, document, depth + 1);
    }
    for key in ["anyOf", "oneOf", "allOf"] {
        for sub in s.get(key).and_then(Value::as_array).into_iter().flatten() {
            changed |= integral_floats_under(value, sub, document, depth + 1);
        }
    }
    let integer = match s.get("type") {
        Some(Value::String(t)) => t == "integer",
        Some(Value::Array(ts)) => {
            ts.iter().any(|t| t == "integer") && !ts.iter().any(|t| t == "number")
        }
        _ => false,
    };
    match value {
        Value::Number(n) if integer && n.is_f64() => {
            // Past 2^53 it is left for the type to refuse.
            if let Some(i) = integral(n.as_f64().expect("BUG: an f64 number")) {
                *value = Value::from(i);
                changed = true;
            }
        }
        Value::Object(members) => {
            let properties = s.get("properties");
            let rest = s.get("additionalProperties");
            for (name, member) in members.iter_mut() {
                if let Some(sub) = properties.and_then(|p| p.get(name)).or(rest) {
                    changed |= integral_floats_under(member, sub, document, depth + 1);
                }
            }
        }
        Value::Array(items) => {
            let prefix = s.get("prefixItems").and_then(Value::as_array);
            let rest = s.get("items");
            for (i, item) in items.iter_mut().enumerate() {
                if let Some(sub) = prefix.and_then(|p| p.get(i)).or(rest) {
                    changed |= integral_floats_under(item, sub, document, depth + 1);
                }
            }
        }
        _ => {}
    }
    changed
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::messages::ClaimRequest;

    #[test]
    fn integral_floats_become_integers_only_where_the_schema_says_integer() {
        let document = serde_json::to_value(schema_of::<crate::EpisodeReport>()).unwrap();
        let mut report = json!({
            "episode": 3.0, "steps": 280.0, "wall_time_s": 2.0,
            "metrics": { "final_ee_error_m": 0.0, "free_form": 7.0 }
        });
        assert!(integral_floats_as_integers(&mut report, &document));
        assert_eq!(report["episode"], json!(3));
        assert_eq!(report["steps"], json!(280));
        // Numbers stay numbers, and a free-form extension keeps what was sent.
        assert_eq!(report["wall_time_s"], json!(2.0));
        assert_eq!(report["metrics"]["final_ee_error_m"], json!(0.0));
        assert_eq!(report["metrics"]["free_form"], json!(7.0));
        // 2.5 is no integer, nor is a float past 2^53: left for the type to refuse.
        let mut half = json!({ "episode": 2.5, "lease_id": -9.3e18 });
        assert!(!integral_floats_as_integers(&mut half, &document));
        assert_eq!(half["episode"], json!(2.5));
        assert_eq!(half["lease_id"], json!(-9.3e18));
    }

    #[test]
    fn integral_numbers_stand_for_one_integer_up_to_2_pow_53() {
        assert_eq!(integral(404.0), Some(404));
        assert_eq!(integral(-3e2), Some(-300));
        assert_eq!(integral(2.5), None);
        assert_eq!(integral(-9_223_372_036_854_775_809.0), None);
        assert_eq!(integral(f64::NAN), None);
    }

    #[test]
    fn integer_formats_get_their_bounds() {
        let mut schema = serde_json::to_value(schema_of::<ClaimRequest>()).unwrap();
        bound_integers(&mut schema);
        let max_jobs = &schema["properties"]["max_jobs"];
        assert_eq!(
            (&max_jobs["minimum"], &max_jobs["maximum"]),
            (&json!(0), &json!(u32::MAX)),
            "{max_jobs}"
        );
    }
}
