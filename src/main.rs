//! `faultgrid`: the one user-facing binary. It parses the command line, sets up logging and hands
//! each command to a library function; the command groups are one file each under `cmd/`, and
//! this binary is the only crate that knows clap.

mod cmd;

use clap::{Parser, Subcommand};

/// Measure how robot policies break when the robot's body breaks.
///
/// faultgrid runs LIBERO tasks natively in MuJoCo with joint faults injected (locked joints,
/// narrowed ranges, friction) and measures success. Set-up: `make setup` once (the README).
#[derive(Parser)]
#[command(name = "faultgrid", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run, replay and inspect single LIBERO episodes in the native env.
    #[command(subcommand)]
    Env(cmd::env::EnvCommand),
    /// Start the orchestrator: SQLite store, scheduler and HTTP API.
    Serve(cmd::serve::ServeArgs),
    /// Launch and steer sweeps through a running orchestrator.
    #[command(subcommand)]
    Sweep(cmd::sweep::SweepCommand),
    /// Read a sweep's results through a running orchestrator.
    #[command(subcommand)]
    Results(cmd::results::ResultsCommand),
    /// Run a Zenoh router (what `zenohd` does) for deployments that span hosts.
    ///
    /// Orchestrators and workers on any host connect to it (`serve --zenoh-mode client
    /// --zenoh-connect tcp/ROUTER:7447`, `worker --connect tcp/ROUTER:7447`); several deployments
    /// share one router by using different `--namespace`s. `zenohd` itself works the same way.
    Router(cmd::router::RouterArgs),
    /// Join a deployment over Zenoh: claim jobs, run their episodes, report every result.
    Worker(cmd::worker::WorkerArgs),
    /// Evaluate built-in backbones (policies) over suites; train `bc`.
    #[command(subcommand)]
    Backbone(cmd::backbone::BackboneCommand),
    /// J-PARC's pipeline (collect, train-encoder, train), the calibrator comparison (eval) and
    /// the encoder's embedding figure (embed).
    #[command(subcommand)]
    Calibrator(cmd::calibrator::CalibratorCommand),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Env(c) => cmd::env::run(c),
        Command::Serve(a) => cmd::serve::run(a),
        Command::Sweep(c) => cmd::sweep::run(c),
        Command::Results(c) => cmd::results::run(c),
        Command::Router(a) => cmd::router::run(a),
        Command::Worker(a) => cmd::worker::run(a),
        Command::Backbone(c) => cmd::backbone::run(c),
        Command::Calibrator(c) => cmd::calibrator::run(c),
    }
}
