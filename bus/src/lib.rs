//! faultgrid's transport between the orchestrator and its workers: Eclipse Zenoh.
//!
//! # Layout
//! - [`BusConfig`]: mode (peer, client, router), endpoints and the key-expression namespace,
//!   from flags; [`open`] turns it into a Zenoh session.
//! - [`Keys`]: every key expression faultgrid uses, under one namespace so several deployments
//!   can share a router.
//! - [`call`] / [`serve`]: typed JSON request/reply over Zenoh queries. The request and reply
//!   types are the `faultgrid_schemas::messages` types; a malformed or unknown message is logged
//!   and answered with an error reply, never a crash on either side.
//!
//! Protocol (all bodies JSON, `<ns>` the namespace, default `faultgrid`):
//! - `<ns>/rpc/announce`  `WorkerAnnounce` → `Ack`
//! - `<ns>/rpc/claim`     `ClaimRequest` → `ClaimGrant`
//! - `<ns>/rpc/report`    `ReportBatch` → `ReportBatchAck`
//! - `<ns>/rpc/heartbeat` `Heartbeat` → `HeartbeatAck`
//! - `<ns>/rpc/release`   `LeaseRelease` → `ReleaseAck`
//! - `<ns>/workers/<id>`  a worker's liveliness token: its disappearance re-queues its leases.
//! - [`router`]: a bare Zenoh router (`faultgrid router`, what `zenohd` does).
//! - [`security`]: the secure bus (TLS, mutual TLS, username/password, access control), and
//!   [`certs`] the files of a test deployment of it (`faultgrid certs`).
//!
//! **Must not depend on** the scheduler, SQLite, the env or the policy runtime: it is the
//! transport, shared by the orchestrator and the workers, and knows only `schemas`.
#![warn(missing_docs)]

use std::future::Future;
use std::time::Duration;

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::json;
use zenoh::Session;

pub mod certs;
pub mod security;

pub use security::{AccessControl, Login, Security, Tls, check_exposure};

/// Errors on the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The Zenoh configuration was rejected.
    #[error("bad Zenoh configuration ({what}): {why}")]
    Config {
        /// Which setting.
        what: String,
        /// Zenoh's reason.
        why: String,
    },
    /// The session could not be opened (nothing listening at a connect endpoint, port taken).
    #[error(
        "cannot open a Zenoh session ({endpoints}): {why}; is the orchestrator (or zenohd) running and reachable?"
    )]
    Open {
        /// The endpoints tried.
        endpoints: String,
        /// Zenoh's reason.
        why: String,
    },
    /// No reply came within the timeout: nobody serves the key, or it is unreachable.
    #[error("no reply on {key} within {timeout:?}: is the orchestrator running and connected?")]
    NoReply {
        /// The key asked.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// The other side answered with an error.
    #[error("{key}: the orchestrator rejected the request: {why}")]
    Remote {
        /// The key asked.
        key: String,
        /// Its reason.
        why: String,
    },
    /// A message did not decode.
    #[error("{key}: malformed message: {why}")]
    Malformed {
        /// The key.
        key: String,
        /// The decoding error.
        why: String,
    },
    /// Any other Zenoh failure.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// Result alias.
pub type Result<T, E = BusError> = std::result::Result<T, E>;

/// How a process joins the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Routes for others: the orchestrator on one host, or `zenohd`.
    Router,
    /// Talks to peers directly.
    Peer,
    /// Talks through a router only (workers on other hosts).
    Client,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "router" => Ok(Mode::Router),
            "peer" => Ok(Mode::Peer),
            "client" => Ok(Mode::Client),
            _ => Err(format!(
                "unknown Zenoh mode `{s}`: expected router, peer or client"
            )),
        }
    }
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Router => "router",
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// Everything needed to open a session.
#[derive(Debug, Clone)]
pub struct BusConfig {
    /// Router, peer or client.
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Key-expression namespace.
    pub namespace: String,
    /// Multicast scouting (off by default: explicit endpoints are predictable in tests and LANs).
    pub multicast_scouting: bool,
    /// TLS, authentication and access control; the default is the plain bus.
    pub security: Security,
}

impl BusConfig {
    /// The orchestrator's default: a router listening on `listen`.
    pub fn router(listen: &str, namespace: &str) -> BusConfig {
        BusConfig {
            mode: Mode::Router,
            listen: vec![listen.to_owned()],
            connect: vec![],
            namespace: namespace.to_owned(),
            multicast_scouting: false,
            security: Security::default(),
        }
    }

    /// A worker's default: a client of `connect`.
    pub fn client(connect: &str, namespace: &str) -> BusConfig {
        BusConfig {
            mode: Mode::Client,
            listen: vec![],
            connect: vec![connect.to_owned()],
            namespace: namespace.to_owned(),
            multicast_scouting: false,
            security: Security::default(),
        }
    }

    fn zenoh_config(&self) -> Result<zenoh::Config> {
        let mut c = zenoh::Config::default();
        let set = set_config;
        set(&mut c, "mode", json!(self.mode.as_str()))?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            json!(self.multicast_scouting),
        )?;
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", json!(self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", json!(self.connect))?;
            // Keep trying: workers must reconnect on their own after an orchestrator restart.
            set(&mut c, "connect/timeout_ms", json!(-1))?;
            set(&mut c, "connect/exit_on_failure", json!(false))?;
        }
        security::check_connect(&self.connect, &self.security)?;
        self.security.apply(&mut c, !self.listen.is_empty())?;
        Ok(c)
    }

    /// The key expressions of this deployment.
    pub fn keys(&self) -> Keys {
        Keys {
            ns: self.namespace.clone(),
        }
    }
}

/// Sets `key` of a Zenoh config to `value`. The error names the key only: values can be secrets.
pub(crate) fn set_config(c: &mut zenoh::Config, key: &str, value: serde_json::Value) -> Result<()> {
    c.insert_json5(key, &value.to_string())
        .map_err(|e| BusError::Config {
            what: key.to_owned(),
            why: e.to_string(),
        })
}

/// A bare Zenoh router (what `zenohd` does) on `listen`, connected to the routers in `connect`,
/// until `shutdown` resolves: orchestrators and workers on any host meet through it, several
/// deployments apart by their namespaces. `ready` is called once it listens. `security` secures
/// its links and says whom it admits and what they may do (see [`security`]).
pub async fn router(
    listen: Vec<String>,
    connect: Vec<String>,
    security: Security,
    ready: impl FnOnce(&BusConfig),
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<()> {
    let config = BusConfig {
        mode: Mode::Router,
        listen,
        connect,
        namespace: String::new(),
        multicast_scouting: false,
        security,
    };
    let session = open(&config).await?;
    ready(&config);
    shutdown.await;
    let _ = session.close().await;
    Ok(())
}

/// Open a Zenoh session.
pub async fn open(config: &BusConfig) -> Result<Session> {
    let endpoints = format!("listen {:?}, connect {:?}", config.listen, config.connect);
    zenoh::open(config.zenoh_config()?)
        .await
        .map_err(|e| BusError::Open {
            endpoints,
            why: e.to_string(),
        })
}

/// Key expressions, namespaced.
#[derive(Debug, Clone)]
pub struct Keys {
    ns: String,
}

impl Keys {
    /// An RPC key: `<ns>/rpc/<name>`.
    pub fn rpc(&self, name: &str) -> String {
        format!("{}/rpc/{name}", self.ns)
    }
    /// A worker's liveliness token.
    pub fn worker(&self, id: &str) -> String {
        format!("{}/workers/{id}", self.ns)
    }
    /// Every worker's liveliness token.
    pub fn workers(&self) -> String {
        format!("{}/workers/*", self.ns)
    }
    /// The worker id in a liveliness key, if it is one of ours.
    pub fn worker_id<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(&self.ns)?.strip_prefix("/workers/")
    }
}

/// Ask `key` and decode the one reply.
pub async fn call<Req: Serialize, Resp: DeserializeOwned>(
    session: &Session,
    key: &str,
    request: &Req,
    timeout: Duration,
) -> Result<Resp> {
    let body = serde_json::to_vec(request).expect("BUG: schema types serialise");
    let replies = session
        .get(key)
        .payload(body)
        .timeout(timeout)
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    let reply = replies.recv_async().await.map_err(|_| BusError::NoReply {
        key: key.to_owned(),
        timeout,
    })?;
    match reply.result() {
        Ok(sample) => {
            serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| BusError::Malformed {
                key: key.to_owned(),
                why: e.to_string(),
            })
        }
        Err(err) => Err(BusError::Remote {
            key: key.to_owned(),
            why: String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
        }),
    }
}

/// Serve `key` until `shutdown`: decode each request, run `handler`, reply with its result
/// (or an error reply with the reason). Requests are handled one at a time per key, in order.
pub async fn serve<Req, Resp, F, Fut>(
    session: &Session,
    key: &str,
    mut handler: F,
    shutdown: impl Future<Output = ()>,
) -> Result<()>
where
    Req: DeserializeOwned,
    Resp: Serialize,
    F: FnMut(Req) -> Fut,
    Fut: Future<Output = std::result::Result<Resp, String>>,
{
    let one = move |mut batch: Vec<Req>| {
        let answer = handler(batch.pop().expect("BUG: batches of one are never empty"));
        async move { vec![answer.await] }
    };
    serve_batched(session, key, 1, one, shutdown).await
}

/// Like [`serve`], but hands `handler` every request already waiting at `key` (up to
/// `max_batch`) at once, so a handler that does one unit of work per call (one database
/// transaction, say) does it once for all of them. Under load the batches grow by themselves:
/// requests that arrive while a batch is being handled form the next one. `handler` returns one
/// answer per request, in order; the replies go back to their own askers.
pub async fn serve_batched<Req, Resp, F, Fut>(
    session: &Session,
    key: &str,
    max_batch: usize,
    mut handler: F,
    shutdown: impl Future<Output = ()>,
) -> Result<()>
where
    Req: DeserializeOwned,
    Resp: Serialize,
    F: FnMut(Vec<Req>) -> Fut,
    Fut: Future<Output = Vec<std::result::Result<Resp, String>>>,
{
    let queryable = session
        .declare_queryable(key)
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    tokio::pin!(shutdown);
    let max_batch = max_batch.max(1);
    loop {
        let first = tokio::select! {
            q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
            () = &mut shutdown => break,
        };
        let mut waiting = vec![first];
        while waiting.len() < max_batch {
            match queryable.try_recv() {
                Ok(Some(q)) => waiting.push(q),
                _ => break,
            }
        }
        let (mut askers, mut requests) = (Vec::with_capacity(waiting.len()), Vec::new());
        for query in waiting {
            let body = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            match serde_json::from_slice::<Req>(&body) {
                Ok(req) => {
                    requests.push(req);
                    askers.push(query);
                }
                Err(e) => {
                    tracing::warn!(key, error = %e, "dropping a malformed request");
                    reply(
                        &query,
                        key,
                        Err::<Resp, _>(format!("malformed request: {e}")),
                    )
                    .await;
                }
            }
        }
        if requests.is_empty() {
            continue;
        }
        let answers = handler(requests).await;
        if answers.len() != askers.len() {
            tracing::error!(
                key,
                "BUG: the handler answered {} of {} requests",
                answers.len(),
                askers.len()
            );
        }
        let mut answers = answers.into_iter();
        for query in askers {
            let answer = answers
                .next()
                .unwrap_or_else(|| Err("internal error: no answer for this request".into()));
            reply(&query, key, answer).await;
        }
    }
    Ok(())
}

async fn reply<Resp: Serialize>(
    query: &zenoh::query::Query,
    key: &str,
    answer: std::result::Result<Resp, String>,
) {
    let sent = match answer {
        Ok(resp) => {
            query
                .reply(
                    key,
                    serde_json::to_vec(&resp).expect("BUG: schema types serialise"),
                )
                .await
        }
        Err(why) => query.reply_err(why.into_bytes()).await,
    };
    if let Err(e) = sent {
        tracing::warn!(key, error = %e, "could not reply (the asker left?)");
    }
}

/// A stop signal that any number of tasks can wait on (shutdown passed in and fanned out).
#[derive(Debug, Clone)]
pub struct Stop(tokio::sync::watch::Receiver<bool>);

/// A stop signal and the sender that fires it.
pub fn stop_signal() -> (tokio::sync::watch::Sender<bool>, Stop) {
    let (tx, rx) = tokio::sync::watch::channel(false);
    (tx, Stop(rx))
}

impl Stop {
    /// Resolves once the signal fires (or its sender is dropped).
    pub fn wait(&self) -> impl Future<Output = ()> + Send + 'static {
        let mut rx = self.0.clone();
        async move {
            let _ = rx.wait_for(|s| *s).await;
        }
    }
}

/// Resolves on Ctrl-C or SIGTERM: the shutdown every faultgrid process passes in and drains on.
pub async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        () = term => {},
    }
    tracing::info!("shutting down: draining");
}
