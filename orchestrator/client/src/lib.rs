//! faultgrid's HTTP client: typed calls to a running orchestrator's JSON API (`faultgrid serve`),
//! for the CLI, the cross-crate tests, benches and research tools.
//!
//! # Layout
//! - [`Client`]: one orchestrator at a base URL, with an optional bearer token for the endpoints
//!   that change state. Every method is one endpoint and answers with its `schemas::api` type.
//! - [`EpisodeQuery`] (from `faultgrid_schemas::api`, the type the server reads too): the filters
//!   and cursor of `GET /api/sweeps/{id}/episodes`.
//! - [`ClientError`]: the orchestrator could not be reached, or it answered with an error.
//!
//! **Must not depend on** the orchestrator crate (no SQLite, no axum, no scheduler), the
//! renderer (`faultgrid-plot`) or anything of the worker side: it speaks only HTTP and the
//! `faultgrid-schemas` wire types, so a research tool can use it without building a server.
#![warn(missing_docs)]

use faultgrid_schemas::api::{
    ApiError, ApiErrorBody, CellStates, EpisodePage, EpisodeRecord, FigureKind, LaunchPlan,
    LaunchResponse, ResultsTable, SensitivityReport, SweepList, SweepStatus, WorkerList,
};
use faultgrid_schemas::sweep::SweepSpec;

pub use faultgrid_schemas::api::EpisodeQuery;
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
    /// Media arrived with bytes that do not hash to their address.
    #[error("media {address} arrived as {len} bytes hashing to {got}: fetch it again")]
    CorruptMedia {
        /// The address asked for.
        address: String,
        /// Bytes received.
        len: usize,
        /// What they hash to.
        got: String,
    },
}

/// `Result` with [`ClientError`].
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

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

    /// `POST /api/sweeps/plan`: a dry run of [`Client::launch`].
    pub async fn plan(&self, spec: &SweepSpec) -> Result<LaunchPlan> {
        self.json(self.request(Method::POST, "/api/sweeps/plan").json(spec))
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
        self.results_with(id, group_by, false).await
    }

    /// [`Client::results`], with `paired` each faulted row's paired difference to fault-free.
    pub async fn results_with(
        &self,
        id: i64,
        group_by: &str,
        paired: bool,
    ) -> Result<ResultsTable> {
        let paired = if paired { "true" } else { "false" };
        self.json(
            self.request(Method::GET, &format!("/api/sweeps/{id}/results"))
                .query(&[("group_by", group_by), ("paired", paired)]),
        )
        .await
    }

    /// `GET /api/sweeps/{id}/cells`: every cell of sweep `id`, with where and why a stopping rule
    /// stopped it.
    pub async fn cells(&self, id: i64) -> Result<CellStates> {
        self.json(self.request(Method::GET, &format!("/api/sweeps/{id}/cells")))
            .await
    }

    /// `GET /api/sweeps/{id}/episodes?...`: one page of sweep `id`'s episodes matching `query`
    /// (or, with `outcome = infra_error`, its logged errors); pass the page's `next_after` as
    /// the next query's `after` for the next page.
    pub async fn episodes(&self, id: i64, query: &EpisodeQuery) -> Result<EpisodePage> {
        self.json(
            self.request(Method::GET, &format!("/api/sweeps/{id}/episodes"))
                .query(query),
        )
        .await
    }

    /// `GET /api/media/{sha256}`: a stored video or trace, its bytes as stored (a trace stays
    /// gzip-compressed), checked against its address.
    pub async fn media(
        &self,
        address: &faultgrid_schemas::record::MediaAddress,
    ) -> Result<Vec<u8>> {
        let url = self.base.clone();
        let bytes = self
            .send(self.request(Method::GET, &format!("/api/media/{}", address.as_str())))
            .await?
            .bytes()
            .await
            .map_err(|source| ClientError::Unreachable { url, source })?
            .to_vec();
        let got = faultgrid_schemas::record::MediaAddress::of(&bytes);
        if got != *address {
            return Err(ClientError::CorruptMedia {
                address: address.as_str().into(),
                len: bytes.len(),
                got: got.as_str().into(),
            });
        }
        Ok(bytes)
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
