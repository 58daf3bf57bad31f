//! Fixture round trips: each file under `tests/fixtures/` parses as its type and serialises back to
//! the same JSON value. The fixtures are what the other side of the wire (a worker, the CLI, a
//! script) may send today; changing a type so that one no longer parses breaks a promise.

use std::path::PathBuf;

use faultgrid_schemas::api::{LaunchResponse, ResultsTable, SweepStatus};
use faultgrid_schemas::messages::{
    AckStatus, ClaimGrant, ClaimRequest, EpisodeOutcome, EpisodeReport, Heartbeat, HeartbeatAck,
    ReportBatchAck,
};
use faultgrid_schemas::sweep::SweepSpec;
use serde::Serialize;
use serde::de::DeserializeOwned;

fn fixture(name: &str) -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn round_trip<T: DeserializeOwned + Serialize>(name: &str) -> T {
    let text = fixture(name);
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    let parsed: T = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(
        serde_json::to_value(&parsed).unwrap(),
        value,
        "{name} does not round-trip"
    );
    parsed
}

#[test]
fn claim_request() {
    let c: ClaimRequest = round_trip("claim_request.json");
    assert_eq!(c.max_jobs, 4);
}

#[test]
fn claim_grant_with_the_sweeps_backbone_table() {
    let g: ClaimGrant = round_trip("claim_grant_backbone_table.json");
    let job = &g.jobs[0];
    assert_eq!(job.cell.id(), job.cell_id);
    let table = job.backbone.as_ref().expect("the fixture ships a table");
    assert_eq!(
        table.spec().map(|s| s.unwrap().to_string()).as_deref(),
        Some("openpi:ws://gpu-host:8000")
    );
    // Where the server is does not enter the cell's content address; what it serves does.
    assert_eq!(job.cell.backbone_config, table.identity());
}

#[test]
fn claim_grant() {
    let g: ClaimGrant = round_trip("claim_grant.json");
    let job = &g.jobs[0];
    assert_eq!(
        job.cell.id(),
        job.cell_id,
        "the fixture's cell id is the hash of its cell"
    );
    assert_eq!(job.cell.fault.to_string(), "lock:j2");
    assert_eq!(job.episodes, vec![0, 1, 2]);
    assert!(job.backbone.is_none(), "grants without a table still parse");
}

#[test]
fn episode_reports() {
    let r: EpisodeReport = round_trip("episode_report_success.json");
    assert_eq!(r.outcome, EpisodeOutcome::Success);
    assert_eq!(r.metrics.extensions["final_ee_error_m"], 0.012);
    assert_eq!(r.metrics.replans, Some(18));
    assert_eq!(
        r.metrics.measurements, None,
        "not a full worker's measurements"
    );
    // What a worker sends: typed measurements and bookkeeping, the teacher's attachment beside.
    let r: EpisodeReport = round_trip("episode_report_measured.json");
    let m = r
        .metrics
        .measurements
        .as_ref()
        .expect("a worker's measurements");
    assert_eq!(m.joint_span.map(|s| s[3]), Some(3.002));
    assert_eq!(m.atoms, [false]);
    assert_eq!(
        (r.metrics.max_steps, r.metrics.replans),
        (Some(300), Some(39))
    );
    assert_eq!(
        r.metrics.extensions.keys().collect::<Vec<_>>(),
        ["jparc_teacher"]
    );
    let r: EpisodeReport = round_trip("episode_report_infra_error.json");
    assert_eq!(
        r.outcome,
        EpisodeOutcome::InfraError {
            reason: "mujoco: simulation unstable at step 131".into()
        }
    );
}

#[test]
fn acks_and_heartbeats() {
    let a: ReportBatchAck = round_trip("report_batch_ack.json");
    assert_eq!(a.acks[1].status, AckStatus::Duplicate);
    assert!(matches!(a.acks[3].status, AckStatus::Rejected { .. }));
    let h: Heartbeat = round_trip("heartbeat.json");
    assert_eq!(h.leases, vec![7, 8]);
    let h: HeartbeatAck = round_trip("heartbeat_ack.json");
    assert_eq!(h.lost, vec![8]);
}

#[test]
fn api_bodies() {
    let s: SweepSpec = round_trip("sweep_spec.json");
    s.validate().unwrap();
    let l: LaunchResponse = round_trip("api_launch_response.json");
    assert_eq!(l.skipped[0].calibrator, "cik");
    let st: SweepStatus = round_trip("api_sweep_status.json");
    assert_eq!(st.progress.recorded, 12);
    assert!(st.paused_backbones.is_empty());
    let st: SweepStatus = round_trip("api_sweep_status_paused.json");
    assert_eq!(st.paused_backbones[0].backbone, "pi05");
    assert!(st.paused_backbones[0].last_reason.contains("unreachable"));
    let t: ResultsTable = round_trip("api_results_table.json");
    assert_eq!(t.rows.len(), 2);
}

#[test]
fn the_example_toml_spec_parses() {
    let s = SweepSpec::from_toml_str(&fixture("table1.toml")).unwrap();
    assert_eq!(s.name, "table1-pi05");
}
