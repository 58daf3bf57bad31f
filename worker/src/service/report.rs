//! Episode results as reports, and sending them until the orchestrator acknowledges them.

use std::time::Duration;

use base64::Engine as _;
use faultgrid_policy::episode::EpisodeResult;
use faultgrid_policy::record::{Recording, trace_bytes};
use faultgrid_schemas::EpisodeMetrics;
use faultgrid_schemas::messages::{
    EpisodeOutcome, EpisodeReport, JobGrant, Provenance, ReportBatch, ReportBatchAck,
};
use faultgrid_schemas::record::{MediaAck, MediaAddress, MediaKind, MediaRef, MediaUpload};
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
        media: Vec::new(),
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
        media: Vec::new(),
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

/// Uploads an episode's video and trace (each until acknowledged, a few tries) and returns what
/// its report should name: the pieces the orchestrator stored. A piece that cannot be uploaded is
/// left out; the episode's outcome is reported either way.
pub(super) async fn upload_recording(
    shared: &Shared,
    job: &JobGrant,
    rec: &Recording,
    stop: &watch::Receiver<bool>,
) -> Vec<MediaRef> {
    let trace = trace_bytes(&rec.trace);
    let pieces = [
        (MediaKind::Video, &rec.video, rec.frames, rec.stride),
        (MediaKind::Trace, &trace, 0, 0),
    ];
    let mut out = Vec::new();
    for (kind, bytes, frames, stride) in pieces {
        let sha256 = MediaAddress::of(bytes);
        let upload = MediaUpload {
            worker: shared.cfg.worker_id.clone(),
            lease_id: job.lease_id,
            kind,
            sha256: sha256.clone(),
            data: base64::engine::general_purpose::STANDARD.encode(bytes),
        };
        let mut tries = 0u32;
        loop {
            match shared.call::<_, MediaAck>("media", &upload).await {
                Ok(_) => {
                    out.push(MediaRef {
                        kind,
                        sha256,
                        bytes: bytes.len() as u64,
                        frames,
                        stride,
                    });
                    break;
                }
                Err(e) => {
                    tries += 1;
                    tracing::warn!(error = %e, tries, kind = kind.as_str(), "media upload failed");
                    if tries >= 5 || *stop.borrow() {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(200 * u64::from(tries))).await;
                }
            }
        }
    }
    out
}
