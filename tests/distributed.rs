//! A real sweep over real Zenoh: orchestrator (real SQLite file, scheduler, bus adapter acting
//! as router on a loopback port) and a worker service (real MuJoCo, real scene pack, scripted
//! backbone) in one process, talking only through Zenoh.

use std::sync::Arc;
use std::time::{Duration, Instant};

use faultgrid_bus::BusConfig;
use faultgrid_env::ScenePack;
use faultgrid_orchestrator::clock::SystemClock;
use faultgrid_orchestrator::scheduler::{Scheduler, SchedulerConfig};
use faultgrid_orchestrator::store::Store;
use faultgrid_schemas::api::Axis;
use faultgrid_schemas::sweep::SweepSpec;
use faultgrid_worker::service::{self, ServiceConfig};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Runs `spec` to completion: the orchestrator's scheduler and bus adapter, and one worker
/// service with one env slot, in this process, talking only through Zenoh on a loopback port.
/// Returns the scheduler (to read results back), the sweep id, its final status, the worker's
/// stats and the store's directory (kept until the caller is done reading).
async fn sweep_over_zenoh(
    pack: &ScenePack,
    spec: &str,
) -> (
    Scheduler,
    i64,
    faultgrid_schemas::api::SweepStatus,
    service::ServiceStats,
    tempfile::TempDir,
) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("fg.db")).await.unwrap();
    let scheduler = Scheduler::new(
        store,
        Arc::new(SystemClock),
        SchedulerConfig {
            scene_pack: pack.manifest().pack_hash.clone(),
            lease_ttl_ms: 20_000,
            ..SchedulerConfig::default()
        },
    );
    let launched = scheduler
        .launch(&SweepSpec::from_toml_str(spec).unwrap())
        .await
        .unwrap();

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let ns = format!("fgtest{}", std::process::id());
    let bus = BusConfig::router(&endpoint, &ns);
    let session = faultgrid_bus::open(&bus).await.unwrap();
    let (stop_orch, orch_stopped) = faultgrid_bus::stop_signal();
    let orch = tokio::spawn(faultgrid_orchestrator::bus::run(
        scheduler.clone(),
        session,
        bus.keys(),
        orch_stopped.wait(),
    ));

    let mut cfg = ServiceConfig::new("w-test".into(), vec!["scripted".into()]);
    cfg.envs = 1;
    cfg.idle_poll = Duration::from_millis(50);
    cfg.heartbeat = Duration::from_millis(500);
    let (stop_worker, worker_stopped) = faultgrid_bus::stop_signal();
    let worker = tokio::spawn(service::run(
        cfg,
        BusConfig::client(&endpoint, &ns),
        worker_stopped.wait(),
    ));

    let started = Instant::now();
    let status = loop {
        let s = scheduler.views().sweep_status(launched.id).await.unwrap();
        if s.progress.recorded == s.progress.episodes_total {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(240),
            "sweep stuck: {:?}",
            s.progress
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    stop_worker.send(true).unwrap();
    let stats = worker.await.unwrap().unwrap();
    stop_orch.send(true).unwrap();
    orch.await.unwrap().unwrap();
    (scheduler, launched.id, status, stats, dir)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_sweep_runs_to_completion_over_zenoh() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let (scheduler, id, status, stats, _dir) = sweep_over_zenoh(
        &pack,
        r#"
        name = "zenoh-e2e"
        suites = ["libero_spatial"]
        tasks = [0]
        episodes = 2
        joints = [1]
        faults = [{ kind = "none" }, { kind = "lock" }]
        backbones = ["scripted"]
        calibrators = ["none"]
        seed = 0
        "#,
    )
    .await;
    assert_eq!(status.progress.episodes_total, 4);
    assert_eq!(status.progress.infra_errors, 0);
    assert_eq!(stats.episodes, 4, "{stats:?}");
    // Physics, not bookkeeping: the healthy robot solves these inits, a locked shoulder cannot lift.
    let table = scheduler.views().results(id, &[Axis::Fault]).await.unwrap();
    let by_fault: std::collections::BTreeMap<String, (u64, u64)> = table
        .rows
        .iter()
        .map(|r| {
            (
                r.group["fault"].as_str().unwrap_or("?").to_owned(),
                (r.n, r.successes),
            )
        })
        .collect();
    assert_eq!(by_fault.get("none"), Some(&(2, 2)), "{by_fault:?}");
    assert_eq!(by_fault.get("lock"), Some(&(2, 0)), "{by_fault:?}");
    // Every episode row carries what produced it.
    let filter = faultgrid_schemas::api::EpisodeQuery::default();
    let episodes = scheduler.views().episodes(id, &filter).await.unwrap();
    assert_eq!(episodes.episodes.len(), 4);
    for e in &episodes.episodes {
        assert_eq!(e.provenance.scene_pack, pack.manifest().pack_hash);
        assert_eq!(e.provenance.mujoco_version, faultgrid_env::mujoco_version());
        assert!(
            e.provenance.backbone.starts_with("scripted@"),
            "{:?}",
            e.provenance
        );
        assert_eq!(e.worker, "w-test");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_stall_rule_ends_locked_episodes_early_and_the_orchestrator_records_them() {
    // The worker runs the cell's `stop_stalled` rule; a locked shoulder stalls the scripted
    // expert long before the budget, the healthy robot never for that long.
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let (scheduler, id, status, _stats, _dir) = sweep_over_zenoh(
        &pack,
        r#"
        name = "zenoh-stalls"
        suites = ["libero_spatial"]
        tasks = [0]
        episodes = 2
        joints = [1]
        faults = [{ kind = "none" }, { kind = "lock" }]
        backbones = ["scripted"]
        stop_stalled = "w60-r10mm"
        "#,
    )
    .await;
    assert_eq!(
        (status.progress.recorded, status.progress.infra_errors),
        (4, 0)
    );
    let rule: faultgrid_schemas::stall::StallRule = "w60-r10mm".parse().unwrap();
    let page = scheduler
        .views()
        .episodes(id, &faultgrid_schemas::api::EpisodeQuery::default())
        .await
        .unwrap();
    for e in &page.episodes {
        let first = e
            .metrics
            .measurements
            .as_ref()
            .unwrap()
            .stalled_at
            .clone()
            .unwrap();
        if e.fault == "none" {
            assert_eq!(
                e.outcome,
                faultgrid_schemas::EpisodeOutcome::Success,
                "{e:?}"
            );
            assert_eq!(e.metrics.ended_stalled, None);
        } else {
            assert_eq!(e.outcome, faultgrid_schemas::EpisodeOutcome::TaskFailure);
            assert_eq!(
                e.metrics.ended_stalled,
                Some(rule),
                "ended by the cell's rule"
            );
            assert!((60..220).contains(&e.steps), "{}", e.steps);
            assert_eq!(
                first.get(&rule),
                Some(&e.steps),
                "at the first step the rule held"
            );
        }
    }
}
