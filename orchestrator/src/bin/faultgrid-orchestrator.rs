//! Test-support binary: the orchestrator's command line on its own, so tests can run (and kill -9)
//! a real orchestrator process. It runs exactly the code `faultgrid serve` / `faultgrid sweep ...`
//! run: `faultgrid_orchestrator::cli::run`.

use clap::Parser;
use faultgrid_orchestrator::cli::{self, Cli};

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,sqlx=warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match cli::run_blocking(Cli::parse().command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
