//! `GET /api/openapi.json`: an OpenAPI 3.1 document assembled from one table of endpoints
//! ([`ENDPOINTS`]) and the JSON Schemas of the `schemas` crate's types (OpenAPI 3.1 schemas *are*
//! JSON Schema 2020-12, so schemars' output is used as is). A test checks that every route the
//! router serves is in the table and vice versa.

use faultgrid_schemas::api::{
    ApiError, EpisodePage, Health, LaunchPlan, LaunchResponse, ResultsTable, SensitivityReport,
    SweepList, SweepStatus, WorkerList,
};
use faultgrid_schemas::messages::{
    ClaimGrant, ClaimRequest, EpisodeReport, Heartbeat, HeartbeatAck, LeaseRelease, ReleaseAck,
    ReportAck, ReportBatch, ReportBatchAck, WorkerAnnounce,
};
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
    /// Query parameters: (name, description).
    pub query: &'static [(&'static str, &'static str)],
    /// JSON request body.
    pub request: Option<SchemaFn>,
    /// Success status and body (`None`: not JSON; `content` says what).
    pub ok: (u16, Option<SchemaFn>),
    /// Content type of a non-JSON success body.
    pub content: &'static str,
}

const EPISODE_FILTERS: &[(&str, &str)] = &[
    (
        "outcome",
        "success, task_failure or infra_error (lists logged errors)",
    ),
    ("suite", "suite name"),
    ("task", "task id <suite>/<index>"),
    ("fault", "fault kind: none, lock, range, friction"),
    ("joint", "faulted joint 0..6"),
    ("backbone", "backbone"),
    ("calibrator", "calibrator"),
    ("cell", "cell id"),
    ("worker", "worker name"),
    (
        "level",
        "fault level (range ratio, friction scale), or `none` for the cells without one",
    ),
    (
        "release_at",
        "the step a fault is released at, or `none` for faults that last the whole episode",
    ),
    ("after", "cursor: next_after of the previous page"),
    ("limit", "page size 1..=1000 (default 100)"),
];

const GROUP_BY: &[(&str, &str)] = &[(
    "group_by",
    "comma-separated subset of suite, task, fault, level, joint, backbone, calibrator, release_at",
)];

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
        query: &[("format", "svg (default) or png")],
        request: None,
        ok: (200, None),
        content: "image/svg+xml",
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

/// The OpenAPI document.
pub fn document() -> Value {
    let mut g = SchemaSettings::draft2020_12()
        .with(|s| s.definitions_path = "/components/schemas".into())
        .into_generator();
    let error_ref = schema::<ApiError>(&mut g);
    let mut paths = Map::new();
    for e in ENDPOINTS {
        let mut op = Map::new();
        op.insert("summary".into(), json!(e.summary));
        op.insert("operationId".into(), json!(operation_id(e)));
        let mut params: Vec<Value> = e
            .query
            .iter()
            .map(|(name, description)| {
                json!({ "name": name, "in": "query", "required": false, "description": description, "schema": { "type": "string" } })
            })
            .collect();
        if e.path.contains("{id}") {
            params.insert(
                0,
                json!({ "name": "id", "in": "path", "required": true, "description": "sweep id", "schema": { "type": "integer" } }),
            );
        }
        if e.path.contains("{kind}") {
            params.insert(
                1,
                json!({ "name": "kind", "in": "path", "required": true, "description": "heatmap, friction-curve, accumulation or sensitivity", "schema": { "type": "string", "enum": ["heatmap", "friction-curve", "accumulation", "sensitivity"] } }),
            );
        }
        if !params.is_empty() {
            op.insert("parameters".into(), Value::Array(params));
        }
        if let Some(request) = e.request {
            let mut content = json!({ "application/json": { "schema": request(&mut g) } });
            if e.path == "/api/sweeps" || e.path == "/api/sweeps/plan" {
                content["application/toml"] = json!({ "schema": { "type": "string", "description": "the same spec as TOML" } });
            }
            op.insert(
                "requestBody".into(),
                json!({ "required": true, "content": content }),
            );
        }
        let ok_content = match e.ok.1 {
            Some(f) => json!({ "application/json": { "schema": f(&mut g) } }),
            None => json!({ e.content: {} }),
        };
        let mut responses = Map::new();
        responses.insert(
            e.ok.0.to_string(),
            json!({ "description": "success", "content": ok_content }),
        );
        let err = |d: &str| json!({ "description": d, "content": { "application/json": { "schema": error_ref.clone() } } });
        if e.request.is_some() || e.method == "post" {
            responses.insert("400".into(), err("malformed body or parameters"));
            responses.insert(
                "401".into(),
                err("a token is configured and the request lacks `Authorization: Bearer <token>`"),
            );
        }
        if e.path == "/api/sweeps" && e.method == "post" {
            responses.insert(
                "422".into(),
                err("the spec breaks a rule; `issues` lists each"),
            );
        }
        if e.path.contains("{id}") {
            responses.insert("404".into(), err("no such sweep"));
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
        if e.path.ends_with("/pause") || e.path.ends_with("/resume") || e.path.ends_with("/cancel")
        {
            responses.insert("409".into(), err("the sweep is cancelled"));
        }
        responses.insert(
            "500".into(),
            err("internal error (details in the orchestrator's log)"),
        );
        op.insert("responses".into(), Value::Object(responses));
        if e.method == "post" {
            op.insert("security".into(), json!([{ "bearer": [] }, {}]));
        }
        let item = paths.entry(e.path.to_owned()).or_insert_with(|| json!({}));
        item[e.method] = Value::Object(op);
    }
    let schemas = g.take_definitions(true);
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "faultgrid orchestrator",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Sweeps of LIBERO robot-manipulation episodes under joint faults: launch, steer, read results; and the worker protocol."
        },
        "paths": paths,
        "components": {
            "schemas": schemas,
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } }
        }
    })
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
