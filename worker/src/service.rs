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

use std::collections::{HashMap, HashSet};
use std::future::Future;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use faultgrid_bus::{BusConfig, BusError, Keys, call};
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::TaskId;
use faultgrid_schemas::messages::{
    ClaimGrant, ClaimRequest, EpisodeOutcome, EpisodeReport, Heartbeat,
    HeartbeatAck, JobGrant, LeaseRelease, Provenance, ReleaseAck, ReportBatch, ReportBatchAck,
    WorkerAnnounce,
};
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, ComponentError};
use tokio::sync::watch;
use zenoh::Session;

use faultgrid_policy::backbone::{Backbone, ChunkConfig};
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::registry::{self, BackboneOptions};

/// Wire protocol version this worker speaks.
pub const PROTOCOL: u32 = 1;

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
enum Spent {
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

struct Shared {
    session: Session,
    keys: Keys,
    cfg: ServiceConfig,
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
    let session = faultgrid_bus::open(&bus).await?;
    let keys = bus.keys();
    let token = session
        .liveliness()
        .declare_token(keys.worker(&cfg.worker_id))
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    let shared = Arc::new(Shared {
        session: session.clone(),
        keys,
        cfg,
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
        protocol: PROTOCOL,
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

async fn sleep_or_stop(d: Duration, stop: &watch::Receiver<bool>) {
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

/// What a slot keeps between episodes: one compiled env per task, and each backbone and
/// calibrator it has built (a `bc` or J-PARC checkpoint is read and hashed once, not once per
/// episode; the J-PARC teacher keeps its fault-free twin envs).
#[derive(Default)]
struct SlotCache {
    envs: HashMap<TaskId, LiberoEnv>,
    backbones: HashMap<(BackboneSpec, BackboneOptions), Arc<dyn Backbone>>,
    calibrators: HashMap<CalibratorSpec, Arc<dyn Calibrator>>,
}

async fn slot_loop(shared: Arc<Shared>, slot: usize, stop: watch::Receiver<bool>) {
    let mut cache = SlotCache::default();
    let mut backoff = shared.cfg.idle_poll;
    loop {
        if *stop.borrow() {
            return;
        }
        let req = ClaimRequest {
            worker: shared.cfg.worker_id.clone(),
            max_jobs: 1,
            backbones: shared.cfg.backbones.clone(),
        };
        let asked = Instant::now();
        let grant = match shared.call::<_, ClaimGrant>("claim", &req).await {
            Ok(g) => g,
            Err(e) => {
                tracing::debug!(slot, error = %e, "claim failed");
                sleep_or_stop(backoff, &stop).await;
                shared.spent(Spent::Orchestrator, asked);
                backoff = (backoff * 2).min(Duration::from_secs(2));
                continue;
            }
        };
        shared.spent(Spent::Orchestrator, asked);
        backoff = shared.cfg.idle_poll;
        if grant.jobs.is_empty() {
            let idle = Instant::now();
            sleep_or_stop(shared.cfg.idle_poll, &stop).await;
            shared.spent(Spent::Idle, idle);
            continue;
        }
        for job in grant.jobs {
            run_job(&shared, slot, job, &mut cache, &stop).await;
        }
    }
}

async fn run_job(
    shared: &Arc<Shared>,
    slot: usize,
    job: JobGrant,
    cache: &mut SlotCache,
    stop: &watch::Receiver<bool>,
) {
    shared
        .leases
        .lock()
        .expect("BUG: lock")
        .insert(job.lease_id);
    shared.stats.lock().expect("BUG: lock").jobs += 1;
    let task = job.cell.task;
    let mut done = 0;
    for &episode in &job.episodes {
        if *stop.borrow()
            || shared
                .lost
                .lock()
                .expect("BUG: lock")
                .contains(&job.lease_id)
        {
            break;
        }
        let started = Instant::now();
        let env = match cache.envs.remove(&task) {
            Some(env) => Ok(env),
            None => shared.pack.load_task(task).and_then(LiberoEnv::new),
        };
        let report = match env {
            Ok(env) => {
                let (env, result) = run_blocking(
                    env,
                    &job,
                    episode,
                    &shared.cfg,
                    cache,
                )
                .await;
                if let Some(env) = env {
                    if cache.envs.len() >= 16 {
                        cache.envs.clear();
                    }
                    cache.envs.insert(task, env);
                }
                report_from(shared, &job, episode, result)
            }
            Err(e) => infra_report(shared, &job, episode, format!("loading {task}: {e}")),
        };
        shared.spent(Spent::Episode, started);
        let infra = matches!(report.outcome, EpisodeOutcome::InfraError { .. });
        let sending = Instant::now();
        let acked = send_report(shared, report, stop).await;
        shared.spent(Spent::Orchestrator, sending);
        if acked {
            done += 1;
            let mut stats = shared.stats.lock().expect("BUG: lock");
            stats.episodes += 1;
            stats.infra_errors += u64::from(infra);
        }
        tracing::debug!(slot, task = %task, episode, "episode reported");
    }
    let lost = shared.lost.lock().expect("BUG: lock").remove(&job.lease_id);
    if done < job.episodes.len() && !lost {
        let release = LeaseRelease {
            worker: shared.cfg.worker_id.clone(),
            leases: vec![job.lease_id],
        };
        let asked = Instant::now();
        match shared.call::<_, ReleaseAck>("release", &release).await {
            Ok(_) => shared.stats.lock().expect("BUG: lock").released += 1,
            Err(e) => {
                tracing::warn!(error = %e, "could not hand the job back; its lease will lapse")
            }
        }
        shared.spent(Spent::Orchestrator, asked);
    }
    shared
        .leases
        .lock()
        .expect("BUG: lock")
        .remove(&job.lease_id);
}

/// Run one episode on a blocking thread; a panic in the episode becomes an infrastructure error
/// (and the env is dropped, since its state is unknown).
async fn run_blocking(
    mut env: LiberoEnv,
    job: &JobGrant,
    episode: u32,
    cfg: &ServiceConfig,
    cache: &mut SlotCache,
) -> (Option<LiberoEnv>, Result<EpisodeResult, String>) {
    let cell = job.cell.clone();
    let calibrator = cell
        .calibrator
        .parse::<CalibratorSpec>()
        .map_err(|e| e.to_string());
    let cached_cal = calibrator
        .as_ref()
        .ok()
        .and_then(|c| cache.calibrators.get(c).cloned());
    let resolved = resolve_backbone(cfg, job);
    let cached = resolved
        .as_ref()
        .ok()
        .and_then(|key| cache.backbones.get(key).cloned());
    let chunk = cfg.chunk;
    let (key, cal_key) = (resolved.clone().ok(), calibrator.clone().ok());
    let handle = tokio::task::spawn_blocking(move || {
        let mut built = None;
        let mut built_cal = None;
        let result = (|| {
            let (spec, options) = resolved?;
            let cal = match cached_cal {
                Some(c) => c,
                None => {
                    let c: Arc<dyn Calibrator> = registry::calibrator(&calibrator?)
                        .map_err(|e| e.to_string())?
                        .into();
                    built_cal = Some(c.clone());
                    c
                }
            };
            let backbone = match cached {
                Some(b) => b,
                None => {
                    let b: Arc<dyn Backbone> = registry::backbone(&spec, &options)
                        .map_err(|e| e.to_string())?
                        .into();
                    built = Some(b.clone());
                    b
                }
            };
            let spec = EpisodeSpec {
                init: episode as usize,
                fault: cell.fault,
                chunk: backbone.chunk().unwrap_or(chunk),
                record_trajectory: false,
            };
            Ok(run_episode_with(
                &mut env,
                backbone.as_ref(),
                cal.as_ref(),
                &spec,
            ))
        })();
        (env, built, built_cal, result)
    });
    match handle.await {
        Ok((env, built, built_cal, result)) => {
            if let (Some(key), Some(b)) = (key, built) {
                cache.backbones.insert(key, b);
            }
            if let (Some(key), Some(c)) = (cal_key, built_cal) {
                cache.calibrators.insert(key, c);
            }
            (Some(env), result)
        }
        Err(e) => (None, Err(format!("episode panicked: {e}"))),
    }
}

/// What runs for `job`'s backbone: its `--backbone NAME=KIND:URL` spelling and options.
///
/// Where the policy is (url, timeout, API key) comes from the worker's flags when given, else from
/// the sweep's `[backbone.NAME]` table shipped with the grant. What determines outcomes
/// (`replan_steps`, `unnorm_key`) comes from the table when it says, since it is part of the cell's
/// content address.
fn resolve_backbone(
    cfg: &ServiceConfig,
    job: &JobGrant,
) -> Result<(BackboneSpec, BackboneOptions), String> {
    let name = &job.cell.backbone;
    let table = job.backbone.as_ref();
    let mut options = cfg.backbone_options.clone();
    if let Some(t) = table {
        if let Some(r) = t.replan_steps {
            options.replan_steps = Some(r as usize);
        }
        if t.unnorm_key.is_some() {
            options.unnorm_key.clone_from(&t.unnorm_key);
        }
        if options.timeout_s.is_none() {
            options.timeout_s = t.timeout_s;
        }
        if let (None, Some(var)) = (&options.api_key, &t.api_key_env) {
            options.api_key = Some(std::env::var(var).map_err(|_| {
                format!(
                    "backbone `{name}`: the spec's api_key_env `{var}` is not set on worker {}",
                    cfg.worker_id
                )
            })?);
        }
    }
    if let Some(spec) = cfg.backbone_specs.get(name) {
        return Ok((spec.clone(), options));
    }
    match table {
        Some(t) => match t.spec() {
            Some(spec) => Ok((spec.map_err(|e| e.to_string())?, options)),
            None => Err(format!(
                "backbone `{name}`: the sweep's [backbone.{name}] table has no url and worker {} \
                 was given none (--backbone {name}={}:URL)",
                cfg.worker_id,
                t.kind.as_str()
            )),
        },
        None if registry::BUILTIN.contains(&name.as_str()) => {
            Ok((name.parse().map_err(|e: ComponentError| e.to_string())?, options))
        }
        None => Err(format!(
            "backbone `{name}`: the sweep has no [backbone.{name}] table and worker {} was given \
             no --backbone {name}=KIND:URL",
            cfg.worker_id
        )),
    }
}

fn provenance(
    shared: &Shared,
    backbone: String,
    calibrator: String,
    calibrator_checkpoint: String,
) -> Provenance {
    Provenance {
        scene_pack: shared.pack.manifest().pack_hash.clone(),
        mujoco_version: faultgrid_env::mujoco_version(),
        backbone,
        calibrator,
        calibrator_checkpoint,
    }
}

fn infra_report(shared: &Shared, job: &JobGrant, episode: u32, reason: String) -> EpisodeReport {
    EpisodeReport {
        lease_id: job.lease_id,
        cell_id: job.cell_id.clone(),
        episode,
        outcome: EpisodeOutcome::InfraError { reason },
        steps: 0,
        wall_time_s: 0.0,
        worker: shared.cfg.worker_id.clone(),
        provenance: provenance(
            shared,
            job.cell.backbone.clone(),
            job.cell.calibrator.clone(),
            "none".into(),
        ),
        metrics: serde_json::Map::new(),
    }
}

fn report_from(
    shared: &Shared,
    job: &JobGrant,
    episode: u32,
    result: Result<EpisodeResult, String>,
) -> EpisodeReport {
    let r = match result {
        Ok(r) => r,
        Err(reason) => return infra_report(shared, job, episode, reason),
    };
    let outcome = r.outcome.clone();
    let mut metrics = match serde_json::to_value(&r.metrics) {
        Ok(serde_json::Value::Object(m)) => m,
        _ => serde_json::Map::new(),
    };
    metrics.insert("task_hash".into(), r.task_hash.clone().into());
    metrics.insert("replans".into(), r.replans.into());
    metrics.insert("policy_s".into(), r.policy_s.into());
    metrics.insert("env_s".into(), r.env_s.into());
    metrics.insert("max_steps".into(), r.max_steps.into());
    for (k, v) in r.attachments {
        metrics.insert(k, v);
    }
    EpisodeReport {
        lease_id: job.lease_id,
        cell_id: job.cell_id.clone(),
        episode,
        outcome,
        steps: r.steps,
        wall_time_s: r.wall_s,
        worker: shared.cfg.worker_id.clone(),
        provenance: provenance(
            shared,
            format!("{}@{}", r.backbone.name, r.backbone.version),
            r.calibrator,
            r.calibrator_checkpoint,
        ),
        metrics,
    }
}

/// Send one report until the orchestrator acknowledges it (or we are stopping and it stays
/// unreachable for a while). Returns whether it was acknowledged.
async fn send_report(shared: &Shared, report: EpisodeReport, stop: &watch::Receiver<bool>) -> bool {
    let batch = ReportBatch {
        reports: vec![report],
    };
    let mut tries = 0u32;
    loop {
        match shared.call::<_, ReportBatchAck>("report", &batch).await {
            Ok(ack) => {
                tracing::debug!(acks = ?ack.acks, "report acknowledged");
                return true;
            }
            Err(e) => {
                tries += 1;
                tracing::warn!(error = %e, tries, "report not acknowledged; retrying");
                if *stop.borrow() && tries >= 10 {
                    return false;
                }
                tokio::time::sleep(Duration::from_millis(200 * u64::from(tries.min(10)))).await;
            }
        }
    }
}

/// `faultgrid worker`: join a deployment and run its episodes.
///
/// Example (same host as `faultgrid serve`): `faultgrid worker --backbone scripted --envs 2`.
/// Across hosts: start the orchestrator with `--zenoh-listen tcp/0.0.0.0:7447` (or run `zenohd`)
/// and give workers `--connect tcp/ORCHESTRATOR:7447`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorkerArgs {
    /// Zenoh endpoint of the orchestrator (or of a zenohd router).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: Vec<String>,
    /// Zenoh mode: `client` (through the endpoint) or `peer`.
    #[arg(long, default_value = "client")]
    pub zenoh_mode: faultgrid_bus::Mode,
    /// Key-expression namespace of the deployment.
    #[arg(long, default_value = "faultgrid")]
    pub namespace: String,
    /// Concurrent env slots [default: one per core].
    #[arg(long)]
    pub envs: Option<usize>,
    /// Backbones to serve (repeat or comma-separate): `scripted`; a spec's backbone name alone
    /// (e.g. `pi05`), reached at the url of the sweep's `[backbone.pi05]` table; or
    /// `NAME=openpi:ws://HOST:PORT` / `NAME=openvla-oft:http://HOST:PORT`, whose url overrides the
    /// spec's (without `NAME=` the name is the kind: `openpi`, `openvla-oft`).
    #[arg(long, value_delimiter = ',', default_value = "scripted")]
    pub backbone: Vec<String>,
    /// Remote backbones: seconds per policy query before the episode is an infrastructure error
    /// (overrides the spec's `timeout_s`).
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Remote backbones: actions executed per query [default: the spec's `replan_steps`, else the
    /// evaluator's, openpi 5, OFT 8]. The spec's value wins: it is part of the cell's identity.
    #[arg(long)]
    pub replan_steps: Option<usize>,
    /// Remote backbones: the environment variable holding the openpi API key (overrides the
    /// spec's `api_key_env`).
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key (the spec's `unnorm_key` wins: it is part of
    /// the cell's identity).
    #[arg(long)]
    pub unnorm_key: Option<String>,
    /// Worker id [default: HOSTNAME-PID].
    #[arg(long)]
    pub id: Option<String>,
    /// Scene pack directory [default: $FAULTGRID_PACK, else the one `make setup` made].
    #[arg(long, env = "FAULTGRID_PACK")]
    pub pack: Option<PathBuf>,
    /// Actions per backbone query.
    #[arg(long, default_value_t = 8)]
    pub chunk: usize,
    /// Actions executed before the next query.
    #[arg(long, default_value_t = 8)]
    pub replan: usize,
    /// Seconds between lease heartbeats.
    #[arg(long, default_value_t = 5.0)]
    pub heartbeat_s: f64,
    /// On exit, write what the worker did as JSON to this file (jobs, episodes, and slot-seconds
    /// spent on episodes, waiting on the orchestrator, and idle).
    #[arg(long)]
    pub stats_out: Option<PathBuf>,
}

impl WorkerArgs {
    /// The service and bus configuration these flags describe.
    pub fn configs(&self) -> Result<(ServiceConfig, BusConfig), faultgrid_policy::error::WorkerError> {
        let id = self.id.clone().unwrap_or_else(|| {
            let host = std::fs::read_to_string("/etc/hostname")
                .map(|h| h.trim().to_owned())
                .unwrap_or_else(|_| "worker".into());
            format!("{host}-{}", std::process::id())
        });
        let mut names = Vec::new();
        let mut specs = std::collections::BTreeMap::new();
        for b in &self.backbone {
            let (name, spec) = match b.split_once('=') {
                Some((n, s)) => (n.to_owned(), Some(s)),
                None => match b.split_once(':') {
                    Some((kind, _)) => (kind.to_owned(), Some(b.as_str())),
                    None => (b.clone(), None),
                },
            };
            if let Some(spec) = spec {
                specs.insert(name.clone(), spec.parse::<BackboneSpec>()?);
            }
            names.push(name);
        }
        let mut cfg = ServiceConfig::new(id, names);
        cfg.backbone_specs = specs;
        cfg.backbone_options = BackboneOptions {
            timeout_s: self.timeout_s,
            replan_steps: self.replan_steps,
            api_key: faultgrid_policy::registry::api_key(self.api_key_env.as_deref())?,
            unnorm_key: self.unnorm_key.clone(),
        };
        if let Some(n) = self.envs {
            cfg.envs = n.max(1);
        }
        cfg.pack = self.pack.clone();
        cfg.chunk = ChunkConfig::new(self.chunk, self.replan)?;
        cfg.heartbeat = Duration::from_secs_f64(self.heartbeat_s.max(0.05));
        let bus = BusConfig {
            mode: self.zenoh_mode,
            listen: vec![],
            connect: self.connect.clone(),
            namespace: self.namespace.clone(),
            multicast_scouting: false,
        };
        Ok((cfg, bus))
    }
}

/// Run `faultgrid worker` on a fresh runtime until SIGTERM / Ctrl-C, then drain.
pub fn run_cli(
    args: &WorkerArgs,
) -> Result<ServiceStats, Box<dyn std::error::Error + Send + Sync>> {
    let (cfg, bus) = args.configs()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let stats = rt.block_on(run(cfg, bus, shutdown_signal()))?;
    eprintln!(
        "worker stopped: {} jobs, {} episodes ({} infrastructure errors), {} handed back; \
         slot time {:.1} s on episodes, {:.1} s waiting on the orchestrator ({:.2}%), {:.1} s idle",
        stats.jobs,
        stats.episodes,
        stats.infra_errors,
        stats.released,
        stats.episode_s,
        stats.orchestrator_s,
        100.0 * stats.wait_fraction(),
        stats.idle_s,
    );
    if let Some(path) = &args.stats_out {
        let json = serde_json::to_string_pretty(&stats).expect("BUG: stats serialise");
        std::fs::write(path, json + "\n")
            .map_err(|e| format!("writing worker stats to {}: {e}", path.display()))?;
    }
    Ok(stats)
}

pub use faultgrid_bus::shutdown_signal;

#[cfg(test)]
mod tests {
    use faultgrid_schemas::messages::{CellDescription, SEED_RULE};
    use faultgrid_schemas::sweep::{BackboneKind, BackboneTable};

    use super::*;

    fn grant(backbone: &str, table: Option<BackboneTable>) -> JobGrant {
        let cell = CellDescription {
            task: "libero_spatial/0".parse().unwrap(),
            fault: "none".parse().unwrap(),
            backbone: backbone.into(),
            backbone_config: "default".into(),
            calibrator: "none".into(),
            calibrator_checkpoint: "default".into(),
            seed: 0,
            seed_rule: SEED_RULE.into(),
            scene_pack: "pack".into(),
        };
        JobGrant {
            job_id: 1,
            lease_id: 1,
            lease_expires_at_ms: 0,
            lease_ttl_ms: 1,
            cell_id: cell.id(),
            cell,
            episodes: vec![0],
            backbone: table,
        }
    }

    fn pi05(url: Option<&str>) -> BackboneTable {
        BackboneTable {
            kind: BackboneKind::Openpi,
            url: url.map(Into::into),
            timeout_s: Some(7.0),
            replan_steps: Some(4),
            api_key_env: None,
            unnorm_key: None,
            checkpoint: None,
            model: None,
        }
    }

    #[test]
    fn the_specs_table_says_where_the_worker_flags_override() {
        let mut cfg = ServiceConfig::new("w".into(), vec!["pi05".into()]);
        // Names only: the spec's url, timeout and replan steps.
        let (spec, o) =
            resolve_backbone(&cfg, &grant("pi05", Some(pi05(Some("ws://gpu:8000"))))).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://gpu:8000");
        assert_eq!((o.timeout_s, o.replan_steps), (Some(7.0), Some(4)));
        // The worker's url and timeout win; the spec's replan steps (cell identity) still do.
        cfg.backbone_specs
            .insert("pi05".into(), "openpi:ws://tunnel:9000".parse().unwrap());
        cfg.backbone_options.timeout_s = Some(30.0);
        cfg.backbone_options.replan_steps = Some(8);
        let (spec, o) =
            resolve_backbone(&cfg, &grant("pi05", Some(pi05(Some("ws://gpu:8000"))))).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://tunnel:9000");
        assert_eq!((o.timeout_s, o.replan_steps), (Some(30.0), Some(4)));
        // An old grant without a table: the worker's flags alone, as before.
        let (spec, _) = resolve_backbone(&cfg, &grant("pi05", None)).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://tunnel:9000");
    }

    #[test]
    fn a_remote_backbone_with_no_url_anywhere_is_an_error_that_says_what_to_pass() {
        let cfg = ServiceConfig::new("w".into(), vec!["pi05".into()]);
        let e = resolve_backbone(&cfg, &grant("pi05", Some(pi05(None)))).unwrap_err();
        assert!(e.contains("--backbone pi05=openpi:URL"), "{e}");
        let e = resolve_backbone(&cfg, &grant("pi05", None)).unwrap_err();
        assert!(e.contains("no [backbone.pi05] table"), "{e}");
        let (spec, _) = resolve_backbone(&cfg, &grant("scripted", None)).unwrap();
        assert_eq!(spec, BackboneSpec::Scripted);
    }

    #[test]
    fn a_bc_table_names_its_checkpoint() {
        let cfg = ServiceConfig::new("w".into(), vec!["mine".into()]);
        let table = BackboneTable {
            kind: BackboneKind::Bc,
            checkpoint: Some("/ckpt/bc-small".into()),
            ..pi05(None)
        };
        let (spec, _) = resolve_backbone(&cfg, &grant("mine", Some(table))).unwrap();
        assert_eq!(spec.to_string(), "bc:/ckpt/bc-small");
    }
}
