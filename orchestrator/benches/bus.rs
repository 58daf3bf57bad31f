//! Scheduling overhead over real Zenoh: many simulated workers on loopback claim trivial jobs
//! and report every episode, against the real scheduler on a real SQLite file.
//!
//! Prints claims/s, episode reports acknowledged/s and claim/report latency percentiles, next
//! to the goals (p99 claim latency < 10 ms with 64 workers, ≥ 5,000 reports/s); the same paced
//! load over mutual TLS with the orchestrator's access control, as a ratio to plain TCP; and
//! claim latency while a large grid is launched beside the load (goal: no claim waits > 100 ms).
//! Run: `cargo bench -p faultgrid-orchestrator --bench bus`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use faultgrid_bus::certs::{CertsRequest, generate};
use faultgrid_bus::{AccessControl, BusConfig, Security, Tls, call};
use faultgrid_orchestrator::bus::MAX_BATCH;
use faultgrid_orchestrator::clock::SystemClock;
use faultgrid_orchestrator::scheduler::{Scheduler, SchedulerConfig};
use faultgrid_orchestrator::store::Store;
use faultgrid_schemas::messages::{
    ClaimGrant, ClaimRequest, EpisodeOutcome, EpisodeReport, Provenance, ReportBatch,
    ReportBatchAck,
};
use faultgrid_schemas::sweep::SweepSpec;

const WORKERS: usize = 64;

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

struct Phase {
    wall: f64,
    jobs: u64,
    reports: u64,
    claims: Vec<f64>,
    report_lat: Vec<f64>,
    /// Latencies (ms) of the claims that were in flight while the side launch ran, and how long
    /// it took (s).
    during_launch: Option<(Vec<f64>, f64)>,
}

/// How a phase runs besides its batching and pace.
#[derive(Default)]
struct Setup {
    /// Mutual TLS with the certificates in this directory (`faultgrid certs`), and the
    /// orchestrator's access control.
    tls: Option<PathBuf>,
    /// One second in, launch this (another backbone's, so the workers never claim it) beside
    /// the load.
    side_launch: Option<&'static str>,
}

/// A grid of 8,440 cells and 422,000 episodes for another backbone: most of the default launch
/// limit.
const SIDE_LAUNCH: &str = r#"
name = "side-launch"
suites = ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
tasks = "all"
episodes = 50
shard_size = 10
joints = [0, 1, 2, 3, 4, 5, 6]
faults = [{ kind = "none" }, { kind = "friction", scale = [110, 120, 130, 140, 150, 160, 170, 180, 190, 200,
          210, 220, 230, 240, 250, 260, 270, 280, 290, 300, 310, 320, 330, 340, 350, 360, 370, 380, 390, 400] }]
backbones = ["elsewhere"]
calibrators = ["none"]
seed = 0
"#;

fn tls(dir: &Path, holder: &str, mutual: bool) -> Security {
    Security {
        tls: Some(Tls {
            ca: dir.join("ca.pem"),
            cert: Some(dir.join(format!("{holder}.pem"))),
            key: Some(dir.join(format!("{holder}.key"))),
            mutual,
        }),
        ..Security::default()
    }
}

/// One run of the whole grid on a fresh store, the orchestrator coalescing at most `max_batch`
/// requests per scheduler call. Without `pace` every worker claims again as soon as its report
/// is acknowledged (saturation); with it, each worker starts one claim-and-report cycle per
/// `pace`, staggered, so the orchestrator sees a steady offered load.
async fn phase(max_batch: usize, pace: Option<Duration>, setup: &Setup) -> Phase {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&dir.path().join("bus.db")).await.unwrap();
    let scheduler = Scheduler::new(store, Arc::new(SystemClock), SchedulerConfig::default());
    let spec = SweepSpec::from_toml_str(
        r#"
        name = "bus-bench"
        suites = ["libero_spatial"]
        tasks = "all"
        episodes = 50
        shard_size = 10
        joints = [0, 1, 2, 3, 4, 5, 6]
        faults = [{ kind = "none" }, { kind = "lock" }, { kind = "range", ratio = [0.05, 0.03] },
                  { kind = "friction", scale = [150, 200, 300] }]
        backbones = ["scripted"]
        calibrators = ["none"]
        seed = 0
        "#,
    )
    .unwrap();
    let launched = scheduler.launch(&spec).await.unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let proto = if setup.tls.is_some() { "tls" } else { "tcp" };
    let endpoint = format!("{proto}/127.0.0.1:{port}");
    let mut bus = BusConfig::router(&endpoint, "fgbench");
    let mut client = BusConfig::client(&endpoint, "fgbench");
    if let Some(dir) = &setup.tls {
        bus.security = Security {
            acl: Some(AccessControl::Orchestrator {
                namespace: "fgbench".into(),
            }),
            ..tls(dir, "orchestrator", true)
        };
        client.security = tls(dir, "worker-1", false);
    }
    let session = faultgrid_bus::open(&bus).await.unwrap();
    let (stop_tx, stop) = faultgrid_bus::stop_signal();
    let orch = tokio::spawn(faultgrid_orchestrator::bus::run_batched(
        scheduler.clone(),
        session,
        bus.keys(),
        max_batch,
        stop.wait(),
    ));

    let mut sessions = Vec::new();
    for _ in 0..WORKERS {
        sessions.push(faultgrid_bus::open(&client).await.unwrap());
    }
    // Let every client finish connecting and the router learn the queryables.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let keys = bus.keys();
    let started = Instant::now();
    let side = setup.side_launch.map(|toml| {
        let (scheduler, spec) = (scheduler.clone(), SweepSpec::from_toml_str(toml).unwrap());
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let from = started.elapsed().as_secs_f64();
            scheduler.launch(&spec).await.unwrap();
            (from, started.elapsed().as_secs_f64())
        })
    });
    let mut tasks = tokio::task::JoinSet::new();
    for (w, s) in sessions.into_iter().enumerate() {
        let keys = keys.clone();
        tasks.spawn(async move {
            let worker = format!("sim-{w}");
            // (start in s since `started`, latency in ms) per claim.
            let (mut claim_ms, mut report_ms, mut reports) = (Vec::new(), Vec::new(), 0u64);
            let mut tick = tokio::time::Instant::now();
            if let Some(pace) = pace {
                tick += pace * w as u32 / WORKERS as u32;
            }
            loop {
                if let Some(pace) = pace {
                    tokio::time::sleep_until(tick).await;
                    tick += pace;
                }
                let t = Instant::now();
                let req = ClaimRequest {
                    worker: worker.clone(),
                    max_jobs: 1,
                    backbones: vec!["scripted".into()],
                    scene_packs: vec![],
                };
                let grant: ClaimGrant = call(&s, &keys.rpc("claim"), &req, Duration::from_secs(10))
                    .await
                    .unwrap();
                claim_ms.push((
                    t.duration_since(started).as_secs_f64(),
                    t.elapsed().as_secs_f64() * 1e3,
                ));
                let Some(job) = grant.jobs.into_iter().next() else {
                    break;
                };
                let batch = ReportBatch {
                    reports: job
                        .episodes
                        .iter()
                        .map(|&e| EpisodeReport {
                            lease_id: job.lease_id,
                            cell_id: job.cell_id.clone(),
                            episode: e,
                            outcome: EpisodeOutcome::Success,
                            steps: 1,
                            wall_time_s: 0.001,
                            worker: worker.clone(),
                            // What the cell says: the store refuses any other provenance.
                            provenance: Provenance {
                                scene_pack: job.cell.scene_pack.clone(),
                                backbone: job.cell.backbone.clone(),
                                calibrator: job.cell.calibrator.to_string(),
                                ..Provenance::default()
                            },
                            metrics: Default::default(),
                            media: Vec::new(),
                        })
                        .collect(),
                };
                let t = Instant::now();
                let ack: ReportBatchAck =
                    call(&s, &keys.rpc("report"), &batch, Duration::from_secs(10))
                        .await
                        .unwrap();
                report_ms.push(t.elapsed().as_secs_f64() * 1e3);
                reports += ack.acks.len() as u64;
            }
            (claim_ms, report_ms, reports)
        });
    }
    let (mut timed, mut report_lat, mut reports) = (Vec::new(), Vec::new(), 0);
    while let Some(r) = tasks.join_next().await {
        let (c, rl, n) = r.unwrap();
        timed.extend(c);
        report_lat.extend(rl);
        reports += n;
    }
    let wall = started.elapsed().as_secs_f64();
    let during_launch = match side {
        None => None,
        Some(side) => {
            let (from, to) = side.await.unwrap();
            if to > wall {
                println!(
                    "  (the side launch outlasted the load by {:.2} s: claims cover only part of it)",
                    to - wall
                );
            }
            let during = timed
                .iter()
                .filter(|(at, ms)| at + ms / 1e3 >= from && *at <= to)
                .map(|(_, ms)| *ms)
                .collect();
            Some((during, to - from))
        }
    };
    let claims = timed.into_iter().map(|(_, ms)| ms).collect();
    let _ = stop_tx.send(true);
    let _ = orch.await;
    let status = scheduler.views().sweep_status(launched.id).await.unwrap();
    assert_eq!(
        status.progress.recorded, status.progress.episodes_total,
        "every episode recorded once"
    );
    assert_eq!(
        reports, status.progress.episodes_total,
        "no report acked twice"
    );
    scheduler.store().close().await;
    Phase {
        wall,
        jobs: launched.jobs,
        reports,
        claims,
        report_lat,
        during_launch,
    }
}

fn print(label: &str, p: &mut Phase) {
    println!(
        "{label}: {} jobs, {} episodes, {:.2} s; claims {:.0}/s, p50 {:.2} ms, p99 {:.2} ms; \
         reports acked {:.0}/s, report p50 {:.2} ms, p99 {:.2} ms",
        p.jobs,
        p.reports,
        p.wall,
        p.claims.len() as f64 / p.wall,
        pct(&mut p.claims, 0.5),
        pct(&mut p.claims, 0.99),
        p.reports as f64 / p.wall,
        pct(&mut p.report_lat, 0.5),
        pct(&mut p.report_lat, 0.99),
    );
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    println!(
        "{WORKERS} simulated workers over loopback Zenoh, one job (10 episodes) per claim, \
         one report batch per job; goals: p99 claim < 10 ms, >= 5000 reports/s"
    );
    let plain = Setup::default();
    let mut base = phase(1, None, &plain).await;
    print(
        "saturated, one request per transaction (baseline)",
        &mut base,
    );
    let mut coalesced = phase(MAX_BATCH, None, &plain).await;
    print(
        "saturated, coalesced (the orchestrator's setting)",
        &mut coalesced,
    );
    let rate = |p: &Phase| p.reports as f64 / p.wall;
    println!(
        "coalesced / baseline: reports/s {:.2}x, p99 claim latency {:.2}x",
        rate(&coalesced) / rate(&base),
        pct(&mut coalesced.claims, 0.99) / pct(&mut base.claims, 0.99),
    );
    let pace = Duration::from_millis(100);
    let offered = format!(
        "each worker one job per {} ms ({} claims/s and {} episode reports/s offered)",
        pace.as_millis(),
        WORKERS as u128 * 1000 / pace.as_millis(),
        WORKERS as u128 * 10_000 / pace.as_millis()
    );
    let mut paced = phase(MAX_BATCH, Some(pace), &plain).await;
    print(
        &format!("paced, coalesced, plain TCP: {offered}"),
        &mut paced,
    );

    let certs = tempfile::tempdir().unwrap();
    generate(&CertsRequest {
        out: certs.path().to_owned(),
        workers: 1,
        hosts: vec!["127.0.0.1".into()],
        passwords: false,
    })
    .unwrap();
    let secure = Setup {
        tls: Some(certs.path().to_owned()),
        ..Setup::default()
    };
    let mut over_tls = phase(MAX_BATCH, Some(pace), &secure).await;
    print(
        "paced, coalesced, mutual TLS + access control",
        &mut over_tls,
    );
    let (saturated_plain, saturated_tls) = (
        phase(MAX_BATCH, None, &plain).await,
        phase(MAX_BATCH, None, &secure).await,
    );
    println!(
        "mutual TLS / plain TCP: paced p50 claim {:.2}x, p99 claim {:.2}x; saturated reports/s {:.2}x",
        pct(&mut over_tls.claims, 0.5) / pct(&mut paced.claims, 0.5),
        pct(&mut over_tls.claims, 0.99) / pct(&mut paced.claims, 0.99),
        rate(&saturated_tls) / rate(&saturated_plain),
    );

    let mut launching = phase(
        MAX_BATCH,
        Some(pace),
        &Setup {
            side_launch: Some(SIDE_LAUNCH),
            ..Setup::default()
        },
    )
    .await;
    print(
        "paced, coalesced, plain TCP, a 422,000-episode launch beside",
        &mut launching,
    );
    let (mut during, took) = launching.during_launch.take().expect("a side launch ran");
    println!(
        "claims in flight during the launch ({took:.2} s): {}, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms \
         (goal: max < 100 ms)",
        during.len(),
        pct(&mut during, 0.5),
        pct(&mut during, 0.99),
        during.iter().copied().fold(0.0, f64::max),
    );
}
