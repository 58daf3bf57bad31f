//! A policy server outage with real processes: `faultgrid serve`, a `faultgrid worker` that names
//! the backbone only (`--backbone pi05`, the url comes from the sweep's `[backbone.pi05]` table),
//! and, later, openpi's real `WebsocketPolicyServer` (`worker/policy/tests/servers/openpi_test_server.py`)
//! on the port the spec names.
//!
//! While nothing listens there, every episode is an infrastructure error with the reason (never a
//! task failure), retries back off, and after `--pause-backbone-after` errors in a row the
//! backbone is paused with the reason in the API instead of burning the queue. Once the server is
//! up, `resume` un-pauses it and the sweep completes with recorded outcomes.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};

use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::api::{SweepState, SweepStatus};
use faultgrid_schemas::sweep::SweepSpec;
use support::{FAULTGRID, free_port, openpi_server, serve_with, wait_for, worker_with};

const PAUSE_AFTER: u64 = 4;
const SHARD: u64 = 2;

fn spec(port: u16) -> String {
    format!(
        r#"
name = "outage"
suites = ["libero_spatial"]
tasks = [0]
episodes = 4
shard_size = {SHARD}
joints = [1]
faults = [{{ kind = "none" }}]
backbones = ["pi05"]
calibrators = ["none"]
seed = 0

[backbone.pi05]
kind = "openpi"
url = "ws://127.0.0.1:{port}"
timeout_s = 20
"#
    )
}

/// Polls the sweep until `done` holds; panics after `limit`.
async fn wait_until(
    client: &Client,
    id: i64,
    limit: Duration,
    what: &str,
    done: impl Fn(&SweepStatus) -> bool,
) -> SweepStatus {
    let t = Instant::now();
    loop {
        if let Ok(s) = client.status(id).await
            && done(&s)
        {
            return s;
        }
        assert!(t.elapsed() < limit, "{what} did not happen in {limit:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unreachable_policy_server_pauses_its_backbone_until_resume() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    let dir = tempfile::tempdir().unwrap();
    let (http, zport, policy_port) = (free_port(), free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let pause_after = PAUSE_AFTER.to_string();
    let _orch = serve_with(
        &[],
        &dir.path().join("outage.db"),
        &format!("127.0.0.1:{http}"),
        &[
            "--zenoh-listen",
            &zenoh,
            "--retry-backoff-ms",
            "200",
            "--pause-backbone-after",
            &pause_after,
            "--max-attempts",
            "50",
        ],
        &hash,
    );
    let client = Client::new(&api, None);
    let id = client
        .launch(&SweepSpec::from_toml_str(&spec(policy_port)).unwrap())
        .await
        .unwrap()
        .id;
    // No url on the worker: it reaches pi05 where the spec says.
    let _worker = worker_with(&[], &zenoh, "w1", &["--backbone", "pi05"]);

    // Nothing listens on the spec's port: the backbone gets paused, with the reason.
    let s = wait_until(&client, id, Duration::from_secs(180), "the pause", |s| {
        !s.paused_backbones.is_empty()
    })
    .await;
    let paused = &s.paused_backbones[0];
    assert_eq!(paused.backbone, "pi05");
    assert_eq!(paused.consecutive_failures, PAUSE_AFTER);
    let url = format!("ws://127.0.0.1:{policy_port}");
    assert!(
        paused.last_reason.contains("unreachable") && paused.last_reason.contains(&url),
        "{}",
        paused.last_reason
    );
    assert_eq!(
        s.state,
        SweepState::Running,
        "paused backbones are not a finished sweep"
    );
    assert_eq!(
        (
            s.progress.recorded,
            s.progress.task_failures,
            s.progress.jobs_failed
        ),
        (0, 0, 0),
        "an outage is never an outcome, and does not use up the jobs"
    );
    // The queue is not burned: after the pause only the episodes already leased may still fail,
    // and the worker idles on empty grants.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let idle = client.status(id).await.unwrap();
    assert!(
        idle.progress.infra_errors <= PAUSE_AFTER + SHARD,
        "{:?}",
        idle.progress
    );
    tokio::time::sleep(Duration::from_secs(2)).await;
    let later = client.status(id).await.unwrap();
    assert_eq!(
        later.progress.infra_errors, idle.progress.infra_errors,
        "a paused backbone's cells must not be handed out"
    );
    assert_eq!(later.progress.recorded, 0);

    // `faultgrid sweep status` says so, and how to continue.
    let out = Command::new(FAULTGRID)
        .args(["sweep", "status", &id.to_string(), "--api", &api])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("backbone `pi05` paused") && text.contains("unreachable"),
        "{text}"
    );
    assert!(
        text.contains(&format!("faultgrid sweep resume {id}")),
        "{text}"
    );

    // The server comes up on that port; resume; the sweep completes with recorded outcomes.
    let dump = tempfile::tempdir().unwrap();
    let _server = openpi_server(policy_port, dump.path(), "ok");
    let resumed = client.act(id, "resume").await.unwrap();
    assert!(resumed.paused_backbones.is_empty());
    wait_for(&client, id, 4, Duration::from_secs(600)).await;
    let done = wait_until(&client, id, Duration::from_secs(30), "finishing", |s| {
        s.state == SweepState::Finished
    })
    .await;
    assert_eq!(done.progress.recorded, 4);
    assert_eq!(
        done.progress.successes + done.progress.task_failures,
        4,
        "{:?}",
        done.progress
    );
    assert_eq!(done.progress.infra_errors, later.progress.infra_errors);
    assert!(done.paused_backbones.is_empty());
    assert!(
        dump.path().join("req_0.json").exists(),
        "the policy server at the spec's url answered the episodes"
    );
}
