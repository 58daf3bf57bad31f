//! The HTTP client the CLI uses to talk to a running orchestrator.

use faultgrid_schemas::api::{
    ApiError, FigureKind, LaunchResponse, ResultsTable, SensitivityReport, SweepList, SweepStatus,
    WorkerList,
};
use faultgrid_schemas::sweep::SweepSpec;
use reqwest::{Method, RequestBuilder};
use serde::de::DeserializeOwned;

use crate::error::{Error, Result};
use crate::plot::Format;

/// A client for one orchestrator.
#[derive(Debug, Clone)]
pub struct Client {
    base: String,
    token: Option<String>,
    http: reqwest::Client,
}

impl Client {
    /// A client for the API at `base` (e.g. `http://127.0.0.1:7878`).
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
            .map_err(|source| Error::Unreachable { url, source })?;
        let status = response.status();
        if status.is_success() {
            return Ok(response);
        }
        let text = response.text().await.unwrap_or_default();
        let body = serde_json::from_str::<ApiError>(&text)
            .map(|e| e.error)
            .unwrap_or_else(|_| faultgrid_schemas::api::ApiErrorBody {
                code: "unknown".into(),
                message: text,
                issues: vec![],
            });
        Err(Error::Api {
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
            .map_err(|source| Error::Unreachable { url, source })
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

    /// `GET /api/sweeps/{id}/figures/{kind}?format=...`: the figure's bytes.
    pub async fn figure(&self, id: i64, kind: FigureKind, format: Format) -> Result<Vec<u8>> {
        let url = self.base.clone();
        let r = self
            .request(Method::GET, &format!("/api/sweeps/{id}/figures/{kind}"))
            .query(&[("format", format.as_str())]);
        let bytes = self
            .send(r)
            .await?
            .bytes()
            .await
            .map_err(|source| Error::Unreachable { url, source })?;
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
}
