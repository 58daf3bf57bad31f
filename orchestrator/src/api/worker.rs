//! `/api/worker/...`: the worker protocol over HTTP. Each handler is one [`crate::Scheduler`]
//! call; a Zenoh adapter makes the same calls with the same `schemas::messages` bodies.

use axum::extract::State;
use axum::routing::post;
use axum::{Json, Router};
use faultgrid_schemas::messages::{
    AckStatus, ClaimGrant, ClaimRequest, EpisodeReport, Heartbeat, HeartbeatAck, LeaseRelease,
    ReleaseAck, ReportAck, ReportBatch, ReportBatchAck, WorkerAnnounce,
};
use faultgrid_schemas::record::{MediaAck, MediaUpload};

use super::error::ApiJson;
use super::{ApiContext, Counters};
use crate::error::Error;

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/api/worker/announce", post(announce))
        .route("/api/worker/claim", post(claim))
        .route("/api/worker/report", post(report))
        .route("/api/worker/reports", post(report_batch))
        .route("/api/worker/heartbeat", post(heartbeat))
        .route("/api/worker/release", post(release))
        .route("/api/worker/media", post(media))
}

async fn announce(
    State(ctx): State<ApiContext>,
    ApiJson(a): ApiJson<WorkerAnnounce>,
) -> Result<Json<serde_json::Value>, Error> {
    ctx.scheduler.announce(&a).await?;
    Ok(Json(serde_json::json!({ "ok": true })))
}

async fn claim(
    State(ctx): State<ApiContext>,
    ApiJson(req): ApiJson<ClaimRequest>,
) -> Result<Json<ClaimGrant>, Error> {
    Ok(Json(ctx.scheduler.claim(&req).await?))
}

fn count(ctx: &ApiContext, acks: &[ReportAck]) {
    let c = &ctx.counters;
    for ack in acks {
        let counter = match ack.status {
            AckStatus::Recorded => &c.recorded,
            AckStatus::Duplicate => &c.duplicate,
            AckStatus::Requeued => &c.requeued,
            AckStatus::Rejected { .. } => &c.rejected,
        };
        Counters::add(counter, 1);
    }
}

async fn report(
    State(ctx): State<ApiContext>,
    ApiJson(r): ApiJson<EpisodeReport>,
) -> Result<Json<ReportAck>, Error> {
    let ack = ctx.scheduler.report(&r).await?;
    count(&ctx, std::slice::from_ref(&ack));
    Ok(Json(ack))
}

async fn report_batch(
    State(ctx): State<ApiContext>,
    ApiJson(b): ApiJson<ReportBatch>,
) -> Result<Json<ReportBatchAck>, Error> {
    let acks = ctx.scheduler.report_batch(&b.reports).await?;
    count(&ctx, &acks);
    Ok(Json(ReportBatchAck { acks }))
}

async fn heartbeat(
    State(ctx): State<ApiContext>,
    ApiJson(h): ApiJson<Heartbeat>,
) -> Result<Json<HeartbeatAck>, Error> {
    Ok(Json(ctx.scheduler.heartbeat(&h).await?))
}

async fn release(
    State(ctx): State<ApiContext>,
    ApiJson(r): ApiJson<LeaseRelease>,
) -> Result<Json<ReleaseAck>, Error> {
    Ok(Json(ctx.scheduler.release(&r).await?))
}

async fn media(
    State(ctx): State<ApiContext>,
    ApiJson(up): ApiJson<MediaUpload>,
) -> Result<Json<MediaAck>, Error> {
    Ok(Json(ctx.scheduler.store_media(&up).await?))
}
