//! The secure bus with real Zenoh sessions on loopback: TLS with mutual authentication, a
//! username/password dictionary, and the orchestrator's access control. Who gets through is
//! decided by Zenoh itself; these tests check that faultgrid configures it so that only
//! authenticated workers reach the orchestrator and that none of them can answer in its place.

use std::path::Path;
use std::time::Duration;

use faultgrid_bus::certs::{CertsRequest, generate};
use faultgrid_bus::{AccessControl, BusConfig, Login, Mode, Security, Tls, call, serve};
use zenoh::Session;

const NS: &str = "fgsecure";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn certs(dir: &Path, passwords: bool) {
    generate(&CertsRequest {
        out: dir.to_owned(),
        workers: 2,
        hosts: vec!["localhost".into(), "127.0.0.1".into()],
        passwords,
    })
    .unwrap();
}

fn tls(dir: &Path, holder: Option<&str>, mutual: bool) -> Tls {
    Tls {
        ca: dir.join("ca.pem"),
        cert: holder.map(|h| dir.join(format!("{h}.pem"))),
        key: holder.map(|h| dir.join(format!("{h}.key"))),
        mutual,
    }
}

/// Answers `<NS>/rpc/<name>` on `session` with `answer`, for as long as the test runs.
fn answer(session: &Session, name: &str, answer: &'static str) {
    let (session, key) = (session.clone(), format!("{NS}/rpc/{name}"));
    tokio::spawn(async move {
        serve(
            &session,
            &key,
            move |_: serde_json::Value| async move { Ok::<_, String>(answer.to_owned()) },
            std::future::pending::<()>(),
        )
        .await
    });
}

/// The orchestrator's session (a router with the orchestrator's access control) answering
/// `claim` with "orchestrator".
async fn orchestrator(endpoint: &str, security: Security) -> Session {
    let mut config = BusConfig::router(endpoint, NS);
    config.security = Security {
        acl: Some(AccessControl::Orchestrator {
            namespace: NS.into(),
        }),
        ..security
    };
    let session = faultgrid_bus::open(&config).await.unwrap();
    answer(&session, "claim", "orchestrator");
    session
}

/// A worker's session, or `None` when the orchestrator does not let it in within 3 s. A client
/// keeps retrying a refused connection inside `open`, which holds its thread, so the attempt
/// runs on a thread of its own (left retrying until the test process exits).
async fn join(endpoint: &str, security: Security) -> Option<Session> {
    let mut config = BusConfig::client(endpoint, NS);
    config.security = security;
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let _ = tx.send(rt.block_on(faultgrid_bus::open(&config)));
    });
    match tokio::time::timeout(Duration::from_secs(3), rx).await {
        Ok(Ok(Ok(session))) => Some(session),
        _ => None,
    }
}

async fn ask(session: &Session, name: &str) -> Result<String, faultgrid_bus::BusError> {
    call(
        session,
        &format!("{NS}/rpc/{name}"),
        &serde_json::json!({}),
        Duration::from_secs(2),
    )
    .await
}

/// Whether a would-be worker reaches the orchestrator: its session opens and `claim` is
/// answered.
async fn reaches(endpoint: &str, security: Security) -> bool {
    match join(endpoint, security).await {
        None => false,
        Some(s) => {
            let answered = ask(&s, "claim").await.is_ok();
            let _ = s.close().await;
            answered
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_workers_with_a_certificate_from_the_deployments_ca_reach_the_orchestrator() {
    let dir = tempfile::tempdir().unwrap();
    let (ours, theirs) = (dir.path().join("ours"), dir.path().join("theirs"));
    certs(&ours, false);
    certs(&theirs, false);
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let _orch = orchestrator(
        &endpoint,
        Security {
            tls: Some(tls(&ours, Some("orchestrator"), true)),
            ..Security::default()
        },
    )
    .await;

    let worker = |dir: &Path, holder: Option<&str>| Security {
        tls: Some(tls(dir, holder, false)),
        ..Security::default()
    };
    assert!(
        reaches(&endpoint, worker(&ours, Some("worker-1"))).await,
        "a worker with its certificate"
    );
    assert!(
        !reaches(&endpoint, worker(&ours, None)).await,
        "no client certificate"
    );
    // Their CA: the worker does not trust our orchestrator, nor we their worker.
    assert!(
        !reaches(&endpoint, worker(&theirs, Some("worker-1"))).await,
        "another CA"
    );
    // Our CA to trust the orchestrator, but a certificate signed by another CA.
    let mixed = Security {
        tls: Some(Tls {
            ca: ours.join("ca.pem"),
            cert: Some(theirs.join("worker-1.pem")),
            key: Some(theirs.join("worker-1.key")),
            mutual: false,
        }),
        ..Security::default()
    };
    assert!(
        !reaches(&endpoint, mixed).await,
        "a certificate from another CA"
    );
    // Plain TCP against the TLS port.
    assert!(
        !reaches(&endpoint.replace("tls/", "tcp/"), Security::default()).await,
        "plain TCP"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_admitted_worker_can_ask_but_never_answer_in_the_orchestrators_place() {
    let dir = tempfile::tempdir().unwrap();
    certs(dir.path(), false);
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let _orch = orchestrator(
        &endpoint,
        Security {
            tls: Some(tls(dir.path(), Some("orchestrator"), true)),
            ..Security::default()
        },
    )
    .await;
    let as_worker = |holder: &str| Security {
        tls: Some(tls(dir.path(), Some(holder), false)),
        ..Security::default()
    };
    let honest = join(&endpoint, as_worker("worker-1"))
        .await
        .expect("worker-1 joins");
    let impostor = join(&endpoint, as_worker("worker-2"))
        .await
        .expect("worker-2 joins");
    // The impostor offers to take reports (and claims, competing with the orchestrator).
    for name in ["report", "claim"] {
        answer(&impostor, name, "forged");
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    for _ in 0..5 {
        assert_eq!(ask(&honest, "claim").await.unwrap(), "orchestrator");
    }
    match ask(&honest, "report").await {
        Err(faultgrid_bus::BusError::NoReply { .. }) => {}
        other => panic!("only the orchestrator may answer `report`: {other:?}"),
    }
    // Nor may a worker publish anything on the deployment's keys.
    let sub = honest.declare_subscriber(format!("{NS}/**")).await.unwrap();
    impostor
        .put(format!("{NS}/rpc/claim"), "forged")
        .await
        .unwrap();
    assert!(
        tokio::time::timeout(Duration::from_millis(500), sub.recv_async())
            .await
            .is_err(),
        "a publication got through"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_users_file_admits_only_the_right_password() {
    let dir = tempfile::tempdir().unwrap();
    certs(dir.path(), true);
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let _orch = orchestrator(
        &endpoint,
        Security {
            // TLS encrypts (no client certificates); the dictionary authenticates.
            tls: Some(tls(dir.path(), Some("orchestrator"), false)),
            users_file: Some(dir.path().join("users.txt")),
            ..Security::default()
        },
    )
    .await;
    let login = |user: &str, password_of: &str| Security {
        tls: Some(tls(dir.path(), None, false)),
        login: Some(
            Login::from_file(user, &dir.path().join(format!("{password_of}.password"))).unwrap(),
        ),
        ..Security::default()
    };
    assert!(
        reaches(&endpoint, login("worker-1", "worker-1")).await,
        "the right password"
    );
    assert!(
        !reaches(&endpoint, login("worker-1", "worker-2")).await,
        "another user's password"
    );
    assert!(
        !reaches(&endpoint, login("worker-9", "worker-1")).await,
        "an unknown user"
    );
    let anonymous = Security {
        tls: Some(tls(dir.path(), None, false)),
        ..Security::default()
    };
    assert!(!reaches(&endpoint, anonymous).await, "no login");
}

#[test]
fn a_tls_deployment_refuses_plain_endpoints() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = BusConfig::client("tcp/127.0.0.1:7447", NS);
    config.mode = Mode::Client;
    config.security.tls = Some(tls(dir.path(), None, false));
    let rt = tokio::runtime::Runtime::new().unwrap();
    let e = rt
        .block_on(faultgrid_bus::open(&config))
        .unwrap_err()
        .to_string();
    assert!(e.contains("connect to tls/127.0.0.1:7447"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_a_router_only_the_named_orchestrator_answers_and_sees_the_workers() {
    let dir = tempfile::tempdir().unwrap();
    certs(dir.path(), false);
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let (stop_router, stopped) = faultgrid_bus::stop_signal();
    let (ready_tx, ready) = tokio::sync::oneshot::channel();
    let router_security = Security {
        tls: Some(tls(dir.path(), Some("router"), true)),
        acl: Some(AccessControl::Router {
            orchestrators: vec!["orchestrator".into()],
        }),
        ..Security::default()
    };
    let listen = vec![endpoint.clone()];
    tokio::spawn(async move {
        faultgrid_bus::router(
            listen,
            vec![],
            router_security,
            |_| {
                let _ = ready_tx.send(());
            },
            stopped.wait(),
        )
        .await
    });
    ready.await.unwrap();
    let as_holder = |holder: &str| Security {
        tls: Some(tls(dir.path(), Some(holder), false)),
        ..Security::default()
    };
    // The orchestrator joins the router as a client, with its own certificate.
    let orch = join(&endpoint, as_holder("orchestrator"))
        .await
        .expect("the orchestrator joins");
    let watcher = orch
        .liveliness()
        .declare_subscriber(format!("{NS}/workers/*"))
        .history(true)
        .await
        .unwrap();
    answer(&orch, "claim", "orchestrator");
    let worker = join(&endpoint, as_holder("worker-1"))
        .await
        .expect("worker-1 joins");
    let impostor = join(&endpoint, as_holder("worker-2"))
        .await
        .expect("worker-2 joins");
    answer(&impostor, "report", "forged");
    let _token = worker
        .liveliness()
        .declare_token(format!("{NS}/workers/worker-1"))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(ask(&worker, "claim").await.unwrap(), "orchestrator");
    assert!(
        matches!(
            ask(&worker, "report").await,
            Err(faultgrid_bus::BusError::NoReply { .. })
        ),
        "a worker answered in the orchestrator's place"
    );
    let seen = tokio::time::timeout(Duration::from_secs(3), watcher.recv_async())
        .await
        .expect("the orchestrator sees the worker's liveliness token")
        .unwrap();
    assert_eq!(seen.key_expr().as_str(), format!("{NS}/workers/worker-1"));
    let _ = stop_router.send(true);
}
