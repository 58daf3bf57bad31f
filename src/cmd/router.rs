//! `faultgrid router`: a bare Zenoh router for deployments that span hosts.

use std::io::Write;

use clap::Args;

use super::{BusAdmissionArgs, BusIdentityArgs, block_on};

/// `faultgrid router`.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (`tls/0.0.0.0:7447` with TLS flags).
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Other routers to connect to.
    #[arg(long)]
    connect: Vec<String>,
    /// With authentication: the certificate common names or user names of the orchestrators,
    /// the only processes allowed to answer the worker protocol (everyone admitted may ask).
    #[arg(
        long = "orchestrator",
        value_name = "NAME",
        default_value = "orchestrator"
    )]
    orchestrators: Vec<String>,
    #[command(flatten)]
    identity: BusIdentityArgs,
    #[command(flatten)]
    admission: BusAdmissionArgs,
}

/// Runs the router until SIGTERM / Ctrl-C.
pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    let mut security = args.admission.security(&args.identity)?;
    if security.authenticates() {
        security.acl = Some(faultgrid_bus::AccessControl::Router {
            orchestrators: args.orchestrators.clone(),
        });
    }
    faultgrid_bus::check_exposure(&args.listen, &security, args.admission.insecure_bus)?;
    let secured = security.authenticates();
    block_on(faultgrid_bus::router(
        args.listen,
        args.connect,
        security,
        |config| {
            println!(
                "faultgrid zenoh router listening on {:?} (connected to {:?}){}",
                config.listen,
                config.connect,
                if secured {
                    format!(
                        ", admitting authenticated processes only, orchestrators {:?}",
                        args.orchestrators
                    )
                } else {
                    String::new()
                }
            );
            let _ = std::io::stdout().flush();
        },
        faultgrid_bus::shutdown_signal(),
    ))
}
