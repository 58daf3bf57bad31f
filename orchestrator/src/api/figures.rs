//! `/api/sweeps/{id}/sensitivity` (the study's appendix B per joint) and
//! `/api/sweeps/{id}/figures/{kind}[?format=svg|png]` (the figures of `faultgrid-plot`).

use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use faultgrid_schemas::api::{FigureKind, SensitivityReport};
use serde::Deserialize;

use super::ApiContext;
use super::sweeps::{parse_id, sweep_id};
use crate::error::Error;
use faultgrid_plot::Format;

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/api/sweeps/{id}/sensitivity", get(sensitivity))
        .route("/api/sweeps/{id}/figures/{kind}", get(figure))
}

async fn sensitivity(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SensitivityReport>, Error> {
    Ok(Json(ctx.views.sensitivity(sweep_id(id)?).await?))
}

/// `?format=svg` (default) or `png`.
#[derive(Debug, Deserialize)]
struct FigureQuery {
    format: Option<String>,
}

async fn figure(
    State(ctx): State<ApiContext>,
    path: Result<Path<(String, String)>, PathRejection>,
    query: Result<Query<FigureQuery>, QueryRejection>,
) -> Result<Response, Error> {
    let Path((id, kind)) =
        path.map_err(|e| Error::BadRequest(format!("bad figure path: {}", e.body_text())))?;
    let id = parse_id(&id)?;
    let kind: FigureKind = kind.parse().map_err(Error::BadRequest)?;
    let Query(q) = query.map_err(|e| Error::BadRequest(e.body_text()))?;
    let format = Format::parse(q.format.as_deref().unwrap_or("svg"))?;
    let bytes = ctx.views.figure(id, kind, format).await?;
    Ok((
        [
            (header::CONTENT_TYPE, format.content_type()),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        bytes,
    )
        .into_response())
}
