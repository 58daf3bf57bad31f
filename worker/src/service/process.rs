//! The `faultgrid worker` process as its flags describe it: [`WorkerOptions`] resolved into the
//! service and bus configuration, and [`run_process`] running it until a signal.

use std::path::PathBuf;
use std::time::Duration;

use faultgrid_bus::{BusConfig, shutdown_signal};
use faultgrid_policy::backbone::ChunkConfig;
use faultgrid_policy::registry::BackboneOptions;
use faultgrid_schemas::BackboneSpec;

use super::{ServiceConfig, ServiceStats, run};

/// How `faultgrid worker` runs: what its flags say, before defaults are resolved.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Zenoh endpoints of the orchestrator (or of a zenohd router).
    pub connect: Vec<String>,
    /// Zenoh mode: `client` (through the endpoints) or `peer`.
    pub zenoh_mode: faultgrid_bus::Mode,
    /// TLS files and login for the secure bus; the default is the plain bus.
    pub security: faultgrid_bus::Security,
    /// Key-expression namespace of the deployment.
    pub namespace: String,
    /// Concurrent env slots; `None`: one per core.
    pub envs: Option<usize>,
    /// Backbones to serve: a built-in or a spec's backbone name alone, or `NAME=KIND:URL` /
    /// `KIND:URL` for a remote one whose url overrides the spec's (the name is then the kind).
    pub backbone: Vec<String>,
    /// Remote backbones: seconds per policy query (overrides the spec's `timeout_s`).
    pub timeout_s: Option<f64>,
    /// Actions executed before the next query; a spec's value wins for its remote backbones.
    pub replan_steps: Option<usize>,
    /// Remote backbones: the environment variable holding the openpi API key.
    pub api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key (the spec's wins).
    pub unnorm_key: Option<String>,
    /// Worker id; `None`: HOSTNAME-PID.
    pub id: Option<String>,
    /// Scene pack directory; `None`: the default one.
    pub pack: Option<PathBuf>,
    /// Actions per backbone query.
    pub chunk: usize,
    /// Seconds between lease heartbeats (at least 0.05).
    pub heartbeat_s: f64,
    /// On exit, write the worker's [`ServiceStats`] as JSON here.
    pub stats_out: Option<PathBuf>,
}

impl WorkerOptions {
    /// The service and bus configuration these options describe.
    pub fn configs(
        &self,
    ) -> Result<(ServiceConfig, BusConfig), faultgrid_policy::error::WorkerError> {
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
        cfg.chunk = ChunkConfig::new(self.chunk, self.replan_steps.unwrap_or(8))?;
        cfg.heartbeat = Duration::from_secs_f64(self.heartbeat_s.max(0.05));
        let bus = BusConfig {
            mode: self.zenoh_mode,
            listen: vec![],
            connect: self.connect.clone(),
            namespace: self.namespace.clone(),
            multicast_scouting: false,
            security: self.security.clone(),
        };
        Ok((cfg, bus))
    }
}

/// Run `faultgrid worker` on a fresh runtime until SIGTERM / Ctrl-C, then drain; prints what it
/// did and writes `stats_out`.
pub fn run_process(
    opts: &WorkerOptions,
) -> Result<ServiceStats, Box<dyn std::error::Error + Send + Sync>> {
    let (cfg, bus) = opts.configs()?;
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
    if let Some(path) = &opts.stats_out {
        let json = serde_json::to_string_pretty(&stats).expect("BUG: stats serialise");
        std::fs::write(path, json + "\n")
            .map_err(|e| format!("writing worker stats to {}: {e}", path.display()))?;
    }
    Ok(stats)
}
