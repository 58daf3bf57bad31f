//! The HTTP API: one module per resource, each with its own `router()`, merged here with the
//! auth rule and the JSON fallbacks.
//!
//! - [`sweeps`]: `/api/sweeps...` (launch, list, status, pause/resume/cancel, results, episodes).
//! - [`worker`]: `/api/worker/...`, the worker protocol over HTTP (the same [`Scheduler`] calls a
//!   Zenoh adapter makes).
//! - [`meta`]: `/api/workers`, `/api/openapi.json`, `/metrics`, `/healthz`.
//! - [`media`]: `/api/media/{sha256}` and an episode's recording under `/api/cells/...`.
//! - [`figures`]: `/api/sweeps/{id}/sensitivity` and `/api/sweeps/{id}/figures/{kind}`.
//! - [`dashboard`]: `/` and `/dashboard/...`, the web dashboard (HTML, not API).
//! - [`openapi`]: the OpenAPI 3.1 document, assembled from the `schemas` types' JSON Schemas.
//! - [`error`]: status codes and the stable error body; JSON extractors that use it.

pub mod dashboard;
pub mod error;
pub mod figures;
pub mod media;
pub mod meta;
pub mod openapi;
pub mod sweeps;
pub mod worker;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};

use crate::Scheduler;
use crate::error::Error;
use crate::views::Views;
use error::HttpError;

/// Largest request body accepted (a report batch of a few thousand episodes fits).
pub const BODY_LIMIT: usize = 16 * 1024 * 1024;

/// What every handler can reach.
#[derive(Clone)]
pub struct ApiContext {
    /// The write side: launches, sweep state changes and the worker protocol.
    pub scheduler: Scheduler,
    /// The read side over the same store.
    pub views: Views,
    /// Bearer token required on mutating endpoints; `None` leaves them open (loopback use).
    pub token: Option<Arc<str>>,
    /// Process-lifetime counters for `/metrics`.
    pub counters: Arc<Counters>,
}

/// Counters kept in memory since start (the store holds the durable counts).
#[derive(Debug, Default)]
pub struct Counters {
    /// Reports acked `recorded`.
    pub recorded: AtomicU64,
    /// Reports acked `duplicate`.
    pub duplicate: AtomicU64,
    /// Reports acked `requeued`.
    pub requeued: AtomicU64,
    /// Reports acked `rejected`.
    pub rejected: AtomicU64,
    /// Leases expired by the reaper.
    pub leases_expired: AtomicU64,
}

impl Counters {
    /// Adds `n` to `counter`.
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// The whole API.
pub fn router(ctx: ApiContext) -> Router {
    Router::new()
        .merge(sweeps::router())
        .merge(worker::router())
        .merge(meta::router())
        .merge(figures::router())
        .merge(media::router())
        .merge(dashboard::router())
        .fallback(no_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(ctx.clone(), require_token))
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .with_state(ctx)
}

async fn no_route() -> HttpError {
    HttpError::new(
        StatusCode::NOT_FOUND,
        "no_such_route",
        "no such endpoint: see GET /api/openapi.json",
    )
}

async fn method_not_allowed() -> HttpError {
    HttpError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "method not allowed on this endpoint",
    )
}

/// When a token is configured, every request that can change state needs it.
async fn require_token(State(ctx): State<ApiContext>, req: Request, next: Next) -> Response {
    let Some(token) = &ctx.token else {
        return next.run(req).await;
    };
    if matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS) {
        return next.run(req).await;
    }
    let given = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match given {
        Some(given) if constant_time_eq(given.as_bytes(), token.as_bytes()) => next.run(req).await,
        _ => Error::Unauthorized.into_response(),
    }
}

/// Compares without an early exit, so the time taken does not reveal a matching prefix.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}
