//! `faultgrid worker`: join a deployment over Zenoh and run its episodes.

use faultgrid_worker::service::WorkerArgs;

pub fn run(args: &WorkerArgs) -> anyhow::Result<()> {
    faultgrid_worker::service::run_cli(args).map_err(|e| anyhow::anyhow!(e))?;
    Ok(())
}
