//! `faultgrid`: the one user-facing binary. Parses the command line, sets up logging and hands
//! off to the library crates; no logic lives here beyond argument plumbing.

mod env_cmd;

use clap::{Parser, Subcommand};
use faultgrid_worker::calibrator::cli::{CalibratorCommand, calibrator_run, embed_cmd};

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
    Env(env_cmd::EnvCommand),
    #[command(flatten)]
    Orchestrator(faultgrid_orchestrator::cli::Command),
    /// Join a deployment over Zenoh: claim jobs, run their episodes, report every result.
    Worker(faultgrid_worker::service::WorkerArgs),
    /// Evaluate built-in backbones (policies) over suites.
    #[command(subcommand)]
    Backbone(faultgrid_worker::cli::BackboneCommand),
    /// J-PARC's pipeline (collect, train-encoder, train) and the calibrator comparison (eval).
    #[command(subcommand)]
    Calibrator(CalibratorCommand),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Env(cmd) => env_cmd::run(cmd),
        Command::Orchestrator(cmd) => Ok(faultgrid_orchestrator::cli::run_blocking(cmd)?),
        Command::Worker(args) => {
            faultgrid_worker::service::run_cli(&args).map_err(|e| anyhow::anyhow!(e))?;
            Ok(())
        }
        Command::Backbone(cmd) => Ok(faultgrid_worker::cli::backbone_run(&cmd)?),
        Command::Calibrator(CalibratorCommand::Embed(a)) => embed(&a),
        Command::Calibrator(cmd) => Ok(calibrator_run(&cmd)?),
    }
}

/// `calibrator embed`: the worker computes the projected latents, `faultgrid-plot` draws them.
fn embed(a: &faultgrid_worker::calibrator::cli::EmbedArgs) -> anyhow::Result<()> {
    use faultgrid_plot as plot;
    let format = plot::Format::of_path(&a.out)?;
    let report = embed_cmd(a)?;
    let svg = plot::embedding(&report)?;
    let bytes = match format {
        plot::Format::Svg => svg.into_bytes(),
        plot::Format::Png => plot::to_png(&svg)?,
    };
    std::fs::write(&a.out, &bytes)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", a.out.display()))?;
    println!(
        "wrote {} ({} latents of {} rollouts; PC1 {:.0}%, PC2 {:.0}% of variance)",
        a.out.display(),
        report.points.len(),
        report
            .points
            .iter()
            .map(|p| (&p.task, p.init, &p.fault))
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        report.explained[0] * 100.0,
        report.explained[1] * 100.0
    );
    Ok(())
}
