//! Read side: sweep status and progress, grouped results, episode pages, workers, metrics.
//! Every query here runs on the reader pool and never blocks the writer.
//!
//! [`Views`] is its own type so that "the scheduler" means the write side only: a [`Views`]
//! holds the store's reader pool, the clock (for rates and liveness) and the lease TTL, and
//! nothing that writes.

use std::collections::BTreeMap;
use std::sync::Arc;

use faultgrid_plot as plot;
use faultgrid_schemas::api::{
    Axis, CellState, CellStates, EpisodePage, EpisodeQuery, EpisodeRecord, FigureKind,
    PairedDifference, PausedBackbone, Progress, RATE_WINDOW_MS, ResultRow, ResultsTable,
    RunningLease, StopCount, StoppingStatus, SweepList, SweepState, SweepStatus, WorkerList,
    WorkerStatus,
};
use faultgrid_schemas::messages::{CellId, EpisodeOutcome, Provenance, WorkerAnnounce};
use faultgrid_schemas::record::{MediaKind, MediaRef};
use faultgrid_schemas::sweep::{Stop, StopReason, StoppingRule};
use serde_json::Value;
use sqlx::SqlitePool;

use crate::clock::Clock;
use crate::error::{Error, Result};
use crate::scheduler::sql;
use crate::stats::{Paired, wilson95};
use crate::store::Store;

/// Whole-store counts for `/metrics`.
#[derive(Debug, Clone, Default)]
pub struct StoreCounts {
    /// Sweeps running / paused / cancelled.
    pub sweeps: [i64; 3],
    /// Jobs queued / leased / done / failed.
    pub jobs: [i64; 4],
    /// Active leases.
    pub leases_active: i64,
    /// Known workers.
    pub workers: i64,
    /// Recorded episodes.
    pub episodes: i64,
    /// Of which successes.
    pub successes: i64,
    /// Logged infrastructure errors.
    pub infra_errors: i64,
    /// Cells.
    pub cells: i64,
}

/// `sweep_cell_states.sql`: id, task, fault, backbone, calibrator, n, successes, looked, stop.
type CellStateRow = (
    String,
    String,
    String,
    String,
    String,
    i64,
    i64,
    i64,
    Option<String>,
);

/// `sweep_row.sql`: id, name, state, episodes, scene pack, created, updated, cells.
type SweepRow = (i64, String, String, u32, String, i64, i64, i64);

/// A results row's group: its value on each of `group_by`'s axes (the row's first columns).
fn group_key(row: &sqlx::sqlite::SqliteRow, group_by: &[Axis]) -> Result<BTreeMap<String, Value>> {
    use sqlx::Row;
    let mut key = BTreeMap::new();
    for (i, &axis) in group_by.iter().enumerate() {
        let value = match axis {
            Axis::Level => row
                .try_get::<Option<f64>, _>(i)?
                .map_or(Value::Null, Value::from),
            Axis::Joint | Axis::ReleaseAt => row
                .try_get::<Option<i64>, _>(i)?
                .map_or(Value::Null, Value::from),
            _ => Value::from(row.try_get::<String, _>(i)?),
        };
        key.insert(axis.as_str().to_owned(), value);
    }
    Ok(key)
}

fn column(axis: Axis) -> &'static str {
    match axis {
        Axis::Suite => "c.suite",
        Axis::Task => "c.task",
        Axis::Fault => "c.fault_kind",
        Axis::Level => "c.level",
        Axis::Joint => "c.joint",
        Axis::Backbone => "c.backbone",
        Axis::Calibrator => "c.calibrator",
        Axis::ReleaseAt => "c.release_at",
    }
}

/// `count` events in the last [`RATE_WINDOW_MS`], per second; `age_ms` (how long the thing
/// counted has existed) shortens the window for something younger than it.
fn per_second(count: i64, age_ms: i64) -> f64 {
    let window_ms = age_ms.clamp(1_000, RATE_WINDOW_MS);
    count.max(0) as f64 * 1000.0 / window_ms as f64
}

fn parse_state(state: &str) -> Result<SweepState> {
    match state {
        "running" => Ok(SweepState::Running),
        "paused" => Ok(SweepState::Paused),
        "cancelled" => Ok(SweepState::Cancelled),
        other => Err(Error::Corrupt(format!("sweep state `{other}`"))),
    }
}

/// The read views over a store: what the HTTP API, the CLI's server side and the tests read.
/// Cheap to clone.
#[derive(Clone)]
pub struct Views {
    /// The store's reader pool; a view never touches the writer.
    pub(crate) reader: SqlitePool,
    /// Now, for rates and ETAs and whether a worker is connected.
    clock: Arc<dyn Clock>,
    /// A worker is connected while it was seen within one lease TTL.
    lease_ttl_ms: u64,
}

impl Views {
    /// Views over `store`, timed by `clock`; `lease_ttl_ms` is the scheduler's lease TTL.
    pub fn new(store: &Store, clock: Arc<dyn Clock>, lease_ttl_ms: u64) -> Views {
        Views {
            reader: store.reader.clone(),
            clock,
            lease_ttl_ms,
        }
    }

    fn now_ms(&self) -> i64 {
        self.clock.now_ms()
    }

    /// State and progress of sweep `id`.
    pub async fn sweep_status(&self, id: i64) -> Result<SweepStatus> {
        let row: Option<SweepRow> = sqlx::query_as(sql!("sweep_row"))
            .bind(id)
            .fetch_optional(&self.reader)
            .await?;
        let Some((id, name, state, episodes, scene_pack, created, updated, cells)) = row else {
            return Err(Error::SweepNotFound(id));
        };
        let (jobs, queued, leased, done, failed, recorded, successes, infra, planned): (
            i64,
            i64,
            i64,
            i64,
            i64,
            i64,
            i64,
            i64,
            i64,
        ) = sqlx::query_as(concat!(sql!("sweep_parts"), sql!("sweep_progress_tail")))
            .bind(id)
            .fetch_one(&self.reader)
            .await?;
        let mut state = parse_state(&state)?;
        if state == SweepState::Running && queued + leased == 0 {
            state = SweepState::Finished;
        }
        let u = |v: i64| v.max(0) as u64;
        let now = self.now_ms();
        let (recent,): (i64,) = sqlx::query_as(sql!("sweep_recent_episodes"))
            .bind(id)
            .bind(now - RATE_WINDOW_MS)
            .fetch_one(&self.reader)
            .await?;
        let episodes_per_s = per_second(recent, now - created);
        let remaining = u(planned).saturating_sub(u(recorded));
        let eta_s = (remaining > 0 && episodes_per_s > 0.0 && state == SweepState::Running)
            .then(|| remaining as f64 / episodes_per_s);
        let paused: Vec<(String, i64, i64, String)> =
            sqlx::query_as(sql!("sweep_paused_backbones"))
                .bind(id)
                .fetch_all(&self.reader)
                .await?;
        Ok(SweepStatus {
            id,
            name,
            state,
            cells: u(cells),
            episodes_per_cell: episodes,
            scene_pack,
            created_at_ms: created,
            updated_at_ms: updated,
            progress: Progress {
                episodes_total: u(planned),
                recorded: u(recorded),
                successes: u(successes),
                task_failures: u(recorded - successes),
                infra_errors: u(infra),
                jobs_total: u(jobs),
                jobs_queued: u(queued),
                jobs_leased: u(leased),
                jobs_done: u(done),
                jobs_failed: u(failed),
            },
            paused_backbones: paused
                .into_iter()
                .map(
                    |(backbone, since_ms, failures, last_reason)| PausedBackbone {
                        backbone,
                        since_ms,
                        consecutive_failures: u(failures),
                        last_reason,
                    },
                )
                .collect(),
            episodes_per_s: Some(episodes_per_s),
            eta_s,
            stopping: self.stopping(id, u(cells)).await?,
        })
    }

    /// [`SweepStatus::stopping`]: `None` unless sweep `id`'s `episodes` is a stopping rule.
    async fn stopping(&self, id: i64, cells: u64) -> Result<Option<StoppingStatus>> {
        let (rule,): (Option<String>,) = sqlx::query_as(sql!("sweep_stopping_rule"))
            .bind(id)
            .fetch_one(&self.reader)
            .await?;
        let Some(rule) = rule else {
            return Ok(None);
        };
        let rule: StoppingRule = serde_json::from_str(&rule)
            .map_err(|e| Error::Corrupt(format!("sweep {id}'s stopping rule {rule}: {e}")))?;
        let rows: Vec<(String, i64, i64)> = sqlx::query_as(sql!("sweep_stops"))
            .bind(id)
            .fetch_all(&self.reader)
            .await?;
        let mut stopped = Vec::new();
        for reason in StopReason::ALL {
            if let Some((_, n, saved)) = rows.iter().find(|(r, _, _)| r == reason.as_str()) {
                stopped.push(StopCount {
                    reason,
                    cells: *n as u64,
                    episodes_saved: (*saved).max(0) as u64,
                });
            }
        }
        let closed: u64 = stopped.iter().map(|s| s.cells).sum();
        Ok(Some(StoppingStatus {
            rule,
            open: cells.saturating_sub(closed),
            episodes_saved: stopped.iter().map(|s| s.episodes_saved).sum(),
            stopped,
        }))
    }

    /// Every cell of sweep `id` with its counts and, under a stopping rule, its stop.
    pub async fn cells(&self, id: i64) -> Result<CellStates> {
        self.sweep_row_exists(id).await?;
        let rows: Vec<CellStateRow> = sqlx::query_as(sql!("sweep_cell_states"))
            .bind(id)
            .fetch_all(&self.reader)
            .await?;
        let mut cells = Vec::with_capacity(rows.len());
        for (cell, task, fault, backbone, calibrator, n, successes, looked, stop) in rows {
            let stop = stop
                .map(|s| {
                    serde_json::from_str::<Stop>(&s)
                        .map_err(|e| Error::Corrupt(format!("cell {cell}'s stop {s}: {e}")))
                })
                .transpose()?;
            cells.push(CellState {
                cell,
                task,
                fault,
                backbone,
                calibrator,
                n: n.max(0) as u64,
                successes: successes.max(0) as u64,
                looked: looked.max(0) as u32,
                stop,
            });
        }
        Ok(CellStates { cells })
    }

    /// Every sweep, newest first.
    pub async fn list_sweeps(&self) -> Result<SweepList> {
        let ids: Vec<(i64,)> = sqlx::query_as(sql!("sweep_ids"))
            .fetch_all(&self.reader)
            .await?;
        let mut sweeps = Vec::with_capacity(ids.len());
        for (id,) in ids {
            sweeps.push(self.sweep_status(id).await?);
        }
        Ok(SweepList { sweeps })
    }

    /// Sweep `id`'s results grouped by `group_by` (any subset of the axes, in the order given).
    pub async fn results(&self, id: i64, group_by: &[Axis]) -> Result<ResultsTable> {
        self.results_with(id, group_by, false).await
    }

    /// [`Views::results`], and with `paired` every faulted row's paired difference to its
    /// fault-free twins (`versus_fault_free`): one more query, which joins every faulted episode
    /// with its twin's (see `orchestrator/BENCH.md` for its cost on the paper's grid).
    pub async fn results_with(
        &self,
        id: i64,
        group_by: &[Axis],
        paired: bool,
    ) -> Result<ResultsTable> {
        // 404 before an empty table.
        self.sweep_row_exists(id).await?;
        let cols: Vec<&str> = group_by.iter().map(|&a| column(a)).collect();
        let list = cols.join(", ");
        let (select, group) = if cols.is_empty() {
            (String::new(), String::new())
        } else {
            (
                format!("{list},"),
                format!("GROUP BY {list} ORDER BY {list}"),
            )
        };
        let text = concat!(sql!("sweep_parts"), sql!("results_tail"))
            .replace("{cols}", &select)
            .replace("{group}", &group);
        let rows = sqlx::query(&text).bind(id).fetch_all(&self.reader).await?;
        let pairs_rows = if paired {
            let text = sql!("results_paired")
                .replace("{cols}", &select)
                .replace("{group}", &group);
            sqlx::query(&text).bind(id).fetch_all(&self.reader).await?
        } else {
            Vec::new()
        };
        let mut paired = BTreeMap::new();
        for row in pairs_rows {
            use sqlx::Row;
            let key = group_key(&row, group_by)?;
            let k = group_by.len();
            let count = |i: usize| row.try_get::<i64, _>(k + i).map(|v| v.max(0) as u64);
            let p = Paired {
                both: count(1)?,
                only_a: count(2)?,
                only_b: count(3)?,
                neither: count(0)?.saturating_sub(count(1)? + count(2)? + count(3)?),
            };
            if let Some((lo, hi)) = p.newcombe95() {
                paired.insert(
                    serde_json::to_string(&key).expect("BUG: a key serialises"),
                    PairedDifference {
                        pairs: p.n(),
                        only_fault_free: p.only_a,
                        only_faulted: p.only_b,
                        delta: p.delta_points() / 100.0,
                        ci95_low: lo,
                        ci95_high: hi,
                        p_value: p.p_value(),
                    },
                );
            }
        }
        let mut out = Vec::with_capacity(rows.len());
        for row in rows {
            use sqlx::Row;
            let key = group_key(&row, group_by)?;
            let versus_fault_free =
                paired.remove(&serde_json::to_string(&key).expect("BUG: a key serialises"));
            let k = group_by.len();
            let n = row.try_get::<i64, _>(k)?.max(0) as u64;
            let successes = row.try_get::<i64, _>(k + 1)?.max(0) as u64;
            let infra_errors = row.try_get::<i64, _>(k + 2)?.max(0) as u64;
            let cell_mean_rate = row.try_get::<Option<f64>, _>(k + 3)?;
            let ci = wilson95(successes, n);
            out.push(ResultRow {
                group: key,
                n,
                successes,
                rate: (n > 0).then(|| successes as f64 / n as f64),
                ci95_low: ci.map(|c| c.0),
                ci95_high: ci.map(|c| c.1),
                infra_errors,
                cell_mean_rate,
                versus_fault_free,
            });
        }
        Ok(ResultsTable {
            sweep_id: id,
            group_by: group_by.to_vec(),
            rows: out,
        })
    }

    async fn sweep_row_exists(&self, id: i64) -> Result<()> {
        let row: Option<(i64,)> = sqlx::query_as("SELECT id FROM sweeps WHERE id = ?1")
            .bind(id)
            .fetch_optional(&self.reader)
            .await?;
        row.map(|_| ()).ok_or(Error::SweepNotFound(id))
    }

    /// A page of sweep `id`'s episodes (or, with `outcome = infra_error`, its logged errors).
    pub async fn episodes(&self, id: i64, f: &EpisodeQuery) -> Result<EpisodePage> {
        self.sweep_row_exists(id).await?;
        let text = if f.outcome.as_deref() == Some("infra_error") {
            sql!("infra_errors_page")
        } else {
            sql!("episodes_page")
        };
        let rows = sqlx::query(text)
            .bind(id)
            .bind(&f.outcome)
            .bind(&f.suite)
            .bind(&f.task)
            .bind(&f.fault)
            .bind(f.joint)
            .bind(&f.backbone)
            .bind(&f.calibrator)
            .bind(&f.cell)
            .bind(&f.worker)
            .bind(f.after())
            .bind(f.limit())
            .bind(f.level.is_some())
            .bind(f.level.flatten())
            .bind(f.release_at.is_some())
            .bind(f.release_at.flatten())
            .fetch_all(&self.reader)
            .await?;
        let full = rows.len() as u32 == f.limit();
        let mut episodes = Vec::with_capacity(rows.len());
        for row in rows {
            use sqlx::Row;
            let id: i64 = row.try_get(0)?;
            let outcome: String = row.try_get(7)?;
            let outcome = match outcome.as_str() {
                "success" => EpisodeOutcome::Success,
                "task_failure" => EpisodeOutcome::TaskFailure,
                "infra_error" => EpisodeOutcome::InfraError {
                    reason: row.try_get::<Option<String>, _>(8)?.unwrap_or_default(),
                },
                other => return Err(Error::Corrupt(format!("episode outcome `{other}`"))),
            };
            let metrics: String = row.try_get(18)?;
            let metrics = serde_json::from_str(&metrics)
                .map_err(|e| Error::Corrupt(format!("episode {id} metrics: {e}")))?;
            episodes.push(EpisodeRecord {
                id,
                cell_id: CellId(row.try_get(1)?),
                task: row.try_get(2)?,
                fault: row.try_get(3)?,
                backbone: row.try_get(4)?,
                calibrator: row.try_get(5)?,
                episode: row.try_get(6)?,
                outcome,
                steps: row.try_get(9)?,
                wall_time_s: row.try_get(10)?,
                worker: row.try_get(11)?,
                lease_id: row.try_get(12)?,
                provenance: Provenance {
                    scene_pack: row.try_get(13)?,
                    mujoco_version: row.try_get(14)?,
                    backbone: row.try_get(15)?,
                    calibrator: row.try_get(16)?,
                    calibrator_checkpoint: row.try_get(17)?,
                },
                metrics,
                recorded_at_ms: row.try_get(19)?,
                media: {
                    let media: String = row.try_get(20)?;
                    serde_json::from_str(&media)
                        .map_err(|e| Error::Corrupt(format!("episode {id} media: {e}")))?
                },
            });
        }
        let next_after = if full {
            episodes.last().map(|e| e.id)
        } else {
            None
        };
        Ok(EpisodePage {
            episodes,
            next_after,
        })
    }

    /// The recording of episode `episode` of cell `cell` (empty when it was not recorded).
    pub async fn episode_media(&self, cell: &str, episode: u32) -> Result<Vec<MediaRef>> {
        let rows: Vec<(String, String, i64, u32, u32)> = sqlx::query_as(sql!("episode_media"))
            .bind(cell)
            .bind(episode)
            .fetch_all(&self.reader)
            .await?;
        rows.into_iter()
            .map(|(kind, sha256, bytes, frames, stride)| {
                Ok(MediaRef {
                    kind: kind.parse().map_err(Error::Corrupt)?,
                    sha256: sha256.parse().map_err(Error::Corrupt)?,
                    bytes: bytes as u64,
                    frames,
                    stride,
                })
            })
            .collect()
    }

    /// What cell `cell` runs (task, fault, backbone, calibrator) and whether its episode `episode`
    /// is stored; `None` for an unknown cell.
    pub async fn cell_identity(
        &self,
        cell: &str,
        episode: u32,
    ) -> Result<Option<(String, String, String, String, bool)>> {
        Ok(sqlx::query_as(sql!("cell_identity"))
            .bind(cell)
            .bind(episode)
            .fetch_optional(&self.reader)
            .await?)
    }

    /// What the media at `sha256` is, and its size; `None` when nothing is stored there.
    pub async fn media_row(&self, sha256: &str) -> Result<Option<(MediaKind, u64)>> {
        let row: Option<(String, i64)> = sqlx::query_as(sql!("media_row"))
            .bind(sha256)
            .fetch_optional(&self.reader)
            .await?;
        row.map(|(kind, bytes)| Ok((kind.parse().map_err(Error::Corrupt)?, bytes as u64)))
            .transpose()
    }

    /// Every worker seen, most recent first, with what it runs now and its recent throughput.
    pub async fn workers(&self) -> Result<WorkerList> {
        type WorkerRow = (String, i64, i64, i64, i64, i64, Option<String>, Option<i64>);
        let rows: Vec<WorkerRow> = sqlx::query_as(sql!("workers"))
            .fetch_all(&self.reader)
            .await?;
        let now = self.now_ms();
        let recent: BTreeMap<String, i64> = sqlx::query_as(sql!("workers_recent_episodes"))
            .bind(now - RATE_WINDOW_MS)
            .fetch_all(&self.reader)
            .await?
            .into_iter()
            .collect();
        type LeaseRow = (String, i64, String, String, String, String, i64, i64, i64);
        let leases: Vec<LeaseRow> = sqlx::query_as(sql!("workers_active_leases"))
            .fetch_all(&self.reader)
            .await?;
        let mut running: BTreeMap<String, Vec<RunningLease>> = BTreeMap::new();
        for (worker, lease_id, task, fault, backbone, calibrator, granted, reported, expires) in
            leases
        {
            // Masks are u64 bit sets stored as SQLite's i64.
            let count = |mask: i64| (mask as u64).count_ones();
            running.entry(worker).or_default().push(RunningLease {
                lease_id,
                task,
                fault,
                backbone,
                calibrator,
                episodes: count(granted),
                reported: count(reported & granted),
                expires_at_ms: expires,
            });
        }
        let ttl = i64::try_from(self.lease_ttl_ms).unwrap_or(i64::MAX);
        let mut workers = Vec::with_capacity(rows.len());
        for (worker, first, last, active, recorded, infra, info, left_at) in rows {
            let announce: Option<WorkerAnnounce> =
                match info {
                    Some(text) => Some(serde_json::from_str(&text).map_err(|e| {
                        Error::Corrupt(format!("worker {worker} announce info: {e}"))
                    })?),
                    None => None,
                };
            let in_window = recent.get(&worker).copied().unwrap_or(0);
            workers.push(WorkerStatus {
                connected: now.saturating_sub(last) <= ttl && left_at.is_none_or(|t| t < last),
                backbones: announce
                    .as_ref()
                    .map(|a| a.backbones.clone())
                    .unwrap_or_default(),
                env_slots: announce.as_ref().map_or(0, |a| a.env_slots),
                episodes_per_s: per_second(in_window, now - first),
                running: running.remove(&worker).unwrap_or_default(),
                worker,
                first_seen_ms: first,
                last_seen_ms: last,
                active_leases: active.max(0) as u64,
                episodes_recorded: recorded.max(0) as u64,
                infra_errors: infra.max(0) as u64,
            });
        }
        Ok(WorkerList { workers })
    }

    /// Whole-store counts.
    pub async fn counts(&self) -> Result<StoreCounts> {
        use sqlx::Row;
        let row = sqlx::query(sql!("metrics")).fetch_one(&self.reader).await?;
        let g = |i: usize| row.try_get::<i64, _>(i);
        Ok(StoreCounts {
            sweeps: [g(0)?, g(1)?, g(2)?],
            jobs: [g(3)?, g(4)?, g(5)?, g(6)?],
            leases_active: g(7)?,
            workers: g(8)?,
            episodes: g(9)?,
            successes: g(10)?,
            infra_errors: g(11)?,
            cells: g(12)?,
        })
    }

    /// Figure `kind` of sweep `id` as `format`.
    pub async fn figure(&self, id: i64, kind: FigureKind, format: plot::Format) -> Result<Vec<u8>> {
        let table = self.results(id, &plot::FIGURE_AXES).await?;
        let report = match kind {
            FigureKind::Sensitivity => Some(self.sensitivity(id).await?),
            _ => None,
        };
        let svg = plot::render(kind, id, &table, report.as_ref())?;
        match format {
            plot::Format::Svg => Ok(svg.into_bytes()),
            // Rasterising takes tens of milliseconds: keep it off the async workers.
            plot::Format::Png => Ok(tokio::task::spawn_blocking(move || plot::to_png(&svg))
                .await
                .map_err(|e| Error::Render(format!("BUG: the PNG task failed: {e}")))??),
        }
    }
}
