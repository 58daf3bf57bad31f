//! `faultgrid worker`: join a deployment over Zenoh and run its episodes.

use std::path::PathBuf;

use clap::Args;
use faultgrid_worker::service::{WorkerOptions, run_process};

use super::{BusIdentityArgs, PackArgs};

/// `faultgrid worker`: join a deployment and run its episodes.
///
/// Example (same host as `faultgrid serve`): `faultgrid worker --backbone scripted --envs 2`.
/// Across hosts: start the orchestrator with `--zenoh-listen tls/0.0.0.0:7447` and TLS or
/// password flags (or run `faultgrid router`), and give workers `--connect tls/ORCHESTRATOR:7447`
/// and their own certificate or login (README: "A secure deployment").
#[derive(Debug, Clone, Args)]
pub struct WorkerArgs {
    /// Zenoh endpoint of the orchestrator (or of a zenohd router).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    #[command(flatten)]
    identity: BusIdentityArgs,
    /// Zenoh mode: `client` (through the endpoint) or `peer`.
    #[arg(long, default_value = "client")]
    zenoh_mode: faultgrid_bus::Mode,
    /// Key-expression namespace of the deployment.
    #[arg(long, default_value = "faultgrid")]
    namespace: String,
    /// Concurrent env slots [default: one per core].
    #[arg(long)]
    envs: Option<usize>,
    /// Backbones to serve (repeat or comma-separate): `scripted`; a spec's backbone name alone
    /// (e.g. `pi05`), reached at the url of the sweep's `[backbone.pi05]` table; or
    /// `NAME=openpi:ws://HOST:PORT` / `NAME=openvla-oft:http://HOST:PORT`, whose url overrides the
    /// spec's (without `NAME=` the name is the kind: `openpi`, `openvla-oft`).
    #[arg(long, value_delimiter = ',', default_value = "scripted")]
    backbone: Vec<String>,
    /// Remote backbones: seconds per policy query before the episode is an infrastructure error
    /// (overrides the spec's `timeout_s`).
    #[arg(long)]
    timeout_s: Option<f64>,
    /// Actions executed before the next query (1..=chunk) [default: 8; remote backbones: the
    /// spec's `replan_steps`, else their evaluator's, openpi 5, OFT 8]. A spec's value wins for
    /// its remote backbones: it is part of the cell's identity.
    #[arg(long, alias = "replan")]
    replan_steps: Option<usize>,
    /// Remote backbones: the environment variable holding the openpi API key (overrides the
    /// spec's `api_key_env`).
    #[arg(long)]
    api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key (the spec's `unnorm_key` wins: it is part of
    /// the cell's identity).
    #[arg(long)]
    unnorm_key: Option<String>,
    /// Worker id [default: HOSTNAME-PID].
    #[arg(long)]
    id: Option<String>,
    #[command(flatten)]
    pack: PackArgs,
    /// Actions per backbone query.
    #[arg(long, default_value_t = 8)]
    chunk: usize,
    /// Seconds between lease heartbeats.
    #[arg(long, default_value_t = 5.0)]
    heartbeat_s: f64,
    /// On exit, write what the worker did as JSON to this file (jobs, episodes, and slot-seconds
    /// spent on episodes, waiting on the orchestrator, and idle).
    #[arg(long)]
    stats_out: Option<PathBuf>,
}

impl TryFrom<WorkerArgs> for WorkerOptions {
    type Error = anyhow::Error;
    fn try_from(a: WorkerArgs) -> anyhow::Result<Self> {
        Ok(WorkerOptions {
            security: a.identity.security()?,
            connect: a.connect,
            zenoh_mode: a.zenoh_mode,
            namespace: a.namespace,
            envs: a.envs,
            backbone: a.backbone,
            timeout_s: a.timeout_s,
            replan_steps: a.replan_steps,
            api_key_env: a.api_key_env,
            unnorm_key: a.unnorm_key,
            id: a.id,
            pack: a.pack.pack,
            chunk: a.chunk,
            heartbeat_s: a.heartbeat_s,
            stats_out: a.stats_out,
        })
    }
}

/// Runs `faultgrid worker` until SIGTERM / Ctrl-C.
pub fn run(args: WorkerArgs) -> anyhow::Result<()> {
    run_process(&args.try_into()?).map_err(|e| anyhow::anyhow!(e))?;
    Ok(())
}
