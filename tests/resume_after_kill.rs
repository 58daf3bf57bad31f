//! Slow end-to-end test: a real orchestrator process (`faultgrid serve`) is killed with SIGKILL
//! mid-sweep, restarted on the same SQLite file, and the sweep completes with every acknowledged
//! episode kept and none recorded twice. Also drives the CLI client subcommands and a SIGTERM
//! drain against it. (The scheduler helpers are the orchestrator tests' `common_support.rs`.)

#[path = "../orchestrator/tests/common_support.rs"]
mod support;

use std::collections::HashSet;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use faultgrid_client::{Client, EpisodeQuery};
use faultgrid_schemas::messages::{
    AckStatus, ClaimGrant, ClaimRequest, ReportAck, ReportBatch, ReportBatchAck,
};
use support::{outcome_of, report};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

const BIN: &str = env!("CARGO_BIN_EXE_faultgrid");

const SPEC: &str = r#"
name = "resume"
suites = ["libero_object"]
tasks = [0, 1]
episodes = 6
shard_size = 2
joints = [1, 2]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
"#;
const TOTAL: usize = 2 * 3 * 6;

/// Fake workers, tasks beyond the test pack: one fixed address, not the pack's.
const FIXED: &[&str] = &["--scene-pack", "resume-test"];

/// `serve` on `db` over HTTP only, with `pack` (its scene pack flags).
async fn start(db: &Path, pack: &[&str]) -> (Child, String) {
    let mut child = Command::new(BIN)
        .args(["serve", "--db"])
        .arg(db)
        .args([
            "--http",
            "127.0.0.1:0",
            "--lease-ttl-ms",
            "300",
            "--no-zenoh",
        ])
        .args(pack)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let line = lines
        .next_line()
        .await
        .unwrap()
        .expect("the server prints its address");
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap()
        .to_owned();
    (child, url)
}

async fn post<T: serde::de::DeserializeOwned>(
    http: &reqwest::Client,
    url: String,
    body: &impl serde::Serialize,
) -> T {
    let r = http.post(url).json(body).send().await.unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    r.json().await.unwrap()
}

async fn recorded(base: &str, id: i64) -> Vec<(String, u32)> {
    let query = EpisodeQuery {
        limit: Some(1000),
        ..EpisodeQuery::default()
    };
    Client::new(base, None)
        .all_episodes(id, &query)
        .await
        .unwrap()
        .into_iter()
        .map(|e| (e.cell_id.0, e.episode))
        .collect()
}

fn acked(acks: &[ReportAck], grants: &ClaimGrant) -> Vec<(String, u32)> {
    acks.iter()
        .filter(|a| matches!(a.status, AckStatus::Recorded | AckStatus::Duplicate))
        .map(|a| {
            let g = grants
                .jobs
                .iter()
                .find(|g| g.lease_id == a.lease_id)
                .unwrap();
            (g.cell_id.0.clone(), a.episode)
        })
        .collect()
}

#[tokio::test]
async fn slow_kill_9_mid_sweep_then_resume_loses_nothing_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("resume.db");
    let spec_path = dir.path().join("resume.toml");
    std::fs::write(&spec_path, SPEC).unwrap();
    let http = reqwest::Client::new();

    // 1. Launch through the CLI client against a real server.
    let (mut server, base) = start(&db, FIXED).await;
    let out = Command::new(BIN)
        .args(["sweep", "launch"])
        .arg(&spec_path)
        .args(["--api", &base])
        .output()
        .await
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.starts_with("sweep 1 `resume`: 6 cells (6 new, 0 reused)"),
        "{stdout}"
    );
    let id = 1;

    // 2. A worker claims everything, reports some episodes one batch at a time, keeps the rest.
    let grants: ClaimGrant = post(
        &http,
        format!("{base}/api/worker/claim"),
        &support::claim("w1", 100),
    )
    .await;
    assert_eq!(grants.jobs.len(), 18);
    let mut acked_before = Vec::new();
    for g in grants.jobs.iter().take(5) {
        let reports = g
            .episodes
            .iter()
            .map(|&e| report(g, "w1", e, outcome_of(e)))
            .collect();
        let acks: ReportBatchAck = post(
            &http,
            format!("{base}/api/worker/reports"),
            &ReportBatch { reports },
        )
        .await;
        acked_before.extend(acked(&acks.acks, &grants));
    }
    // Half of a sixth job, then a batch in flight while the process is killed.
    let g6 = &grants.jobs[5];
    let acks: ReportBatchAck = post(
        &http,
        format!("{base}/api/worker/reports"),
        &ReportBatch {
            reports: vec![report(g6, "w1", g6.episodes[0], outcome_of(g6.episodes[0]))],
        },
    )
    .await;
    acked_before.extend(acked(&acks.acks, &grants));
    let in_flight: Vec<_> = grants.jobs[6..9]
        .iter()
        .flat_map(|g| {
            g.episodes
                .iter()
                .map(move |&e| report(g, "w1", e, outcome_of(e)))
        })
        .collect();
    let flight = {
        let http = http.clone();
        let url = format!("{base}/api/worker/reports");
        tokio::spawn(async move {
            http.post(url)
                .json(&ReportBatch { reports: in_flight })
                .send()
                .await
        })
    };
    tokio::time::sleep(Duration::from_millis(5)).await;
    server.start_kill().unwrap(); // SIGKILL
    server.wait().await.unwrap();
    if let Ok(Ok(r)) = flight.await
        && r.status().is_success()
        && let Ok(acks) = r.json::<ReportBatchAck>().await
    {
        // The ack arrived before the kill: those episodes are promised too.
        acked_before.extend(acked(&acks.acks, &grants));
    }
    assert!(acked_before.len() >= 11);

    // 3. Restart on the same file: every acknowledged episode is there.
    let (mut server, base) = start(&db, FIXED).await;
    let present: HashSet<_> = recorded(&base, id).await.into_iter().collect();
    for ep in &acked_before {
        assert!(present.contains(ep), "acknowledged episode {ep:?} was lost");
    }

    // 4. A late report from a pre-kill lease for an unrecorded episode is accepted.
    let late = report(g6, "w1", g6.episodes[1], outcome_of(g6.episodes[1]));
    let ack: ReportAck = post(&http, format!("{base}/api/worker/report"), &late).await;
    assert!(
        matches!(ack.status, AckStatus::Recorded | AckStatus::Duplicate),
        "{ack:?}"
    );

    // 5. Another worker finishes the sweep once the old leases lapse (300 ms) and are re-queued.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let st = Client::new(&base, None).status(id).await.unwrap();
        if st.state.as_str() == "finished" {
            assert_eq!(st.progress.recorded as usize, TOTAL);
            break;
        }
        assert!(Instant::now() < deadline, "sweep did not finish: {st:?}");
        let grant: ClaimGrant = post(
            &http,
            format!("{base}/api/worker/claim"),
            &support::claim("w2", 4),
        )
        .await;
        if grant.jobs.is_empty() {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        }
        let reports = grant
            .jobs
            .iter()
            .flat_map(|g| {
                g.episodes
                    .iter()
                    .map(move |&e| report(g, "w2", e, outcome_of(e)))
            })
            .collect();
        let _: ReportBatchAck = post(
            &http,
            format!("{base}/api/worker/reports"),
            &ReportBatch { reports },
        )
        .await;
    }

    // 6. Exactly the grid: every (cell, episode) once.
    let all = recorded(&base, id).await;
    assert_eq!(all.len(), TOTAL);
    assert_eq!(
        all.iter().collect::<HashSet<_>>().len(),
        TOTAL,
        "no episode twice"
    );
    let t = Client::new(&base, None).results(id, "").await.unwrap();
    assert_eq!(t.rows[0].n as usize, TOTAL);
    assert_eq!(
        t.rows[0].successes as usize,
        TOTAL / 2,
        "even episodes succeed"
    );

    // 7. The CLI's read commands against the restarted server.
    let out = Command::new(BIN)
        .args([
            "results",
            "table",
            "1",
            "--group-by",
            "fault",
            "--api",
            &base,
        ])
        .output()
        .await
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        table.lines().next().unwrap().starts_with("fault  n"),
        "{table}"
    );
    assert!(table.contains("lock   24  12    50.0%"), "{table}");
    let out = Command::new(BIN)
        .args(["sweep", "status", "1", "--api", &base])
        .output()
        .await
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("finished — 36/36 episodes recorded"));
    let out = Command::new(BIN)
        .args(["sweep", "status", "7", "--api", &base])
        .output()
        .await
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no sweep 7"));

    // 8. SIGTERM drains and exits cleanly.
    let pid = server.id().unwrap().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .await
            .unwrap()
            .success()
    );
    let status = tokio::time::timeout(Duration::from_secs(30), server.wait())
        .await
        .unwrap()
        .unwrap();
    assert!(status.success(), "{status:?}");
}

/// An orchestrator that addressed cells with the whole pack's hash (`--scene-pack`, as earlier
/// versions' `--pack` did), restarted on that pack: its cells are re-addressed with their tasks'
/// hashes at start, keep their episodes, and stay the same cells when the pack gains a task; a
/// worker whose copy of a task differs is granted none of that task's jobs.
#[tokio::test]
async fn restarting_on_the_pack_readdresses_old_cells_and_keeps_them_as_the_pack_grows() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("pack.db");
    let pack = dir.path().join("pack");
    let spec = faultgrid_schemas::SweepSpec::from_toml_str(SPEC).unwrap();
    let http = reqwest::Client::new();

    // Before: cells under `pack-a`; one job's episodes recorded.
    let (mut server, base) = start(&db, &["--scene-pack", "pack-a"]).await;
    let id = Client::new(&base, None).launch(&spec).await.unwrap().id;
    let grants: ClaimGrant = post(
        &http,
        format!("{base}/api/worker/claim"),
        &support::claim("w1", 1),
    )
    .await;
    let g = &grants.jobs[0];
    let reports = g
        .episodes
        .iter()
        .map(|&e| report(g, "w1", e, outcome_of(e)));
    let _: ReportBatchAck = post(
        &http,
        format!("{base}/api/worker/reports"),
        &ReportBatch {
            reports: reports.collect(),
        },
    )
    .await;
    let before = recorded(&base, id).await;
    assert_eq!(before.len(), g.episodes.len());
    server.kill().await.unwrap();

    // Restarted on the pack whose hash that was: the episodes sit under the new addresses.
    let tasks = [
        ("libero_object/0", "task-o0"),
        ("libero_object/1", "task-o1"),
    ];
    support::write_manifest(&pack, &tasks, "pack-a");
    let pack_arg = ["--pack", pack.to_str().unwrap()];
    let (mut server, base) = start(&db, &pack_arg).await;
    let after = recorded(&base, id).await;
    assert_eq!(after.len(), before.len());
    let expected = faultgrid_orchestrator::grid::expand_with(&spec, |t| {
        if t.index == 0 { "task-o0" } else { "task-o1" }
    });
    let ids: HashSet<&str> = expected.cells.iter().map(|c| c.id.0.as_str()).collect();
    for (cell, _) in &after {
        assert!(
            ids.contains(cell.as_str()),
            "{cell} is not a task-hash address"
        );
    }
    server.kill().await.unwrap();

    // The pack gains a task: a relaunch reuses every cell and episode.
    support::write_manifest(
        &pack,
        &[tasks[0], tasks[1], ("libero_object/2", "task-o2")],
        "pack-b",
    );
    let (mut server, base) = start(&db, &pack_arg).await;
    let again = Client::new(&base, None).launch(&spec).await.unwrap();
    assert_eq!((again.new_cells, again.reused_cells, again.jobs), (0, 6, 0));
    assert_eq!(again.episodes_reused as usize, before.len());
    // A worker whose copy of libero_object/1 differs is granted only libero_object/0's jobs.
    let claim = ClaimRequest {
        scene_packs: vec!["pack-c".into(), "task-o0".into(), "task-o1-edited".into()],
        ..support::claim("w2", 100)
    };
    let grants: ClaimGrant = post(&http, format!("{base}/api/worker/claim"), &claim).await;
    assert!(!grants.jobs.is_empty());
    for g in &grants.jobs {
        assert_eq!(
            (g.cell.task.index, g.cell.scene_pack.as_str()),
            (0, "task-o0")
        );
    }
    server.kill().await.unwrap();
}
