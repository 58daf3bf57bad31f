//! `faultgrid worker`: a process that joins the bus, claims jobs, runs their episodes in N env
//! slots and reports every episode as it finishes.
//!
//! Each slot owns its envs (one compiled model per task, reused across episodes) and runs
//! episodes on a blocking thread; slots share the Zenoh session, the liveliness token and a
//! heartbeat task that renews every lease the worker holds. Reports are retried until the
//! orchestrator acknowledges them, so an orchestrator restart loses nothing: the worker's session
//! reconnects on its own and the late report is accepted while its episode is unrecorded.
//!
//! SIGTERM (the `shutdown` future) drains: every slot finishes the episode it is running,
//! reports it, and hands the rest of its job back (`release`) before the worker leaves.
//!
//! Here: the configuration, the shared state, `run` and the heartbeat task; `slot` (claim, run,
//! report, the per-slot caches), `resolve` (which backbone a grant runs as), `report` (results
//! as reports, sent until acknowledged), `process` (the process from plain [`WorkerOptions`],
//! which the binary builds from its flags).

use std::collections::HashSet;
use std::future::Future;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use faultgrid_bus::{BusConfig, BusError, Keys, call};
use faultgrid_env::ScenePack;
use faultgrid_policy::backbone::ChunkConfig;
use faultgrid_policy::registry::{self, BackboneOptions};
use faultgrid_schemas::BackboneSpec;
use faultgrid_schemas::messages::{Heartbeat, HeartbeatAck, PROTOCOL_VERSION, WorkerAnnounce};
use tokio::sync::watch;
use zenoh::Session;

mod process;
mod report;
mod resolve;
mod slot;

use slot::slot_loop;

pub use faultgrid_bus::shutdown_signal;
pub use process::{WorkerOptions, run_process};

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Unique worker id (hostname-pid by default).
    pub worker_id: String,
    /// Concurrent env slots.
    pub envs: usize,
    /// Backbones this worker serves; claims ask only for their jobs.
    pub backbones: Vec<String>,
    /// Scene pack directory (default: `ScenePack::default_path`).
    pub pack: Option<PathBuf>,
    /// Action chunking (built-in backbones; remote ones use their evaluator's).
    pub chunk: ChunkConfig,
    /// What runs for each served backbone name: `openpi:ws://…` / `openvla-oft:http://…` for
    /// remote ones, overriding the url of the sweep's `[backbone.NAME]` table that comes with
    /// each job; a name not listed runs as that table says, or is a built-in backbone.
    pub backbone_specs: std::collections::BTreeMap<String, BackboneSpec>,
    /// Options for the remote backbones (timeout, API key, ...).
    pub backbone_options: BackboneOptions,
    /// How long to wait for the orchestrator's reply to one request.
    pub rpc_timeout: Duration,
    /// Sleep between claims when there is no work.
    pub idle_poll: Duration,
    /// Heartbeat period.
    pub heartbeat: Duration,
}

impl ServiceConfig {
    /// Defaults for `backbones` with one env per core.
    pub fn new(worker_id: String, backbones: Vec<String>) -> ServiceConfig {
        ServiceConfig {
            worker_id,
            envs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            backbones,
            pack: None,
            chunk: ChunkConfig::STUDY,
            backbone_specs: Default::default(),
            backbone_options: BackboneOptions::default(),
            rpc_timeout: Duration::from_secs(5),
            idle_poll: Duration::from_millis(250),
            heartbeat: Duration::from_secs(5),
        }
    }
}

/// What a worker did before it stopped, and where its slots' time went.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ServiceStats {
    /// Jobs claimed.
    pub jobs: u64,
    /// Episodes run and acknowledged.
    pub episodes: u64,
    /// Of those, infrastructure errors.
    pub infra_errors: u64,
    /// Leases handed back unfinished.
    pub released: u64,
    /// Slot-seconds spent running episodes (loading envs included).
    pub episode_s: f64,
    /// Slot-seconds spent waiting on the orchestrator: claim, report and release round trips,
    /// retries included.
    pub orchestrator_s: f64,
    /// Slot-seconds idle because the orchestrator had no job to give.
    pub idle_s: f64,
}

impl ServiceStats {
    /// The share of working slot time (episodes + orchestrator) spent waiting on the
    /// orchestrator.
    pub fn wait_fraction(&self) -> f64 {
        let working = self.episode_s + self.orchestrator_s;
        if working > 0.0 {
            self.orchestrator_s / working
        } else {
            0.0
        }
    }
}

/// Which part of a slot's time a span belongs to.
#[derive(Clone, Copy)]
pub(super) enum Spent {
    Episode,
    Orchestrator,
    Idle,
}

/// Errors that stop a worker (episode failures never do: they are reported).
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The scene pack is missing or broken.
    #[error(transparent)]
    Env(#[from] faultgrid_env::EnvError),
    /// Nothing to serve.
    #[error("no backbone to serve: pass --backbone (built-in: {0})")]
    NoBackbone(String),
}

pub(super) struct Shared {
    session: Session,
    keys: Keys,
    cfg: ServiceConfig,
    /// What claims name as this worker's scene packs: the pack's hash and its tasks' hashes.
    scene_packs: Vec<String>,
    pack: ScenePack,
    leases: Mutex<HashSet<i64>>,
    lost: Mutex<HashSet<i64>>,
    stats: Mutex<ServiceStats>,
}

impl Shared {
    fn spent(&self, what: Spent, since: std::time::Instant) {
        let s = since.elapsed().as_secs_f64();
        let mut stats = self.stats.lock().expect("BUG: stats lock poisoned");
        match what {
            Spent::Episode => stats.episode_s += s,
            Spent::Orchestrator => stats.orchestrator_s += s,
            Spent::Idle => stats.idle_s += s,
        }
    }

    async fn call<Req: serde::Serialize, Resp: serde::de::DeserializeOwned>(
        &self,
        name: &str,
        req: &Req,
    ) -> Result<Resp, BusError> {
        call(
            &self.session,
            &self.keys.rpc(name),
            req,
            self.cfg.rpc_timeout,
        )
        .await
    }
}

/// Run a worker until `shutdown` resolves, then drain.
pub async fn run(
    cfg: ServiceConfig,
    bus: BusConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ServiceStats, ServiceError> {
    if cfg.backbones.is_empty() {
        return Err(ServiceError::NoBackbone(registry::BUILTIN.join(", ")));
    }
    for name in &cfg.backbones {
        match cfg.backbone_specs.get(name) {
            Some(spec) => drop(
                registry::backbone(spec, &cfg.backbone_options)
                    .map_err(|e| ServiceError::NoBackbone(format!("{e}")))?,
            ),
            None if registry::BUILTIN.contains(&name.as_str()) => {}
            // Not built in: the sweep's `[backbone.NAME]` table says how to reach it.
            None => tracing::info!(
                backbone = name,
                "serving `{name}` as the sweep specs' [backbone.{name}] tables describe it"
            ),
        }
    }
    let pack = ScenePack::open_default(cfg.pack.as_deref())?;
    // Zenoh keeps retrying a connection it cannot make (nobody listening, a refused TLS
    // handshake or password) without a word: say so once, with what to check.
    let waiting = {
        let (connect, tls) = (bus.connect.clone(), bus.security.tls.is_some());
        tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_secs(15)).await;
            eprintln!(
                "worker: still not connected to {connect:?} after 15 s; is the orchestrator (or \
                 router) up and reachable{}? RUST_LOG=zenoh=debug shows Zenoh's reason",
                if tls {
                    ", and was this worker's certificate signed by the CA the orchestrator trusts"
                } else {
                    ", and does it require TLS (tls/ endpoints) or a --bus-user login"
                }
            );
        })
    };
    let opened = faultgrid_bus::open(&bus).await;
    waiting.abort();
    let session = opened?;
    let keys = bus.keys();
    let token = session
        .liveliness()
        .declare_token(keys.worker(&cfg.worker_id))
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    let manifest = pack.manifest();
    let scene_packs = std::iter::once(manifest.pack_hash.clone())
        .chain(manifest.tasks.values().map(|t| t.hash.clone()))
        .collect();
    let shared = Arc::new(Shared {
        session: session.clone(),
        keys,
        cfg,
        scene_packs,
        pack,
        leases: Mutex::default(),
        lost: Mutex::default(),
        stats: Mutex::default(),
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop_tx.send(true);
    });

    // Announce (retrying until the orchestrator answers, or we are told to stop).
    let announce = WorkerAnnounce {
        worker: shared.cfg.worker_id.clone(),
        backbones: shared.cfg.backbones.clone(),
        env_slots: shared.cfg.envs as u32,
        version: env!("CARGO_PKG_VERSION").into(),
        protocol: PROTOCOL_VERSION,
    };
    loop {
        if *stop_rx.borrow() {
            break;
        }
        match shared
            .call::<_, serde_json::Value>("announce", &announce)
            .await
        {
            Ok(_) => break,
            Err(e) => {
                tracing::info!(error = %e, "waiting for the orchestrator");
                sleep_or_stop(Duration::from_millis(500), &stop_rx).await;
            }
        }
    }
    tracing::info!(
        worker = shared.cfg.worker_id,
        envs = shared.cfg.envs,
        "worker ready"
    );

    let heartbeat = tokio::spawn(heartbeat_loop(shared.clone(), stop_rx.clone()));
    let mut slots = tokio::task::JoinSet::new();
    for slot in 0..shared.cfg.envs {
        slots.spawn(slot_loop(shared.clone(), slot, stop_rx.clone()));
    }
    while slots.join_next().await.is_some() {}
    heartbeat.abort();
    drop(token);
    let _ = session.close().await;
    let stats = shared
        .stats
        .lock()
        .expect("BUG: stats lock poisoned")
        .clone();
    Ok(stats)
}

pub(super) async fn sleep_or_stop(d: Duration, stop: &watch::Receiver<bool>) {
    let mut stop = stop.clone();
    tokio::select! {
        () = tokio::time::sleep(d) => {},
        _ = stop.wait_for(|s| *s) => {},
    }
}

async fn heartbeat_loop(shared: Arc<Shared>, stop: watch::Receiver<bool>) {
    loop {
        sleep_or_stop(shared.cfg.heartbeat, &stop).await;
        if *stop.borrow() {
            return;
        }
        let leases: Vec<i64> = shared
            .leases
            .lock()
            .expect("BUG: lock")
            .iter()
            .copied()
            .collect();
        if leases.is_empty() {
            continue;
        }
        let hb = Heartbeat {
            worker: shared.cfg.worker_id.clone(),
            leases,
        };
        match shared.call::<_, HeartbeatAck>("heartbeat", &hb).await {
            Ok(ack) if !ack.lost.is_empty() => {
                tracing::warn!(lost = ?ack.lost, "leases lost (expired or released elsewhere)");
                shared.lost.lock().expect("BUG: lock").extend(ack.lost);
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "heartbeat failed; retrying"),
        }
    }
}
