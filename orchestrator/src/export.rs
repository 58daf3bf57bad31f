//! `faultgrid results export --format parquet`: a sweep's episodes as one Parquet file, one row
//! per episode with every axis, the outcome, what produced it, its recording's addresses and
//! every metric, for pandas and polars users.
//!
//! Columns: the grid axes (`suite`, `task`, `task_index`, `fault`, `fault_kind`, `joint`, `level`,
//! `release_at`, `backbone`, `calibrator`, `episode`), the outcome (`outcome`, `success`, `steps`,
//! `wall_time_s`), provenance (`cell_id`, `worker`, `lease_id`, `scene_pack`, `mujoco_version`,
//! `backbone_version`, `calibrator_checkpoint`, `recorded_at_ms`), `video_sha256` and
//! `trace_sha256` (null when not recorded), `metrics` (the whole metrics object as JSON) and, for
//! every top-level metric that is a number, a boolean or a string in every row that has it,
//! `metrics.<name>` (null where a row lacks it). Nullable columns are Parquet `OPTIONAL`.

use std::sync::Arc;

use faultgrid_schemas::api::EpisodeRecord;
use faultgrid_schemas::record::MediaKind;
use faultgrid_schemas::{FaultSpec, TaskId};
use parquet::basic::{LogicalType, Repetition, Type as Physical};
use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use serde_json::Value;

use crate::error::{Error, Result};

/// One column's values, `None` for null.
enum Values {
    I64(Vec<Option<i64>>),
    F64(Vec<Option<f64>>),
    Bool(Vec<Option<bool>>),
    Str(Vec<Option<String>>),
}

struct Column {
    name: String,
    values: Values,
}

fn col(name: &str, values: Values) -> Column {
    Column {
        name: name.into(),
        values,
    }
}

fn strs<'a>(rows: &'a [EpisodeRecord], f: impl Fn(&'a EpisodeRecord) -> Option<String>) -> Values {
    Values::Str(rows.iter().map(f).collect())
}

fn ints(rows: &[EpisodeRecord], f: impl Fn(&EpisodeRecord) -> Option<i64>) -> Values {
    Values::I64(rows.iter().map(f).collect())
}

/// The Parquet file of `rows`, the episodes of one sweep.
pub fn episodes_parquet(rows: &[EpisodeRecord]) -> Result<Vec<u8>> {
    let bad = |e: &EpisodeRecord, what: &str| {
        Error::Corrupt(format!(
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
                .map(|m| m.sha256.clone())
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
    write(&columns, rows.len())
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

fn write(columns: &[Column], rows: usize) -> Result<Vec<u8>> {
    let err = |e: parquet::errors::ParquetError| Error::Corrupt(format!("writing Parquet: {e}"));
    let fields = columns
        .iter()
        .map(|c| {
            let (physical, logical) = match c.values {
                Values::I64(_) => (Physical::INT64, None),
                Values::F64(_) => (Physical::DOUBLE, None),
                Values::Bool(_) => (Physical::BOOLEAN, None),
                Values::Str(_) => (Physical::BYTE_ARRAY, Some(LogicalType::String)),
            };
            Type::primitive_type_builder(&c.name, physical)
                .with_repetition(Repetition::OPTIONAL)
                .with_logical_type(logical)
                .build()
                .map(Arc::new)
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(err)?;
    let schema = Type::group_type_builder("episodes")
        .with_fields(fields)
        .build()
        .map_err(err)?;
    let props = WriterProperties::builder()
        .set_created_by(format!("faultgrid {}", env!("CARGO_PKG_VERSION")))
        .build();
    let mut out = Vec::new();
    let mut w =
        SerializedFileWriter::new(&mut out, Arc::new(schema), Arc::new(props)).map_err(err)?;
    let mut group = w.next_row_group().map_err(err)?;
    for c in columns {
        let mut cw = group
            .next_column()
            .map_err(err)?
            .expect("BUG: one writer per column");
        macro_rules! put {
            ($ty:ty, $v:expr, $map:expr) => {{
                let defs: Vec<i16> = $v.iter().map(|x| i16::from(x.is_some())).collect();
                let present: Vec<_> = $v.iter().flatten().map($map).collect();
                cw.typed::<$ty>()
                    .write_batch(&present, Some(&defs), None)
                    .map_err(err)?;
            }};
        }
        match &c.values {
            Values::I64(v) => put!(Int64Type, v, |x: &i64| *x),
            Values::F64(v) => put!(DoubleType, v, |x: &f64| *x),
            Values::Bool(v) => put!(BoolType, v, |x: &bool| *x),
            Values::Str(v) => put!(ByteArrayType, v, |x: &String| ByteArray::from(x.as_str())),
        }
        cw.close().map_err(err)?;
    }
    let written = group.close().map_err(err)?.num_rows();
    debug_assert_eq!(written as usize, rows);
    w.close().map_err(err)?;
    Ok(out)
}
