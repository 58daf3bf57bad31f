//! `/api/workers`, `/api/openapi.json`, `/metrics`, `/healthz`.

use std::fmt::Write as _;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use faultgrid_schemas::api::{Health, WorkerList};

use super::ApiContext;
use crate::error::Error;

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/api/workers", get(workers))
        .route("/api/openapi.json", get(openapi))
        .route("/metrics", get(metrics))
        .route("/healthz", get(healthz))
}

async fn workers(State(ctx): State<ApiContext>) -> Result<Json<WorkerList>, Error> {
    Ok(Json(ctx.views.workers().await?))
}

async fn openapi(State(ctx): State<ApiContext>) -> Json<serde_json::Value> {
    Json(super::openapi::document(ctx.token.is_some()))
}

async fn healthz(State(ctx): State<ApiContext>) -> Result<Json<Health>, Error> {
    ctx.scheduler.store().ping().await?;
    Ok(Json(Health {
        status: "ok".into(),
    }))
}

async fn metrics(State(ctx): State<ApiContext>) -> Result<Response, Error> {
    let c = ctx.views.counts().await?;
    let mut out = String::new();
    let mut family = |name: &str, kind: &str, help: &str, samples: &[(&str, i64)]| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, v) in samples {
            if labels.is_empty() {
                let _ = writeln!(out, "{name} {v}");
            } else {
                let _ = writeln!(out, "{name}{{{labels}}} {v}");
            }
        }
    };
    family(
        "faultgrid_sweeps",
        "gauge",
        "Sweeps by stored state.",
        &[
            ("state=\"running\"", c.sweeps[0]),
            ("state=\"paused\"", c.sweeps[1]),
            ("state=\"cancelled\"", c.sweeps[2]),
        ],
    );
    family(
        "faultgrid_jobs",
        "gauge",
        "Jobs (episode shards) by state.",
        &[
            ("state=\"queued\"", c.jobs[0]),
            ("state=\"leased\"", c.jobs[1]),
            ("state=\"done\"", c.jobs[2]),
            ("state=\"failed\"", c.jobs[3]),
        ],
    );
    let rejected: Vec<(String, i64)> = ctx
        .scheduler
        .rejections()
        .iter()
        .map(|(kind, n)| (format!("reason=\"{}\"", kind.label()), *n as i64))
        .collect();
    let rejected: Vec<(&str, i64)> = rejected.iter().map(|(l, n)| (l.as_str(), *n)).collect();
    family(
        "faultgrid_reports_rejected_total",
        "counter",
        "Worker reports rejected since start, nothing recorded: lease (unknown or another \
         worker's), cell (not the lease's), episode (not granted), provenance (another scene \
         pack, backbone or calibrator), implausible (an outcome that cannot have happened).",
        &rejected,
    );
    family(
        "faultgrid_cells",
        "gauge",
        "Content-addressed cells in the store.",
        &[("", c.cells)],
    );
    family(
        "faultgrid_leases_active",
        "gauge",
        "Leases currently held by workers.",
        &[("", c.leases_active)],
    );
    family(
        "faultgrid_workers",
        "gauge",
        "Workers ever seen.",
        &[("", c.workers)],
    );
    family(
        "faultgrid_episodes_recorded",
        "gauge",
        "Episodes with a recorded outcome.",
        &[("", c.episodes)],
    );
    family(
        "faultgrid_episode_successes",
        "gauge",
        "Recorded successes.",
        &[("", c.successes)],
    );
    family(
        "faultgrid_infra_errors",
        "gauge",
        "Logged infrastructure errors (retried, never outcomes).",
        &[("", c.infra_errors)],
    );
    let k = &ctx.counters;
    let n = |a: &std::sync::atomic::AtomicU64| {
        i64::try_from(a.load(Ordering::Relaxed)).unwrap_or(i64::MAX)
    };
    family(
        "faultgrid_reports_total",
        "counter",
        "Episode reports acked since start, by ack status.",
        &[
            ("status=\"recorded\"", n(&k.recorded)),
            ("status=\"duplicate\"", n(&k.duplicate)),
            ("status=\"requeued\"", n(&k.requeued)),
            ("status=\"rejected\"", n(&k.rejected)),
        ],
    );
    family(
        "faultgrid_leases_expired_total",
        "counter",
        "Leases expired by the reaper since start.",
        &[("", n(&k.leases_expired))],
    );
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    )
        .into_response())
}
