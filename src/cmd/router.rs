//! `faultgrid router`: a bare Zenoh router for deployments that span hosts.

use std::io::Write;

use clap::Args;

use super::block_on;

/// `faultgrid router`.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoints to listen on.
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Other routers to connect to.
    #[arg(long)]
    connect: Vec<String>,
}

/// Runs the router until SIGTERM / Ctrl-C.
pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    block_on(faultgrid_bus::router(
        args.listen,
        args.connect,
        |config| {
            println!(
                "faultgrid zenoh router listening on {:?} (connected to {:?})",
                config.listen, config.connect
            );
            let _ = std::io::stdout().flush();
        },
        faultgrid_bus::shutdown_signal(),
    ))
}
