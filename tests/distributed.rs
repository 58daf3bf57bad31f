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
            media_dir: Some(dir.path().join("fg.media")),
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

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn failures_are_recorded_over_zenoh_as_the_same_video_a_local_replay_makes() {
    use faultgrid_policy::calibrator::NoCalibrator;
    use faultgrid_policy::episode::{EpisodeSpec, run_episode};
    use faultgrid_policy::record::{RecordOptions, record_episode, trace_from_bytes};
    use faultgrid_schemas::EpisodeOutcome;
    use faultgrid_schemas::record::MediaKind;

    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let (scheduler, id, status, _stats, dir) = sweep_over_zenoh(
        &pack,
        r#"
        name = "record-e2e"
        suites = ["libero_spatial"]
        tasks = [0]
        episodes = 2
        joints = [1]
        faults = [{ kind = "none" }, { kind = "lock" }]
        backbones = ["scripted"]
        record = "failures"
        record_stride = 25
        "#,
    )
    .await;
    assert_eq!(status.progress.infra_errors, 0);
    let filter = faultgrid_schemas::api::EpisodeQuery::default();
    let page = scheduler.views().episodes(id, &filter).await.unwrap();
    assert_eq!(page.episodes.len(), 4);
    let media = scheduler.media().unwrap();
    let mut failures = 0;
    for e in &page.episodes {
        let failed = e.outcome == EpisodeOutcome::TaskFailure;
        assert_eq!(
            !e.media.is_empty(),
            failed,
            "only failures are recorded: {e:?}"
        );
        if !failed {
            continue;
        }
        failures += 1;
        let kinds: Vec<MediaKind> = e.media.iter().map(|m| m.kind).collect();
        assert_eq!(kinds, [MediaKind::Trace, MediaKind::Video]);
        let video = &e.media[1];
        let bytes = std::fs::read(media.path(&video.sha256)).unwrap();
        assert_eq!(bytes.len() as u64, video.bytes);
        assert_eq!(
            faultgrid_schemas::record::MediaAddress::of(&bytes),
            video.sha256
        );
        let mp4 =
            mp4::Mp4Reader::read_header(std::io::Cursor::new(&bytes), bytes.len() as u64).unwrap();
        assert_eq!(mp4.tracks()[&1].sample_count(), video.frames);
        assert_eq!(video.stride, 25);
        assert_eq!(video.frames as usize, (e.steps as usize).div_ceil(25) + 1);

        let trace =
            trace_from_bytes(&std::fs::read(media.path(&e.media[0].sha256)).unwrap()).unwrap();
        assert_eq!(trace.len(), e.steps as usize);
        assert_eq!(trace.fault.to_string(), "lock:j1");
        assert_eq!(trace.init, e.episode);
        assert_eq!(
            trace.twin_outcome,
            Some(EpisodeOutcome::Success),
            "the healthy twin solves it"
        );

        // The same episode recorded here, in another env: the same bytes.
        let mut env = faultgrid_env::LiberoEnv::new(pack.load_task(trace.task).unwrap()).unwrap();
        let backbone = faultgrid_policy::registry::backbone(
            &faultgrid_schemas::BackboneSpec::Scripted,
            &Default::default(),
        )
        .unwrap();
        let spec = EpisodeSpec {
            init: e.episode as usize,
            fault: trace.fault,
            chunk: faultgrid_policy::ChunkConfig::STUDY,
            record_trajectory: true,
            stop_stalled: None,
        };
        let run = run_episode(&mut env, backbone.as_ref(), &spec);
        assert_eq!(run.steps, e.steps);
        let opts = RecordOptions {
            stride: 25,
            twin: true,
        };
        let local = record_episode(
            &mut env,
            backbone.as_ref(),
            &NoCalibrator,
            &spec,
            &run,
            opts,
        )
        .unwrap();
        assert_eq!(
            faultgrid_schemas::record::MediaAddress::of(&local.video),
            video.sha256
        );
        assert_eq!(local.trace, trace);
    }
    assert_eq!(failures, 2, "a locked shoulder fails both episodes");
    drop(dir);
}
