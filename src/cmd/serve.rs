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
    /// One hash written into every new cell's content address, in place of a pack's task hashes
    /// (for an orchestrator without the pack on its machine; reports' packs are then checked
    /// against this hash only). Workers announce their pack's whole hash (`pack_hash` in its
    /// `manifest.json`, 64 hex digits), so a shortened one (as `env tasks` prints) is refused:
    /// it would match no worker.
    #[arg(long, conflicts_with = "pack", value_parser = parse_pack_hash)]
    scene_pack: Option<String>,
    /// The scene pack the sweeps run on [default: FAULTGRID_PACK, else the pack `make setup`
    /// exports, ~/.cache/faultgrid/pack, when it is there]. Each launch reads its manifest: every
    /// new cell is addressed with its task's own hash (a cell keeps its address when the pack
    /// gains tasks), workers on another pack are granted none of its jobs, and a spec naming a
    /// task the pack lacks is rejected at once with the `make pack TASKS=...` that exports it.
    /// Cells made under this pack's whole hash by earlier versions are re-addressed at start.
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

/// A `--scene-pack` value: anything but a shortened hash (hex digits, fewer than a whole hash's
/// 64), which no worker announces, so its sweep's jobs would wait forever.
fn parse_pack_hash(s: &str) -> Result<String, String> {
    let hex = !s.is_empty() && s.bytes().all(|b| b.is_ascii_hexdigit());
    if hex && s.len() < 64 {
        Err(format!(
            "`{s}` is a shortened pack hash: workers announce the whole one (64 hex digits, \
             `pack_hash` in the pack's manifest.json), so no worker would be granted a job; give \
             the whole hash, or leave --scene-pack out and name the pack with --pack"
        ))
    } else {
        Ok(s.to_owned())
    }
}

impl TryFrom<ServeArgs> for ServeOptions {
    type Error = anyhow::Error;
    fn try_from(a: ServeArgs) -> anyhow::Result<Self> {
        Ok(ServeOptions {
            db: a.db,
            http: a.http,
            token: a.token,
            pack: match (&a.scene_pack, a.pack) {
                (None, None) => default_pack(),
                (_, pack) => pack,
            },
            scene_pack: a
                .scene_pack
                .unwrap_or_else(|| faultgrid_orchestrator::scheduler::UNKNOWN_PACK.to_owned()),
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

/// The pack `serve` uses when neither `--pack` nor `--scene-pack` is given: the default pack
/// directory when it holds a manifest; otherwise none, with a warning, because reports' scene
/// packs cannot be checked against `unknown-pack` cells.
fn default_pack() -> Option<PathBuf> {
    let dir = faultgrid_schemas::pack::default_dir(None);
    if dir.join("manifest.json").is_file() {
        return Some(dir);
    }
    eprintln!(
        "warning: no scene pack at {} (`make setup` exports one; or pass --pack DIR): new cells \
         are addressed with `unknown-pack`, so workers' scene packs are not checked",
        dir.display()
    );
    None
}

/// Runs the orchestrator until SIGTERM / Ctrl-C.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    block_on(serve(args.try_into()?))
}

#[cfg(test)]
mod tests {
    use super::parse_pack_hash;

    #[test]
    fn a_shortened_pack_hash_is_refused_and_a_whole_one_or_a_label_kept() {
        let whole = "cc6dd15b56f8b7dd401b60a10f7181318ba1514cafbc7bc17793ac1ab183a4ee";
        assert_eq!(parse_pack_hash(whole).unwrap(), whole);
        assert!(
            parse_pack_hash(&whole[..16])
                .unwrap_err()
                .contains("shortened")
        );
        assert_eq!(parse_pack_hash("resume-test").unwrap(), "resume-test");
    }
}
