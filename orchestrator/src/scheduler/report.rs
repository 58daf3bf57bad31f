//! The report path: [`Scheduler::report_batch`] and its phases, one transaction per batch.

use std::collections::hash_map::Entry;
use std::collections::{HashMap, HashSet};

use faultgrid_schemas::messages::{
    AckStatus, CellDescription, CellId, EpisodeOutcome, EpisodeReport, ReportAck,
};
use sqlx::{Sqlite, Transaction};

use super::checks::{Rejection, check_report};
use super::{ROWS_PER_INSERT, Scheduler, SchedulerConfig, ms, multi_row_sql, sql};
use crate::error::Result;
use crate::grid::full_mask;

impl Scheduler {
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
        for r in reports {
            super::named(&r.worker, "report")?;
        }
        let now = self.now_ms();
        let mut tx = self.store.writer.begin().await?;
        let mut batch = ReportBatchState::new(reports, now);
        let (outcomes, errors) = batch.check_leases(&mut tx).await?;
        for (r, why) in reports.iter().zip(&batch.rejections) {
            if let Some((kind, reason)) = why {
                self.rejections.count(*kind);
                tracing::warn!(
                    worker = %r.worker, lease = r.lease_id, episode = r.episode,
                    kind = kind.label(), reason = %reason, "report rejected, nothing recorded"
                );
            }
        }
        batch.record_outcomes(&mut tx, &outcomes).await?;
        batch.log_infra_errors(&mut tx, &errors).await?;
        batch
            .update_backbone_health(&mut tx, self.config.pause_after_failures)
            .await?;
        let acks = batch.acks();
        batch.add_job_and_cell_counters(&mut tx).await?;
        batch.end_reported_leases(&mut tx, &self.config).await?;
        batch.add_worker_counters(&mut tx).await?;
        super::stopping::look_at(&mut tx, &batch.cells_with_new_outcomes()).await?;
        tx.commit().await?;
        Ok(acks)
    }
}

/// What a lease's report is checked against, loaded once per lease per batch.
pub(super) struct LeaseCtx {
    pub(super) job_id: i64,
    pub(super) worker: String,
    pub(super) granted: u64,
    pub(super) cell_pk: i64,
    pub(super) first_episode: u32,
    pub(super) cell_id: CellId,
    /// The cell's backbone, whose run of infrastructure errors the report extends or ends.
    pub(super) backbone: String,
    /// The cell as handed to workers: what a report's provenance must match.
    pub(super) cell: CellDescription,
    /// Episodes of this batch that count as reported for the lease.
    pub(super) reported: u64,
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
    /// Why each rejected report was rejected, by report index.
    rejections: Vec<Option<(Rejection, String)>>,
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
            rejections: vec![None; reports.len()],
            jobs: HashMap::new(),
            workers: HashMap::new(),
        }
    }

    /// The cells this batch recorded episodes of: what adaptive stopping looks at again.
    fn cells_with_new_outcomes(&self) -> Vec<i64> {
        let mut cells: Vec<i64> = self
            .jobs
            .values()
            .filter(|d| d.done != 0)
            .map(|d| d.cell_pk)
            .collect();
        cells.sort_unstable();
        cells.dedup();
        cells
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
            let why = match self.leases.get(&r.lease_id).expect("BUG: inserted above") {
                None => Some((
                    Rejection::Lease,
                    format!("unknown lease {}: claim a job first", r.lease_id),
                )),
                Some(ctx) => check_report(ctx, r),
            };
            if let Some((kind, reason)) = why {
                self.acks[i] = Some(AckStatus::Rejected {
                    reason: reason.clone(),
                });
                self.rejections[i] = Some((kind, reason));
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
        let mut recorded_media: Vec<(usize, i64)> = Vec::new();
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
                if !r.media.is_empty() {
                    recorded_media.push((i, ctx.cell_pk));
                }
                AckStatus::Recorded
            } else {
                AckStatus::Duplicate
            });
            ctx.reported |= bit;
        }
        for (i, cell_pk) in recorded_media {
            let r = &reports[i];
            for m in &r.media {
                let linked = sqlx::query(sql!("insert_episode_media"))
                    .bind(cell_pk)
                    .bind(r.episode)
                    .bind(m.kind.as_str())
                    .bind(m.sha256.as_str())
                    .bind(m.frames)
                    .bind(m.stride)
                    .execute(&mut **tx)
                    .await?
                    .rows_affected();
                if linked == 0 {
                    tracing::warn!(
                        cell = %r.cell_id, episode = r.episode, kind = m.kind.as_str(),
                        sha256 = %m.sha256,
                        "a report names media that were never uploaded; the episode is recorded \
                         without them"
                    );
                }
            }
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

/// `lease_context.sql`: job, worker, granted mask, state, cell pk, first episode, count, cell id,
/// backbone, cell description (JSON).
type LeaseRow = (
    i64,
    String,
    i64,
    String,
    i64,
    u32,
    u32,
    String,
    String,
    String,
);

async fn load_lease(tx: &mut Transaction<'_, Sqlite>, lease_id: i64) -> Result<Option<LeaseCtx>> {
    let row: Option<LeaseRow> = sqlx::query_as(sql!("lease_context"))
        .bind(lease_id)
        .fetch_optional(&mut **tx)
        .await?;
    Ok(row.map(
        |(
            job_id,
            worker,
            granted,
            _state,
            cell_pk,
            first_episode,
            _count,
            cell_id,
            backbone,
            desc,
        )| {
            LeaseCtx {
                job_id,
                worker,
                granted: granted as u64,
                cell_pk,
                first_episode,
                cell_id: CellId(cell_id),
                backbone,
                cell: serde_json::from_str(&desc).expect("BUG: cells store their description"),
                reported: 0,
            }
        },
    ))
}
