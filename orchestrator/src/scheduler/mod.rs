//! The transport-independent scheduler: launching sweeps and the worker protocol
//! (`claim`, `report`, `heartbeat`, `release`, `expire_leases`). HTTP (`api::worker`) and, later,
//! Zenoh are thin adapters over these methods.
//!
//! The read side (status, results, episodes, workers, figures) is [`Views`], which a scheduler
//! hands out with [`Scheduler::views`].
//!
//! Every method is one write transaction on the store's single writer connection, so an ack
//! returned to a worker means the result is committed.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use faultgrid_schemas::TaskId;
use faultgrid_schemas::api::{LaunchPlan, LaunchResponse, SweepState, SweepStatus};
use faultgrid_schemas::messages::{
    CellDescription, CellId, ClaimGrant, ClaimRequest, Heartbeat, HeartbeatAck, JobGrant,
    LeaseRelease, PROTOCOL_VERSION, ReleaseAck, WorkerAnnounce,
};
use faultgrid_schemas::pack::PackManifest;
use faultgrid_schemas::record::{DEFAULT_STRIDE, RecordRequest};
use faultgrid_schemas::sweep::{BackboneTable, SpecError, SpecIssue, SweepSpec};

use crate::clock::Clock;
use crate::error::{Error, Result};
use crate::grid::{self, full_mask};
use crate::store::Store;
use crate::views::Views;

mod checks;
mod media;
mod readdress;
mod report;
mod stopping;

pub use checks::{MIN_STEP_S, Rejection, Rejections};
pub use media::MAX_MEDIA_BYTES;
pub use readdress::Readdressed;

macro_rules! sql {
    ($name:literal) => {
        include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/queries/",
            $name,
            ".sql"
        ))
    };
}
pub(crate) use sql;

/// The manifest of the scene pack at `dir` (`serve --pack`), or the error that says what to run.
pub(crate) fn read_manifest(dir: &std::path::Path) -> Result<PackManifest> {
    let path = dir.join("manifest.json");
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
        path: format!(
            "{} (the orchestrator's --pack: no scene pack there; `make setup` exports one)",
            path.display()
        ),
        source,
    })?;
    PackManifest::from_json(&text)
        .map_err(|why| Error::Corrupt(format!("{}: {why}", path.display())))
}

/// The scene pack of cells launched on an orchestrator with no pack: reports' packs cannot be
/// checked against it, and it matches every worker's (`claim_jobs.sql` spells it too).
pub const UNKNOWN_PACK: &str = "unknown-pack";

/// Refuses a message whose `worker` is empty: every worker has a name ([`WorkerAnnounce`]).
pub(crate) fn named(worker: &str, what: &str) -> Result<()> {
    if worker.is_empty() {
        return Err(Error::BadRequest(format!(
            "{what}: `worker` must not be empty"
        )));
    }
    Ok(())
}

/// What a launch addresses its new cells with.
#[derive(Debug)]
enum CellPacks {
    /// One hash for every cell (`serve --scene-pack`, or `unknown-pack`).
    Fixed(String),
    /// Each task's own hash from the orchestrator's pack.
    PerTask(PackManifest),
}

impl CellPacks {
    /// The scene pack `task`'s cells are addressed with.
    fn for_task(&self, task: TaskId) -> &str {
        match self {
            CellPacks::Fixed(hash) => hash,
            CellPacks::PerTask(manifest) => manifest
                .task_hash(task)
                .expect("BUG: the launch checked that the pack holds every task"),
        }
    }

    /// What the sweep row records: the whole pack's hash, or the fixed one.
    fn pack_hash(&self) -> &str {
        match self {
            CellPacks::Fixed(hash) => hash,
            CellPacks::PerTask(manifest) => &manifest.pack_hash,
        }
    }
}

/// How the scheduler hands out and takes back work.
#[derive(Debug, Clone)]
pub struct SchedulerConfig {
    /// Scene pack hash put into every new cell's content address, when `pack` is not set.
    pub scene_pack: String,
    /// The orchestrator's scene pack directory. When set, every launch reads its manifest: each
    /// new cell is addressed with its task's own hash from it (in place of `scene_pack`), so a
    /// cell keeps its address when the pack gains tasks, and a spec naming a task the pack lacks
    /// is rejected, naming the command that exports it.
    pub pack: Option<PathBuf>,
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
    /// The most episodes (`cells × episodes`) one launch may plan; a bigger grid is refused
    /// before anything is built or written.
    pub max_launch_episodes: u64,
    /// Where recorded episodes' media are kept (`faultgrid serve`: `<db>.media/`); `None` keeps
    /// none, and uploads are refused with what to do.
    pub media_dir: Option<PathBuf>,
}

/// The default [`SchedulerConfig::max_launch_episodes`]: twice the study's full grid (two
/// backbones × three calibrators × 86,000 episodes is about 516,000).
pub const MAX_LAUNCH_EPISODES: u64 = 1_000_000;

impl Default for SchedulerConfig {
    fn default() -> Self {
        SchedulerConfig {
            scene_pack: UNKNOWN_PACK.to_owned(),
            pack: None,
            lease_ttl_ms: 60_000,
            max_attempts: 5,
            max_jobs_per_claim: 256,
            retry_backoff_ms: 2_000,
            retry_backoff_max_ms: 300_000,
            pause_after_failures: 10,
            max_launch_episodes: MAX_LAUNCH_EPISODES,
            media_dir: None,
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
    /// Reports rejected since start, by kind (`/metrics`).
    pub(crate) rejections: Arc<Rejections>,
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
            rejections: Arc::default(),
        }
    }

    /// Reports rejected since start, by kind.
    pub fn rejections(&self) -> [(Rejection, u64); 5] {
        self.rejections.snapshot()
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

    /// What `spec`'s new cells are addressed with: with a configured pack, each task's own hash
    /// from its manifest, after checking that it holds every task the spec names (a spec that
    /// names one it lacks is rejected at `tasks`, with the command that exports it); without one,
    /// the configured hash.
    fn scene_pack_for(&self, spec: &SweepSpec) -> Result<CellPacks> {
        let Some(dir) = &self.config.pack else {
            return Ok(CellPacks::Fixed(self.config.scene_pack.clone()));
        };
        let manifest = read_manifest(dir)?;
        match manifest.missing_from(spec.task_ids(), dir) {
            None => Ok(CellPacks::PerTask(manifest)),
            Some(missing) => Err(SpecError::Invalid(vec![SpecIssue {
                field: "tasks".into(),
                reason: format!(
                    "{missing}, on the orchestrator's machine and on every worker's, then launch again"
                ),
            }])
            .into()),
        }
    }

    /// What launching `spec` would make, by count only (nothing is built or written): a dry run.
    pub fn plan(&self, spec: &SweepSpec) -> Result<LaunchPlan> {
        Ok(self.plan_on_pack(spec)?.0)
    }

    /// [`Scheduler::plan`], and what the cells would be addressed with.
    fn plan_on_pack(&self, spec: &SweepSpec) -> Result<(LaunchPlan, CellPacks)> {
        spec.validate()?;
        let scene_pack = self.scene_pack_for(spec)?;
        let (cells, skipped) = grid::count(spec);
        let episodes = cells.saturating_mul(u64::from(spec.episodes.max()));
        let shards = u64::from(spec.episodes.max().div_ceil(spec.shard_size().max(1)));
        let plan = LaunchPlan {
            name: spec.name.clone(),
            cells,
            skipped_cells: skipped.iter().map(|s| s.cells).sum(),
            skipped,
            episodes,
            jobs_at_most: cells.saturating_mul(shards),
            max_launch_episodes: self.config.max_launch_episodes,
            within_limit: episodes <= self.config.max_launch_episodes,
        };
        Ok((plan, scene_pack))
    }

    /// Validates `spec`, expands its grid, and persists the sweep, its cells and the jobs for
    /// episodes no earlier sweep already planned. Cells shared with earlier sweeps keep their jobs
    /// and recorded episodes.
    pub async fn launch(&self, spec: &SweepSpec) -> Result<LaunchResponse> {
        let (plan, scene_pack) = self.plan_on_pack(spec)?;
        if !plan.within_limit {
            return Err(SpecError::Invalid(vec![SpecIssue {
                field: "episodes".into(),
                reason: format!(
                    "the grid is {} cells × {} episodes = {} episodes (up to {} jobs), over this \
                     orchestrator's limit of {} episodes per launch: launch a smaller grid (check \
                     with `sweep launch --dry-run`), or start `faultgrid serve` with \
                     --max-launch-episodes N",
                    plan.cells,
                    spec.episodes.max(),
                    plan.episodes,
                    plan.jobs_at_most,
                    plan.max_launch_episodes
                ),
            }])
            .into());
        }
        let grid = grid::expand_with(spec, |task| scene_pack.for_task(task));
        let episodes = spec.episodes.max();
        let shard = spec.shard_size();
        let spec_json = serde_json::to_string(spec).expect("BUG: a SweepSpec serialises");
        let skipped_json =
            serde_json::to_string(&grid.skipped).expect("BUG: SkippedCells serialise");

        // Cells and their jobs go in one bounded transaction per CELLS_PER_LAUNCH_TX cells, so
        // claims and reports wait at most one of them however big the grid. Each raises its
        // cells' `planned` in the same transaction, so concurrent launches never plan an episode
        // twice. No sweep names the cells until the last transaction, so none of their jobs is
        // handed out before the sweep exists; a launch cut short leaves cells and jobs that the
        // next launch of the spec adopts.
        let mut new_cells = 0u64;
        let mut jobs = 0u64;
        let mut cell_pks = Vec::with_capacity(grid.cells.len());
        for chunk in grid.cells.chunks(CELLS_PER_LAUNCH_TX) {
            let mut tx = self.store.writer.begin().await?;
            let mut new_jobs: Vec<(i64, u32, u32)> = Vec::new();
            let first = cell_pks.len();
            for cell in chunk {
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
                    .bind(&cell.description.scene_pack)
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
            for rows in new_jobs.chunks(ROWS_PER_INSERT) {
                let text = multi_row_sql(
                    sql!("insert_jobs_head"),
                    "(?, ?, ?, 'queued')",
                    rows.len(),
                    "",
                );
                let mut q = sqlx::query(&text);
                for &(pk, first, count) in rows {
                    q = q.bind(pk).bind(first).bind(count);
                }
                q.execute(&mut *tx).await?;
            }
            let pks = serde_json::to_string(&cell_pks[first..]).expect("BUG: ids serialise");
            sqlx::query(sql!("cells_planned"))
                .bind(&pks)
                .bind(episodes)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            jobs += new_jobs.len() as u64;
        }
        // The sweep and its membership: from this commit on, its jobs are handed out.
        let mut tx = self.store.writer.begin().await?;
        let (id,): (i64,) = sqlx::query_as(sql!("insert_sweep"))
            .bind(&spec.name)
            .bind(&spec_json)
            .bind(scene_pack.pack_hash())
            .bind(episodes)
            .bind(&skipped_json)
            .bind(self.now_ms())
            .fetch_one(&mut *tx)
            .await?;
        for chunk in cell_pks.chunks(ROWS_PER_INSERT) {
            let text = multi_row_sql(sql!("insert_sweep_cells_head"), "(?, ?)", chunk.len(), "");
            let mut q = sqlx::query(&text);
            for &pk in chunk {
                q = q.bind(id).bind(pk);
            }
            q.execute(&mut *tx).await?;
        }
        tx.commit().await?;
        if spec.episodes.rule().is_some() {
            // Cells shared with earlier sweeps may be settled by what they already recorded; a
            // transaction per pass keeps the writer free for claims and reports in between.
            for chunk in cell_pks.chunks(stopping::CELLS_PER_PASS) {
                let mut tx = self.store.writer.begin().await?;
                stopping::look_at(&mut tx, chunk).await?;
                tx.commit().await?;
            }
        }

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
        named(&announce.worker, "announce")?;
        if announce.protocol < PROTOCOL_VERSION {
            return Err(Error::Conflict(format!(
                "worker {} (faultgrid {}) speaks protocol {} and this orchestrator speaks \
                 {PROTOCOL_VERSION}: upgrade the worker; since protocol 2 a `range` fault has the \
                 study's meaning, which older workers do not run (docs/COMPATIBILITY.md)",
                announce.worker,
                if announce.version.is_empty() {
                    "unknown"
                } else {
                    &announce.version
                },
                announce.protocol,
            )));
        }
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

        // 1. Workers seen; consecutive requests with the same backbone and scene-pack filters
        //    form a group, so the result is the same as answering them one by one in arrival
        //    order.
        let mut groups: Vec<((String, String), Vec<usize>)> = Vec::new();
        let mut refused: HashMap<usize, Error> = HashMap::new();
        for (i, request) in requests.iter().enumerate() {
            if let Err(e) = named(&request.worker, "claim") {
                refused.insert(i, e);
                continue;
            }
            sqlx::query(sql!("upsert_worker"))
                .bind(&request.worker)
                .bind(now)
                .execute(&mut *tx)
                .await?;
            let filters = (
                serde_json::to_string(&request.backbones).expect("BUG: strings serialise"),
                serde_json::to_string(&request.scene_packs).expect("BUG: strings serialise"),
            );
            match groups.last_mut() {
                Some((f, members)) if *f == filters => members.push(i),
                _ => groups.push((filters, vec![i])),
            }
        }

        // 2. One queue query per group, its jobs dealt out in queue order (first_episode, id);
        //    the query takes exactly as many jobs as the group wants, so none is left unleased.
        let mut dealt: Vec<(usize, ClaimedJob)> = Vec::new();
        for ((backbones, scene_packs), members) in &groups {
            let limit: u32 = members.iter().map(|&i| wants(&requests[i])).sum();
            let mut claimed: Vec<ClaimedJob> = sqlx::query_as(sql!("claim_jobs"))
                .bind(limit)
                .bind(backbones)
                .bind(now)
                .bind(scene_packs)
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
        type CellGrant = (
            CellId,
            CellDescription,
            Option<BackboneTable>,
            Option<RecordRequest>,
        );
        let mut cells: HashMap<i64, CellGrant> = HashMap::new();
        if !dealt.is_empty() {
            let pks: Vec<i64> = dealt.iter().map(|(_, j)| j.1).collect();
            let list = serde_json::to_string(&pks).expect("BUG: ids serialise");
            type CellRow = (i64, String, String, Option<String>, Option<String>);
            let rows: Vec<CellRow> = sqlx::query_as(sql!("cells_by_pk"))
                .bind(&list)
                .bind(DEFAULT_STRIDE)
                .fetch_all(&mut *tx)
                .await?;
            for (pk, id, description, table, record) in rows {
                let record = record
                    .map(|t| serde_json::from_str::<RecordRequest>(&t))
                    .transpose()
                    .map_err(|e| Error::Corrupt(format!("cell {id}'s record request: {e}")))?;
                let description: CellDescription = serde_json::from_str(&description)
                    .map_err(|e| Error::Corrupt(format!("cell {id} description: {e}")))?;
                let table = table
                    .map(|t| serde_json::from_str::<BackboneTable>(&t))
                    .transpose()
                    .map_err(|e| Error::Corrupt(format!("cell {id}'s backbone table: {e}")))?;
                cells.insert(pk, (CellId(id), description, table, record));
            }
        }

        // 4. The grants.
        let mut jobs: Vec<Vec<JobGrant>> = vec![Vec::new(); requests.len()];
        for (i, (job_id, cell_pk, first, count, done)) in dealt {
            let granted = full_mask(count) & !(done as u64);
            let (cell_id, cell, backbone, record) =
                cells.get(&cell_pk).cloned().ok_or_else(|| {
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
                record,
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

    /// Extends the worker's active leases named in `heartbeat` by the lease TTL from now.
    pub async fn heartbeat(&self, heartbeat: &Heartbeat) -> Result<HeartbeatAck> {
        named(&heartbeat.worker, "heartbeat")?;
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
        named(&release.worker, "release")?;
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

/// Rows per multi-row INSERT (at most 15 parameters each; SQLite allows 32766 per statement).
pub(super) const ROWS_PER_INSERT: usize = 500;

/// Cells (with their jobs) written per launch transaction: a few milliseconds of writing, the
/// longest a launch makes claims and reports wait.
pub(super) const CELLS_PER_LAUNCH_TX: usize = 64;

/// `claim_jobs.sql`: job id, cell pk, first episode, episode count, done mask.
type ClaimedJob = (i64, i64, u32, u32, i64);

/// `head` (a query file ending in `VALUES`) with `rows` copies of `group`, then `tail`.
pub(super) fn multi_row_sql(head: &str, group: &str, rows: usize, tail: &str) -> String {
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
pub(super) fn ms(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}
