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

use crate::api;
use crate::component::{BackboneSpec, CalibratorSpec};
use crate::fault::FaultSpec;
use crate::messages;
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
            "description": "A calibrator as its string form: `none`, `cik`, `jparc` (the default checkpoint), `jparc:PATH` or `jparc-teacher`.",
            "type": "string",
            "pattern": "^(none|cik|jparc|jparc:.*\\S.*|jparc-teacher)$"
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
        (
            "api_launch_response.json",
            schema_of::<api::LaunchResponse>(),
        ),
        ("api_sweep_status.json", schema_of::<api::SweepStatus>()),
        ("api_sweep_list.json", schema_of::<api::SweepList>()),
        ("api_results_table.json", schema_of::<api::ResultsTable>()),
        ("api_episode_page.json", schema_of::<api::EpisodePage>()),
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
