//! Crash tests with real processes, real Zenoh and a real SQLite file: `faultgrid serve` and
//! `faultgrid worker` are started as a user starts them, and killed with SIGKILL mid-sweep.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use faultgrid_env::ScenePack;
use faultgrid_orchestrator::client::Client;
use faultgrid_schemas::sweep::SweepSpec;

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

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn serve(db: &std::path::Path, http: u16, zenoh: &str, pack_hash: &str) -> Proc {
    let mut child = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .args([
            "serve",
            "--http",
            &format!("127.0.0.1:{http}"),
            "--zenoh-listen",
            zenoh,
        ])
        .args(["--scene-pack", pack_hash, "--lease-ttl-ms", "4000", "--db"])
        .arg(db)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the HTTP line: the store is open and the API is up.
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    while out.read_line(&mut line).unwrap() > 0 && !line.contains("listening on http://") {
        line.clear();
    }
    std::thread::spawn(move || for _ in out.lines() {});
    Proc(child)
}

fn worker(zenoh: &str, id: &str) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_faultgrid"))
            .args([
                "worker",
                "--connect",
                zenoh,
                "--envs",
                "1",
                "--id",
                id,
                "--heartbeat-s",
                "0.5",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// Per-episode (cell, episode) → (outcome, steps), read back through the API.
async fn outcomes(api: &str, id: i64) -> Vec<(String, u32, String, u32)> {
    let body: serde_json::Value =
        reqwest_get(&format!("{api}/api/sweeps/{id}/episodes?limit=1000")).await;
    let mut v: Vec<_> = body["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["cell_id"].as_str().unwrap().to_owned(),
                e["episode"].as_u64().unwrap() as u32,
                e["outcome"]["kind"].as_str().unwrap().to_owned(),
                e["steps"].as_u64().unwrap() as u32,
            )
        })
        .collect();
    v.sort();
    v
}

async fn reqwest_get(url: &str) -> serde_json::Value {
    reqwest::get(url)
        .await
        .unwrap()
        .error_for_status()
        .unwrap()
        .json()
        .await
        .unwrap()
}

async fn wait_for(client: &Client, id: i64, recorded_at_least: u64, limit: Duration) -> u64 {
    let t = Instant::now();
    loop {
        if let Ok(s) = client.status(id).await
            && s.progress.recorded >= recorded_at_least
        {
            return s.progress.recorded;
        }
        assert!(
            t.elapsed() < limit,
            "sweep did not reach {recorded_at_least} episodes in {limit:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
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
