//! `faultgrid results export`: a finished (or running) sweep's episodes, read through the
//! orchestrator's HTTP API, written as files other tools read.
//!
//! - `--format parquet` ([`export_parquet`]): one Parquet file, one row per episode with every
//!   axis, the outcome, what produced it, its recording's addresses and every metric, for pandas
//!   and polars users.
//! - `--format lerobot` ([`lerobot`]): the recorded episodes as a LeRobot dataset.
//!
//! Parquet is written with the `parquet` crate's column API ([`Column`], [`write_parquet`]): no
//! Arrow, no Python.
//!
//! The episode table's
//! Columns: the grid axes (`suite`, `task`, `task_index`, `fault`, `fault_kind`, `joint`, `level`,
//! `release_at`, `backbone`, `calibrator`, `episode`), the outcome (`outcome`, `success`, `steps`,
//! `wall_time_s`), provenance (`cell_id`, `worker`, `lease_id`, `scene_pack`, `mujoco_version`,
//! `backbone_version`, `calibrator_checkpoint`, `recorded_at_ms`), `video_sha256` and
//! `trace_sha256` (null when not recorded), `metrics` (the whole metrics object as JSON) and, for
//! every top-level metric that is a number, a boolean or a string in every row that has it,
//! `metrics.<name>` (null where a row lacks it). Nullable columns are Parquet `OPTIONAL`.

pub mod lerobot;
pub mod table;

use std::path::Path;

use faultgrid_schemas::api::EpisodeRecord;
use faultgrid_schemas::record::MediaKind;
use faultgrid_schemas::{FaultSpec, TaskId};
use serde_json::Value;

use faultgrid_policy::error::{Result, WorkerError};
pub use table::{Column, Values, col, write_parquet};

fn strs<'a>(rows: &'a [EpisodeRecord], f: impl Fn(&'a EpisodeRecord) -> Option<String>) -> Values {
    Values::Str(rows.iter().map(f).collect())
}

fn ints(rows: &[EpisodeRecord], f: impl Fn(&EpisodeRecord) -> Option<i64>) -> Values {
    Values::I64(rows.iter().map(f).collect())
}

/// Where a sweep is read from.
#[derive(Debug, Clone)]
pub struct SweepSource {
    /// The orchestrator's API, e.g. `http://127.0.0.1:7878`.
    pub api: String,
    /// Its bearer token, if it has one.
    pub token: Option<String>,
    /// The sweep.
    pub sweep: i64,
}

impl SweepSource {
    fn client(&self) -> faultgrid_client::Client {
        faultgrid_client::Client::new(&self.api, self.token.clone())
    }

    /// Runs one API call to its end on a runtime of this thread.
    fn call<T>(
        &self,
        f: impl std::future::Future<Output = faultgrid_client::Result<T>>,
    ) -> Result<T> {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| WorkerError::Export(format!("starting an HTTP runtime: {e}")))?
            .block_on(f)
            .map_err(|e| WorkerError::Export(format!("sweep {}: {e}", self.sweep)))
    }

    /// The sweep's name and every episode it stored.
    fn episodes(&self) -> Result<(String, Vec<EpisodeRecord>)> {
        let c = self.client();
        let status = self.call(c.status(self.sweep))?;
        let rows = self
            .call(c.all_episodes(self.sweep, &faultgrid_schemas::api::EpisodeQuery::default()))?;
        Ok((status.name, rows))
    }
}

/// `results export --format parquet`: every episode of the sweep (paged through the API) as one
/// Parquet file at `out`.
pub fn export_parquet(source: &SweepSource, out: &Path) -> Result<()> {
    let (name, rows) = source.episodes()?;
    let bytes = episodes_parquet(&rows)?;
    crate::options::write_file(out, &bytes)?;
    let recorded = rows.iter().filter(|e| !e.media.is_empty()).count();
    println!(
        "wrote {} ({} episodes of sweep {} `{name}`, {recorded} with a recording; {:.1} kB)",
        out.display(),
        rows.len(),
        source.sweep,
        bytes.len() as f64 / 1000.0
    );
    Ok(())
}

/// The Parquet file of `rows`, the episodes of one sweep.
pub fn episodes_parquet(rows: &[EpisodeRecord]) -> Result<Vec<u8>> {
    let columns = episode_columns(rows)?;
    write_parquet(&columns, rows.len(), &[])
}

/// The episode table's columns for `rows` (see the module docs), shared by both formats.
pub fn episode_columns(rows: &[EpisodeRecord]) -> Result<Vec<Column>> {
    let bad = |e: &EpisodeRecord, what: &str| {
        WorkerError::Export(format!(
            "episode {} of cell {}: {what}",
            e.episode, e.cell_id
        ))
    };
    let mut tasks = Vec::with_capacity(rows.len());
    let mut faults = Vec::with_capacity(rows.len());
    for e in rows {
        tasks.push(e.task.parse::<TaskId>().map_err(|_| bad(e, "task"))?);
        faults.push(e.fault.parse::<FaultSpec>().map_err(|_| bad(e, "fault"))?);
    }
    let sha = |kind: MediaKind| {
        move |e: &EpisodeRecord| {
            e.media
                .iter()
                .find(|m| m.kind == kind)
                .map(|m| m.sha256.to_string())
        }
    };
    let metrics: Vec<Value> = rows
        .iter()
        .map(|e| serde_json::to_value(&e.metrics).expect("BUG: metrics serialise"))
        .collect();
    let mut columns = vec![
        col(
            "suite",
            Values::Str(tasks.iter().map(|t| Some(t.suite.to_string())).collect()),
        ),
        col("task", strs(rows, |e| Some(e.task.clone()))),
        col(
            "task_index",
            Values::I64(tasks.iter().map(|t| Some(i64::from(t.index))).collect()),
        ),
        col("fault", strs(rows, |e| Some(e.fault.clone()))),
        col(
            "fault_kind",
            Values::Str(faults.iter().map(|f| Some(f.kind.name().into())).collect()),
        ),
        col(
            "joint",
            Values::I64(faults.iter().map(|f| f.joint.map(i64::from)).collect()),
        ),
        col(
            "level",
            Values::F64(faults.iter().map(|f| f.level()).collect()),
        ),
        col(
            "release_at",
            Values::I64(
                faults
                    .iter()
                    .map(|f| f.schedule.and_then(|s| s.end).map(i64::from))
                    .collect(),
            ),
        ),
        col("backbone", strs(rows, |e| Some(e.backbone.clone()))),
        col("calibrator", strs(rows, |e| Some(e.calibrator.clone()))),
        col("episode", ints(rows, |e| Some(i64::from(e.episode)))),
        col("outcome", strs(rows, |e| Some(e.outcome.name().into()))),
        col(
            "success",
            Values::Bool(rows.iter().map(|e| Some(e.outcome.is_success())).collect()),
        ),
        col("steps", ints(rows, |e| Some(i64::from(e.steps)))),
        col(
            "wall_time_s",
            Values::F64(rows.iter().map(|e| Some(e.wall_time_s)).collect()),
        ),
        col("cell_id", strs(rows, |e| Some(e.cell_id.0.clone()))),
        col("worker", strs(rows, |e| Some(e.worker.clone()))),
        col("lease_id", ints(rows, |e| Some(e.lease_id))),
        col(
            "scene_pack",
            strs(rows, |e| Some(e.provenance.scene_pack.clone())),
        ),
        col(
            "mujoco_version",
            strs(rows, |e| Some(e.provenance.mujoco_version.clone())),
        ),
        col(
            "backbone_version",
            strs(rows, |e| Some(e.provenance.backbone.clone())),
        ),
        col(
            "calibrator_checkpoint",
            strs(rows, |e| Some(e.provenance.calibrator_checkpoint.clone())),
        ),
        col("recorded_at_ms", ints(rows, |e| Some(e.recorded_at_ms))),
        col("video_sha256", strs(rows, sha(MediaKind::Video))),
        col("trace_sha256", strs(rows, sha(MediaKind::Trace))),
        col(
            "metrics",
            Values::Str(metrics.iter().map(|m| Some(m.to_string())).collect()),
        ),
    ];
    columns.extend(scalar_metrics(&metrics));
    Ok(columns)
}

/// A `metrics.<name>` column for each top-level metric whose present values are all numbers, all
/// booleans or all strings, in name order.
fn scalar_metrics(metrics: &[Value]) -> Vec<Column> {
    let mut names = std::collections::BTreeSet::new();
    for m in metrics {
        if let Value::Object(o) = m {
            names.extend(o.keys().cloned());
        }
    }
    let mut out = Vec::new();
    for name in names {
        let vals: Vec<Option<&Value>> = metrics
            .iter()
            .map(|m| m.get(&name).filter(|v| !v.is_null()))
            .collect();
        let all = |f: fn(&Value) -> bool| vals.iter().flatten().all(|v| f(v));
        let values = if all(Value::is_number) {
            Values::F64(vals.iter().map(|v| v.and_then(Value::as_f64)).collect())
        } else if all(Value::is_boolean) {
            Values::Bool(vals.iter().map(|v| v.and_then(Value::as_bool)).collect())
        } else if all(Value::is_string) {
            Values::Str(
                vals.iter()
                    .map(|v| v.and_then(Value::as_str).map(str::to_owned))
                    .collect(),
            )
        } else {
            continue;
        };
        out.push(col(&format!("metrics.{name}"), values));
    }
    out
}
