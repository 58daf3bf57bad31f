//! `faultgrid certs`: the files of a test deployment of the secure bus.

use std::path::PathBuf;

use clap::Args;
use faultgrid_bus::certs::{CertsRequest, generate};

/// `faultgrid certs`: make a CA and certificates for an orchestrator, a router and N workers.
///
/// Example: `faultgrid certs --out certs --workers 4 --host orch.lan --passwords`, then start the
/// orchestrator with `--zenoh-listen tls/0.0.0.0:7447 --tls-ca certs/ca.pem --tls-cert
/// certs/orchestrator.pem --tls-key certs/orchestrator.key --mtls` and each worker with
/// `--connect tls/orch.lan:7447 --tls-ca certs/ca.pem --tls-cert certs/worker-1.pem --tls-key
/// certs/worker-1.key`. For a test deployment: keep `ca.pem` public, give each host only its
/// own certificate and key, and use your own PKI in production.
#[derive(Debug, Args)]
pub struct CertsArgs {
    /// Directory to write into (created; existing files are never overwritten).
    #[arg(long)]
    out: PathBuf,
    /// How many worker certificates (`worker-1` … `worker-N`).
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Host names or addresses the orchestrator and router certificates are valid for: what
    /// workers write in `--connect tls/HOST:PORT` [always: localhost, 127.0.0.1].
    #[arg(long = "host", value_name = "HOST")]
    hosts: Vec<String>,
    /// Also write `users.txt` (for `--bus-users`) and a `NAME.password` file per orchestrator
    /// and worker (for `--bus-user NAME --bus-password-file`).
    #[arg(long)]
    passwords: bool,
}

/// Writes the files and lists them.
pub fn run(args: CertsArgs) -> anyhow::Result<()> {
    let mut hosts = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
    for h in args.hosts {
        if !hosts.contains(&h) {
            hosts.push(h);
        }
    }
    let made = generate(&CertsRequest {
        out: args.out.clone(),
        workers: args.workers,
        hosts: hosts.clone(),
        passwords: args.passwords,
    })?;
    println!(
        "wrote {} files to {} (orchestrator and router valid for {}):",
        made.files.len(),
        args.out.display(),
        hosts.join(", ")
    );
    for f in &made.files {
        println!("  {}", f.display());
    }
    println!(
        "keys (*.key, *.password, users.txt) are readable by you only: copy each host just its own"
    );
    Ok(())
}
