//! One env slot: claim a job, run its episodes one by one on a blocking thread, report each.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use faultgrid_env::LiberoEnv;
use faultgrid_policy::backbone::Backbone;
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::record::{RecordOptions, Recording, record_episode};
use faultgrid_policy::registry::{self, BackboneOptions};
use faultgrid_schemas::messages::{
    ClaimGrant, ClaimRequest, EpisodeOutcome, JobGrant, LeaseRelease, ReleaseAck,
};
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, TaskId};
use tokio::sync::watch;

use super::report::{infra_report, report_from, send_report, upload_recording};
use super::resolve::resolve_backbone;
use super::{ServiceConfig, Shared, Spent, sleep_or_stop};

/// What a slot keeps between episodes: one compiled env per task, and each backbone and
/// calibrator it has built (a `bc` or J-PARC checkpoint is read and hashed once, not once per
/// episode; the J-PARC teacher keeps its fault-free twin envs).
#[derive(Default)]
struct SlotCache {
    envs: HashMap<TaskId, LiberoEnv>,
    backbones: HashMap<(BackboneSpec, BackboneOptions), Arc<dyn Backbone>>,
    calibrators: HashMap<CalibratorSpec, Arc<dyn Calibrator>>,
}

pub(super) async fn slot_loop(shared: Arc<Shared>, slot: usize, stop: watch::Receiver<bool>) {
    let mut cache = SlotCache::default();
    let mut backoff = shared.cfg.idle_poll;
    loop {
        if *stop.borrow() {
            return;
        }
        let req = ClaimRequest {
            worker: shared.cfg.worker_id.clone(),
            max_jobs: 1,
            backbones: shared.cfg.backbones.clone(),
            scene_packs: shared.scene_packs.clone(),
        };
        let asked = Instant::now();
        let grant = match shared.call::<_, ClaimGrant>("claim", &req).await {
            Ok(g) => g,
            Err(e) => {
                tracing::debug!(slot, error = %e, "claim failed");
                sleep_or_stop(backoff, &stop).await;
                shared.spent(Spent::Orchestrator, asked);
                backoff = (backoff * 2).min(Duration::from_secs(2));
                continue;
            }
        };
        shared.spent(Spent::Orchestrator, asked);
        backoff = shared.cfg.idle_poll;
        if grant.jobs.is_empty() {
            let idle = Instant::now();
            sleep_or_stop(shared.cfg.idle_poll, &stop).await;
            shared.spent(Spent::Idle, idle);
            continue;
        }
        for job in grant.jobs {
            run_job(&shared, slot, job, &mut cache, &stop).await;
        }
    }
}

async fn run_job(
    shared: &Arc<Shared>,
    slot: usize,
    job: JobGrant,
    cache: &mut SlotCache,
    stop: &watch::Receiver<bool>,
) {
    shared
        .leases
        .lock()
        .expect("BUG: lock")
        .insert(job.lease_id);
    shared.stats.lock().expect("BUG: lock").jobs += 1;
    let task = job.cell.task;
    let mut done = 0;
    for &episode in &job.episodes {
        if *stop.borrow()
            || shared
                .lost
                .lock()
                .expect("BUG: lock")
                .contains(&job.lease_id)
        {
            break;
        }
        let started = Instant::now();
        let env = match cache.envs.remove(&task) {
            Some(env) => Ok(env),
            None => shared.pack.load_task(task).and_then(LiberoEnv::new),
        };
        let report = match env {
            Ok(env) => {
                let (env, result) = run_blocking(env, &job, episode, &shared.cfg, cache).await;
                if let Some(env) = env {
                    if cache.envs.len() >= 16 {
                        cache.envs.clear();
                    }
                    cache.envs.insert(task, env);
                }
                match result {
                    Ok((result, recording)) => {
                        let mut report = report_from(shared, &job, episode, Ok(result));
                        if let Some(rec) = recording {
                            report.media = upload_recording(shared, &job, &rec, stop).await;
                        }
                        report
                    }
                    Err(e) => report_from(shared, &job, episode, Err(e)),
                }
            }
            Err(e) => infra_report(shared, &job, episode, format!("loading {task}: {e}")),
        };
        shared.spent(Spent::Episode, started);
        let infra = matches!(report.outcome, EpisodeOutcome::InfraError { .. });
        let sending = Instant::now();
        let acked = send_report(shared, report, stop).await;
        shared.spent(Spent::Orchestrator, sending);
        if acked {
            done += 1;
            let mut stats = shared.stats.lock().expect("BUG: lock");
            stats.episodes += 1;
            stats.infra_errors += u64::from(infra);
        }
        tracing::debug!(slot, task = %task, episode, "episode reported");
    }
    let lost = shared.lost.lock().expect("BUG: lock").remove(&job.lease_id);
    if done < job.episodes.len() && !lost {
        let release = LeaseRelease {
            worker: shared.cfg.worker_id.clone(),
            leases: vec![job.lease_id],
        };
        let asked = Instant::now();
        match shared.call::<_, ReleaseAck>("release", &release).await {
            Ok(_) => shared.stats.lock().expect("BUG: lock").released += 1,
            Err(e) => {
                tracing::warn!(error = %e, "could not hand the job back; its lease will lapse")
            }
        }
        shared.spent(Spent::Orchestrator, asked);
    }
    shared
        .leases
        .lock()
        .expect("BUG: lock")
        .remove(&job.lease_id);
}

/// An episode's result, and its recording when the grant asked to keep it.
type Ran = (EpisodeResult, Option<Recording>);

/// Run one episode on a blocking thread; a panic in the episode becomes an infrastructure error
/// (and the env is dropped, since its state is unknown).
async fn run_blocking(
    mut env: LiberoEnv,
    job: &JobGrant,
    episode: u32,
    cfg: &ServiceConfig,
    cache: &mut SlotCache,
) -> (Option<LiberoEnv>, Result<Ran, String>) {
    let cell = job.cell.clone();
    let calibrator = cell.calibrator.clone();
    let cached_cal = cache.calibrators.get(&calibrator).cloned();
    let resolved = resolve_backbone(cfg, job);
    let cached = resolved
        .as_ref()
        .ok()
        .and_then(|key| cache.backbones.get(key).cloned());
    let chunk = cfg.chunk;
    let record = job.record;
    let (key, cal_key) = (resolved.clone().ok(), calibrator.clone());
    let handle = tokio::task::spawn_blocking(move || {
        let mut built = None;
        let mut built_cal = None;
        let result = (|| {
            let (spec, options) = resolved?;
            let cal = match cached_cal {
                Some(c) => c,
                None => {
                    let c: Arc<dyn Calibrator> = registry::calibrator(&calibrator)
                        .map_err(|e| e.to_string())?
                        .into();
                    built_cal = Some(c.clone());
                    c
                }
            };
            let backbone = match cached {
                Some(b) => b,
                None => {
                    let b: Arc<dyn Backbone> = registry::backbone(&spec, &options)
                        .map_err(|e| e.to_string())?
                        .into();
                    built = Some(b.clone());
                    b
                }
            };
            let spec = EpisodeSpec {
                init: episode as usize,
                fault: cell.fault,
                chunk: backbone.chunk().unwrap_or(chunk),
                record_trajectory: record.is_some_and(|r| r.policy.may_keep(episode)),
                stop_stalled: cell.stop_stalled,
            };
            let mut result = run_episode_with(&mut env, backbone.as_ref(), cal.as_ref(), &spec);
            let recording = match record {
                Some(r) if r.policy.keeps(episode, &result.outcome) => {
                    let opts = RecordOptions {
                        stride: r.stride,
                        twin: true,
                    };
                    match record_episode(
                        &mut env,
                        backbone.as_ref(),
                        cal.as_ref(),
                        &spec,
                        &result,
                        opts,
                    ) {
                        Ok(rec) => Some(rec),
                        Err(e) => {
                            tracing::warn!(episode, error = %e, "episode not recorded");
                            None
                        }
                    }
                }
                _ => None,
            };
            result.trajectory = None;
            Ok((result, recording))
        })();
        (env, built, built_cal, result)
    });
    match handle.await {
        Ok((env, built, built_cal, result)) => {
            if let (Some(key), Some(b)) = (key, built) {
                cache.backbones.insert(key, b);
            }
            if let Some(c) = built_cal {
                cache.calibrators.insert(cal_key, c);
            }
            (Some(env), result)
        }
        Err(e) => (None, Err(format!("episode panicked: {e}"))),
    }
}
