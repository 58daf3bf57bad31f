//! `/api/sweeps...`: launch, list, status, pause/resume/cancel, results (JSON and CSV), episodes.

use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, Path, Query, RawQuery, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use faultgrid_schemas::api::{
    Axis, CellStates, EpisodePage, EpisodeQuery, LaunchPlan, LaunchResponse, ResultsTable,
    SweepList, SweepStatus,
};
use faultgrid_schemas::json_schema::integral;
use faultgrid_schemas::sweep::{SpecError, SweepSpec};
use serde::Deserialize;

use super::ApiContext;
use super::error::{HttpError, integral_floats_fixed, read_body};
use crate::error::Error;
use crate::scheduler::SweepAction;

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/api/sweeps", post(launch).get(list))
        .route("/api/sweeps/plan", post(plan))
        .route("/api/sweeps/{id}", get(status))
        .route("/api/sweeps/{id}/pause", post(pause))
        .route("/api/sweeps/{id}/resume", post(resume))
        .route("/api/sweeps/{id}/cancel", post(cancel))
        .route("/api/sweeps/{id}/results", get(results))
        .route("/api/sweeps/{id}/results.csv", get(results_csv))
        .route("/api/sweeps/{id}/episodes", get(episodes))
        .route("/api/sweeps/{id}/cells", get(cells))
}

/// A sweep spec body: JSON (`application/json`, the default) or TOML (`application/toml`).
struct SpecBody(SweepSpec);

impl<S: Send + Sync> FromRequest<S> for SpecBody {
    type Rejection = Response;

    async fn from_request(req: Request, state: &S) -> Result<Self, Response> {
        let ct = req
            .headers()
            .get(header::CONTENT_TYPE)
            .map(|v| v.to_str().unwrap_or("?").to_owned())
            .unwrap_or_else(|| "application/json".into());
        let toml = ct.starts_with("application/toml") || ct.starts_with("text/toml");
        if !toml && !ct.starts_with("application/json") {
            return Err(HttpError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                format!("content type `{ct}` is not supported: send application/json or application/toml"),
            )
            .into_response());
        }
        let bytes = read_body(req, state)
            .await
            .map_err(IntoResponse::into_response)?;
        let spec = if toml {
            let text = std::str::from_utf8(&bytes)
                .map_err(|_| Error::BadRequest("TOML body is not UTF-8".into()).into_response())?;
            SweepSpec::from_toml_str(text)
        } else {
            SweepSpec::from_json_slice(&bytes).or_else(|refused| {
                match (&refused, integral_floats_fixed::<SweepSpec>(&bytes)) {
                    (SpecError::Parse { .. }, Some(fixed)) => SweepSpec::from_json_slice(&fixed),
                    _ => Err(refused),
                }
            })
        };
        spec.map(SpecBody)
            .map_err(|e| Error::Spec(e).into_response())
    }
}

pub(super) fn sweep_id(path: Result<Path<String>, PathRejection>) -> Result<i64, Error> {
    let Path(id) =
        path.map_err(|e| Error::BadRequest(format!("bad sweep id: {}", e.body_text())))?;
    parse_id(&id)
}

/// A sweep id: an integer, also when written as an integral number (`404.0`), which the API
/// document's `integer` allows.
pub(super) fn parse_id(text: &str) -> Result<i64, Error> {
    text.parse()
        .ok()
        .or_else(|| text.parse().ok().and_then(integral))
        .ok_or_else(|| Error::BadRequest(format!("bad sweep id `{text}`: ids are integers")))
}

async fn launch(
    State(ctx): State<ApiContext>,
    SpecBody(spec): SpecBody,
) -> Result<(StatusCode, Json<LaunchResponse>), Error> {
    let launched = ctx.scheduler.launch(&spec).await?;
    tracing::info!(id = launched.id, name = %launched.name, cells = launched.cells, jobs = launched.jobs, "sweep launched");
    Ok((StatusCode::CREATED, Json(launched)))
}

/// A dry run: the launch's counts and whether its size is accepted; nothing is written.
async fn plan(
    State(ctx): State<ApiContext>,
    SpecBody(spec): SpecBody,
) -> Result<Json<LaunchPlan>, Error> {
    Ok(Json(ctx.scheduler.plan(&spec)?))
}

async fn list(State(ctx): State<ApiContext>) -> Result<Json<SweepList>, Error> {
    Ok(Json(ctx.views.list_sweeps().await?))
}

async fn status(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SweepStatus>, Error> {
    Ok(Json(ctx.views.sweep_status(sweep_id(id)?).await?))
}

async fn pause(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SweepStatus>, Error> {
    Ok(Json(
        ctx.scheduler
            .set_sweep_state(sweep_id(id)?, SweepAction::Pause)
            .await?,
    ))
}

async fn resume(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SweepStatus>, Error> {
    Ok(Json(
        ctx.scheduler
            .set_sweep_state(sweep_id(id)?, SweepAction::Resume)
            .await?,
    ))
}

async fn cancel(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<SweepStatus>, Error> {
    Ok(Json(
        ctx.scheduler
            .set_sweep_state(sweep_id(id)?, SweepAction::Cancel)
            .await?,
    ))
}

/// `?group_by=suite,fault`.
#[derive(Debug, Deserialize)]
struct ResultsQuery {
    #[serde(default)]
    group_by: String,
    /// Add each faulted row's paired difference to fault-free.
    #[serde(default)]
    paired: bool,
}

async fn grouped(
    ctx: &ApiContext,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<ResultsQuery>, QueryRejection>,
) -> Result<ResultsTable, Error> {
    let id = sweep_id(id)?;
    let Query(q) = query.map_err(|e| Error::BadRequest(e.body_text()))?;
    let axes = Axis::parse_list(&q.group_by).map_err(|e| Error::BadRequest(e.to_string()))?;
    ctx.views.results_with(id, &axes, q.paired).await
}

async fn results(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<ResultsQuery>, QueryRejection>,
) -> Result<Json<ResultsTable>, Error> {
    Ok(Json(grouped(&ctx, id, query).await?))
}

async fn results_csv(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
    query: Result<Query<ResultsQuery>, QueryRejection>,
) -> Result<Response, Error> {
    let table = grouped(&ctx, id, query).await?;
    Ok((
        [(header::CONTENT_TYPE, "text/csv; charset=utf-8")],
        results_to_csv(&table),
    )
        .into_response())
}

/// The results table as CSV: the group axes, then n, successes, rate, ci95_low, ci95_high,
/// infra_errors. Empty cells for nulls.
pub fn results_to_csv(table: &ResultsTable) -> String {
    let mut out = String::new();
    let mut header: Vec<&str> = table.group_by.iter().map(|a| a.as_str()).collect();
    header.extend([
        "n",
        "successes",
        "rate",
        "ci95_low",
        "ci95_high",
        "infra_errors",
        "pairs_vs_fault_free",
        "delta_vs_fault_free",
        "delta_ci95_low",
        "delta_ci95_high",
        "mcnemar_p",
        "cell_mean_rate",
    ]);
    out.push_str(&header.join(","));
    out.push('\n');
    let num = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
    for row in &table.rows {
        let mut fields: Vec<String> = table
            .group_by
            .iter()
            .map(|a| match &row.group[a.as_str()] {
                serde_json::Value::Null => String::new(),
                serde_json::Value::String(s) => csv_field(s),
                other => other.to_string(),
            })
            .collect();
        fields.extend([
            row.n.to_string(),
            row.successes.to_string(),
            num(row.rate),
            num(row.ci95_low),
            num(row.ci95_high),
            row.infra_errors.to_string(),
        ]);
        let d = row.versus_fault_free.as_ref();
        fields.extend([
            d.map(|d| d.pairs.to_string()).unwrap_or_default(),
            num(d.map(|d| d.delta)),
            num(d.map(|d| d.ci95_low)),
            num(d.map(|d| d.ci95_high)),
            num(d.map(|d| d.p_value)),
            num(row.cell_mean_rate),
        ]);
        out.push_str(&fields.join(","));
        out.push('\n');
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// `query` with each integral number (`limit=5.0`) of a parameter in `integers` written as an
/// integer, as the API document's `integer` allows.
fn integral_query(query: &str, integers: &[&str]) -> String {
    let pairs = query.split('&').map(|pair| match pair.split_once('=') {
        Some((name, value)) if integers.contains(&name) && value.contains(['.', 'e', 'E']) => {
            match value.parse().ok().and_then(integral) {
                Some(i) => format!("{name}={i}"),
                None => pair.to_owned(),
            }
        }
        _ => pair.to_owned(),
    });
    pairs.collect::<Vec<_>>().join("&")
}

async fn episodes(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
    RawQuery(query): RawQuery,
) -> Result<Json<EpisodePage>, Error> {
    let id = sweep_id(id)?;
    let query = integral_query(query.as_deref().unwrap_or(""), EpisodeQuery::INTEGERS);
    let uri: axum::http::Uri = format!("/?{query}")
        .parse()
        .map_err(|e| Error::BadRequest(format!("bad query string: {e}")))?;
    let Query(q) =
        Query::<EpisodeQuery>::try_from_uri(&uri).map_err(|e| Error::BadRequest(e.body_text()))?;
    if let Some(o) = &q.outcome
        && !["success", "task_failure", "infra_error"].contains(&o.as_str())
    {
        return Err(Error::BadRequest(format!(
            "bad outcome `{o}`: expected success, task_failure or infra_error"
        )));
    }
    if q.limit() == 0 || q.limit() > EpisodeQuery::MAX_LIMIT {
        return Err(Error::BadRequest(format!(
            "limit must be 1..={}",
            EpisodeQuery::MAX_LIMIT
        )));
    }
    Ok(Json(ctx.views.episodes(id, &q).await?))
}

async fn cells(
    State(ctx): State<ApiContext>,
    id: Result<Path<String>, PathRejection>,
) -> Result<Json<CellStates>, Error> {
    let id = sweep_id(id)?;
    Ok(Json(ctx.views.cells(id).await?))
}
