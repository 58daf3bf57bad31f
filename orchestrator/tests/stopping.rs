//! Adaptive stopping against a real SQLite file: a settled cell stops being handed out and its
//! results end where it stopped; where it stops depends on the outcomes, not on the order reports
//! arrive in; a later sweep sharing the cells is settled by what they recorded, and asking for
//! more precision continues their prefix.

#[path = "common_support.rs"]
mod support;

use faultgrid_orchestrator::Scheduler;
use faultgrid_schemas::api::{Axis, SweepState};
use faultgrid_schemas::messages::{EpisodeOutcome, JobGrant};
use faultgrid_schemas::sweep::{StopReason, StoppingRule, Twin};
use support::*;

/// One task, fault-free plus locks on j1 and j3, up to 50 episodes in shards of 5, each faulted
/// cell compared with the fault-free one.
const ADAPTIVE: &str = r#"
name = "adaptive"
suites = ["libero_goal"]
tasks = [0]
episodes = { max = 50, min = 5, versus_fault_free = 0.1 }
shard_size = 5
joints = [1, 3]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
"#;

/// The fake policy: fault-free and lock:j3 succeed on 4 episodes of 5 (the same ones), lock:j1
/// never does.
fn outcome(grant: &JobGrant, episode: u32) -> EpisodeOutcome {
    let solved = grant.cell.fault.to_string() != "lock:j1" && episode % 5 != 4;
    if solved {
        EpisodeOutcome::Success
    } else {
        EpisodeOutcome::TaskFailure
    }
}

fn outcomes_of(fault: &str, n: usize) -> Vec<bool> {
    (0..n).map(|e| fault != "lock:j1" && e % 5 != 4).collect()
}

/// Claims `per_claim` jobs at a time and reports them, `order` picking the order of the grants'
/// reports, until nothing is handed out; returns the episodes reported.
async fn drain(s: &Scheduler, per_claim: u32, order: fn(&mut Vec<JobGrant>)) -> u64 {
    let mut reported = 0;
    loop {
        let mut jobs = s.claim(&claim("w1", per_claim)).await.unwrap().jobs;
        if jobs.is_empty() {
            return reported;
        }
        order(&mut jobs);
        for g in &jobs {
            let reports: Vec<_> = g
                .episodes
                .iter()
                .map(|&e| report(g, "w1", e, outcome(g, e)))
                .collect();
            reported += reports.len() as u64;
            s.report_batch(&reports).await.unwrap();
        }
    }
}

fn rule() -> StoppingRule {
    *spec(ADAPTIVE).episodes.rule().unwrap()
}

/// Where the rule stops lock:j1 on these outcomes, by the pure function.
fn expected_j1_stop() -> u32 {
    let healthy = outcomes_of("none", 50);
    let twin = Twin {
        outcomes: &healthy,
        stopped: false,
    };
    let stop = rule()
        .look(&outcomes_of("lock:j1", 50), Some(twin), 0)
        .stop
        .unwrap();
    assert_eq!(stop.reason, StopReason::Worse);
    stop.n
}

#[tokio::test]
async fn a_settled_cell_is_no_longer_handed_out_and_its_results_end_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _clock) = scheduler(&dir).await;
    let id = s.launch(&spec(ADAPTIVE)).await.unwrap().id;
    let reported = drain(&s, 1, |_| {}).await;

    let n_stop = expected_j1_stop();
    assert!((5..50).contains(&n_stop), "{n_stop}");
    // Claims go breadth-first (early episodes of every cell first), a job at a time: lock:j1's
    // last job is the one its stop fell in; nothing after it was handed out.
    let j1_run = n_stop.div_ceil(5) * 5;
    assert_eq!(reported, 50 + 50 + u64::from(j1_run));

    let cells = s.views().cells(id).await.unwrap().cells;
    let by_fault = |f: &str| cells.iter().find(|c| c.fault == f).unwrap();
    let j1 = by_fault("lock:j1");
    let stop = j1.stop.expect("lock:j1 stopped");
    assert_eq!(
        (stop.reason, stop.n, stop.successes),
        (StopReason::Worse, n_stop, 0)
    );
    assert_eq!(
        j1.n,
        u64::from(n_stop),
        "the sweep's episodes of a stopped cell end at its stop"
    );
    let (_, hi) = stop.versus_fault_free.unwrap();
    assert!(hi < 0.0, "settled below the fault-free twin: {stop:?}");
    for f in ["none", "lock:j3"] {
        let c = by_fault(f);
        assert_eq!(
            c.stop.map(|s| (s.reason, s.n)),
            Some((StopReason::Max, 50)),
            "{f}"
        );
    }

    let status = s.views().sweep_status(id).await.unwrap();
    assert_eq!(status.state, SweepState::Finished, "{status:?}");
    assert_eq!(status.progress.episodes_total, 100 + u64::from(n_stop));
    assert_eq!(status.progress.recorded, 100 + u64::from(n_stop));
    let st = status
        .stopping
        .expect("an adaptive sweep reports its stops");
    assert_eq!(st.open, 0);
    assert_eq!(st.episodes_saved, u64::from(50 - n_stop));
    let reasons: Vec<_> = st.stopped.iter().map(|c| (c.reason, c.cells)).collect();
    assert_eq!(reasons, [(StopReason::Worse, 1), (StopReason::Max, 2)]);

    let table = s
        .views()
        .results_with(id, &[Axis::Fault, Axis::Joint], true)
        .await
        .unwrap();
    let j1_row = table
        .rows
        .iter()
        .find(|r| r.group["fault"] == "lock" && r.group["joint"] == 1)
        .unwrap();
    assert_eq!((j1_row.n, j1_row.successes), (u64::from(n_stop), 0));
    // Paired with the fault-free episodes of the same init states, up to the stop.
    let d = j1_row
        .versus_fault_free
        .as_ref()
        .expect("a faulted row is paired");
    let healthy = outcomes_of("none", n_stop as usize);
    let solved = healthy.iter().filter(|&&s| s).count() as u64;
    assert_eq!(
        (d.pairs, d.only_fault_free, d.only_faulted),
        (u64::from(n_stop), solved, 0)
    );
    assert!((d.delta + solved as f64 / f64::from(n_stop)).abs() < 1e-12);
    assert!(d.ci95_high < 0.0 && d.p_value < 0.01, "{d:?}");
    let ff_row = table
        .rows
        .iter()
        .find(|r| r.group["fault"] == "none")
        .unwrap();
    assert_eq!(ff_row.versus_fault_free, None);
    // Both locks in one row: lock:j1 stopped at n_stop with 0, lock:j3 ran 50 at 80%. The
    // pooled rate weights lock:j3 by its 50 episodes; the cell mean weights each cell once.
    let by_fault = s.views().results(id, &[Axis::Fault]).await.unwrap();
    let lock = by_fault
        .rows
        .iter()
        .find(|r| r.group["fault"] == "lock")
        .unwrap();
    assert_eq!((lock.n, lock.successes), (u64::from(n_stop) + 50, 40));
    assert!(
        (lock.cell_mean_rate.unwrap() - 0.4).abs() < 1e-12,
        "{lock:?}"
    );
    assert!(lock.rate.unwrap() > 0.5, "pooled: {lock:?}");
    let page = s
        .views()
        .episodes(
            id,
            &faultgrid_schemas::api::EpisodeQuery {
                joint: Some(1),
                limit: Some(100),
                ..Default::default()
            },
        )
        .await
        .unwrap();
    assert_eq!(
        page.episodes.len(),
        n_stop as usize,
        "episode pages end at the stop too"
    );
}

#[tokio::test]
async fn where_a_cell_stops_does_not_depend_on_the_order_reports_arrive_in() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _clock) = scheduler(&dir).await;
    let id = s.launch(&spec(ADAPTIVE)).await.unwrap().id;
    // Every job leased at once, the faulted cells' reports first: lock:j1's looks wait for the
    // fault-free twin's episodes, then stop where the pure rule says.
    drain(&s, 100, |jobs| {
        jobs.sort_by_key(|g| (g.cell.fault.to_string() == "none", g.episodes[0]))
    })
    .await;
    let cells = s.views().cells(id).await.unwrap().cells;
    let j1 = cells.iter().find(|c| c.fault == "lock:j1").unwrap();
    assert_eq!(j1.stop.map(|s| s.n), Some(expected_j1_stop()));
    assert_eq!(
        j1.n,
        u64::from(expected_j1_stop()),
        "results end at the stop, not at what ran"
    );
}

#[tokio::test]
async fn a_later_sweep_is_settled_by_recorded_episodes_and_more_precision_continues_the_prefix() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _clock) = scheduler(&dir).await;
    s.launch(&spec(ADAPTIVE)).await.unwrap();
    drain(&s, 1, |_| {}).await;
    let recorded_j1 = expected_j1_stop().div_ceil(5) * 5;

    // A precision rule on the same cells: 0 of n has a sequence at most 0.4 wide from n = 11 on,
    // which lock:j1's recorded prefix already covers, so it stops at launch.
    let loose = ADAPTIVE
        .replace("adaptive", "loose")
        .replace("versus_fault_free = 0.1", "ci_halfwidth = 0.2");
    let id = s.launch(&spec(&loose)).await.unwrap().id;
    let j1 = s.views().cells(id).await.unwrap().cells;
    let j1 = j1.iter().find(|c| c.fault == "lock:j1").unwrap();
    assert!(recorded_j1 >= 11, "{recorded_j1}");
    assert_eq!(
        j1.stop.map(|s| (s.reason, s.n)),
        Some((StopReason::Precision, 11))
    );
    assert!(
        s.claim(&claim("w1", 10)).await.unwrap().jobs.is_empty(),
        "nothing left to run for a settled cell"
    );

    // Tighter: 0 of n must reach a width of 0.2, past what lock:j1 recorded, so its next jobs
    // (planned by the first sweep, never run) are handed out and continue its prefix.
    let tight = loose
        .replace("loose", "tight")
        .replace("ci_halfwidth = 0.2", "ci_halfwidth = 0.1");
    let id = s.launch(&spec(&tight)).await.unwrap().id;
    let first = s.claim(&claim("w1", 1)).await.unwrap().jobs;
    assert_eq!(first.len(), 1);
    assert_eq!(first[0].cell.fault.to_string(), "lock:j1");
    assert_eq!(
        first[0].episodes[0], recorded_j1,
        "the prefix continues where it ended"
    );
    for g in &first {
        let reports: Vec<_> = g
            .episodes
            .iter()
            .map(|&e| report(g, "w1", e, outcome(g, e)))
            .collect();
        s.report_batch(&reports).await.unwrap();
    }
    drain(&s, 1, |_| {}).await;
    let cells = s.views().cells(id).await.unwrap().cells;
    let j1 = cells.iter().find(|c| c.fault == "lock:j1").unwrap();
    let stop = j1.stop.unwrap();
    assert_eq!(stop.reason, StopReason::Precision);
    assert!(
        stop.n > recorded_j1 && stop.interval.1 - stop.interval.0 <= 0.2,
        "{stop:?}"
    );
}

#[tokio::test]
async fn a_failure_cut_short_is_recorded_only_from_a_cell_that_stops_stalled_episodes_by_that_rule()
{
    use faultgrid_schemas::messages::AckStatus;
    let dir = tempfile::tempdir().unwrap();
    let (s, _clock) = scheduler(&dir).await;
    let plain = SMALL.replace("tasks = [0, 1]", "tasks = [0]");
    let stopping = format!(
        "stop_stalled = \"w60-r10mm\"\n{}",
        plain.replace("small", "stalls")
    );
    s.launch(&spec(&plain)).await.unwrap();
    s.launch(&spec(&stopping)).await.unwrap();
    let jobs = s.claim(&claim("w1", 100)).await.unwrap().jobs;
    let (with, without): (Vec<&JobGrant>, Vec<&JobGrant>) =
        jobs.iter().partition(|g| g.cell.stop_stalled.is_some());
    assert_eq!(
        (with.len(), without.len()),
        (4, 4),
        "the rule is part of the cell's address"
    );
    assert!(
        with.iter()
            .all(|g| without.iter().all(|h| h.cell_id != g.cell_id))
    );

    let cut = |g: &JobGrant, steps: u32, rule: Option<&str>| {
        let mut r = report(g, "w1", g.episodes[0], EpisodeOutcome::TaskFailure);
        r.steps = steps;
        r.metrics.ended_stalled = rule.map(|t| t.parse().unwrap());
        r
    };
    let rejected = |a: AckStatus| matches!(a, AckStatus::Rejected { .. });
    // By the cell's own rule, after its window: a stalled episode, recorded.
    let ack = s
        .report(&cut(with[0], 120, Some("w60-r10mm")))
        .await
        .unwrap();
    assert_eq!(ack.status, AckStatus::Recorded);
    // Before the window could have passed, or by another rule: cannot have happened.
    assert!(rejected(
        s.report(&cut(with[1], 30, Some("w60-r10mm")))
            .await
            .unwrap()
            .status
    ));
    assert!(rejected(
        s.report(&cut(with[1], 120, Some("w40-r10mm")))
            .await
            .unwrap()
            .status
    ));
    // A cell that runs failures to the budget accepts no short failure, stalled or not.
    assert!(rejected(
        s.report(&cut(without[0], 120, Some("w60-r10mm")))
            .await
            .unwrap()
            .status
    ));
    assert!(rejected(
        s.report(&cut(without[0], 120, None)).await.unwrap().status
    ));
}
