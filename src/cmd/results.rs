//! `faultgrid results …`: read a sweep's results through a running orchestrator.

use std::path::PathBuf;

use clap::Subcommand;
use faultgrid_orchestrator::commands::{results_export, results_plot, results_table};
use faultgrid_schemas::api::FigureKind;

use super::{ApiArgs, block_on};

/// `faultgrid results …`.
#[derive(Debug, Subcommand)]
pub enum ResultsCommand {
    /// Print the success table of a sweep.
    Table {
        /// Sweep id.
        id: i64,
        /// Comma-separated axes: suite, task, fault, level, joint, backbone, calibrator,
        /// release_at.
        #[arg(long, default_value = "fault,joint")]
        group_by: String,
        /// Print CSV instead of an aligned table.
        #[arg(long)]
        csv: bool,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Draw a figure of a sweep's results as SVG or PNG (the dashboard shows the same ones).
    ///
    /// Kinds: `heatmap` (success per joint × fault level, one panel per backbone and
    /// calibrator); `friction-curve` (success against friction scale per joint, fault-free at
    /// 1); `accumulation` (success against the step a fault is released at, from a spec entry
    /// like `{ kind = "lock", release_at = [20, 40, 80] }`, fault-free at 0, the whole-episode
    /// lock dotted); `sensitivity` (the study's usage-weighted end-effector sensitivity per
    /// joint from successful fault-free episodes, beside lock success). Success rates carry
    /// Wilson 95% intervals; every mark's numbers are in its `data-*` attributes.
    #[command(verbatim_doc_comment)]
    Plot {
        /// Sweep id.
        id: i64,
        /// heatmap, friction-curve, accumulation or sensitivity.
        #[arg(long, value_parser = parse_figure_kind)]
        kind: FigureKind,
        /// Where to write it; the extension (.svg or .png) picks the format.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Write every episode of a sweep to a file, one row per episode.
    ///
    /// `parquet`: every axis (suite, task, fault, fault_kind, joint, level, release_at,
    /// backbone, calibrator, episode), the outcome, provenance, the recording's addresses
    /// (video_sha256, trace_sha256) and every metric (`metrics` as JSON, and each scalar one as a
    /// `metrics.<name>` column): `pandas.read_parquet(FILE)` or `polars.read_parquet(FILE)`.
    #[command(verbatim_doc_comment)]
    Export {
        /// Sweep id.
        id: i64,
        /// File format (only `parquet` for now).
        #[arg(long, value_parser = ["parquet"], default_value = "parquet")]
        format: String,
        /// Where to write it.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        api: ApiArgs,
    },
}

fn parse_figure_kind(s: &str) -> Result<FigureKind, String> {
    s.parse()
}

/// Runs a `results` command.
pub fn run(cmd: ResultsCommand) -> anyhow::Result<()> {
    match cmd {
        ResultsCommand::Table {
            id,
            group_by,
            csv,
            api,
        } => block_on(results_table(&api.into(), id, &group_by, csv)),
        ResultsCommand::Plot { id, kind, out, api } => {
            block_on(results_plot(&api.into(), id, kind, &out))
        }
        ResultsCommand::Export { id, out, api, .. } => {
            block_on(results_export(&api.into(), id, &out))
        }
    }
}
