//! The paper's full grid, end to end through the scheduler, on a real SQLite file:
//!
//! 1. expand and persist 4 suites × 10 tasks × 50 episodes × {fault-free, 7 joints × (range 0.05,
//!    range 0.03, lock, friction 150/200/300)} × 2 backbones × 3 calibrators (CIK × friction
//!    skipped), in one `Scheduler::launch`;
//! 2. ingest a result for every episode through the worker path (`claim` then `report_batch`, one
//!    transaction per claim of 256 jobs);
//! 3. time the grouped results query over the full table;
//! 4. move every cell from the whole pack's address to its task's (what `serve` does once when a
//!    store made by a version before per-task addresses meets its pack), then relaunch the spec
//!    on the pack: every cell and episode must be reused. Measured against the launch of step 1.
//!
//! Baseline, measured in the same run: bare `INSERT`s of two integers into a table with no
//! index, in transactions of the same size, on the same kind of connection. The ratio says how
//! much the guarded ingestion costs over SQLite's floor.
//!
//! Run: `cargo bench -p faultgrid-orchestrator --bench grid`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use faultgrid_orchestrator::clock::SystemClock;
use faultgrid_orchestrator::{Scheduler, SchedulerConfig, Store};
use faultgrid_schemas::api::Axis;
use faultgrid_schemas::messages::{ClaimRequest, EpisodeOutcome, EpisodeReport, Provenance};
use faultgrid_schemas::sweep::SweepSpec;

const PAPER: &str = r#"
name = "paper-full-grid"
suites = ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
tasks = "all"
episodes = 50
joints = [0, 1, 2, 3, 4, 5, 6]
faults = [{ kind = "none" }, { kind = "range", ratio = [0.05, 0.03] }, { kind = "lock" },
          { kind = "friction", scale = [150, 200, 300] }]
backbones = ["openvla-oft", "pi05"]
calibrators = ["none", "cik", "jparc"]
"#;

const JOBS_PER_CLAIM: u32 = 256;

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

fn verdict(ok: bool) -> &'static str {
    if ok { "meets goal" } else { "MISSES goal" }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let dir = tempfile::tempdir().expect("a temp dir");
    let store = Store::open(&dir.path().join("bench.db"))
        .await
        .expect("open the store");
    // Addressed as before per-task addresses: every cell under the whole pack's hash.
    let config = SchedulerConfig {
        lease_ttl_ms: 3_600_000,
        scene_pack: "bench-pack".into(),
        ..SchedulerConfig::default()
    };
    let s = Scheduler::new(store.clone(), Arc::new(SystemClock), config.clone());
    let spec = SweepSpec::from_toml_str(PAPER).expect("the paper spec is valid");

    // 1. Expansion + persistence.
    let t = Instant::now();
    let launched = s.launch(&spec).await.expect("launch");
    let launch = t.elapsed();
    println!(
        "grid: {} cells ({} skipped), {} jobs, {} episodes",
        launched.cells, launched.skipped_cells, launched.jobs, launched.episodes
    );
    println!(
        "expand + persist: {:.3} s  (goal < 5 s: {})",
        secs(launch),
        verdict(secs(launch) < 5.0)
    );

    // 2. Ingestion through claim + report_batch.
    let provenance = Provenance {
        scene_pack: "bench-pack".into(),
        mujoco_version: "3.3.0".into(),
        backbone: String::new(),
        calibrator: String::new(),
        calibrator_checkpoint: "default".into(),
    };
    let metrics: faultgrid_schemas::EpisodeMetrics =
        serde_json::from_str(r#"{"final_ee_error_m": 0.0123, "replans": 18}"#)
            .expect("BUG: literal JSON");
    let (mut n, mut batches) = (0u64, 0u64);
    let mut report_time = Duration::ZERO;
    let t = Instant::now();
    loop {
        let claim = ClaimRequest {
            worker: "bench".into(),
            max_jobs: JOBS_PER_CLAIM,
            backbones: vec![],
            scene_packs: vec![],
        };
        let grant = s.claim(&claim).await.expect("claim");
        if grant.jobs.is_empty() {
            break;
        }
        let mut reports = Vec::with_capacity(grant.jobs.len() * 10);
        for g in &grant.jobs {
            let provenance = Provenance {
                backbone: g.cell.backbone.clone(),
                calibrator: g.cell.calibrator.to_string(),
                ..provenance.clone()
            };
            for &e in &g.episodes {
                let fails = (e + g.job_id as u32).is_multiple_of(3);
                reports.push(EpisodeReport {
                    lease_id: g.lease_id,
                    cell_id: g.cell_id.clone(),
                    episode: e,
                    outcome: if fails {
                        EpisodeOutcome::TaskFailure
                    } else {
                        EpisodeOutcome::Success
                    },
                    // A failure runs to the suite's budget: the store refuses anything else.
                    steps: if fails {
                        g.cell.task.suite.max_steps()
                    } else {
                        200
                    },
                    wall_time_s: 3.5,
                    worker: "bench".into(),
                    provenance: provenance.clone(),
                    metrics: metrics.clone(),
                    media: Vec::new(),
                });
            }
        }
        let r = Instant::now();
        let acks = s.report_batch(&reports).await.expect("report");
        report_time += r.elapsed();
        n += acks.len() as u64;
        batches += 1;
    }
    let ingest = t.elapsed();
    let rate = n as f64 / secs(ingest);
    println!(
        "ingest: {n} results in {batches} claim+report transactions, {:.2} s: {:.0} results/s  (goal >= 20000/s: {})",
        secs(ingest),
        rate,
        verdict(rate >= 20_000.0)
    );
    println!(
        "  of which report_batch alone: {:.2} s, {:.0} results/s",
        secs(report_time),
        n as f64 / secs(report_time)
    );
    let status = s.views().sweep_status(launched.id).await.expect("status");
    assert_eq!(
        status.progress.recorded, launched.episodes,
        "every episode recorded once"
    );

    // 3. Grouped results over the full table.
    let axes = [
        Axis::Suite,
        Axis::Fault,
        Axis::Level,
        Axis::Joint,
        Axis::Backbone,
        Axis::Calibrator,
    ];
    let mut times = Vec::new();
    let mut rows = 0;
    for _ in 0..7 {
        let t = Instant::now();
        rows = s
            .views()
            .results(launched.id, &axes)
            .await
            .expect("results")
            .rows
            .len();
        times.push(t.elapsed());
    }
    times.sort();
    let median = times[times.len() / 2];
    println!(
        "grouped query (suite,fault,level,joint,backbone,calibrator -> {rows} rows): median {:.1} ms of 7, max {:.1} ms  (goal < 100 ms: {})",
        secs(median) * 1e3,
        secs(times[times.len() - 1]) * 1e3,
        verdict(secs(median) < 0.1)
    );
    let t = Instant::now();
    let by_fault = s
        .views()
        .results(launched.id, &[Axis::Fault, Axis::Joint])
        .await
        .expect("results")
        .rows
        .len();
    println!(
        "grouped query (fault,joint -> {by_fault} rows): {:.1} ms",
        secs(t.elapsed()) * 1e3
    );
    let t = Instant::now();
    let paired = s
        .views()
        .results_with(launched.id, &[Axis::Fault, Axis::Joint], true)
        .await
        .expect("results")
        .rows
        .iter()
        .filter(|r| r.versus_fault_free.is_some())
        .count();
    println!(
        "grouped query with paired differences to fault-free (fault,joint -> {paired} paired rows): {:.1} ms",
        secs(t.elapsed()) * 1e3
    );
    let t = Instant::now();
    s.views().sweep_status(launched.id).await.expect("status");
    println!(
        "sweep status (progress counts): {:.1} ms",
        secs(t.elapsed()) * 1e3
    );

    // 4. Re-addressing, then a relaunch on the pack.
    let pack = dir.path().join("pack");
    std::fs::create_dir_all(&pack).expect("pack dir");
    let tasks: serde_json::Map<String, serde_json::Value> = spec
        .task_ids()
        .into_iter()
        .map(|t| {
            let entry = serde_json::json!({ "hash": format!("task-{t}"), "language": "" });
            (t.to_string(), entry)
        })
        .collect();
    let manifest = serde_json::json!({
        "format": faultgrid_schemas::pack::FORMAT,
        "exporter_version": faultgrid_schemas::pack::EXPORTER_VERSION,
        "versions": {},
        "tasks": tasks,
        "pack_hash": "bench-pack",
    });
    std::fs::write(pack.join("manifest.json"), manifest.to_string()).expect("manifest");
    let manifest = faultgrid_schemas::PackManifest::from_json(&manifest.to_string())
        .expect("BUG: a valid manifest");
    let on_pack = Scheduler::new(
        store,
        Arc::new(SystemClock),
        SchedulerConfig {
            pack: Some(pack),
            ..config
        },
    );
    let t = Instant::now();
    let moved = on_pack
        .readdress_cells(&manifest)
        .await
        .expect("readdress")
        .expect("first run");
    let readdress = t.elapsed();
    assert_eq!(moved.cells, launched.cells, "every cell moved");
    println!(
        "re-address {} cells to their tasks' hashes: {:.3} s ({:.1} µs a cell; {:.2}x the launch of step 1)",
        moved.cells,
        secs(readdress),
        secs(readdress) * 1e6 / moved.cells as f64,
        secs(readdress) / secs(launch)
    );
    let t = Instant::now();
    let again = on_pack.launch(&spec).await.expect("relaunch");
    println!(
        "relaunch on the pack: {} cells reused, {} new, {} episodes reused, {:.3} s",
        again.reused_cells,
        again.new_cells,
        again.episodes_reused,
        secs(t.elapsed())
    );
    assert_eq!(
        (again.new_cells, again.episodes_reused),
        (0, launched.episodes),
        "the re-addressed cells and their episodes are reused"
    );

    // Baseline: SQLite's floor for the same number of rows and transactions.
    let base = Store::open(&dir.path().join("baseline.db"))
        .await
        .expect("open baseline");
    sqlx::query("CREATE TABLE baseline (a INTEGER, b INTEGER)")
        .execute(&base_pool(&base))
        .await
        .expect("create");
    let per_tx = n / batches.max(1);
    let t = Instant::now();
    let mut written = 0u64;
    while written < n {
        let mut tx = base_pool(&base).begin().await.expect("begin");
        for i in 0..per_tx.min(n - written) {
            sqlx::query("INSERT INTO baseline (a, b) VALUES (?1, ?2)")
                .bind(i as i64)
                .bind(written as i64)
                .execute(&mut *tx)
                .await
                .expect("insert");
        }
        tx.commit().await.expect("commit");
        written += per_tx.min(n - written);
    }
    let floor = n as f64 / secs(t.elapsed());
    println!(
        "baseline: bare 2-integer INSERTs, {per_tx} per transaction: {floor:.0} rows/s; ingestion runs at {:.2}x of it",
        rate / floor
    );
}

/// The store's writer pool (the bench reaches in for the baseline table only).
fn base_pool(store: &Store) -> sqlx::SqlitePool {
    store.writer_pool().clone()
}
