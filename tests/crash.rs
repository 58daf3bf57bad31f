//! Crash tests with real processes, real Zenoh and a real SQLite file: `faultgrid serve` and
//! `faultgrid worker` are started as a user starts them, and killed with SIGKILL mid-sweep.

mod support;

use std::time::Duration;

use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::sweep::SweepSpec;
use support::{episodes, free_port, serve, wait_for, worker};

const SPEC: &str = r#"
name = "crash"
suites = ["libero_spatial"]
tasks = [0]
episodes = 6
shard_size = 3
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
calibrators = ["none"]
seed = 0
"#;

/// Per-episode (cell, episode) → (outcome, steps), read back through the API.
async fn outcomes(api: &str, id: i64) -> Vec<(String, u32, String, u32)> {
    episodes(api, id)
        .await
        .into_iter()
        .map(|r| (r.cell, r.episode, r.outcome, r.steps))
        .collect()
}

/// Run the spec once through `serve` + workers, with `crash` interrupting it; return outcomes.
async fn run(crash: bool) -> Vec<(String, u32, String, u32)> {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("crash.db");
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let mut orch = serve(&db, http, &zenoh, &hash);
    let client = Client::new(&api, None);
    let id = client
        .launch(&SweepSpec::from_toml_str(SPEC).unwrap())
        .await
        .unwrap()
        .id;
    let total = 12;
    let mut w1 = worker(&zenoh, "w1");
    if crash {
        // kill -9 a worker mid-job: its lease's remaining episodes go to another worker.
        wait_for(&client, id, 1, Duration::from_secs(120)).await;
        let _ = w1.0.kill();
        let _ = w1.0.wait();
        let _w2 = worker(&zenoh, "w2");
        // kill -9 the orchestrator mid-sweep and restart it on the same file: the worker
        // reconnects on its own and the sweep completes.
        wait_for(&client, id, 4, Duration::from_secs(120)).await;
        let _ = orch.0.kill();
        let _ = orch.0.wait();
        orch = serve(&db, http, &zenoh, &hash);
        wait_for(&client, id, total, Duration::from_secs(240)).await;
        let s = client.status(id).await.unwrap();
        assert_eq!(
            s.progress.infra_errors, 0,
            "a killed worker's episodes must not count as failures"
        );
        let o = outcomes(&api, id).await;
        drop(_w2);
        drop(orch);
        o
    } else {
        wait_for(&client, id, total, Duration::from_secs(240)).await;
        let o = outcomes(&api, id).await;
        drop(w1);
        drop(orch);
        o
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_worker_and_orchestrator_lose_nothing_and_change_nothing() {
    let interrupted = run(true).await;
    let clean = run(false).await;
    // Exactly once: 12 distinct (cell, episode) rows.
    assert_eq!(interrupted.len(), 12);
    let mut keys: Vec<_> = interrupted
        .iter()
        .map(|(c, e, _, _)| (c.clone(), *e))
        .collect();
    keys.dedup();
    assert_eq!(keys.len(), 12, "an episode was recorded twice");
    // The built-in backbone is deterministic: the same outcomes and step counts, episode for
    // episode, as the same sweep run without interruption.
    assert_eq!(interrupted, clean);
    assert!(
        clean.iter().any(|(_, _, o, _)| o == "success")
            && clean.iter().any(|(_, _, o, _)| o == "task_failure")
    );
}
