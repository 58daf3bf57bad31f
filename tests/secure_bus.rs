//! The secure bus with real processes on loopback, set up as the README's "A secure deployment"
//! says: `faultgrid certs` makes the files, `faultgrid serve` listens on TLS and requires client
//! certificates (or a users file), and `faultgrid worker`s join with their own. Intruders (no
//! certificate, a certificate from another CA, plain TCP, a wrong password) start first and
//! record nothing; the deployment's own worker then completes the sweep alone.

mod support;

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::sweep::SweepSpec;
use support::{
    FAULTGRID, certs, episodes, free_port, serve_with, strs, tls, wait_for, worker_with,
};

const SPEC: &str = r#"
name = "secure"
suites = ["libero_spatial"]
tasks = [0]
episodes = 2
shard_size = 2
faults = [{ kind = "none" }]
backbones = ["scripted"]
calibrators = ["none"]
seed = 0
"#;

fn path(p: PathBuf) -> String {
    p.display().to_string()
}

/// Launches [`SPEC`], lets the intruders try for a while, checks they got nothing, then starts
/// `worker-1` on `endpoint` with `flags` and checks that it alone records every episode.
async fn intruders_get_nothing_and_the_worker_completes(
    api: &str,
    intruders: Vec<support::Proc>,
    endpoint: &str,
    flags: &[String],
) {
    let client = Client::new(api, None);
    let id = client
        .launch(&SweepSpec::from_toml_str(SPEC).unwrap())
        .await
        .unwrap()
        .id;
    tokio::time::sleep(Duration::from_secs(8)).await;
    let status = client.status(id).await.unwrap();
    assert_eq!(status.progress.recorded, 0, "an intruder recorded episodes");
    let workers = client.workers().await.unwrap().workers;
    assert!(
        workers.is_empty(),
        "an intruder announced itself: {workers:?}"
    );
    drop(intruders);
    let _worker = worker_with(&[], endpoint, "worker-1", &strs(flags));
    wait_for(&client, id, 2, Duration::from_secs(240)).await;
    let rows = episodes(api, id).await;
    assert_eq!(rows.len(), 2);
    assert!(rows.iter().all(|r| r.worker == "worker-1"), "{rows:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_mutual_tls_only_the_deployments_own_worker_records_episodes() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap();
    let (ours, theirs) = (dir.path().join("ours"), dir.path().join("theirs"));
    certs(&ours, &[]);
    certs(&theirs, &[]);
    let (http, zport) = (free_port(), free_port());
    let endpoint = format!("tls/127.0.0.1:{zport}");
    let mut flags = vec![
        "--zenoh-listen".to_owned(),
        endpoint.clone(),
        "--mtls".to_owned(),
    ];
    flags.extend(tls(&ours, Some("orchestrator")));
    let _orch = serve_with(
        &[],
        &dir.path().join("secure.db"),
        &format!("127.0.0.1:{http}"),
        &strs(&flags),
        &pack.manifest().pack_hash,
    );
    let intruders = vec![
        worker_with(&[], &endpoint, "no-certificate", &strs(&tls(&ours, None))),
        worker_with(
            &[],
            &endpoint,
            "other-ca",
            &strs(&tls(&theirs, Some("worker-1"))),
        ),
        worker_with(&[], &format!("tcp/127.0.0.1:{zport}"), "plain-tcp", &[]),
    ];
    intruders_get_nothing_and_the_worker_completes(
        &format!("http://127.0.0.1:{http}"),
        intruders,
        &endpoint,
        &tls(&ours, Some("worker-1")),
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_users_file_only_the_right_password_records_episodes() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap();
    let certs_dir = dir.path().join("certs");
    certs(&certs_dir, &["--passwords"]);
    let (http, zport) = (free_port(), free_port());
    let endpoint = format!("tcp/127.0.0.1:{zport}");
    let users = path(certs_dir.join("users.txt"));
    let _orch = serve_with(
        &[],
        &dir.path().join("secure.db"),
        &format!("127.0.0.1:{http}"),
        &["--zenoh-listen", &endpoint, "--bus-users", &users],
        &pack.manifest().pack_hash,
    );
    let login = |user: &str, password_of: &str| {
        vec![
            "--bus-user".to_owned(),
            user.to_owned(),
            "--bus-password-file".to_owned(),
            path(certs_dir.join(format!("{password_of}.password"))),
        ]
    };
    let intruders = vec![
        worker_with(&[], &endpoint, "anonymous", &[]),
        worker_with(
            &[],
            &endpoint,
            "wrong-password",
            &strs(&login("worker-1", "worker-2")),
        ),
    ];
    intruders_get_nothing_and_the_worker_completes(
        &format!("http://127.0.0.1:{http}"),
        intruders,
        &endpoint,
        &login("worker-1", "worker-1"),
    )
    .await;
}

#[test]
fn listening_beyond_loopback_without_authentication_is_refused_unless_overridden() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port().to_string();
    let serve = Command::new(FAULTGRID)
        .args(["serve", "--http", "127.0.0.1:0", "--zenoh-listen"])
        .arg(format!("tcp/0.0.0.0:{port}"))
        .arg("--db")
        .arg(dir.path().join("x.db"))
        .output()
        .unwrap();
    let router = Command::new(FAULTGRID)
        .args(["router", "--listen"])
        .arg(format!("tcp/0.0.0.0:{port}"))
        .output()
        .unwrap();
    for (what, out) in [("serve", serve), ("router", router)] {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{what} started: {err}");
        assert!(
            err.contains("--insecure-bus") && err.contains("faultgrid certs"),
            "{what}: {err}"
        );
    }
}
