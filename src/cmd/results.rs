//! `faultgrid results …`: read a sweep's results through a running orchestrator.

use std::path::PathBuf;

use clap::Subcommand;
use faultgrid_orchestrator::commands::{results_plot, results_table};
use faultgrid_research::export::lerobot::{LerobotOptions, export_lerobot};
use faultgrid_research::export::{SweepSource, export_parquet};
use faultgrid_schemas::api::FigureKind;

use super::{ApiArgs, PackArgs, block_on};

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
    /// Write a sweep's episodes for other tools: a Parquet table or a LeRobot dataset.
    ///
    /// `parquet` (OUT is a file): one row per episode with every axis (suite, task, fault,
    /// fault_kind, joint, level, release_at, backbone, calibrator, episode), the outcome,
    /// provenance, the recording's addresses (video_sha256, trace_sha256) and every metric
    /// (`metrics` as JSON, and each scalar one as a `metrics.<name>` column):
    /// `pandas.read_parquet(FILE)` or `polars.read_parquet(FILE)`.
    ///
    /// `lerobot` (OUT is a new or empty directory): the sweep's recorded episodes (spec `record`)
    /// as a LeRobot dataset, format v3.0 (PyPI lerobot 0.6): per frame both cameras under
    /// LeRobot's LIBERO keys `observation.images.image` and `.image2` (an H.264 MP4 per episode
    /// and camera, as the policy sees them), the 8-D LIBERO `observation.state`, joint positions and velocities,
    /// the executed and the backbone's action, whether the fault acts; per episode its task
    /// text, fault, outcome, cell and every axis above. Frames are rendered again by replaying
    /// each stored trace in the scene pack (checked against the trace at every step; no policy
    /// runs), one every `--stride` control steps (fps = 20 / stride). Load it with
    /// `LeRobotDataset("local/NAME", root=OUT)`.
    #[command(verbatim_doc_comment)]
    Export {
        /// Sweep id.
        id: i64,
        /// `parquet` or `lerobot`.
        #[arg(long, value_parser = ["parquet", "lerobot"], default_value = "parquet")]
        format: String,
        /// Where to write it: a file (parquet) or a new or empty directory (lerobot).
        #[arg(long)]
        out: PathBuf,
        /// lerobot: a frame every N control steps; N divides 20 (1, 2, 4, 5, 10 or 20).
        #[arg(long, default_value_t = 1)]
        stride: u32,
        #[command(flatten)]
        pack: PackArgs,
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
        ResultsCommand::Export {
            id,
            format,
            out,
            stride,
            pack,
            api,
        } => {
            let source = SweepSource {
                api: api.api,
                token: api.token,
                sweep: id,
            };
            if format == "lerobot" {
                let pack = pack.open()?;
                export_lerobot(&source, &pack, &LerobotOptions { out, stride })?;
            } else {
                export_parquet(&source, &out)?;
            }
            Ok(())
        }
    }
}
