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
    /// With TLS or password flags it admits only authenticated processes and lets only the
    /// `--orchestrator` names answer the worker protocol.
    Router(cmd::router::RouterArgs),
    /// Make a CA and certificates (and optionally passwords) for a test deployment of the
    /// secure bus.
    Certs(cmd::certs::CertsArgs),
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
        Command::Certs(a) => cmd::certs::run(a),
        Command::Worker(a) => cmd::worker::run(a),
        Command::Backbone(c) => cmd::backbone::run(c),
        Command::Calibrator(c) => cmd::calibrator::run(c),
    }
}

#[cfg(test)]
mod tests {
    //! The command line as users type it: clap's own consistency checks, the shared groups'
    //! per-command defaults and requirements, and the old spellings that are aliases now.

    use clap::{CommandFactory, Parser};
    use faultgrid_research::calibrator_cmds::{CollectCmdOptions, EvalCmdOptions};
    use faultgrid_research::eval::EvalOptions;
    use faultgrid_research::train_bc::TrainBcOptions;

    use super::{Cli, Command};
    use crate::cmd::backbone::BackboneCommand;
    use crate::cmd::calibrator::CalibratorCommand;

    fn parse(line: &str) -> Command {
        match Cli::try_parse_from(line.split_whitespace()) {
            Ok(cli) => cli.command,
            Err(e) => panic!("`{line}`: {e}"),
        }
    }

    fn eval(line: &str) -> EvalOptions {
        match parse(line) {
            Command::Backbone(BackboneCommand::Eval(a)) => a.into(),
            _ => panic!("not backbone eval"),
        }
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn suite_is_an_alias_of_suites_everywhere() {
        for flag in ["--suite", "--suites"] {
            let o = eval(&format!(
                "faultgrid backbone eval {flag} libero_spatial,libero_goal"
            ));
            let names: Vec<_> = o.tasks.suites.iter().map(|s| s.as_str()).collect();
            assert_eq!(names, ["libero_spatial", "libero_goal"], "{flag}");
            match parse(&format!(
                "faultgrid calibrator eval {flag} libero_object --inits 0..4"
            )) {
                Command::Calibrator(CalibratorCommand::Eval(a)) => {
                    let o = EvalCmdOptions::from(a);
                    assert_eq!(o.tasks.suites.len(), 1, "{flag}");
                    assert_eq!(o.inits, 0..4);
                }
                _ => panic!("not calibrator eval"),
            }
        }
    }

    #[test]
    fn shared_groups_keep_each_commands_defaults() {
        let o = eval("faultgrid backbone eval --tasks libero_spatial/0 --replan 4");
        assert_eq!(o.jobs, 1, "backbone eval runs one env unless told");
        assert_eq!(o.run.replan_steps, Some(4), "--replan is --replan-steps");
        assert_eq!(o.run.chunk, 8);
        match parse("faultgrid backbone train-bc --tasks libero_spatial/0") {
            Command::Backbone(BackboneCommand::TrainBc(a)) => {
                let o = TrainBcOptions::from(a);
                assert_eq!((o.jobs, o.inits), (2, 25..50));
            }
            _ => panic!("not train-bc"),
        }
        match parse("faultgrid calibrator collect --suites libero_spatial --out d") {
            Command::Calibrator(CalibratorCommand::Collect(a)) => {
                let o = CollectCmdOptions::from(a);
                assert_eq!((o.jobs, o.inits), (2, 25..50));
                assert!(o.from_sweep.is_none());
            }
            _ => panic!("not collect"),
        }
    }

    #[test]
    fn each_command_says_what_stands_in_for_suites() {
        let missing = |line: &str| {
            let e = Cli::try_parse_from(line.split_whitespace())
                .err()
                .unwrap_or_else(|| panic!("`{line}` parsed"));
            assert_eq!(
                e.kind(),
                clap::error::ErrorKind::MissingRequiredArgument,
                "{line}"
            );
            assert!(e.to_string().contains("--suites <SUITES>"), "{line}: {e}");
        };
        missing("faultgrid backbone eval");
        missing("faultgrid backbone train-bc");
        missing("faultgrid calibrator collect --out d");
        missing("faultgrid calibrator eval");
        missing("faultgrid calibrator embed --checkpoint c --out e.svg");
        // What stands in for them, per command.
        parse("faultgrid backbone train-bc --demos demos.json");
        parse("faultgrid calibrator collect --out d --from-sweep 3 --api http://h:1");
        parse("faultgrid calibrator embed --replot p.json --out e.svg");
    }

    #[test]
    fn inits_are_a_non_empty_range() {
        use crate::cmd::parse_range;
        assert_eq!(parse_range("25..50"), Ok(25..50));
        assert!(parse_range("5..5").unwrap_err().contains("empty range"));
        assert!(parse_range("3").unwrap_err().contains("expected A..B"));
        assert!(
            parse_range("a..4")
                .unwrap_err()
                .contains("not an init index")
        );
    }
}
