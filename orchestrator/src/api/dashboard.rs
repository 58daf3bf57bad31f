//! The web dashboard: `/` redirects to `/dashboard/`, every `/dashboard/...` page is the same
//! `index.html` (the script routes on the path), and its script and stylesheet are compiled into
//! the binary from `dashboards/` so the dashboard works with no network beyond the orchestrator.
//!
//! The pages read only the JSON API (`/api/sweeps...`, `/api/workers`) and the figures
//! (`/api/sweeps/{id}/figures/{kind}`); they are not part of the API and not in the OpenAPI
//! document.

use axum::Router;
use axum::http::header;
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;

use super::ApiContext;

const INDEX: &str = include_str!("../../../dashboards/index.html");
const APP_JS: &str = include_str!("../../../dashboards/app.js");
const STYLE: &str = include_str!("../../../dashboards/style.css");

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/", get(|| async { Redirect::to("/dashboard/") }))
        .route("/dashboard", get(|| async { Redirect::to("/dashboard/") }))
        .route("/dashboard/", get(index))
        .route("/dashboard/{*page}", get(index))
        .route(
            "/dashboard/assets/app.js",
            get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/dashboard/assets/style.css",
            get(|| async { asset("text/css; charset=utf-8", STYLE) }),
        )
}

async fn index() -> Response {
    asset("text/html; charset=utf-8", INDEX)
}

/// The assets change only with the binary; `no-cache` makes a browser revalidate after an upgrade.
fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}
