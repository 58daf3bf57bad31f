//! `faultgrid router`: a bare Zenoh router for deployments that span hosts.

use std::io::Write;

use clap::Args;

/// `router`.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoints to listen on.
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    pub listen: Vec<String>,
    /// Other routers to connect to.
    #[arg(long)]
    pub connect: Vec<String>,
}

pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(faultgrid_bus::router(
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
    ))?;
    Ok(())
}
