//! Shared helpers for the integration tests (included with `#[path]`, not a test of its own).
#![allow(dead_code)]

use std::sync::Arc;

use faultgrid_orchestrator::clock::ManualClock;
use faultgrid_orchestrator::{Scheduler, SchedulerConfig, Store};
use faultgrid_schemas::messages::{
    ClaimRequest, EpisodeOutcome, EpisodeReport, JobGrant, Provenance,
};
use faultgrid_schemas::sweep::SweepSpec;

pub const TTL_MS: u64 = 10_000;

/// The longest retry backoff of [`scheduler`]'s default configuration.
pub const RETRY_MAX_MS: i64 = 300_000;

/// A scheduler on a fresh SQLite file, with a manual clock.
pub async fn scheduler(dir: &tempfile::TempDir) -> (Scheduler, Arc<ManualClock>) {
    scheduler_with(
        dir,
        SchedulerConfig {
            lease_ttl_ms: TTL_MS,
            max_attempts: 3,
            ..SchedulerConfig::default()
        },
    )
    .await
}

pub async fn scheduler_with(
    dir: &tempfile::TempDir,
    config: SchedulerConfig,
) -> (Scheduler, Arc<ManualClock>) {
    let store = Store::open(&dir.path().join("faultgrid.db")).await.unwrap();
    let clock = Arc::new(ManualClock::at(1_000_000));
    (Scheduler::new(store, clock.clone(), config), clock)
}

pub fn spec(toml: &str) -> SweepSpec {
    SweepSpec::from_toml_str(toml).unwrap()
}

/// Two tasks of one suite, 4 episodes in shards of 2, fault-free + lock on j1, one backbone.
pub const SMALL: &str = r#"
name = "small"
suites = ["libero_goal"]
tasks = [0, 1]
episodes = 4
shard_size = 2
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
"#;

pub fn claim(worker: &str, max_jobs: u32) -> ClaimRequest {
    ClaimRequest {
        worker: worker.into(),
        max_jobs,
        backbones: vec![],
        scene_packs: vec![],
    }
}

/// A report for `episode` of `grant` by `worker`.
pub fn report(
    grant: &JobGrant,
    worker: &str,
    episode: u32,
    outcome: EpisodeOutcome,
) -> EpisodeReport {
    EpisodeReport {
        lease_id: grant.lease_id,
        cell_id: grant.cell_id.clone(),
        episode,
        // A failure runs to the suite's budget; the store refuses anything else.
        steps: match outcome {
            EpisodeOutcome::TaskFailure => grant.cell.task.suite.max_steps(),
            _ => 100 + episode,
        },
        outcome,
        wall_time_s: 1.5,
        worker: worker.into(),
        provenance: Provenance {
            scene_pack: grant.cell.scene_pack.clone(),
            mujoco_version: "3.3.0".into(),
            backbone: grant.cell.backbone.clone(),
            calibrator: grant.cell.calibrator.to_string(),
            calibrator_checkpoint: grant.cell.calibrator_checkpoint.clone(),
        },
        metrics: serde_json::from_str(r#"{"final_ee_error_m": 0.01}"#).unwrap(),
        media: Vec::new(),
    }
}

/// The deterministic outcome the tests' fake policy gets: success on even episodes.
pub fn outcome_of(episode: u32) -> EpisodeOutcome {
    if episode.is_multiple_of(2) {
        EpisodeOutcome::Success
    } else {
        EpisodeOutcome::TaskFailure
    }
}

/// Claims and reports until nothing is left; returns the number of episodes reported.
pub async fn run_to_completion(s: &Scheduler, worker: &str) -> u64 {
    let mut n = 0;
    loop {
        let grant = s.claim(&claim(worker, 8)).await.unwrap();
        if grant.jobs.is_empty() {
            return n;
        }
        let reports: Vec<_> = grant
            .jobs
            .iter()
            .flat_map(|g| {
                g.episodes
                    .iter()
                    .map(move |&e| report(g, worker, e, outcome_of(e)))
            })
            .collect();
        n += reports.len() as u64;
        s.report_batch(&reports).await.unwrap();
    }
}

/// Writes a scene pack manifest into `dir` (the orchestrator reads nothing else of a pack) with
/// `tasks` as (`<suite>/<index>`, hash) and the whole pack's hash `pack_hash`.
pub fn write_manifest(
    dir: &std::path::Path,
    tasks: &[(&str, &str)],
    pack_hash: &str,
) -> faultgrid_schemas::PackManifest {
    use faultgrid_schemas::pack::{EXPORTER_VERSION, FORMAT, ManifestTask};
    let manifest = faultgrid_schemas::PackManifest {
        format: FORMAT.into(),
        exporter_version: EXPORTER_VERSION.into(),
        versions: Default::default(),
        tasks: tasks
            .iter()
            .map(|(task, hash)| {
                let entry = ManifestTask {
                    hash: (*hash).into(),
                    language: format!("do {task}"),
                };
                ((*task).to_owned(), entry)
            })
            .collect(),
        pack_hash: pack_hash.into(),
    };
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    manifest
}
