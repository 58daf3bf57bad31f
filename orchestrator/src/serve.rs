//! `faultgrid serve`: the orchestrator process. It opens the SQLite store, serves the HTTP API
//! and (unless told not to) meets its workers on Zenoh, until SIGTERM or Ctrl-C; then both drain.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use faultgrid_bus::{AccessControl, BusConfig, Mode, Security, shutdown_signal};

use crate::clock::SystemClock;
use crate::error::{Error, Result};
use crate::server::{self, ServeConfig};
use crate::{Scheduler, SchedulerConfig, Store};

/// How `faultgrid serve` runs: what its flags say.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The SQLite database file, created if missing.
    pub db: PathBuf,
    /// Address of the HTTP API; port 0 picks one (the first line printed names it).
    pub http: SocketAddr,
    /// When set, every mutating endpoint requires `Authorization: Bearer <token>`.
    pub token: Option<String>,
    /// Scene pack hash written into new cells' content addresses (when `pack` is not set).
    pub scene_pack: String,
    /// The scene pack directory whose manifest each launch reads (hash and tasks).
    pub pack: Option<PathBuf>,
    /// Lease length in milliseconds; the lease reaper runs four times per lease.
    pub lease_ttl_ms: u64,
    /// Failed attempts before a job is marked failed.
    pub max_attempts: u32,
    /// First retry backoff of a job re-queued after infrastructure errors (doubles per attempt).
    pub retry_backoff_ms: u64,
    /// The longest such backoff.
    pub retry_backoff_max_ms: u64,
    /// Infrastructure errors in a row after which a backbone is paused (0: never).
    pub pause_backbone_after: u32,
    /// The most episodes one launch may plan.
    pub max_launch_episodes: u64,
    /// Where workers meet the orchestrator on Zenoh; `None` serves HTTP only.
    pub zenoh: Option<ZenohOptions>,
}

/// Where the orchestrator meets its workers on Zenoh.
#[derive(Debug, Clone)]
pub struct ZenohOptions {
    /// `router` (workers connect here directly) or `peer`/`client` (behind a router).
    pub mode: Mode,
    /// Endpoints to listen on; ignored in `client` mode, where everything goes through the
    /// router.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. a `zenohd` router shared by several deployments.
    pub connect: Vec<String>,
    /// Key-expression namespace, so several deployments can share one router.
    pub namespace: String,
    /// TLS and authentication (see [`faultgrid_bus::security`]). In `router` mode under TLS or
    /// authentication, the session also enforces the orchestrator's access control: workers
    /// may ask the RPC keys, nobody else may answer them.
    pub security: Security,
    /// Listen on a non-loopback address without authenticating workers.
    pub insecure: bool,
}

impl ZenohOptions {
    /// The bus configuration these options describe, after the `--insecure-bus` guard.
    pub fn config(&self) -> faultgrid_bus::Result<BusConfig> {
        let mut security = self.security.clone();
        if self.mode == Mode::Router && (security.authenticates() || security.tls.is_some()) {
            security.acl = Some(AccessControl::Orchestrator {
                namespace: self.namespace.clone(),
            });
        }
        let config = BusConfig {
            mode: self.mode,
            listen: if self.mode == Mode::Client {
                vec![]
            } else {
                self.listen.clone()
            },
            connect: self.connect.clone(),
            namespace: self.namespace.clone(),
            multicast_scouting: false,
            security,
        };
        faultgrid_bus::check_exposure(&config.listen, &config.security, self.insecure)?;
        Ok(config)
    }
}

/// Runs the orchestrator on the current tokio runtime until SIGTERM or Ctrl-C, then drains the
/// HTTP server and the bus.
pub async fn serve(opts: ServeOptions) -> Result<()> {
    // Refuse an exposed, unauthenticated bus before anything starts.
    let bus_config = match &opts.zenoh {
        None => None,
        Some(zenoh) => Some(zenoh.config().map_err(|e| Error::Bus(e.to_string()))?),
    };
    // Fail at start, not at the first launch, when the pack is missing or unreadable.
    let manifest = match &opts.pack {
        Some(dir) => Some(crate::scheduler::read_manifest(dir)?),
        None => None,
    };
    let store = Store::open(&opts.db).await?;
    let scheduler = Scheduler::new(
        store,
        Arc::new(SystemClock),
        SchedulerConfig {
            scene_pack: opts.scene_pack,
            pack: opts.pack,
            lease_ttl_ms: opts.lease_ttl_ms,
            max_attempts: opts.max_attempts,
            retry_backoff_ms: opts.retry_backoff_ms,
            retry_backoff_max_ms: opts.retry_backoff_max_ms,
            pause_after_failures: opts.pause_backbone_after,
            max_launch_episodes: opts.max_launch_episodes,
            media_dir: Some(opts.db.with_extension("media")),
            ..SchedulerConfig::default()
        },
    );
    if let Some(manifest) = &manifest
        && let Some(done) = scheduler.readdress_cells(manifest).await?
        && done.cells + done.kept > 0
    {
        eprintln!(
            "re-addressed {} cells of scene pack {} with their tasks' own hashes ({} kept their \
             address); their recorded episodes are reused",
            done.cells, manifest.pack_hash, done.kept
        );
    }
    let listener = tokio::net::TcpListener::bind(opts.http)
        .await
        .map_err(|source| Error::Io {
            path: format!("binding {}", opts.http),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| Error::Io {
        path: "listener".into(),
        source,
    })?;
    // Tests and scripts read this line to learn the port when --http ends in :0.
    println!(
        "faultgrid orchestrator listening on http://{addr} (db {})",
        opts.db.display()
    );
    let _ = std::io::stdout().flush();
    let reap_interval = Duration::from_millis((opts.lease_ttl_ms / 4).clamp(50, 5_000));
    let config = ServeConfig {
        token: opts.token,
        reap_interval,
        ..ServeConfig::default()
    };
    // One signal stops both the HTTP server and the bus; each drains on its own.
    let (stop_tx, stop) = faultgrid_bus::stop_signal();
    let stopped = || stop.wait();
    let bus = match bus_config {
        None => None,
        Some(bus_config) => {
            let keys = bus_config.keys();
            let opening = {
                let bus_config = bus_config.clone();
                async move { faultgrid_bus::open(&bus_config).await }
            };
            if bus_config.mode == Mode::Router {
                // Listening only: fails at once if the endpoint is taken.
                let session = opening.await.map_err(|e| Error::Bus(e.to_string()))?;
                println!(
                    "faultgrid orchestrator on zenoh {:?} (mode router, namespace {})",
                    bus_config.listen, bus_config.namespace
                );
                let _ = std::io::stdout().flush();
                Some(tokio::spawn(crate::bus::run(
                    scheduler.clone(),
                    session,
                    keys,
                    stopped(),
                )))
            } else {
                // Through a router that may not be up yet: keep serving HTTP while Zenoh
                // connects.
                println!(
                    "faultgrid orchestrator joining zenoh through {:?} (mode {:?}, namespace {})",
                    bus_config.connect, bus_config.mode, bus_config.namespace
                );
                let _ = std::io::stdout().flush();
                let (scheduler, stop) = (scheduler.clone(), stop.clone());
                Some(tokio::spawn(async move {
                    let session = tokio::select! {
                        s = opening => s?,
                        () = stop.wait() => return Ok(()),
                    };
                    tracing::info!("connected to the zenoh router");
                    crate::bus::run(scheduler, session, keys, stop.wait()).await
                }))
            }
        }
    };
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = stop_tx.send(true);
    });
    let served = server::run(listener, scheduler, config, stopped()).await;
    if let Some(bus) = bus {
        let _ = bus.await;
    }
    served
}
