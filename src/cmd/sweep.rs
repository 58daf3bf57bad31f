//! `faultgrid sweep …`: launch and steer sweeps through a running orchestrator.

use std::path::PathBuf;

use clap::Subcommand;
use faultgrid_orchestrator::SweepAction;
use faultgrid_orchestrator::commands::{
    sweep_act, sweep_cells, sweep_launch, sweep_list, sweep_status,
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
