//! Episode results as reports, and sending them until the orchestrator acknowledges them.

use std::time::Duration;

use faultgrid_policy::episode::EpisodeResult;
use faultgrid_schemas::EpisodeMetrics;
use faultgrid_schemas::messages::{
    EpisodeOutcome, EpisodeReport, JobGrant, Provenance, ReportBatch, ReportBatchAck,
};
use tokio::sync::watch;

use super::Shared;

fn provenance(
    shared: &Shared,
    backbone: String,
    calibrator: String,
    calibrator_checkpoint: String,
) -> Provenance {
    Provenance {
        scene_pack: shared.pack.manifest().pack_hash.clone(),
        mujoco_version: faultgrid_env::mujoco_version(),
        backbone,
        calibrator,
        calibrator_checkpoint,
    }
}

pub(super) fn infra_report(
    shared: &Shared,
    job: &JobGrant,
    episode: u32,
    reason: String,
) -> EpisodeReport {
    EpisodeReport {
        lease_id: job.lease_id,
        cell_id: job.cell_id.clone(),
        episode,
        outcome: EpisodeOutcome::InfraError { reason },
        steps: 0,
        wall_time_s: 0.0,
        worker: shared.cfg.worker_id.clone(),
        provenance: provenance(
            shared,
            job.cell.backbone.clone(),
            job.cell.calibrator.to_string(),
            "none".into(),
        ),
        metrics: EpisodeMetrics::default(),
    }
}

pub(super) fn report_from(
    shared: &Shared,
    job: &JobGrant,
    episode: u32,
    result: Result<EpisodeResult, String>,
) -> EpisodeReport {
    let r = match result {
        Ok(r) => r,
        Err(reason) => return infra_report(shared, job, episode, reason),
    };
    let outcome = r.outcome.clone();
    let metrics = EpisodeMetrics {
        measurements: Some(r.metrics),
        task_hash: Some(r.task_hash),
        replans: Some(r.replans),
        policy_s: Some(r.policy_s),
        env_s: Some(r.env_s),
        max_steps: Some(r.max_steps),
        ended_stalled: r.ended_stalled,
        extensions: r.attachments,
    };
    EpisodeReport {
        lease_id: job.lease_id,
        cell_id: job.cell_id.clone(),
        episode,
        outcome,
        steps: r.steps,
        wall_time_s: r.wall_s,
        worker: shared.cfg.worker_id.clone(),
        provenance: provenance(
            shared,
            format!("{}@{}", r.backbone.name, r.backbone.version),
            r.calibrator,
            r.calibrator_checkpoint,
        ),
        metrics,
    }
}

/// Send one report until the orchestrator acknowledges it (or we are stopping and it stays
/// unreachable for a while). Returns whether it was acknowledged.
pub(super) async fn send_report(
    shared: &Shared,
    report: EpisodeReport,
    stop: &watch::Receiver<bool>,
) -> bool {
    let batch = ReportBatch {
        reports: vec![report],
    };
    let mut tries = 0u32;
    loop {
        match shared.call::<_, ReportBatchAck>("report", &batch).await {
            Ok(ack) => {
                tracing::debug!(acks = ?ack.acks, "report acknowledged");
                return true;
            }
            Err(e) => {
                tries += 1;
                tracing::warn!(error = %e, tries, "report not acknowledged; retrying");
                if *stop.borrow() && tries >= 10 {
                    return false;
                }
                tokio::time::sleep(Duration::from_millis(200 * u64::from(tries.min(10)))).await;
            }
        }
    }
}
