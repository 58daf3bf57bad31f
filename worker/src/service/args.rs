//! `faultgrid worker`'s command line, and running the worker from it.

use std::path::PathBuf;
use std::time::Duration;

use faultgrid_bus::{BusConfig, shutdown_signal};
use faultgrid_policy::backbone::ChunkConfig;
use faultgrid_policy::registry::BackboneOptions;
use faultgrid_schemas::BackboneSpec;

use super::{ServiceConfig, ServiceStats, run};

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
    /// Actions executed before the next query (1..=chunk) [default: 8; remote backbones: the
    /// spec's `replan_steps`, else their evaluator's, openpi 5, OFT 8]. A spec's value wins for
    /// its remote backbones: it is part of the cell's identity.
    #[arg(long, alias = "replan")]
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
