//! The transport-independent scheduler: launching sweeps and the worker protocol
//! (`claim`, `report`, `heartbeat`, `release`, `expire_leases`). HTTP (`api::worker`) and, later,
//! Zenoh are thin adapters over these methods.
//!
//! The read side (status, results, episodes, workers, figures) is [`Views`], which a scheduler
//! hands out with [`Scheduler::views`].
//!
//! Every method is one write transaction on the store's single writer connection, so an ack
//! returned to a worker means the result is committed.

use std::collections::hash_map::Entry;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use faultgrid_schemas::api::{LaunchResponse, SweepState, SweepStatus};
use faultgrid_schemas::messages::{
    AckStatus, CellDescription, CellId, ClaimGrant, ClaimRequest, EpisodeOutcome, EpisodeReport,
    Heartbeat, HeartbeatAck, JobGrant, LeaseRelease, ReleaseAck, ReportAck, WorkerAnnounce,
};
use faultgrid_schemas::sweep::{BackboneTable, SweepSpec};
use sqlx::{Sqlite, Transaction};

use crate::clock::Clock;
use crate::error::{Error, Result};
use crate::grid::{self, full_mask};
use crate::store::Store;
use crate::views::Views;

macro_rules! sql {
    ($name:literal) => {
        include_str!(concat!("../queries/", $name, ".sql"))
    };
}
pub(crate) use sql;

/// How the scheduler hands out and takes back work.
#[derive(Debug, Clone)]
pub struct SchedulerConfig {
    /// Scene pack hash put into every new cell's content address.
    pub scene_pack: String,
    /// How long a lease lasts without a heartbeat.
    pub lease_ttl_ms: u64,
    /// A job whose leases end or lapse with work left this many times is marked failed.
    pub max_attempts: u32,
    /// Upper bound on `max_jobs` of one claim.
    pub max_jobs_per_claim: u32,
    /// A job re-queued after an attempt with infrastructure errors waits
    /// `retry_backoff_ms × 2^(failed attempts − 1)` before it is handed out again (0: at once).
    /// A lapsed lease (the worker vanished) and a released one re-queue at once.
    pub retry_backoff_ms: u64,
    /// The longest such wait.
    pub retry_backoff_max_ms: u64,
    /// A backbone with this many infrastructure errors in a row (no success or task failure in
    /// between) is paused: its cells are not handed out until a sweep using it is resumed
    /// (0: never pause).
    pub pause_after_failures: u32,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        SchedulerConfig {
            scene_pack: "unknown-pack".to_owned(),
            lease_ttl_ms: 60_000,
            max_attempts: 5,
            max_jobs_per_claim: 256,
            retry_backoff_ms: 2_000,
            retry_backoff_max_ms: 300_000,
            pause_after_failures: 10,
        }
    }
}

/// The scheduler: the store, a clock and the rules; the write side. Cheap to clone.
#[derive(Clone)]
pub struct Scheduler {
    pub(crate) store: Store,
    pub(crate) clock: Arc<dyn Clock>,
    pub(crate) config: Arc<SchedulerConfig>,
    /// The read side over the same store and clock (launch and state changes answer with a
    /// sweep's status).
    views: Views,
}

/// What a lease's report is checked against, loaded once per lease per batch.
struct LeaseCtx {
    job_id: i64,
    worker: String,
    granted: u64,
    cell_pk: i64,
    first_episode: u32,
    cell_id: CellId,
    /// The cell's backbone, whose run of infrastructure errors the report extends or ends.
    backbone: String,
    /// Episodes of this batch that count as reported for the lease.
    reported: u64,
}

/// A job's changes from one batch.
#[derive(Default)]
struct JobDelta {
    cell_pk: i64,
    done: u64,
    successes: i64,
    infra: i64,
}

/// A backbone's reports in one batch, in order.
#[derive(Default)]
struct BackboneDelta {
    /// A success or task failure ended the run of infrastructure errors.
    reset: bool,
    /// Infrastructure errors logged since (or in all, without a reset).
    failures: i64,
    /// The last one's reason.
    last_reason: Option<String>,
}

/// The action of `POST /api/sweeps/{id}/{action}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SweepAction {
    /// Stop handing out the sweep's jobs.
    Pause,
    /// Hand them out again: retry failed jobs, skip retry backoffs, and un-pause the sweep's
    /// backbones.
    Resume,
    /// Stop for good.
    Cancel,
}

impl Scheduler {
    /// A scheduler over `store`.
    pub fn new(store: Store, clock: Arc<dyn Clock>, config: SchedulerConfig) -> Self {
        let views = Views::new(&store, clock.clone(), config.lease_ttl_ms);
        Scheduler {
            store,
            clock,
            config: Arc::new(config),
            views,
        }
    }

    /// The read views over the same store and clock.
    pub fn views(&self) -> &Views {
        &self.views
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The configuration.
    pub fn config(&self) -> &SchedulerConfig {
        &self.config
    }

    /// Now, by the scheduler's clock.
    pub fn now_ms(&self) -> i64 {
        self.clock.now_ms()
    }

    /// Validates `spec`, expands its grid, and persists the sweep, its cells and the jobs for
    /// episodes no earlier sweep already planned. Cells shared with earlier sweeps keep their jobs
    /// and recorded episodes.
    pub async fn launch(&self, spec: &SweepSpec) -> Result<LaunchResponse> {
        spec.validate()?;
        let grid = grid::expand(spec, &self.config.scene_pack);
        let now = self.now_ms();
        let episodes = spec.episodes;
        let shard = spec.shard_size();
        let spec_json = serde_json::to_string(spec).expect("BUG: a SweepSpec serialises");
        let skipped_json =
            serde_json::to_string(&grid.skipped).expect("BUG: SkippedCells serialise");

        let mut tx = self.store.writer.begin().await?;
        let (id,): (i64,) = sqlx::query_as(sql!("insert_sweep"))
            .bind(&spec.name)
            .bind(&spec_json)
            .bind(&self.config.scene_pack)
            .bind(episodes)
            .bind(&skipped_json)
            .bind(now)
            .fetch_one(&mut *tx)
            .await?;
        let mut new_cells = 0u64;
        let mut cell_pks = Vec::with_capacity(grid.cells.len());
        let mut new_jobs: Vec<(i64, u32, u32)> = Vec::new();
        for cell in &grid.cells {
            let description =
                serde_json::to_string(&cell.description).expect("BUG: a cell serialises");
            let (pk, planned): (i64, u32) = sqlx::query_as(sql!("upsert_cell"))
                .bind(&cell.id.0)
                .bind(cell.suite.as_str())
                .bind(cell.description.task.to_string())
                .bind(cell.description.fault.to_string())
                .bind(cell.fault_kind)
                .bind(cell.joint)
                .bind(cell.level)
                .bind(&cell.description.backbone)
                .bind(cell.description.calibrator.to_string())
                .bind(&description)
                .bind(cell.release_at)
                .fetch_one(&mut *tx)
                .await?;
            if planned == 0 {
                new_cells += 1;
            }
            new_jobs.extend(
                grid::shards(planned, episodes, shard).map(|(first, count)| (pk, first, count)),
            );
            cell_pks.push(pk);
        }
        // Jobs and sweep membership, many rows per statement.
        for chunk in new_jobs.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("insert_jobs_head"),
                "(?, ?, ?, 'queued')",
                chunk.len(),
                "",
            );
            let mut q = sqlx::query(&text);
            for &(pk, first, count) in chunk {
                q = q.bind(pk).bind(first).bind(count);
            }
            q.execute(&mut *tx).await?;
        }
        for chunk in cell_pks.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(sql!("insert_sweep_cells_head"), "(?, ?)", chunk.len(), "");
            let mut q = sqlx::query(&text);
            for &pk in chunk {
                q = q.bind(id).bind(pk);
            }
            q.execute(&mut *tx).await?;
        }
        sqlx::query(sql!("sweep_cells_planned"))
            .bind(id)
            .bind(episodes)
            .execute(&mut *tx)
            .await?;
        let jobs = new_jobs.len() as u64;
        tx.commit().await?;

        let status = self.views.sweep_status(id).await?;
        let cells = grid.cells.len() as u64;
        Ok(LaunchResponse {
            id,
            name: spec.name.clone(),
            cells,
            new_cells,
            reused_cells: cells - new_cells,
            skipped_cells: grid.skipped_cells(),
            skipped: grid.skipped,
            jobs,
            episodes: cells * u64::from(episodes),
            episodes_reused: status.progress.recorded,
        })
    }

    /// Pauses, resumes or cancels sweep `id`. Resuming also gives the sweep's failed and queued
    /// jobs a fresh set of attempts with no retry backoff, and un-pauses its backbones (for every
    /// sweep: a backbone pause is deployment-wide). A cancelled sweep cannot be paused or resumed.
    pub async fn set_sweep_state(&self, id: i64, action: SweepAction) -> Result<SweepStatus> {
        let current = self.views.sweep_status(id).await?;
        if current.state == SweepState::Cancelled {
            return Err(Error::Conflict(format!(
                "sweep {id} is cancelled; launch its spec again to continue (recorded episodes are reused)"
            )));
        }
        let target = match action {
            SweepAction::Pause => "paused",
            SweepAction::Resume => "running",
            SweepAction::Cancel => "cancelled",
        };
        let mut tx = self.store.writer.begin().await?;
        sqlx::query(sql!("set_sweep_state"))
            .bind(id)
            .bind(target)
            .bind(self.now_ms())
            .execute(&mut *tx)
            .await?;
        if action == SweepAction::Resume {
            sqlx::query(sql!("retry_failed_jobs"))
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query(sql!("resume_sweep_backbones"))
                .bind(id)
                .execute(&mut *tx)
                .await?;
        }
        tx.commit().await?;
        self.views.sweep_status(id).await
    }

    /// Records that a worker exists and what it can do.
    pub async fn announce(&self, announce: &WorkerAnnounce) -> Result<()> {
        let info = serde_json::to_string(announce).expect("BUG: WorkerAnnounce serialises");
        sqlx::query(sql!("announce_worker"))
            .bind(&announce.worker)
            .bind(self.now_ms())
            .bind(info)
            .execute(&self.store.writer)
            .await?;
        Ok(())
    }

    /// Leases up to `request.max_jobs` runnable jobs to `request.worker`, earliest episodes first.
    pub async fn claim(&self, request: &ClaimRequest) -> Result<ClaimGrant> {
        let mut grants = self.claim_many(std::slice::from_ref(request)).await?;
        grants.pop().expect("BUG: one grant per request")
    }

    /// Several workers' claims in one transaction (the bus coalesces the claims waiting at its
    /// key), with the same grants as answering them one by one in arrival order; consecutive
    /// requests for the same backbones share one queue query. A request that is itself wrong gets its own
    /// error; a store error fails them all and commits nothing.
    pub async fn claim_many(&self, requests: &[ClaimRequest]) -> Result<Vec<Result<ClaimGrant>>> {
        let now = self.now_ms();
        let ttl = self.config.lease_ttl_ms;
        let expires = now.saturating_add(i64::try_from(ttl).unwrap_or(i64::MAX));
        let wants = |r: &ClaimRequest| r.max_jobs.clamp(1, self.config.max_jobs_per_claim);
        let mut tx = self.store.writer.begin().await?;

        // 1. Workers seen; consecutive requests with the same backbone filter form a group, so
        //    the result is the same as answering them one by one in arrival order.
        let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
        let mut refused: HashMap<usize, Error> = HashMap::new();
        for (i, request) in requests.iter().enumerate() {
            if request.worker.is_empty() {
                refused.insert(
                    i,
                    Error::BadRequest("claim: `worker` must not be empty".into()),
                );
                continue;
            }
            sqlx::query(sql!("upsert_worker"))
                .bind(&request.worker)
                .bind(now)
                .execute(&mut *tx)
                .await?;
            let backbones =
                serde_json::to_string(&request.backbones).expect("BUG: strings serialise");
            match groups.last_mut() {
                Some((b, members)) if *b == backbones => members.push(i),
                _ => groups.push((backbones, vec![i])),
            }
        }

        // 2. One queue query per group, its jobs dealt out in queue order (first_episode, id);
        //    the query takes exactly as many jobs as the group wants, so none is left unleased.
        let mut dealt: Vec<(usize, ClaimedJob)> = Vec::new();
        for (backbones, members) in &groups {
            let limit: u32 = members.iter().map(|&i| wants(&requests[i])).sum();
            let mut claimed: Vec<ClaimedJob> = sqlx::query_as(sql!("claim_jobs"))
                .bind(limit)
                .bind(backbones)
                .bind(now)
                .fetch_all(&mut *tx)
                .await?;
            // RETURNING order is unspecified.
            claimed.sort_by_key(|&(id, _, first, _, _)| (first, id));
            let mut queue = claimed.into_iter();
            for &i in members {
                dealt.extend(
                    queue
                        .by_ref()
                        .take(wants(&requests[i]) as usize)
                        .map(|j| (i, j)),
                );
            }
        }

        // 3. One lease per job, a statement per ROWS_PER_INSERT rows; the jobs' cells.
        let mut leases: HashMap<i64, i64> = HashMap::with_capacity(dealt.len());
        for chunk in dealt.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("insert_leases_head"),
                "(?, ?, ?, 'active', ?, ?)",
                chunk.len(),
                "RETURNING job_id, id",
            );
            let mut q = sqlx::query_as::<_, (i64, i64)>(&text);
            for &(i, (job_id, _, _, count, done)) in chunk {
                let granted = full_mask(count) & !(done as u64);
                q = q
                    .bind(job_id)
                    .bind(&requests[i].worker)
                    .bind(granted as i64)
                    .bind(now)
                    .bind(expires);
            }
            leases.extend(q.fetch_all(&mut *tx).await?);
        }
        type CellGrant = (CellId, CellDescription, Option<BackboneTable>);
        let mut cells: HashMap<i64, CellGrant> = HashMap::new();
        if !dealt.is_empty() {
            let pks: Vec<i64> = dealt.iter().map(|(_, j)| j.1).collect();
            let list = serde_json::to_string(&pks).expect("BUG: ids serialise");
            let rows: Vec<(i64, String, String, Option<String>)> =
                sqlx::query_as(sql!("cells_by_pk"))
                    .bind(&list)
                    .fetch_all(&mut *tx)
                    .await?;
            for (pk, id, description, table) in rows {
                let description: CellDescription = serde_json::from_str(&description)
                    .map_err(|e| Error::Corrupt(format!("cell {id} description: {e}")))?;
                let table = table
                    .map(|t| serde_json::from_str::<BackboneTable>(&t))
                    .transpose()
                    .map_err(|e| Error::Corrupt(format!("cell {id}'s backbone table: {e}")))?;
                cells.insert(pk, (CellId(id), description, table));
            }
        }

        // 4. The grants.
        let mut jobs: Vec<Vec<JobGrant>> = vec![Vec::new(); requests.len()];
        for (i, (job_id, cell_pk, first, count, done)) in dealt {
            let granted = full_mask(count) & !(done as u64);
            let (cell_id, cell, backbone) = cells.get(&cell_pk).cloned().ok_or_else(|| {
                Error::Corrupt(format!("job {job_id} names missing cell {cell_pk}"))
            })?;
            let lease_id = *leases
                .get(&job_id)
                .ok_or_else(|| Error::Corrupt(format!("no lease row returned for job {job_id}")))?;
            jobs[i].push(JobGrant {
                job_id,
                lease_id,
                lease_expires_at_ms: expires,
                lease_ttl_ms: ttl,
                cell_id,
                cell,
                episodes: (0..count)
                    .filter(|k| granted & (1 << k) != 0)
                    .map(|k| first + k)
                    .collect(),
                backbone,
            });
        }
        tx.commit().await?;
        Ok(jobs
            .into_iter()
            .enumerate()
            .map(|(i, jobs)| match refused.remove(&i) {
                Some(e) => Err(e),
                None => Ok(ClaimGrant { jobs }),
            })
            .collect())
    }

    /// Records one episode report; see [`Scheduler::report_batch`].
    pub async fn report(&self, report: &EpisodeReport) -> Result<ReportAck> {
        let mut acks = self.report_batch(std::slice::from_ref(report)).await?;
        Ok(acks.pop().expect("BUG: one ack per report"))
    }

    /// Records a batch of episode reports in one transaction and returns one ack per report.
    ///
    /// - A success or task failure is stored once per (cell, episode); a second report of the same
    ///   episode, from any lease, is a `duplicate`. A late report from a lapsed lease is accepted
    ///   while the episode is not yet recorded.
    /// - An infrastructure error is logged (once per lease and episode), never counted as an
    ///   outcome; when the lease has reported everything it was granted, its job goes back to the
    ///   queue with the unrecorded episodes (or to `failed` after `max_attempts`).
    /// - A report that does not match its lease is `rejected` and changes nothing.
    pub async fn report_batch(&self, reports: &[EpisodeReport]) -> Result<Vec<ReportAck>> {
        let now = self.now_ms();
        let mut tx = self.store.writer.begin().await?;
        let mut batch = ReportBatchState::new(reports, now);
        let (outcomes, errors) = batch.check_leases(&mut tx).await?;
        batch.record_outcomes(&mut tx, &outcomes).await?;
        batch.log_infra_errors(&mut tx, &errors).await?;
        batch
            .update_backbone_health(&mut tx, self.config.pause_after_failures)
            .await?;
        let acks = batch.acks();
        batch.add_job_and_cell_counters(&mut tx).await?;
        batch.end_reported_leases(&mut tx, &self.config).await?;
        batch.add_worker_counters(&mut tx).await?;
        tx.commit().await?;
        Ok(acks)
    }

    /// Extends the worker's active leases named in `heartbeat` by the lease TTL from now.
    pub async fn heartbeat(&self, heartbeat: &Heartbeat) -> Result<HeartbeatAck> {
        let now = self.now_ms();
        let ttl = self.config.lease_ttl_ms;
        let expires = now.saturating_add(i64::try_from(ttl).unwrap_or(i64::MAX));
        let mut tx = self.store.writer.begin().await?;
        sqlx::query(sql!("upsert_worker"))
            .bind(&heartbeat.worker)
            .bind(now)
            .execute(&mut *tx)
            .await?;
        let (mut renewed, mut lost) = (Vec::new(), Vec::new());
        for &lease in &heartbeat.leases {
            let row: Option<(i64,)> = sqlx::query_as(sql!("renew_lease"))
                .bind(lease)
                .bind(&heartbeat.worker)
                .bind(expires)
                .fetch_optional(&mut *tx)
                .await?;
            if row.is_some() {
                renewed.push(lease)
            } else {
                lost.push(lease)
            }
        }
        tx.commit().await?;
        Ok(HeartbeatAck {
            renewed,
            lost,
            lease_ttl_ms: ttl,
        })
    }

    /// Ends the worker's named (or all) active leases and re-queues their jobs at once, without
    /// counting a failed attempt: a draining worker hands work back.
    pub async fn release(&self, release: &LeaseRelease) -> Result<ReleaseAck> {
        self.end_leases(release, None).await
    }

    /// A worker's liveliness token disappeared: release all its leases (as [`Scheduler::release`])
    /// and record when it left, so it is shown disconnected until it is seen again.
    pub async fn worker_left(&self, worker: &str) -> Result<ReleaseAck> {
        let release = LeaseRelease {
            worker: worker.to_owned(),
            leases: vec![],
        };
        self.end_leases(&release, Some(self.now_ms())).await
    }

    async fn end_leases(&self, release: &LeaseRelease, left_at: Option<i64>) -> Result<ReleaseAck> {
        let list = serde_json::to_string(&release.leases).expect("BUG: ids serialise");
        let mut tx = self.store.writer.begin().await?;
        if let Some(at) = left_at {
            sqlx::query(sql!("worker_left"))
                .bind(&release.worker)
                .bind(at)
                .execute(&mut *tx)
                .await?;
        }
        let rows: Vec<(i64, i64)> = sqlx::query_as(sql!("release_leases"))
            .bind(&release.worker)
            .bind(&list)
            .fetch_all(&mut *tx)
            .await?;
        for (_, job_id) in &rows {
            sqlx::query(sql!("job_requeue"))
                .bind(job_id)
                .execute(&mut *tx)
                .await?;
        }
        tx.commit().await?;
        let mut released: Vec<i64> = rows.into_iter().map(|(id, _)| id).collect();
        released.sort_unstable();
        Ok(ReleaseAck { released })
    }

    /// Expires every active lease whose time is up at `now_ms` and re-queues its job (a failed
    /// attempt). Returns how many leases expired. Results from an expired lease are still accepted
    /// while their episode is unrecorded.
    pub async fn expire_leases(&self, now_ms: i64) -> Result<u64> {
        let mut tx = self.store.writer.begin().await?;
        let rows: Vec<(i64, i64)> = sqlx::query_as(sql!("expire_leases"))
            .bind(now_ms)
            .fetch_all(&mut *tx)
            .await?;
        for (_, job_id) in &rows {
            // The worker vanished; that says nothing about the job, so no backoff.
            sqlx::query(sql!("job_requeue_failed_attempt"))
                .bind(job_id)
                .bind(self.config.max_attempts)
                .bind(now_ms)
                .bind(0i64)
                .bind(0i64)
                .execute(&mut *tx)
                .await?;
        }
        tx.commit().await?;
        Ok(rows.len() as u64)
    }
}

/// One report batch on its way through [`Scheduler::report_batch`]'s phases, all in the batch's
/// one transaction: check against leases, record outcomes, log infrastructure errors, backbone
/// health, acks, then job and cell counters, ended leases and worker counters.
struct ReportBatchState<'r> {
    reports: &'r [EpisodeReport],
    /// The batch's one timestamp.
    now: i64,
    /// Each report's metrics as stored (JSON text), by report index.
    metrics: Vec<String>,
    /// Every lease named in the batch, loaded once; `None`: no such lease.
    leases: HashMap<i64, Option<LeaseCtx>>,
    /// Each report's ack status so far, by report index.
    acks: Vec<Option<AckStatus>>,
    /// Per job: what the batch adds to its counters.
    jobs: HashMap<i64, JobDelta>,
    /// Per worker: episodes recorded and infrastructure errors logged.
    workers: HashMap<&'r str, (i64, i64)>,
}

impl<'r> ReportBatchState<'r> {
    fn new(reports: &'r [EpisodeReport], now: i64) -> Self {
        ReportBatchState {
            reports,
            now,
            metrics: Vec::new(),
            leases: HashMap::new(),
            acks: vec![None; reports.len()],
            jobs: HashMap::new(),
            workers: HashMap::new(),
        }
    }

    /// Checks every report against its lease: a mismatch is `rejected`; the rest are returned
    /// as (outcomes, infrastructure errors), report indices in order.
    async fn check_leases(
        &mut self,
        tx: &mut Transaction<'_, Sqlite>,
    ) -> Result<(Vec<usize>, Vec<usize>)> {
        let (mut outcomes, mut errors) = (Vec::new(), Vec::new());
        for (i, r) in self.reports.iter().enumerate() {
            if let Entry::Vacant(slot) = self.leases.entry(r.lease_id) {
                slot.insert(load_lease(tx, r.lease_id).await?);
            }
            let Some(ctx) = self.leases.get(&r.lease_id).expect("BUG: inserted above") else {
                self.acks[i] = Some(rejected(format!(
                    "unknown lease {}: claim a job first",
                    r.lease_id
                )));
                continue;
            };
            if let Some(reason) = check_report(ctx, r) {
                self.acks[i] = Some(rejected(reason));
                continue;
            }
            match r.outcome {
                EpisodeOutcome::Success | EpisodeOutcome::TaskFailure => outcomes.push(i),
                EpisodeOutcome::InfraError { .. } => errors.push(i),
            }
        }
        Ok((outcomes, errors))
    }

    /// Outcomes, many rows per statement; RETURNING names the rows that were new, which are
    /// `recorded`, the others `duplicate`.
    async fn record_outcomes(
        &mut self,
        tx: &mut Transaction<'_, Sqlite>,
        outcomes: &[usize],
    ) -> Result<()> {
        let reports = self.reports;
        self.metrics = reports
            .iter()
            .map(|r| serde_json::to_string(&r.metrics).expect("BUG: metrics serialise"))
            .collect();
        let mut inserted: HashSet<(i64, u32)> = HashSet::new();
        for chunk in outcomes.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("insert_episodes_head"),
                "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                chunk.len(),
                "RETURNING cell_pk, episode",
            );
            let mut q = sqlx::query_as::<_, (i64, u32)>(&text);
            for &i in chunk {
                let r = &reports[i];
                let ctx = self.leases[&r.lease_id]
                    .as_ref()
                    .expect("BUG: checked above");
                let p = &r.provenance;
                q = q
                    .bind(ctx.cell_pk)
                    .bind(r.episode)
                    .bind(r.outcome.name())
                    .bind(r.steps)
                    .bind(r.wall_time_s)
                    .bind(ctx.job_id)
                    .bind(r.lease_id)
                    .bind(&r.worker)
                    .bind(&p.scene_pack)
                    .bind(&p.mujoco_version)
                    .bind(&p.backbone)
                    .bind(&p.calibrator)
                    .bind(&p.calibrator_checkpoint)
                    .bind(&self.metrics[i])
                    .bind(self.now);
            }
            inserted.extend(q.fetch_all(&mut **tx).await?);
        }
        for &i in outcomes {
            let r = &reports[i];
            let ctx = self
                .leases
                .get_mut(&r.lease_id)
                .and_then(Option::as_mut)
                .expect("BUG: checked above");
            let bit = 1u64 << (r.episode - ctx.first_episode);
            // The first report of an episode in the batch is the one that was inserted.
            self.acks[i] = Some(if inserted.remove(&(ctx.cell_pk, r.episode)) {
                let job = self.jobs.entry(ctx.job_id).or_default();
                job.cell_pk = ctx.cell_pk;
                job.done |= bit;
                job.successes += i64::from(r.outcome == EpisodeOutcome::Success);
                self.workers.entry(&r.worker).or_default().0 += 1;
                AckStatus::Recorded
            } else {
                AckStatus::Duplicate
            });
            ctx.reported |= bit;
        }
        Ok(())
    }

    /// Infrastructure errors (rare): logged unless the episode is recorded by now (`requeued`),
    /// else `duplicate`.
    async fn log_infra_errors(
        &mut self,
        tx: &mut Transaction<'_, Sqlite>,
        errors: &[usize],
    ) -> Result<()> {
        let reports = self.reports;
        for &i in errors {
            let r = &reports[i];
            let ctx = self
                .leases
                .get_mut(&r.lease_id)
                .and_then(Option::as_mut)
                .expect("BUG: checked above");
            let EpisodeOutcome::InfraError { reason } = &r.outcome else {
                unreachable!("BUG: sorted above")
            };
            let bit = 1u64 << (r.episode - ctx.first_episode);
            let p = &r.provenance;
            let (recorded,): (bool,) = sqlx::query_as(sql!("episode_recorded"))
                .bind(ctx.cell_pk)
                .bind(r.episode)
                .fetch_one(&mut **tx)
                .await?;
            let logged = !recorded
                && sqlx::query(sql!("insert_infra_error"))
                    .bind(ctx.cell_pk)
                    .bind(r.episode)
                    .bind(reason)
                    .bind(r.steps)
                    .bind(r.wall_time_s)
                    .bind(ctx.job_id)
                    .bind(r.lease_id)
                    .bind(&r.worker)
                    .bind(&p.scene_pack)
                    .bind(&p.mujoco_version)
                    .bind(&p.backbone)
                    .bind(&p.calibrator)
                    .bind(&p.calibrator_checkpoint)
                    .bind(&self.metrics[i])
                    .bind(self.now)
                    .execute(&mut **tx)
                    .await?
                    .rows_affected()
                    == 1;
            self.acks[i] = Some(if logged {
                let job = self.jobs.entry(ctx.job_id).or_default();
                job.cell_pk = ctx.cell_pk;
                job.infra += 1;
                self.workers.entry(&r.worker).or_default().1 += 1;
                AckStatus::Requeued
            } else {
                AckStatus::Duplicate
            });
            ctx.reported |= bit;
        }
        Ok(())
    }

    /// A backbone's run of infrastructure errors, in report order: an outcome ends it, a logged
    /// error extends it (a retransmitted one does not); `pause_after_failures` in a row pause it.
    async fn update_backbone_health(
        &self,
        tx: &mut Transaction<'_, Sqlite>,
        pause_after_failures: u32,
    ) -> Result<()> {
        let mut backbones: HashMap<&str, BackboneDelta> = HashMap::new();
        for (r, status) in self.reports.iter().zip(&self.acks) {
            let Some(ctx) = self.leases.get(&r.lease_id).and_then(Option::as_ref) else {
                continue;
            };
            match (&r.outcome, status) {
                (_, Some(AckStatus::Rejected { .. }) | None) => {}
                (EpisodeOutcome::InfraError { reason }, Some(AckStatus::Requeued)) => {
                    let d = backbones.entry(&ctx.backbone).or_default();
                    d.failures += 1;
                    d.last_reason = Some(reason.clone());
                }
                (EpisodeOutcome::InfraError { .. }, _) => {}
                (EpisodeOutcome::Success | EpisodeOutcome::TaskFailure, _) => {
                    let d = backbones.entry(&ctx.backbone).or_default();
                    *d = BackboneDelta {
                        reset: true,
                        ..BackboneDelta::default()
                    };
                }
            }
        }
        for (backbone, d) in &backbones {
            if d.failures == 0 {
                sqlx::query(sql!("backbone_reset"))
                    .bind(backbone)
                    .execute(&mut **tx)
                    .await?;
            } else {
                sqlx::query(sql!("backbone_failures"))
                    .bind(backbone)
                    .bind(d.failures)
                    .bind(d.reset)
                    .bind(&d.last_reason)
                    .bind(self.now)
                    .bind(pause_after_failures)
                    .execute(&mut **tx)
                    .await?;
            }
        }
        Ok(())
    }

    /// One ack per report, in order; every report has a status by now.
    fn acks(&self) -> Vec<ReportAck> {
        self.reports
            .iter()
            .zip(&self.acks)
            .map(|(r, status)| ReportAck {
                lease_id: r.lease_id,
                episode: r.episode,
                status: status.clone().expect("BUG: every report got a status"),
            })
            .collect()
    }

    /// Job and cell counters, a statement per ROWS_PER_INSERT rows; complete jobs are done.
    async fn add_job_and_cell_counters(&self, tx: &mut Transaction<'_, Sqlite>) -> Result<()> {
        let deltas: Vec<(&i64, &JobDelta)> = self.jobs.iter().collect();
        let mut finished = Vec::new();
        let mut cells: HashMap<i64, (u32, i64, i64)> = HashMap::new();
        for chunk in deltas.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("jobs_add_results_head"),
                "(?, ?, ?, ?, ?)",
                chunk.len(),
                sql!("jobs_add_results_tail"),
            );
            let mut q = sqlx::query_as::<_, (i64, i64, u32)>(&text);
            for &(job_id, d) in chunk {
                q = q
                    .bind(job_id)
                    .bind(d.done as i64)
                    .bind(d.done.count_ones())
                    .bind(d.successes)
                    .bind(d.infra);
                let cell = cells.entry(d.cell_pk).or_default();
                cell.0 += d.done.count_ones();
                cell.1 += d.successes;
                cell.2 += d.infra;
            }
            for (job_id, done, count) in q.fetch_all(&mut **tx).await? {
                if done as u64 == full_mask(count) {
                    finished.push(job_id);
                }
            }
        }
        let cells: Vec<_> = cells.into_iter().collect();
        for chunk in cells.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("cells_add_results_head"),
                "(?, ?, ?, ?)",
                chunk.len(),
                sql!("cells_add_results_tail"),
            );
            let mut q = sqlx::query(&text);
            for &(pk, (recorded, successes, infra)) in chunk {
                q = q.bind(pk).bind(recorded).bind(successes).bind(infra);
            }
            q.execute(&mut **tx).await?;
        }
        if !finished.is_empty() {
            let list = serde_json::to_string(&finished).expect("BUG: ids serialise");
            sqlx::query(sql!("jobs_done"))
                .bind(&list)
                .execute(&mut **tx)
                .await?;
            sqlx::query(sql!("jobs_done_leases"))
                .bind(&list)
                .execute(&mut **tx)
                .await?;
        }
        Ok(())
    }

    /// Leases that have reported everything they were granted end; if their job still has
    /// unrecorded episodes (infrastructure errors), it goes back to the queue (with a backoff,
    /// or to `failed` after `max_attempts`).
    async fn end_reported_leases(
        &self,
        tx: &mut Transaction<'_, Sqlite>,
        config: &SchedulerConfig,
    ) -> Result<()> {
        let reported: Vec<(i64, u64)> = self
            .leases
            .iter()
            .filter_map(|(&id, ctx)| {
                ctx.as_ref()
                    .filter(|c| c.reported != 0)
                    .map(|c| (id, c.reported))
            })
            .collect();
        for chunk in reported.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(
                sql!("leases_add_reported_head"),
                "(?, ?)",
                chunk.len(),
                sql!("leases_add_reported_tail"),
            );
            let mut q = sqlx::query_as::<_, (i64, i64, i64, String, i64)>(&text);
            for &(id, bits) in chunk {
                q = q.bind(id).bind(bits as i64);
            }
            for (lease_id, reported, granted, state, job_id) in q.fetch_all(&mut **tx).await? {
                if state == "active" && reported & granted == granted {
                    sqlx::query(sql!("lease_end"))
                        .bind(lease_id)
                        .bind("done")
                        .execute(&mut **tx)
                        .await?;
                    sqlx::query(sql!("job_requeue_failed_attempt"))
                        .bind(job_id)
                        .bind(config.max_attempts)
                        .bind(self.now)
                        .bind(ms(config.retry_backoff_ms))
                        .bind(ms(config.retry_backoff_max_ms))
                        .execute(&mut **tx)
                        .await?;
                }
            }
        }
        Ok(())
    }

    /// Each worker's recorded episodes and logged errors, and when it was last seen.
    async fn add_worker_counters(&self, tx: &mut Transaction<'_, Sqlite>) -> Result<()> {
        for (worker, (recorded, infra)) in &self.workers {
            sqlx::query(sql!("worker_add_results"))
                .bind(*worker)
                .bind(self.now)
                .bind(*recorded)
                .bind(*infra)
                .execute(&mut **tx)
                .await?;
        }
        Ok(())
    }
}

/// Rows per multi-row INSERT (at most 15 parameters each; SQLite allows 32766 per statement).
const ROWS_PER_INSERT: usize = 500;

/// `head` (a query file ending in `VALUES`) with `rows` copies of `group`, then `tail`.
fn multi_row_sql(head: &str, group: &str, rows: usize, tail: &str) -> String {
    let mut text = String::with_capacity(head.len() + rows * (group.len() + 2) + tail.len() + 1);
    text.push_str(head);
    for k in 0..rows {
        if k > 0 {
            text.push_str(",\n");
        }
        text.push_str(group);
    }
    text.push('\n');
    text.push_str(tail);
    text
}

/// A configured duration as SQLite's integer.
fn ms(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

fn rejected(reason: String) -> AckStatus {
    AckStatus::Rejected { reason }
}

/// `claim_jobs.sql`: job id, cell pk, first episode, episode count, done mask.
type ClaimedJob = (i64, i64, u32, u32, i64);

/// `lease_context.sql`: job, worker, granted mask, state, cell pk, first episode, count, cell id,
/// backbone.
type LeaseRow = (i64, String, i64, String, i64, u32, u32, String, String);

async fn load_lease(tx: &mut Transaction<'_, Sqlite>, lease_id: i64) -> Result<Option<LeaseCtx>> {
    let row: Option<LeaseRow> = sqlx::query_as(sql!("lease_context"))
        .bind(lease_id)
        .fetch_optional(&mut **tx)
        .await?;
    Ok(row.map(
        |(job_id, worker, granted, _state, cell_pk, first_episode, _count, cell_id, backbone)| {
            LeaseCtx {
                job_id,
                worker,
                granted: granted as u64,
                cell_pk,
                first_episode,
                cell_id: CellId(cell_id),
                backbone,
                reported: 0,
            }
        },
    ))
}

/// Why a report does not match its lease, if it does not.
fn check_report(ctx: &LeaseCtx, r: &EpisodeReport) -> Option<String> {
    if r.cell_id != ctx.cell_id {
        return Some(format!(
            "cell {} is not lease {}'s cell {}",
            r.cell_id, r.lease_id, ctx.cell_id
        ));
    }
    if r.worker != ctx.worker {
        return Some(format!(
            "lease {} belongs to worker `{}`, not `{}`",
            r.lease_id, ctx.worker, r.worker
        ));
    }
    let granted = r
        .episode
        .checked_sub(ctx.first_episode)
        .filter(|&k| k < 64 && ctx.granted & (1 << k) != 0)
        .is_some();
    if !granted {
        return Some(format!(
            "episode {} was not granted by lease {}",
            r.episode, r.lease_id
        ));
    }
    if !r.wall_time_s.is_finite() || r.wall_time_s < 0.0 {
        return Some(format!(
            "wall_time_s {} must be a finite number >= 0",
            r.wall_time_s
        ));
    }
    None
}
