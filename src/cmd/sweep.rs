//! `faultgrid sweep …`: launch and steer sweeps through a running orchestrator.

use std::path::PathBuf;

use clap::Subcommand;
use faultgrid_orchestrator::SweepAction;
use faultgrid_orchestrator::commands::{
    DiffArms, sweep_act, sweep_cells, sweep_diff, sweep_launch, sweep_list, sweep_status,
};

use super::{ApiArgs, block_on};

/// `faultgrid sweep …`.
#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Launch the sweep described by a TOML (or JSON) spec file.
    Launch {
        /// The spec file.
        spec: PathBuf,
        /// Stay and show progress until the sweep finishes.
        #[arg(long, conflicts_with = "dry_run")]
        follow: bool,
        /// Print the grid's cells, episodes and jobs, and whether the orchestrator accepts its
        /// size, without launching anything.
        #[arg(long)]
        dry_run: bool,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// List sweeps.
    List {
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Show a sweep's state and progress.
    Status {
        /// Sweep id.
        id: i64,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// A sweep's cells: episodes, successes and, under a stopping rule
    /// (`episodes = { max, ci_halfwidth, versus_fault_free }`), where and why each stopped, with
    /// its confidence sequence.
    Cells {
        /// Sweep id.
        id: i64,
        /// Only the cells still open (or, with --stopped, only the stopped ones).
        #[arg(long, conflicts_with = "stopped")]
        open: bool,
        /// Only the stopped cells.
        #[arg(long)]
        stopped: bool,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Compare two arms episode by episode on the same grid positions and init states: sweep B
    /// against sweep A, or within sweep A two backbones (--backbones X,Y) or calibrators
    /// (--calibrators X,Y; Y against X). Prints the paired difference per fault family and per
    /// cell with the exact McNemar test, Holm-corrected for the number of cells (and of
    /// families), and exits with status 2 when B is worse than A anywhere at a family-wise 5%
    /// (1 is any other error): a regression gate for CI.
    ///
    /// Example: faultgrid sweep diff 3 --calibrators none,jparc
    Diff {
        /// Sweep A (the baseline).
        a: i64,
        /// Sweep B, compared with A; or give --backbones / --calibrators instead.
        #[arg(required_unless_present_any = ["backbones", "calibrators"], conflicts_with_all = ["backbones", "calibrators"])]
        b: Option<i64>,
        /// Two backbones of sweep A: `X,Y` compares Y against X.
        #[arg(long, value_name = "X,Y", conflicts_with = "calibrators")]
        backbones: Option<String>,
        /// Two calibrators of sweep A: `X,Y` compares Y against X.
        #[arg(long, value_name = "X,Y")]
        calibrators: Option<String>,
        /// List every compared cell, not only those that differ.
        #[arg(long)]
        all: bool,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Resume a paused sweep: retry its failed jobs, skip retry backoffs, and un-pause its
    /// backbones that kept failing.
    Resume {
        /// Sweep id.
        id: i64,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Pause a sweep: no new jobs are handed out.
    Pause {
        /// Sweep id.
        id: i64,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Cancel a sweep for good.
    Cancel {
        /// Sweep id.
        id: i64,
        #[command(flatten)]
        api: ApiArgs,
    },
}

/// Runs a `sweep` command.
pub fn run(cmd: SweepCommand) -> anyhow::Result<()> {
    match cmd {
        SweepCommand::Launch {
            spec,
            follow,
            dry_run,
            api,
        } => block_on(sweep_launch(&api.into(), &spec, follow, dry_run)),
        SweepCommand::List { api } => block_on(sweep_list(&api.into())),
        SweepCommand::Status { id, api } => block_on(sweep_status(&api.into(), id)),
        SweepCommand::Diff {
            a,
            b,
            backbones,
            calibrators,
            all,
            api,
        } => {
            let pair = |s: String| -> anyhow::Result<(String, String)> {
                match s.split_once(',') {
                    Some((x, y)) if !x.is_empty() && !y.is_empty() && !y.contains(',') => {
                        Ok((x.to_owned(), y.to_owned()))
                    }
                    _ => anyhow::bail!(
                        "expected two names as X,Y (Y is compared against X), got `{s}`"
                    ),
                }
            };
            let arms = match (b, backbones, calibrators) {
                (Some(b), _, _) => DiffArms::Sweeps(a, b),
                (None, Some(s), _) => {
                    let (x, y) = pair(s)?;
                    DiffArms::Backbones(a, x, y)
                }
                (None, None, Some(s)) => {
                    let (x, y) = pair(s)?;
                    DiffArms::Calibrators(a, x, y)
                }
                (None, None, None) => unreachable!("clap requires B or an arm pair"),
            };
            let regressions = block_on(sweep_diff(&api.into(), &arms, all))?;
            if regressions > 0 {
                std::process::exit(2);
            }
            Ok(())
        }
        SweepCommand::Cells {
            id,
            open,
            stopped,
            api,
        } => block_on(sweep_cells(&api.into(), id, (open, stopped).into())),
        SweepCommand::Resume { id, api } => {
            block_on(sweep_act(&api.into(), id, SweepAction::Resume))
        }
        SweepCommand::Pause { id, api } => block_on(sweep_act(&api.into(), id, SweepAction::Pause)),
        SweepCommand::Cancel { id, api } => {
            block_on(sweep_act(&api.into(), id, SweepAction::Cancel))
        }
    }
}
