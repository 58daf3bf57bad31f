//! `faultgrid serve`: the orchestrator process.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;
use faultgrid_orchestrator::serve::{ServeOptions, serve};

use super::{BusArgs, block_on};

/// `faultgrid serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The SQLite database file (created if missing).
    #[arg(long, default_value = "faultgrid.db")]
    db: PathBuf,
    /// Address to serve the HTTP API on (loopback by default; port 0 picks one).
    #[arg(long, default_value = "127.0.0.1:7878")]
    http: SocketAddr,
    /// Require `Authorization: Bearer <TOKEN>` on every mutating endpoint.
    #[arg(long, env = "FAULTGRID_TOKEN")]
    token: Option<String>,
    /// Scene pack hash written into new cells' content addresses, when `--pack` is not given.
    #[arg(long, default_value = "unknown-pack", conflicts_with = "pack")]
    scene_pack: String,
    /// The scene pack the sweeps run on (the directory `make setup` exports). Each launch reads
    /// its manifest: the pack's hash goes into new cells' content addresses, and a spec naming a
    /// task the pack lacks is rejected at once with the `make pack TASKS=...` that exports it.
    #[arg(long)]
    pack: Option<PathBuf>,
    /// Lease length in milliseconds; workers heartbeat well within it.
    #[arg(long, default_value_t = 60_000)]
    lease_ttl_ms: u64,
    /// Failed attempts (lapsed leases, infrastructure errors) before a job is marked failed.
    #[arg(long, default_value_t = 5)]
    max_attempts: u32,
    /// A job re-queued after infrastructure errors waits this many ms × 2^(failed attempts − 1)
    /// before it is handed out again (0: at once).
    #[arg(long, default_value_t = 2_000)]
    retry_backoff_ms: u64,
    /// The longest such wait, in ms.
    #[arg(long, default_value_t = 300_000)]
    retry_backoff_max_ms: u64,
    /// Pause a backbone after this many infrastructure errors in a row (no success or task
    /// failure between them): its cells are not handed out until `sweep resume` (0: never).
    #[arg(long, default_value_t = 10)]
    pause_backbone_after: u32,
    /// The most episodes (cells × episodes) one launch may plan; a bigger grid is refused with
    /// its size (`sweep launch --dry-run` shows it first).
    #[arg(long, default_value_t = faultgrid_orchestrator::scheduler::MAX_LAUNCH_EPISODES)]
    max_launch_episodes: u64,
    #[command(flatten)]
    bus: BusArgs,
}

impl TryFrom<ServeArgs> for ServeOptions {
    type Error = anyhow::Error;
    fn try_from(a: ServeArgs) -> anyhow::Result<Self> {
        Ok(ServeOptions {
            db: a.db,
            http: a.http,
            token: a.token,
            scene_pack: a.scene_pack,
            pack: a.pack,
            lease_ttl_ms: a.lease_ttl_ms,
            max_attempts: a.max_attempts,
            retry_backoff_ms: a.retry_backoff_ms,
            retry_backoff_max_ms: a.retry_backoff_max_ms,
            pause_backbone_after: a.pause_backbone_after,
            max_launch_episodes: a.max_launch_episodes,
            zenoh: a.bus.zenoh()?,
        })
    }
}

/// Runs the orchestrator until SIGTERM / Ctrl-C.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    block_on(serve(args.try_into()?))
}
