//! The real HTTP server on 127.0.0.1:0 over a real SQLite file, spoken to with reqwest: every
//! endpoint, the error shape, the auth rule, OpenAPI completeness, and property tests that
//! garbage bodies get 4xx, never 5xx.

#[path = "common_support.rs"]
mod support;

use std::sync::Arc;

use faultgrid_orchestrator::api::openapi::ENDPOINTS;
use faultgrid_orchestrator::clock::SystemClock;
use faultgrid_orchestrator::server::{self, ServeConfig};
use faultgrid_orchestrator::{Scheduler, SchedulerConfig, Store};
use faultgrid_schemas::api::{
    ApiError, EpisodePage, LaunchPlan, LaunchResponse, ResultsTable, SweepList, SweepStatus,
    WorkerList,
};
use faultgrid_schemas::messages::{
    ClaimGrant, EpisodeOutcome, HeartbeatAck, ReportBatch, ReportBatchAck,
};
use reqwest::StatusCode;
use serde_json::{Value, json};
use support::{SMALL, outcome_of, report};
use tokio::sync::oneshot;

struct TestServer {
    base: String,
    http: reqwest::Client,
    stop: Option<oneshot::Sender<()>>,
    done: tokio::task::JoinHandle<faultgrid_orchestrator::Result<()>>,
    _dir: tempfile::TempDir,
}

impl TestServer {
    async fn start(token: Option<&str>) -> TestServer {
        Self::start_with(token, SchedulerConfig::default()).await
    }

    async fn start_with(token: Option<&str>, scheduler: SchedulerConfig) -> TestServer {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("api.db")).await.unwrap();
        let scheduler = Scheduler::new(store, Arc::new(SystemClock), scheduler);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (stop, stopped) = oneshot::channel();
        let config = ServeConfig {
            token: token.map(str::to_owned),
            ..ServeConfig::default()
        };
        let done = tokio::spawn(server::run(listener, scheduler, config, async move {
            let _ = stopped.await;
        }));
        TestServer {
            base,
            http: reqwest::Client::new(),
            stop: Some(stop),
            done,
            _dir: dir,
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn post(&self, path: &str, body: &Value) -> reqwest::Response {
        self.http
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap()
    }

    /// POST `body` to `path` with `Authorization: Bearer <token>`.
    async fn post_as(
        &self,
        token: &str,
        path: &str,
        body: &impl serde::Serialize,
    ) -> reqwest::Response {
        self.http
            .post(self.url(path))
            .bearer_auth(token)
            .json(body)
            .send()
            .await
            .unwrap()
    }

    async fn post_json<T: serde::de::DeserializeOwned>(&self, path: &str, body: &Value) -> T {
        self.post(path, body).await.json().await.unwrap()
    }

    async fn get(&self, path: &str) -> reqwest::Response {
        self.http.get(self.url(path)).send().await.unwrap()
    }

    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        self.done.await.unwrap().unwrap();
    }
}

fn small_json() -> Value {
    serde_json::to_value(support::spec(SMALL)).unwrap()
}

async fn error_of(r: reqwest::Response) -> (StatusCode, ApiError) {
    let status = r.status();
    let text = r.text().await.unwrap();
    let e: ApiError = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("error body `{text}` is not ApiError: {e}"));
    (status, e)
}

/// With a scene pack (the real one `make setup` exports), a launch naming a task the pack lacks is
/// rejected at `tasks` with the command that exports it, and creates nothing; one within the pack
/// is addressed under the pack's own hash.
#[tokio::test]
async fn launch_checks_tasks_against_the_scene_pack() {
    // The default pack without libero_goal/3 and libero_10/9, whatever this machine has
    // exported.
    let full = faultgrid_schemas::pack::default_dir(None);
    assert!(
        full.join("manifest.json").is_file(),
        "no scene pack at {}: run `make setup`",
        full.display()
    );
    let keep = tempfile::tempdir().unwrap();
    let dir = keep.path().join("partial-pack");
    let manifest = faultgrid_schemas::pack::link_subset(&full, &dir, |t| {
        !["libero_goal/3", "libero_10/9"].contains(&t.to_string().as_str())
    })
    .unwrap();
    let config = SchedulerConfig {
        pack: Some(dir.clone()),
        ..SchedulerConfig::default()
    };
    let s = TestServer::start_with(None, config).await;

    let mut bad = small_json();
    bad["suites"] = json!(["libero_goal", "libero_10"]);
    bad["tasks"] = json!([0, 3, 9]);
    let (status, e) = error_of(s.post("/api/sweeps", &bad).await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, "invalid_spec")
    );
    assert_eq!(e.error.issues.len(), 1, "{:?}", e.error.issues);
    let issue = &e.error.issues[0];
    assert_eq!(issue.field, "tasks");
    let missing: Vec<faultgrid_schemas::TaskId> = [
        "libero_goal/3",
        "libero_goal/9",
        "libero_10/3",
        "libero_10/9",
    ]
    .iter()
    .filter(|t| !manifest.tasks.contains_key(**t))
    .map(|t| t.parse().unwrap())
    .collect();
    let command = faultgrid_schemas::pack::export_command_for(&missing, &dir);
    assert!(
        command.contains(" make pack TASKS=libero_goal/3,"),
        "{command}"
    );
    assert!(
        issue.reason.contains(&format!("`{command}`")),
        "{}",
        issue.reason
    );
    let list: SweepList = s.get("/api/sweeps").await.json().await.unwrap();
    assert!(list.sweeps.is_empty(), "a rejected launch created a sweep");

    let r = s.post("/api/sweeps", &small_json()).await;
    assert_eq!(r.status(), StatusCode::CREATED);
    let launched: LaunchResponse = r.json().await.unwrap();
    let status: SweepStatus = s
        .get(&format!("/api/sweeps/{}", launched.id))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(status.scene_pack, manifest.pack_hash);
    s.stop().await;
}

#[tokio::test]
async fn launch_status_list_and_lifecycle() {
    let s = TestServer::start(None).await;
    let r = s.post("/api/sweeps", &small_json()).await;
    assert_eq!(r.status(), StatusCode::CREATED);
    let launched: LaunchResponse = r.json().await.unwrap();
    assert_eq!(
        (launched.cells, launched.jobs, launched.episodes),
        (4, 8, 16)
    );

    // TOML bodies are accepted too.
    let r = s
        .http
        .post(s.url("/api/sweeps"))
        .header("content-type", "application/toml")
        .body(include_str!("../../schemas/tests/fixtures/table1.toml"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::CREATED);
    let table1: LaunchResponse = r.json().await.unwrap();
    assert_eq!(table1.skipped_cells, 840);
    assert_eq!(table1.skipped[0].calibrator, "cik");

    let list: SweepList = s.get("/api/sweeps").await.json().await.unwrap();
    assert_eq!(
        list.sweeps.iter().map(|s| s.id).collect::<Vec<_>>(),
        vec![table1.id, launched.id]
    );

    let st: SweepStatus = s
        .get(&format!("/api/sweeps/{}", launched.id))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(st.progress.jobs_queued, 8);
    let st: SweepStatus = s
        .post(&format!("/api/sweeps/{}/pause", launched.id), &json!({}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(st.state.as_str(), "paused");
    let st: SweepStatus = s
        .post(&format!("/api/sweeps/{}/resume", launched.id), &json!({}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(st.state.as_str(), "running");
    let st: SweepStatus = s
        .post(&format!("/api/sweeps/{}/cancel", launched.id), &json!({}))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(st.state.as_str(), "cancelled");
    let (status, e) = error_of(
        s.post(&format!("/api/sweeps/{}/resume", launched.id), &json!({}))
            .await,
    )
    .await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::CONFLICT, "conflict")
    );
    assert!(
        e.error.message.contains("launch its spec again"),
        "{}",
        e.error.message
    );

    let (status, e) = error_of(s.get("/api/sweeps/999").await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::NOT_FOUND, "not_found")
    );
    let (status, e) = error_of(s.get("/api/sweeps/abc").await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::BAD_REQUEST, "bad_request")
    );
    s.stop().await;
}

#[tokio::test]
async fn malformed_and_invalid_bodies_are_4xx_with_the_error_shape() {
    let s = TestServer::start(None).await;
    let mut bad = small_json();
    bad["episodes"] = json!(0);
    bad["joints"] = json!([9]);
    let (status, e) = error_of(s.post("/api/sweeps", &bad).await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, "invalid_spec")
    );
    let fields: Vec<&str> = e.error.issues.iter().map(|i| i.field.as_str()).collect();
    assert_eq!(fields, vec!["episodes", "joints[0]"]);

    let r = s
        .http
        .post(s.url("/api/sweeps"))
        .header("content-type", "application/json")
        .body("{")
        .send()
        .await
        .unwrap();
    let (status, e) = error_of(r).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::BAD_REQUEST, "invalid_spec")
    );

    let r = s
        .http
        .post(s.url("/api/sweeps"))
        .header("content-type", "text/plain")
        .body("x")
        .send()
        .await
        .unwrap();
    assert_eq!(error_of(r).await.0, StatusCode::UNSUPPORTED_MEDIA_TYPE);

    let (status, e) = error_of(s.post("/api/worker/claim", &json!({ "worker": 3 })).await).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(e.error.message.contains("worker"), "{}", e.error.message);

    let (status, e) = error_of(s.get("/api/sweeps/1/results?group_by=colour").await).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(
        e.error.message.contains("unknown axis `colour`"),
        "{}",
        e.error.message
    );

    let (status, e) = error_of(s.get("/api/nope").await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::NOT_FOUND, "no_such_route")
    );
    let r = s.http.delete(s.url("/api/sweeps")).send().await.unwrap();
    assert_eq!(error_of(r).await.0, StatusCode::METHOD_NOT_ALLOWED);

    let huge = "x".repeat(faultgrid_orchestrator::api::BODY_LIMIT + 1);
    let r = s
        .http
        .post(s.url("/api/sweeps"))
        .header("content-type", "application/json")
        .body(huge)
        .send()
        .await
        .unwrap();
    assert_eq!(error_of(r).await.0, StatusCode::PAYLOAD_TOO_LARGE);
    s.stop().await;
}

#[tokio::test]
async fn worker_protocol_results_episodes_workers_and_metrics() {
    let s = TestServer::start(None).await;
    let launched: LaunchResponse = s.post_json("/api/sweeps", &small_json()).await;
    let id = launched.id;

    let grant: ClaimGrant = s
        .post(
            "/api/worker/claim",
            &json!({ "worker": "w1", "max_jobs": 100 }),
        )
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(grant.jobs.len(), 8);
    let hb: HeartbeatAck = s
        .post(
            "/api/worker/heartbeat",
            &json!({ "worker": "w1", "leases": [grant.jobs[0].lease_id] }),
        )
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(hb.renewed, vec![grant.jobs[0].lease_id]);

    let mut reports = Vec::new();
    for g in &grant.jobs {
        for &e in &g.episodes {
            reports.push(report(g, "w1", e, outcome_of(e)));
        }
    }
    // One infrastructure error on top, for a recorded episode: ignored as a duplicate.
    reports.push(report(
        &grant.jobs[0],
        "w1",
        0,
        EpisodeOutcome::InfraError {
            reason: "late crash".into(),
        },
    ));
    let acks: ReportBatchAck = s
        .post(
            "/api/worker/reports",
            &serde_json::to_value(ReportBatch { reports }).unwrap(),
        )
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(acks.acks.len(), 17);
    assert!(
        acks.acks[..16]
            .iter()
            .all(|a| a.status == faultgrid_schemas::messages::AckStatus::Recorded)
    );

    let st: SweepStatus = s
        .get(&format!("/api/sweeps/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(st.state.as_str(), "finished");
    assert_eq!(st.progress.recorded, 16);

    let t: ResultsTable = s
        .get(&format!("/api/sweeps/{id}/results?group_by=fault,joint"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(t.rows.len(), 2);
    assert_eq!(t.rows[0].n, 8);

    let r = s
        .get(&format!(
            "/api/sweeps/{id}/results.csv?group_by=fault,joint&paired=true"
        ))
        .await;
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/csv")
    );
    let csv = r.text().await.unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "fault,joint,n,successes,rate,ci95_low,ci95_high,infra_errors,pairs_vs_fault_free,\
         delta_vs_fault_free,delta_ci95_low,delta_ci95_high,mcnemar_p,cell_mean_rate"
    );
    assert!(lines[1].starts_with("lock,1,8,4,0.500000,"), "{csv}");
    // The same outcomes on both: 8 pairs, no difference, nothing discordant (p = 1).
    assert!(
        lines[1].contains(",8,0.000000,") && lines[1].ends_with(",1.000000,0.500000"),
        "{csv}"
    );
    assert!(lines[2].starts_with("none,,8,4,0.500000,"), "{csv}");
    assert!(
        lines[2].ends_with(",,,,,0.500000"),
        "no pairs for the fault-free row: {csv}"
    );

    // Pagination: 16 episodes in pages of 5, each once.
    let mut seen = Vec::new();
    let mut after = 0;
    loop {
        let page: EpisodePage = s
            .get(&format!("/api/sweeps/{id}/episodes?limit=5&after={after}"))
            .await
            .json()
            .await
            .unwrap();
        seen.extend(page.episodes.iter().map(|e| (e.cell_id.clone(), e.episode)));
        match page.next_after {
            Some(next) => after = next,
            None => break,
        }
    }
    assert_eq!(seen.len(), 16);
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 16);
    let page: EpisodePage = s
        .get(&format!(
            "/api/sweeps/{id}/episodes?outcome=success&fault=lock"
        ))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(page.episodes.len(), 4);
    assert!(
        page.episodes
            .iter()
            .all(|e| e.outcome == EpisodeOutcome::Success && e.fault == "lock:j1")
    );
    assert_eq!(
        page.episodes[0].metrics.extensions["final_ee_error_m"],
        0.01
    );
    assert_eq!(page.episodes[0].provenance.mujoco_version, "3.3.0");
    let (status, _) = error_of(
        s.get(&format!("/api/sweeps/{id}/episodes?outcome=meh"))
            .await,
    )
    .await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    let (status, _) = error_of(s.get(&format!("/api/sweeps/{id}/episodes?limit=0")).await).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);

    let w: WorkerList = s.get("/api/workers").await.json().await.unwrap();
    assert_eq!(w.workers.len(), 1);
    assert_eq!(
        (w.workers[0].worker.as_str(), w.workers[0].episodes_recorded),
        ("w1", 16)
    );

    let metrics = s.get("/metrics").await.text().await.unwrap();
    for needle in [
        "# TYPE faultgrid_jobs gauge",
        "faultgrid_jobs{state=\"done\"} 8",
        "faultgrid_episodes_recorded 16",
        "faultgrid_reports_total{status=\"recorded\"} 16",
        "faultgrid_reports_total{status=\"duplicate\"} 1",
    ] {
        assert!(
            metrics.contains(needle),
            "metrics lack `{needle}`:\n{metrics}"
        );
    }
    let health: Value = s.get("/healthz").await.json().await.unwrap();
    assert_eq!(health, json!({ "status": "ok" }));
    s.stop().await;
}

/// The issue's example, scaled to two tasks: 1,998 friction levels on every joint. The default
/// limit refuses it with its size; a dry run shows the counts and writes nothing.
#[tokio::test]
async fn oversized_launches_are_refused_with_their_size_and_a_dry_run_writes_nothing() {
    let s = TestServer::start(None).await;
    let mut huge = small_json();
    let levels: Vec<f64> = (0..1998).map(|i| 1.0 + f64::from(i)).collect();
    huge["faults"] = json!([{ "kind": "friction", "scale": levels }]);
    huge["joints"] = json!([0, 1, 2, 3, 4, 5, 6]);
    huge["episodes"] = json!(50);
    let r = s.post("/api/sweeps/plan", &huge).await;
    assert_eq!(r.status(), StatusCode::OK);
    let plan: LaunchPlan = r.json().await.unwrap();
    assert_eq!(plan.cells, 2 * 1998 * 7);
    assert_eq!(plan.episodes, 2 * 1998 * 7 * 50);
    assert_eq!(plan.max_launch_episodes, 1_000_000);
    assert!(!plan.within_limit);

    let (status, e) = error_of(s.post("/api/sweeps", &huge).await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, "invalid_spec")
    );
    let issue = &e.error.issues[0];
    assert_eq!(issue.field, "episodes");
    for needle in [
        "27972 cells × 50 episodes = 1398600 episodes",
        "limit of 1000000",
        "--max-launch-episodes",
    ] {
        assert!(issue.reason.contains(needle), "{needle}: {}", issue.reason);
    }

    let small: LaunchPlan = s.post_json("/api/sweeps/plan", &small_json()).await;
    assert_eq!(
        (small.cells, small.episodes, small.jobs_at_most),
        (4, 16, 8)
    );
    assert!(small.within_limit);
    let list: SweepList = s.get("/api/sweeps").await.json().await.unwrap();
    assert!(
        list.sweeps.is_empty(),
        "a dry run or a refused launch created a sweep"
    );
    let metrics = s.get("/metrics").await.text().await.unwrap();
    assert!(metrics.contains("faultgrid_cells 0"), "{metrics}");
    // The plan is what the launch then makes.
    let launched: LaunchResponse = s.post_json("/api/sweeps", &small_json()).await;
    assert_eq!(
        (launched.cells, launched.episodes, launched.jobs),
        (4, 16, 8)
    );
    s.stop().await;
}

#[tokio::test]
async fn mutating_endpoints_need_the_token_when_one_is_set() {
    let s = TestServer::start(Some("s3cret")).await;
    let (status, e) = error_of(s.post("/api/sweeps", &small_json()).await).await;
    assert_eq!(
        (status, e.error.code.as_str()),
        (StatusCode::UNAUTHORIZED, "unauthorized")
    );
    let r = s.post_as("wrong", "/api/sweeps", &small_json()).await;
    assert_eq!(r.headers()["www-authenticate"], "Bearer");
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    for e in ENDPOINTS.iter().filter(|e| e.method == "post") {
        let path = e.path.replace("{id}", "1");
        let r = s.post(&path, &json!({})).await;
        assert_eq!(
            r.status(),
            StatusCode::UNAUTHORIZED,
            "POST {path} without a token"
        );
    }
    let r = s.post_as("s3cret", "/api/sweeps", &small_json()).await;
    assert_eq!(r.status(), StatusCode::CREATED);
    // Reads stay open.
    assert_eq!(s.get("/api/sweeps").await.status(), StatusCode::OK);
    assert_eq!(s.get("/metrics").await.status(), StatusCode::OK);
    s.stop().await;
}

fn refs(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            if let Some(Value::String(r)) = m.get("$ref") {
                out.push(r.clone());
            }
            m.values().for_each(|v| refs(v, out));
        }
        Value::Array(a) => a.iter().for_each(|v| refs(v, out)),
        _ => {}
    }
}

#[tokio::test]
async fn openapi_documents_every_route_and_its_refs_resolve() {
    let s = TestServer::start(None).await;
    let id = s
        .post("/api/sweeps", &small_json())
        .await
        .json::<LaunchResponse>()
        .await
        .unwrap()
        .id;
    let doc: Value = s.get("/api/openapi.json").await.json().await.unwrap();
    assert_eq!(doc["openapi"], "3.1.0");
    let paths = doc["paths"].as_object().unwrap();
    assert_eq!(
        paths
            .values()
            .map(|p| p.as_object().unwrap().len())
            .sum::<usize>(),
        ENDPOINTS.len()
    );
    // Every documented route exists (answers something other than the router's fallbacks).
    for (path, item) in paths {
        for method in item.as_object().unwrap().keys() {
            let url = s.url(&path.replace("{id}", &id.to_string()));
            let r = match method.as_str() {
                "get" => s.http.get(&url).send().await.unwrap(),
                _ => s.http.post(&url).json(&json!({})).send().await.unwrap(),
            };
            let status = r.status();
            let text = r.text().await.unwrap();
            assert!(
                status != StatusCode::METHOD_NOT_ALLOWED && !text.contains("no_such_route"),
                "{method} {path}: {status} {text}"
            );
        }
    }
    let mut all = Vec::new();
    refs(&doc, &mut all);
    assert!(all.len() > 20);
    for r in all {
        let name = r
            .strip_prefix("#/components/schemas/")
            .unwrap_or_else(|| panic!("unexpected $ref {r}"));
        assert!(
            doc["components"]["schemas"].get(name).is_some(),
            "{r} does not resolve"
        );
    }
    for name in [
        "SweepSpec",
        "EpisodeReport",
        "ClaimGrant",
        "ResultsTable",
        "ApiError",
        "FaultSpec",
        "TaskId",
    ] {
        assert!(
            doc["components"]["schemas"].get(name).is_some(),
            "{name} missing"
        );
    }
    s.stop().await;
}

#[test]
fn garbage_bodies_get_4xx_never_5xx() {
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};

    let rt = tokio::runtime::Runtime::new().unwrap();
    let s = rt.block_on(TestServer::start(None));
    let id = rt.block_on(async {
        s.post("/api/sweeps", &small_json())
            .await
            .json::<LaunchResponse>()
            .await
            .unwrap()
            .id
    });
    let posts: Vec<String> = ENDPOINTS
        .iter()
        .filter(|e| e.method == "post")
        .map(|e| e.path.replace("{id}", &id.to_string()))
        .collect();

    // Arbitrary JSON values, and near-miss bodies: a valid body with one field replaced by junk.
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<f64>()
            .prop_filter("finite", |f| f.is_finite())
            .prop_map(Value::from),
        "\\PC{0,12}".prop_map(Value::from),
    ];
    let value = leaf.prop_recursive(3, 24, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::from),
            prop::collection::btree_map("[a-z_]{1,10}", inner, 0..4)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    });
    let fields = [
        "name",
        "suites",
        "tasks",
        "episodes",
        "joints",
        "faults",
        "backbones",
        "calibrators",
        "shard_size",
        "worker",
        "max_jobs",
        "lease_id",
        "cell_id",
        "episode",
        "outcome",
        "reports",
        "leases",
    ];
    let strategy = (
        0..posts.len(),
        value,
        0..fields.len(),
        any::<bool>(),
        "\\PC{0,40}",
    );

    let mut runner = TestRunner::new(Config {
        cases: 200,
        ..Config::default()
    });
    runner
        .run(&strategy, |(endpoint, junk, field, near_miss, raw)| {
            let path = &posts[endpoint];
            let status = rt.block_on(async {
                let request = s.http.post(s.url(path));
                let request = if raw.len() % 5 == 0 {
                    request
                        .header("content-type", "application/json")
                        .body(raw.clone())
                } else if near_miss {
                    let mut body = small_json();
                    body[fields[field]] = junk.clone();
                    request.json(&body)
                } else {
                    request.json(&junk)
                };
                request.send().await.unwrap().status()
            });
            prop_assert!(
                !status.is_server_error(),
                "POST {} answered {}",
                path,
                status
            );
            Ok(())
        })
        .unwrap();
    let health = rt.block_on(async { s.get("/healthz").await.status() });
    assert_eq!(health, StatusCode::OK);
    rt.block_on(s.stop());
}

/// The API keeps the contract its document states, checked from outside by a third-party
/// property-based tester: schemathesis (pinned in `tools/requirements-apitest.txt`, installed in
/// `.venv-apitest` by `make test`'s set-up) reads `/api/openapi.json` of a real server that
/// requires a token and holds a sweep with episodes, generates requests for every operation, valid
/// ones and ones the document forbids, and checks every answer: no 5xx, only documented statuses,
/// bodies matching their schemas, valid requests accepted, invalid ones refused, no POST taken
/// without the token. A fixed seed and example count make the run the same each time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_api_keeps_the_contract_its_document_states() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let tester = root.join(".venv-apitest/bin/schemathesis");
    assert!(
        tester.is_file(),
        "{} is missing: run `make setup` (tools/setup.sh test installs the API tester)",
        tester.display()
    );
    let s = TestServer::start(Some("contract")).await;
    let launched: LaunchResponse = s
        .post_as("contract", "/api/sweeps", &small_json())
        .await
        .json()
        .await
        .unwrap();
    let grants: ClaimGrant = s
        .post_as("contract", "/api/worker/claim", &support::claim("w", 2))
        .await
        .json()
        .await
        .unwrap();
    let reports = grants
        .jobs
        .iter()
        .flat_map(|g| g.episodes.iter().map(|&e| report(g, "w", e, outcome_of(e))))
        .collect();
    let r = s
        .post_as("contract", "/api/worker/reports", &ReportBatch { reports })
        .await;
    assert_eq!(r.status(), StatusCode::OK);

    let work = tempfile::tempdir().unwrap();
    let out = tokio::process::Command::new(&tester)
        .arg("--config-file")
        .arg(root.join("orchestrator/tests/schemathesis.toml"))
        .arg("run")
        .arg(s.url("/api/openapi.json"))
        .args([
            "--checks",
            "all",
            "--max-examples",
            "25",
            "--seed",
            "20261217",
        ])
        .args([
            "--workers",
            "1",
            "--generation-database",
            "none",
            "--no-color",
        ])
        .args(["--header", "Authorization: Bearer contract"])
        .current_dir(work.path())
        .output()
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "schemathesis found contract failures (sweep {}):\n{text}\n{}",
        launched.id,
        String::from_utf8_lossy(&out.stderr)
    );
    // It did test the operations: a run that tested nothing would pass too.
    assert!(text.contains("passed"), "{text}");
    s.stop().await;
}
