//! The read side the dashboard and the figures use, against a real SQLite file and a manual
//! clock: throughput and ETA, what each worker runs, the release_at axis and the episode filters
//! that a clicked heatmap cell sends.

#[path = "common_support.rs"]
mod support;

use faultgrid_schemas::api::EpisodeQuery;
use faultgrid_schemas::api::{Axis, RATE_WINDOW_MS};
use faultgrid_schemas::messages::{EpisodeOutcome, WorkerAnnounce};
use support::*;

const ACCUMULATION: &str = r#"
name = "acc"
suites = ["libero_goal"]
tasks = [0]
episodes = 2
shard_size = 2
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }, { kind = "lock", release_at = [20, 80] },
          { kind = "friction", scale = [150, 300] }]
backbones = ["scripted"]
"#;

#[tokio::test]
async fn throughput_counts_the_last_minute_and_gives_an_eta() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler(&dir).await;
    let id = s.launch(&spec(SMALL)).await.unwrap().id;
    let st = s.views().sweep_status(id).await.unwrap();
    assert_eq!(st.episodes_per_s, Some(0.0));
    assert_eq!(st.eta_s, None, "nothing recorded yet: no rate, no ETA");

    // 4 of 16 episodes, recorded 30 s after launch: the window is the sweep's 30 s of life.
    clock.advance(30_000);
    let grant = s.claim(&claim("w", 2)).await.unwrap();
    let reports: Vec<_> = grant
        .jobs
        .iter()
        .flat_map(|g| {
            g.episodes
                .iter()
                .map(move |&e| report(g, "w", e, outcome_of(e)))
        })
        .collect();
    assert_eq!(reports.len(), 4);
    s.report_batch(&reports).await.unwrap();
    let st = s.views().sweep_status(id).await.unwrap();
    let rate = st.episodes_per_s.unwrap();
    assert!((rate - 4.0 / 30.0).abs() < 1e-12, "{rate}");
    let eta = st.eta_s.unwrap();
    assert!((eta - 12.0 / rate).abs() < 1e-9, "{eta}");

    // A minute later nothing new was recorded: the rate falls to 0 and the ETA goes away.
    clock.advance(RATE_WINDOW_MS + 1);
    let st = s.views().sweep_status(id).await.unwrap();
    assert_eq!(st.episodes_per_s, Some(0.0));
    assert_eq!(st.eta_s, None);
    // The list carries the same numbers.
    let listed = s.views().list_sweeps().await.unwrap().sweeps;
    assert_eq!(listed[0], st);
}

#[tokio::test]
async fn workers_show_what_they_run_and_whether_they_are_connected() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler(&dir).await;
    s.launch(&spec(SMALL)).await.unwrap();
    s.announce(&WorkerAnnounce {
        worker: "w1".into(),
        backbones: vec!["scripted".into()],
        env_slots: 2,
        version: "test".into(),
        protocol: faultgrid_schemas::messages::PROTOCOL_VERSION,
    })
    .await
    .unwrap();
    let grant = s.claim(&claim("w1", 1)).await.unwrap();
    let job = &grant.jobs[0];
    s.report(&report(job, "w1", job.episodes[0], EpisodeOutcome::Success))
        .await
        .unwrap();
    clock.advance(10_000);
    let workers = s.views().workers().await.unwrap().workers;
    let w = &workers[0];
    assert_eq!(w.worker, "w1");
    assert!(w.connected);
    assert_eq!(w.backbones, ["scripted"]);
    assert_eq!(w.env_slots, 2);
    assert_eq!(w.running.len(), 1);
    let r = &w.running[0];
    assert_eq!(r.lease_id, job.lease_id);
    assert_eq!(r.task, job.cell.task.to_string());
    assert_eq!(r.fault, job.cell.fault.to_string());
    assert_eq!((r.episodes, r.reported), (2, 1));
    // One episode in its 10 s of life.
    assert!(
        (w.episodes_per_s - 0.1).abs() < 1e-12,
        "{}",
        w.episodes_per_s
    );

    // Its liveliness token goes: disconnected at once, its lease released.
    let ack = s.worker_left("w1").await.unwrap();
    assert_eq!(ack.released, [job.lease_id]);
    let w = &s.views().workers().await.unwrap().workers[0];
    assert!(!w.connected);
    assert!(w.running.is_empty());
    // Seen again (it reconnected and claims): connected.
    clock.advance(1);
    let again = s.claim(&claim("w1", 1)).await.unwrap();
    assert!(s.views().workers().await.unwrap().workers[0].connected);
    assert_eq!(
        s.views().workers().await.unwrap().workers[0].running.len(),
        again.jobs.len()
    );

    // Silent for longer than a lease: not connected any more (and its lease lapses).
    clock.advance(TTL_MS as i64 + 1);
    s.expire_leases(s.now_ms()).await.unwrap();
    let w = &s.views().workers().await.unwrap().workers[0];
    assert!(!w.connected);
    assert!(w.running.is_empty());
}

#[tokio::test]
async fn release_at_is_an_axis_and_episodes_filter_by_level_and_release() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let id = s.launch(&spec(ACCUMULATION)).await.unwrap().id;
    run_to_completion(&s, "w").await;
    let t = s
        .views()
        .results(
            id,
            &[Axis::Fault, Axis::Level, Axis::ReleaseAt, Axis::Joint],
        )
        .await
        .unwrap();
    let keys: Vec<(String, String, String)> = t
        .rows
        .iter()
        .map(|r| {
            (
                r.group["fault"].to_string(),
                r.group["level"].to_string(),
                r.group["release_at"].to_string(),
            )
        })
        .collect();
    let want = [
        ("\"friction\"", "150.0", "null"),
        ("\"friction\"", "300.0", "null"),
        ("\"lock\"", "null", "null"),
        ("\"lock\"", "null", "20"),
        ("\"lock\"", "null", "80"),
        ("\"none\"", "null", "null"),
    ];
    assert_eq!(
        keys,
        want.map(|(a, b, c)| (a.to_owned(), b.to_owned(), c.to_owned()))
            .to_vec()
    );
    let page = |f: EpisodeQuery| {
        let s = s.clone();
        async move {
            s.views()
                .episodes(
                    id,
                    &EpisodeQuery {
                        limit: Some(100),
                        ..f
                    },
                )
                .await
                .unwrap()
                .episodes
                .into_iter()
                .map(|e| e.fault)
                .collect::<Vec<_>>()
        }
    };
    let lock = |release_at| EpisodeQuery {
        fault: Some("lock".into()),
        release_at: Some(release_at),
        ..Default::default()
    };
    assert_eq!(page(lock(None)).await, ["lock:j1", "lock:j1"]);
    assert_eq!(
        page(lock(Some(20))).await,
        ["lock:j1@0..20", "lock:j1@0..20"]
    );
    let all_locks = page(EpisodeQuery {
        fault: Some("lock".into()),
        ..Default::default()
    })
    .await;
    assert_eq!(all_locks.len(), 6, "no release_at filter: every lock cell");
    let friction = page(EpisodeQuery {
        fault: Some("friction".into()),
        level: Some(Some(300.0)),
        ..Default::default()
    })
    .await;
    assert_eq!(friction, ["friction:j1:300", "friction:j1:300"]);
    let no_level = page(EpisodeQuery {
        level: Some(None),
        release_at: Some(None),
        ..Default::default()
    })
    .await;
    assert_eq!(no_level, ["none", "none", "lock:j1", "lock:j1"]);
}

/// The real server on 127.0.0.1:0 over `s`; the returned sender stops it.
async fn serve(
    s: &faultgrid_orchestrator::Scheduler,
) -> (String, tokio::sync::oneshot::Sender<()>) {
    use faultgrid_orchestrator::server::{self, ServeConfig};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(server::run(
        listener,
        s.clone(),
        ServeConfig::default(),
        async move {
            let _ = stopped.await;
        },
    ));
    (base, stop)
}

#[tokio::test]
async fn the_dashboard_is_served_from_the_binary() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let (base, _stop) = serve(&s).await;
    let http = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let r = http.get(format!("{base}/")).send().await.unwrap();
    assert_eq!(r.status(), 303);
    assert_eq!(r.headers()["location"], "/dashboard/");
    // Every page is the one index; it loads only assets the orchestrator itself serves.
    for page in ["/dashboard/", "/dashboard/sweeps/7", "/dashboard/workers"] {
        let r = http.get(format!("{base}{page}")).send().await.unwrap();
        assert_eq!(r.status(), 200, "{page}");
        assert!(
            r.headers()["content-type"]
                .to_str()
                .unwrap()
                .starts_with("text/html")
        );
        let html = r.text().await.unwrap();
        assert!(
            !html.contains("http://") && !html.contains("https://"),
            "{page} loads something from elsewhere"
        );
        for asset in ["/dashboard/assets/app.js", "/dashboard/assets/style.css"] {
            assert!(html.contains(asset), "{page} does not load {asset}");
        }
    }
    for (asset, kind) in [
        ("/dashboard/assets/app.js", "text/javascript"),
        ("/dashboard/assets/style.css", "text/css"),
    ] {
        let r = http.get(format!("{base}{asset}")).send().await.unwrap();
        assert_eq!(r.status(), 200);
        assert!(
            r.headers()["content-type"]
                .to_str()
                .unwrap()
                .starts_with(kind)
        );
        let text = r.text().await.unwrap();
        assert!(
            !text.contains("https://"),
            "{asset} reaches out: it must work offline"
        );
    }
}

#[tokio::test]
async fn the_grafana_dashboard_covers_every_metrics_series() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let (base, _stop) = serve(&s).await;
    let text = reqwest::get(format!("{base}/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let families: std::collections::BTreeSet<String> = text
        .lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .map(|l| l.split(' ').next().unwrap().to_owned())
        .collect();
    assert!(families.len() >= 10, "{families:?}");
    let grafana: serde_json::Value =
        serde_json::from_str(include_str!("../../dashboards/grafana/faultgrid.json")).unwrap();
    let mut used = std::collections::BTreeSet::new();
    let mut ids = std::collections::BTreeSet::new();
    for p in grafana["panels"].as_array().unwrap() {
        assert!(ids.insert(p["id"].as_u64().unwrap()), "duplicate panel id");
        assert_eq!(p["datasource"]["uid"], "${datasource}", "{}", p["title"]);
        for t in p["targets"].as_array().unwrap() {
            let expr = t["expr"].as_str().unwrap();
            let names: Vec<&str> = expr
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .filter(|w| w.starts_with("faultgrid_"))
                .collect();
            assert!(!names.is_empty(), "{expr}");
            for n in names {
                assert!(
                    families.contains(n),
                    "{expr}: `{n}` is not a /metrics series"
                );
                used.insert(n.to_owned());
            }
        }
    }
    let unused: Vec<_> = families.difference(&used).collect();
    assert!(
        unused.is_empty(),
        "/metrics series with no panel: {unused:?}"
    );
}
