//! Scaling: the same fixed sweep run by 1 and then 2 `faultgrid worker` processes (one env slot
//! each) against a real `faultgrid serve` over loopback Zenoh, on this machine. Prints episodes/s
//! for each, the speed-up, and the share of the workers' working time spent waiting on the
//! orchestrator (claim, report and release round trips; goal under 2%), from the workers' own
//! `--stats-out` accounts. Both runs must record the same per-episode outcomes.
//!
//! Run: `cargo bench --bench scaling` (needs the scene pack: `make setup`).

#[path = "../tests/support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::sweep::SweepSpec;
use support::{episodes, free_port, serve, wait_for, worker_with};

const SPEC: &str = r#"
name = "scaling"
suites = ["libero_spatial", "libero_object"]
tasks = [0, 1, 2]
episodes = 4
shard_size = 2
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
calibrators = ["none"]
seed = 0
"#;

struct Run {
    workers: usize,
    wall_s: f64,
    episodes: u64,
    episode_s: f64,
    orchestrator_s: f64,
    outcomes: Vec<(String, u32, String, u32)>,
}

async fn run(workers: usize, hash: &str) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let _orch = serve(&dir.path().join("scaling.db"), http, &zenoh, hash);
    let client = Client::new(&api, None);
    let spec = SweepSpec::from_toml_str(SPEC).unwrap();
    // Workers first, so each has connected and announced before the clock starts.
    let stats: Vec<_> = (0..workers)
        .map(|w| dir.path().join(format!("w{w}.json")))
        .collect();
    let procs: Vec<_> = stats
        .iter()
        .enumerate()
        .map(|(w, path)| {
            worker_with(
                &[],
                &zenoh,
                &format!("w{w}"),
                &["--stats-out", path.to_str().unwrap()],
            )
        })
        .collect();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let started = Instant::now();
    let launched = client.launch(&spec).await.unwrap();
    let total = launched.episodes;
    wait_for(&client, launched.id, total, Duration::from_secs(1800)).await;
    let wall_s = started.elapsed().as_secs_f64();
    for p in procs {
        assert!(p.terminate().success(), "a worker did not drain cleanly");
    }
    let (mut episode_s, mut orchestrator_s, mut acked) = (0.0, 0.0, 0);
    for path in &stats {
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        episode_s += s["episode_s"].as_f64().unwrap();
        orchestrator_s += s["orchestrator_s"].as_f64().unwrap();
        acked += s["episodes"].as_u64().unwrap();
    }
    assert_eq!(acked, total, "every episode acknowledged once");
    let outcomes = episodes(&api, launched.id)
        .await
        .into_iter()
        .map(|r| (r.cell, r.episode, r.outcome, r.steps))
        .collect();
    Run {
        workers,
        wall_s,
        episodes: total,
        episode_s,
        orchestrator_s,
        outcomes,
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    println!(
        "fixed sweep: {} cores on this machine, workers with one env slot each, scripted backbone",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let mut runs = Vec::new();
    for workers in [1, 2] {
        let r = run(workers, &hash).await;
        println!(
            "{} worker process(es): {} episodes in {:.1} s = {:.2} episodes/s; slot time {:.1} s \
             on episodes, {:.2} s waiting on the orchestrator = {:.2}% (goal < 2%)",
            r.workers,
            r.episodes,
            r.wall_s,
            r.episodes as f64 / r.wall_s,
            r.episode_s,
            r.orchestrator_s,
            100.0 * r.orchestrator_s / (r.episode_s + r.orchestrator_s),
        );
        runs.push(r);
    }
    let rate = |r: &Run| r.episodes as f64 / r.wall_s;
    println!(
        "2 workers / 1 worker: {:.2}x episodes/s",
        rate(&runs[1]) / rate(&runs[0])
    );
    assert_eq!(
        runs[0].outcomes, runs[1].outcomes,
        "the same sweep gave different outcomes with 1 and 2 workers"
    );
    println!("per-episode outcomes identical in both runs");
}
