//! faultgrid's HTTP client: typed calls to a running orchestrator's JSON API (`faultgrid serve`),
//! for the CLI, the cross-crate tests, benches and research tools.
//!
//! # Layout
//! - [`Client`]: one orchestrator at a base URL, with an optional bearer token for the endpoints
//!   that change state. Every method is one endpoint and answers with its `schemas::api` type.
//! - [`EpisodeQuery`]: the filters and cursor of `GET /api/sweeps/{id}/episodes`.
//! - [`ClientError`]: the orchestrator could not be reached, or it answered with an error.
//!
//! **Must not depend on** the orchestrator crate (no SQLite, no axum, no scheduler), the
//! renderer (`faultgrid-plot`) or anything of the worker side: it speaks only HTTP and the
//! `faultgrid-schemas` wire types, so a research tool can use it without building a server.
#![warn(missing_docs)]

use faultgrid_schemas::api::{
    ApiError, ApiErrorBody, EpisodePage, EpisodeRecord, FigureKind, LaunchResponse, ResultsTable,
    SensitivityReport, SweepList, SweepStatus, WorkerList,
};
use faultgrid_schemas::sweep::SweepSpec;
use reqwest::{Method, RequestBuilder};
use serde::de::DeserializeOwned;

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The API could not be reached, or its answer could not be read.
    #[error(
        "cannot reach the orchestrator at {url}: {source} (is `faultgrid serve` running? set --api)"
    )]
    Unreachable {
        /// The URL tried.
        url: String,
        /// Why.
        source: reqwest::Error,
    },
    /// The API answered with an error.
    #[error("orchestrator answered {status}: {}", .body.message)]
    Api {
        /// HTTP status.
        status: u16,
        /// Its error body (`code` `unknown` when the answer was not the API's error shape).
        body: ApiErrorBody,
    },
}

/// `Result` with [`ClientError`].
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

/// Filters and cursor of `GET /api/sweeps/{id}/episodes`; `None` leaves a filter out (the
/// server's default). The server checks the values and answers 400 for a bad one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeQuery {
    /// `success`, `task_failure` or `infra_error` (the latter lists logged errors).
    pub outcome: Option<String>,
    /// Suite name.
    pub suite: Option<String>,
    /// Task id `<suite>/<index>`.
    pub task: Option<String>,
    /// Fault kind (`none`, `lock`, `range`, `friction`).
    pub fault: Option<String>,
    /// Joint.
    pub joint: Option<u8>,
    /// Backbone.
    pub backbone: Option<String>,
    /// Calibrator.
    pub calibrator: Option<String>,
    /// Cell id.
    pub cell: Option<String>,
    /// Worker.
    pub worker: Option<String>,
    /// Fault level; `Some(None)` is the cells without one (none, lock).
    pub level: Option<Option<f64>>,
    /// Release step; `Some(None)` is the faults that last the whole episode.
    pub release_at: Option<Option<u32>>,
    /// Records with id greater than this (a page's `next_after`).
    pub after: Option<i64>,
    /// Page size (the server's default is 100).
    pub limit: Option<u32>,
}

impl EpisodeQuery {
    /// The query string's pairs, in the API's names.
    fn pairs(&self) -> Vec<(&'static str, String)> {
        let none_or = |v: Option<String>| v.unwrap_or_else(|| "none".to_owned());
        let mut out = Vec::new();
        let strings = [
            ("outcome", &self.outcome),
            ("suite", &self.suite),
            ("task", &self.task),
            ("fault", &self.fault),
            ("backbone", &self.backbone),
            ("calibrator", &self.calibrator),
            ("cell", &self.cell),
            ("worker", &self.worker),
        ];
        for (name, value) in strings {
            if let Some(v) = value {
                out.push((name, v.clone()));
            }
        }
        if let Some(j) = self.joint {
            out.push(("joint", j.to_string()));
        }
        // Display of f64 is the shortest form that parses back to the same value.
        if let Some(level) = self.level {
            out.push(("level", none_or(level.map(|v| v.to_string()))));
        }
        if let Some(step) = self.release_at {
            out.push(("release_at", none_or(step.map(|v| v.to_string()))));
        }
        if let Some(after) = self.after {
            out.push(("after", after.to_string()));
        }
        if let Some(limit) = self.limit {
            out.push(("limit", limit.to_string()));
        }
        out
    }
}

/// A client for one orchestrator.
#[derive(Debug, Clone)]
pub struct Client {
    base: String,
    token: Option<String>,
    http: reqwest::Client,
}

impl Client {
    /// A client for the API at `base` (e.g. `http://127.0.0.1:7878`); `token` is sent as
    /// `Authorization: Bearer <token>` (what `serve --token` requires on non-GET requests).
    pub fn new(base: &str, token: Option<String>) -> Self {
        Client {
            base: base.trim_end_matches('/').to_owned(),
            token,
            http: reqwest::Client::new(),
        }
    }

    fn request(&self, method: Method, path: &str) -> RequestBuilder {
        let r = self.http.request(method, format!("{}{path}", self.base));
        match &self.token {
            Some(t) => r.bearer_auth(t),
            None => r,
        }
    }

    async fn send(&self, r: RequestBuilder) -> Result<reqwest::Response> {
        let url = self.base.clone();
        let response = r
            .send()
            .await
            .map_err(|source| ClientError::Unreachable { url, source })?;
        let status = response.status();
        if status.is_success() {
            return Ok(response);
        }
        let text = response.text().await.unwrap_or_default();
        let body = serde_json::from_str::<ApiError>(&text)
            .map(|e| e.error)
            .unwrap_or_else(|_| ApiErrorBody {
                code: "unknown".into(),
                message: text,
                issues: vec![],
            });
        Err(ClientError::Api {
            status: status.as_u16(),
            body,
        })
    }

    async fn json<T: DeserializeOwned>(&self, r: RequestBuilder) -> Result<T> {
        let url = self.base.clone();
        self.send(r)
            .await?
            .json()
            .await
            .map_err(|source| ClientError::Unreachable { url, source })
    }

    /// `POST /api/sweeps`.
    pub async fn launch(&self, spec: &SweepSpec) -> Result<LaunchResponse> {
        self.json(self.request(Method::POST, "/api/sweeps").json(spec))
            .await
    }

    /// `GET /api/sweeps`.
    pub async fn list(&self) -> Result<SweepList> {
        self.json(self.request(Method::GET, "/api/sweeps")).await
    }

    /// `GET /api/sweeps/{id}`.
    pub async fn status(&self, id: i64) -> Result<SweepStatus> {
        self.json(self.request(Method::GET, &format!("/api/sweeps/{id}")))
            .await
    }

    /// `POST /api/sweeps/{id}/{action}` with action `pause`, `resume` or `cancel`.
    pub async fn act(&self, id: i64, action: &str) -> Result<SweepStatus> {
        self.json(self.request(Method::POST, &format!("/api/sweeps/{id}/{action}")))
            .await
    }

    /// `GET /api/sweeps/{id}/figures/{kind}?format=...`: the figure's bytes. `format` is `svg`
    /// or `png` (`faultgrid_plot::Format::as_str`; the server answers 400 for anything else).
    pub async fn figure(&self, id: i64, kind: FigureKind, format: &str) -> Result<Vec<u8>> {
        let url = self.base.clone();
        let r = self
            .request(Method::GET, &format!("/api/sweeps/{id}/figures/{kind}"))
            .query(&[("format", format)]);
        let bytes = self
            .send(r)
            .await?
            .bytes()
            .await
            .map_err(|source| ClientError::Unreachable { url, source })?;
        Ok(bytes.to_vec())
    }

    /// `GET /api/sweeps/{id}/sensitivity`.
    pub async fn sensitivity(&self, id: i64) -> Result<SensitivityReport> {
        self.json(self.request(Method::GET, &format!("/api/sweeps/{id}/sensitivity")))
            .await
    }

    /// `GET /api/workers`.
    pub async fn workers(&self) -> Result<WorkerList> {
        self.json(self.request(Method::GET, "/api/workers")).await
    }

    /// `GET /api/sweeps/{id}/results?group_by=...`.
    pub async fn results(&self, id: i64, group_by: &str) -> Result<ResultsTable> {
        self.json(
            self.request(Method::GET, &format!("/api/sweeps/{id}/results"))
                .query(&[("group_by", group_by)]),
        )
        .await
    }

    /// `GET /api/sweeps/{id}/episodes?...`: one page of sweep `id`'s episodes matching `query`
    /// (or, with `outcome = infra_error`, its logged errors); pass the page's `next_after` as
    /// the next query's `after` for the next page.
    pub async fn episodes(&self, id: i64, query: &EpisodeQuery) -> Result<EpisodePage> {
        self.json(
            self.request(Method::GET, &format!("/api/sweeps/{id}/episodes"))
                .query(&query.pairs()),
        )
        .await
    }

    /// Every episode of sweep `id` matching `query`, page after page from `query.after`.
    pub async fn all_episodes(&self, id: i64, query: &EpisodeQuery) -> Result<Vec<EpisodeRecord>> {
        let mut query = query.clone();
        let mut out = Vec::new();
        loop {
            let page = self.episodes(id, &query).await?;
            out.extend(page.episodes);
            match page.next_after {
                Some(after) => query.after = Some(after),
                None => return Ok(out),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_query_names_every_filter_as_the_api_does() {
        assert!(EpisodeQuery::default().pairs().is_empty());
        let q = EpisodeQuery {
            outcome: Some("success".into()),
            suite: Some("libero_goal".into()),
            task: Some("libero_goal/1".into()),
            fault: Some("friction".into()),
            joint: Some(3),
            backbone: Some("scripted".into()),
            calibrator: Some("none".into()),
            cell: Some("abc".into()),
            worker: Some("w1".into()),
            level: Some(Some(0.1)),
            release_at: Some(None),
            after: Some(42),
            limit: Some(7),
        };
        let pairs = q.pairs();
        let get = |k: &str| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.as_str());
        assert_eq!(pairs.len(), 13, "{pairs:?}");
        assert_eq!(get("level"), Some("0.1"));
        assert_eq!(get("release_at"), Some("none"));
        assert_eq!(get("joint"), Some("3"));
        assert_eq!(get("after"), Some("42"));
        assert_eq!(get("limit"), Some("7"));
        let q = EpisodeQuery {
            level: Some(None),
            release_at: Some(Some(40)),
            ..EpisodeQuery::default()
        };
        assert_eq!(
            q.pairs(),
            [("level", "none".into()), ("release_at", "40".into())]
        );
    }
}
