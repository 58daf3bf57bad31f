//! `GET /api/openapi.json`: an OpenAPI 3.1 document assembled from one table of endpoints
//! ([`ENDPOINTS`]) and the JSON Schemas of the `schemas` crate's types (OpenAPI 3.1 schemas *are*
//! JSON Schema 2020-12, so schemars' output is used as is). A test checks that every route the
//! router serves is in the table and vice versa.

use faultgrid_schemas::api::{
    ApiError, CellStates, EpisodePage, Health, LaunchPlan, LaunchResponse, ResultsTable,
    SensitivityReport, SweepList, SweepStatus, WorkerList,
};
use faultgrid_schemas::messages::{
    ClaimGrant, ClaimRequest, EpisodeReport, Heartbeat, HeartbeatAck, LeaseRelease, ReleaseAck,
    ReportAck, ReportBatch, ReportBatchAck, WorkerAnnounce,
};
use faultgrid_schemas::record::{MediaAck, MediaRef, MediaUpload};
use faultgrid_schemas::sweep::SweepSpec;
use schemars::generate::SchemaSettings;
use schemars::{JsonSchema, SchemaGenerator};
use serde_json::{Map, Value, json};

/// A body's schema: a function registering the type with a generator and returning its `$ref`.
type SchemaFn = fn(&mut SchemaGenerator) -> Value;

fn schema<T: JsonSchema>(g: &mut SchemaGenerator) -> Value {
    g.subschema_for::<T>().to_value()
}

/// One documented endpoint.
pub struct Endpoint {
    /// `get` or `post`.
    pub method: &'static str,
    /// Path template, `{id}` for the sweep id.
    pub path: &'static str,
    /// One line.
    pub summary: &'static str,
    /// Query parameters.
    pub query: &'static [Param],
    /// JSON request body.
    pub request: Option<SchemaFn>,
    /// Success status and body (`None`: not JSON; `content` says what).
    pub ok: (u16, Option<SchemaFn>),
    /// Content types of a non-JSON success body, comma-separated.
    pub content: &'static str,
}

/// A query parameter: its name, one line, and its JSON Schema (as JSON text), which says exactly
/// what the handler accepts: a value outside it is a 400, a value inside it never is.
pub struct Param {
    /// Name.
    pub name: &'static str,
    /// One line.
    pub description: &'static str,
    /// JSON Schema of the value.
    pub schema: &'static str,
}

const fn param(name: &'static str, description: &'static str, schema: &'static str) -> Param {
    Param {
        name,
        description,
        schema,
    }
}

const ANY: &str = r#"{ "type": "string" }"#;

const EPISODE_FILTERS: &[Param] = &[
    param(
        "outcome",
        "success, task_failure or infra_error (lists logged errors)",
        r#"{ "type": "string", "enum": ["success", "task_failure", "infra_error"] }"#,
    ),
    param("suite", "suite name", ANY),
    param("task", "task id <suite>/<index>", ANY),
    param(
        "fault",
        "fault kind: none, lock, range, range-stiff, friction",
        ANY,
    ),
    param(
        "joint",
        "faulted joint 0..6",
        r#"{ "type": "integer", "minimum": 0, "maximum": 255 }"#,
    ),
    param("backbone", "backbone", ANY),
    param("calibrator", "calibrator", ANY),
    param("cell", "cell id", ANY),
    param("worker", "worker name", ANY),
    param(
        "level",
        "fault level (range ratio, friction scale), or `none` for the cells without one",
        r#"{ "anyOf": [{ "type": "number" }, { "type": "string", "const": "none" }] }"#,
    ),
    param(
        "release_at",
        "the step a fault is released at, or `none` for faults that last the whole episode",
        r#"{ "anyOf": [{ "type": "integer", "minimum": 0, "maximum": 4294967295 }, { "type": "string", "const": "none" }] }"#,
    ),
    param(
        "after",
        "cursor: next_after of the previous page",
        r#"{ "type": "integer", "format": "int64" }"#,
    ),
    param(
        "limit",
        "page size 1..=1000 (default 100)",
        r#"{ "type": "integer", "minimum": 1, "maximum": 1000 }"#,
    ),
];

const GROUP_BY: &[Param] = &[
    param(
        "group_by",
        "comma-separated subset of suite, task, fault, level, joint, backbone, calibrator, release_at (each at most once)",
        r#"{ "type": "array", "uniqueItems": true, "items": { "type": "string", "enum": ["suite", "task", "fault", "level", "joint", "backbone", "calibrator", "release_at"] } }"#,
    ),
    param(
        "paired",
        "true: add each faulted row's paired difference to fault-free (versus_fault_free; one more query over every faulted episode)",
        r#"{ "type": "boolean" }"#,
    ),
];

/// Every endpoint the router serves.
pub const ENDPOINTS: &[Endpoint] = &[
    Endpoint {
        method: "post",
        path: "/api/sweeps",
        summary: "Launch a sweep (JSON body, or TOML with Content-Type: application/toml)",
        query: &[],
        request: Some(schema::<SweepSpec>),
        ok: (201, Some(schema::<LaunchResponse>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/sweeps/plan",
        summary: "Dry run of a launch: its cells, episodes and jobs, and whether this orchestrator accepts its size; nothing is written",
        query: &[],
        request: Some(schema::<SweepSpec>),
        ok: (200, Some(schema::<LaunchPlan>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps",
        summary: "List sweeps, newest first",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SweepList>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}",
        summary: "A sweep's state and progress counts",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SweepStatus>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/sweeps/{id}/pause",
        summary: "Stop handing out the sweep's jobs",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SweepStatus>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/sweeps/{id}/resume",
        summary: "Hand out the sweep's jobs again: retry failed jobs, skip retry backoffs, un-pause its failing backbones",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SweepStatus>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/sweeps/{id}/cancel",
        summary: "Stop the sweep for good (recorded episodes stay)",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SweepStatus>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/results",
        summary: "Success rates with Wilson 95% intervals, grouped by any subset of axes",
        query: GROUP_BY,
        request: None,
        ok: (200, Some(schema::<ResultsTable>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/results.csv",
        summary: "The same table as CSV",
        query: GROUP_BY,
        request: None,
        ok: (200, None),
        content: "text/csv",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/episodes",
        summary: "Recorded episodes (or logged infrastructure errors), filtered, paginated by cursor",
        query: EPISODE_FILTERS,
        request: None,
        ok: (200, Some(schema::<EpisodePage>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/cells",
        summary: "Every cell with its counts and, under a stopping rule, where and why it stopped",
        query: &[],
        request: None,
        ok: (200, Some(schema::<CellStates>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/sensitivity",
        summary: "Usage-weighted end-effector sensitivity per joint (from successful fault-free episodes) beside lock success per joint",
        query: &[],
        request: None,
        ok: (200, Some(schema::<SensitivityReport>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/sweeps/{id}/figures/{kind}",
        summary: "A figure: heatmap, friction-curve, accumulation or sensitivity; every mark's numbers in data-* attributes",
        query: &[param(
            "format",
            "svg (default) or png",
            r#"{ "type": "string", "enum": ["svg", "png"] }"#,
        )],
        request: None,
        ok: (200, None),
        content: "image/svg+xml,image/png",
    },
    Endpoint {
        method: "get",
        path: "/api/cells/{cell}/episodes/{episode}/media",
        summary: "A recorded episode's video and step trace (each at /api/media/{sha256}), or not_recorded saying how to record it",
        query: &[],
        request: None,
        ok: (200, Some(schema::<Vec<MediaRef>>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/media/{sha256}",
        summary: "Stored media by content address: an episode video (video/mp4, byte ranges) or step trace (gzip-encoded JSON StepTrace)",
        query: &[],
        request: None,
        ok: (200, None),
        content: "video/mp4,application/json",
    },
    Endpoint {
        method: "get",
        path: "/api/workers",
        summary: "Workers seen, most recent first",
        query: &[],
        request: None,
        ok: (200, Some(schema::<WorkerList>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/announce",
        summary: "A worker says who it is and what it runs",
        query: &[],
        request: Some(schema::<WorkerAnnounce>),
        ok: (200, None),
        content: "application/json",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/claim",
        summary: "Lease up to max_jobs jobs, earliest episodes first",
        query: &[],
        request: Some(schema::<ClaimRequest>),
        ok: (200, Some(schema::<ClaimGrant>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/report",
        summary: "Report one episode",
        query: &[],
        request: Some(schema::<EpisodeReport>),
        ok: (200, Some(schema::<ReportAck>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/reports",
        summary: "Report a batch of episodes in one transaction",
        query: &[],
        request: Some(schema::<ReportBatch>),
        ok: (200, Some(schema::<ReportBatchAck>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/heartbeat",
        summary: "Renew leases",
        query: &[],
        request: Some(schema::<Heartbeat>),
        ok: (200, Some(schema::<HeartbeatAck>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/release",
        summary: "Hand leases back (draining)",
        query: &[],
        request: Some(schema::<LeaseRelease>),
        ok: (200, Some(schema::<ReleaseAck>)),
        content: "",
    },
    Endpoint {
        method: "post",
        path: "/api/worker/media",
        summary: "Upload a recorded episode's video or trace before the report that names it",
        query: &[],
        request: Some(schema::<MediaUpload>),
        ok: (200, Some(schema::<MediaAck>)),
        content: "",
    },
    Endpoint {
        method: "get",
        path: "/api/openapi.json",
        summary: "This document",
        query: &[],
        request: None,
        ok: (200, None),
        content: "application/json",
    },
    Endpoint {
        method: "get",
        path: "/metrics",
        summary: "Prometheus text exposition",
        query: &[],
        request: None,
        ok: (200, None),
        content: "text/plain",
    },
    Endpoint {
        method: "get",
        path: "/healthz",
        summary: "Liveness: the store answers",
        query: &[],
        request: None,
        ok: (200, Some(schema::<Health>)),
        content: "",
    },
];

/// The OpenAPI document of a server that requires a bearer token on every POST (`token`), or on
/// none.
pub fn document(token: bool) -> Value {
    let mut g = SchemaSettings::draft2020_12()
        .with(|s| s.definitions_path = "/components/schemas".into())
        .into_generator();
    let error_ref = schema::<ApiError>(&mut g);
    let mut paths = Map::new();
    for e in ENDPOINTS {
        let mut op = Map::new();
        op.insert("summary".into(), json!(e.summary));
        op.insert("operationId".into(), json!(operation_id(e)));
        let mut params: Vec<Value> = e.query.iter().map(query_param).collect();
        if e.path.contains("{id}") {
            params.insert(
                0,
                json!({ "name": "id", "in": "path", "required": true, "description": "sweep id", "schema": { "type": "integer", "format": "int64" } }),
            );
        }
        if e.path.contains("{kind}") {
            params.insert(
                1,
                json!({ "name": "kind", "in": "path", "required": true, "description": "heatmap, friction-curve, accumulation or sensitivity", "schema": { "type": "string", "enum": ["heatmap", "friction-curve", "accumulation", "sensitivity"] } }),
            );
        }
        if e.path.contains("{cell}") {
            params.push(json!({ "name": "cell", "in": "path", "required": true, "description": "cell id (content address)", "schema": { "type": "string" } }));
            params.push(json!({ "name": "episode", "in": "path", "required": true, "description": "episode index", "schema": { "type": "integer", "minimum": 0, "maximum": 4294967295u64 } }));
        }
        if e.path.contains("{sha256}") {
            params.push(json!({ "name": "sha256", "in": "path", "required": true, "description": "media address: SHA-256 of the bytes, lowercase hex", "schema": { "type": "string", "pattern": faultgrid_schemas::record::MEDIA_ADDRESS_PATTERN } }));
        }
        let spec_body = e.path == "/api/sweeps" || e.path == "/api/sweeps/plan";
        if let Some(request) = e.request {
            let mut content = json!({ "application/json": { "schema": request(&mut g) } });
            if spec_body {
                content["application/toml"] = json!({ "schema": { "type": "string", "description": "the same spec as TOML" } });
            }
            op.insert(
                "requestBody".into(),
                json!({ "required": true, "content": content }),
            );
        }
        let ok_content = match e.ok.1 {
            Some(f) => json!({ "application/json": { "schema": f(&mut g) } }),
            None => Value::Object(
                e.content
                    .split(',')
                    .map(|c| (c.into(), json!({})))
                    .collect(),
            ),
        };
        let mut responses = Map::new();
        responses.insert(
            e.ok.0.to_string(),
            json!({ "description": "success", "content": ok_content }),
        );
        let err = |d: &str| json!({ "description": d, "content": { "application/json": { "schema": error_ref.clone() } } });
        if e.request.is_some() || !params.is_empty() {
            responses.insert(
                "400".into(),
                err("malformed body or parameters (`bad_request`)"),
            );
        }
        if token && e.method == "post" {
            responses.insert(
                "401".into(),
                err("the request lacks `Authorization: Bearer <token>` (`unauthorized`)"),
            );
        }
        if e.request.is_some() {
            let limit = super::BODY_LIMIT >> 20;
            responses.insert(
                "413".into(),
                err(&format!(
                    "the body is over {limit} MiB (`payload_too_large`)"
                )),
            );
            responses.insert(
                "415".into(),
                err(if spec_body {
                    "the content type is neither application/json nor application/toml"
                } else {
                    "the content type is not application/json"
                }),
            );
        }
        if spec_body {
            responses.insert(
                "422".into(),
                err("the spec is well-formed but breaks a rule that spans fields (a task index past its suite's last, a fault without joints, a kind listed twice, a grid over the launch limit); `issues` lists each with its field"),
            );
        }
        if e.path.contains("{id}") {
            responses.insert("404".into(), err("no such sweep (`not_found`)"));
        }
        if e.path.contains("{cell}") {
            responses.insert(
                "404".into(),
                err("the episode has no recording (`not_recorded`: the message says how one is made)"),
            );
        }
        if e.path.contains("{sha256}") {
            responses.insert("404".into(), err("no media stored there (`no_data`)"));
        }
        if e.path == "/api/worker/media" {
            responses.insert(
                "409".into(),
                err("the upload does not match its lease or its bytes, is over the size limit, or this orchestrator keeps no media (`conflict`; the message says which)"),
            );
        }
        if e.path.contains("/figures/") {
            responses.insert(
                "404".into(),
                err("no such sweep, or it lacks the cells the figure needs (`no_data`)"),
            );
            responses.insert(
                "503".into(),
                err("PNG asked for and this host has no fonts (`unavailable`)"),
            );
        }
        if e.path == "/api/worker/announce" {
            responses.insert(
                "409".into(),
                err("the worker speaks an older protocol than the orchestrator (`conflict`): upgrade it"),
            );
        }
        if e.path.ends_with("/pause") || e.path.ends_with("/resume") || e.path.ends_with("/cancel")
        {
            responses.insert("409".into(), err("the sweep is cancelled (`conflict`)"));
        }
        responses.insert(
            "500".into(),
            err("internal error (details in the orchestrator's log)"),
        );
        if !params.is_empty() {
            op.insert("parameters".into(), Value::Array(params));
        }
        op.insert("responses".into(), Value::Object(responses));
        if token && e.method == "post" {
            op.insert("security".into(), json!([{ "bearer": [] }]));
        }
        let item = paths.entry(e.path.to_owned()).or_insert_with(|| json!({}));
        item[e.method] = Value::Object(op);
    }
    let schemas = g.take_definitions(true);
    let mut components = json!({ "schemas": schemas });
    if token {
        components["securitySchemes"] = json!({ "bearer": { "type": "http", "scheme": "bearer" } });
    }
    let mut document = json!({
        "openapi": "3.1.0",
        "info": {
            "title": "faultgrid orchestrator",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Sweeps of LIBERO robot-manipulation episodes under joint faults: launch, steer, read results; and the worker protocol. Integers may be sent as integral numbers (`3.0`)."
        },
        "paths": paths,
        "components": components
    });
    faultgrid_schemas::json_schema::bound_integers(&mut document);
    document
}

/// A query parameter's OpenAPI object; a list is comma-separated (`group_by=suite,fault`).
fn query_param(p: &Param) -> Value {
    let schema: Value = serde_json::from_str(p.schema).expect("BUG: a parameter schema is JSON");
    let mut param = json!({ "name": p.name, "in": "query", "required": false, "description": p.description, "schema": schema });
    if schema["type"] == "array" {
        param["style"] = json!("form");
        param["explode"] = json!(false);
    }
    param
}

fn operation_id(e: &Endpoint) -> String {
    let mut id = e.method.to_owned();
    for part in e
        .path
        .split(['/', '.'])
        .filter(|p| !p.is_empty() && *p != "api")
    {
        let part = part.trim_matches(['{', '}']);
        id.push('_');
        id.push_str(part);
    }
    id
}
