//! The scheduler against a real SQLite file: grid counts, sharding order, exactly-once ingestion
//! under duplicate and late reports, infrastructure errors, lease expiry, pause/resume/cancel and
//! reuse across overlapping sweeps.

#[path = "common_support.rs"]
mod support;

use std::collections::HashSet;

use faultgrid_orchestrator::scheduler::Rejection;
use faultgrid_orchestrator::{Error, Readdressed, SchedulerConfig, SweepAction, grid};
use faultgrid_schemas::api::{Axis, SweepState};
use faultgrid_schemas::messages::{
    AckStatus, ClaimRequest, EpisodeOutcome, EpisodeReport, Heartbeat, JobGrant, LeaseRelease,
};
use support::*;

const PAPER: &str = r#"
name = "paper"
suites = ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
tasks = "all"
episodes = 50
joints = [0, 1, 2, 3, 4, 5, 6]
faults = [{ kind = "none" }, { kind = "range", ratio = [0.05, 0.03] }, { kind = "lock" },
          { kind = "friction", scale = [150, 200, 300] }]
backbones = ["openvla-oft", "pi05"]
calibrators = ["none", "cik", "jparc"]
"#;

#[test]
fn paper_grid_counts() {
    let g = grid::expand(&spec(PAPER), "pack");
    // Per (suite, task, backbone): none/jparc get 1 + 7 × 6 cells, cik gets 1 + 7 × 3.
    assert_eq!(g.cells.len(), 40 * 2 * (43 + 43 + 22));
    assert_eq!(g.skipped_cells(), 40 * 2 * 21);
    assert_eq!(g.skipped.len(), 1);
    assert_eq!(g.skipped[0].calibrator, "cik");
    assert_eq!(g.skipped[0].fault, "friction");
    let fault_free = g.cells.iter().filter(|c| c.fault_kind == "none").count();
    assert_eq!(
        fault_free,
        40 * 2 * 3,
        "one fault-free cell per (suite, task, backbone, calibrator)"
    );
    assert!(
        g.cells
            .iter()
            .filter(|c| c.fault_kind == "none")
            .all(|c| c.joint.is_none())
    );
    let ids: HashSet<_> = g.cells.iter().map(|c| &c.id).collect();
    assert_eq!(ids.len(), g.cells.len(), "cell ids are distinct");
}

#[test]
fn issue_example_grid_counts() {
    let g = grid::expand(
        &spec(include_str!("../../schemas/tests/fixtures/table1.toml")),
        "pack",
    );
    assert_eq!(g.cells.len(), 40 * (43 + 22));
    assert_eq!(g.skipped_cells(), 40 * 21);
    assert!(
        g.skipped[0]
            .reason
            .contains("cik needs an identified joint constraint")
    );
}

#[test]
fn cell_ids_depend_on_the_scene_pack() {
    let a = grid::expand(&spec(SMALL), "pack-a");
    let b = grid::expand(&spec(SMALL), "pack-b");
    assert_ne!(a.cells[0].id, b.cells[0].id);
    assert_eq!(a, grid::expand(&spec(SMALL), "pack-a"));
}

#[tokio::test]
async fn launch_persists_cells_and_shards() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let r = s.launch(&spec(SMALL)).await.unwrap();
    assert_eq!(
        (r.cells, r.new_cells, r.reused_cells, r.skipped_cells),
        (4, 4, 0, 0)
    );
    assert_eq!(r.jobs, 8);
    assert_eq!(r.episodes, 16);
    let st = s.views().sweep_status(r.id).await.unwrap();
    assert_eq!(st.state, SweepState::Running);
    assert_eq!(st.progress.jobs_queued, 8);
    assert_eq!(st.progress.episodes_total, 16);
}

#[tokio::test]
async fn every_cell_gets_early_episodes_before_any_gets_late_ones() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    s.launch(&spec(SMALL)).await.unwrap();
    let first = s.claim(&claim("w", 4)).await.unwrap();
    assert_eq!(first.jobs.len(), 4);
    assert!(
        first.jobs.iter().all(|j| j.episodes == vec![0, 1]),
        "{:?}",
        first.jobs
    );
    let cells: HashSet<_> = first.jobs.iter().map(|j| j.cell_id.clone()).collect();
    assert_eq!(cells.len(), 4, "one early shard of each cell");
    let second = s.claim(&claim("w", 8)).await.unwrap();
    assert_eq!(second.jobs.len(), 4);
    assert!(second.jobs.iter().all(|j| j.episodes == vec![2, 3]));
    assert!(s.claim(&claim("w", 8)).await.unwrap().jobs.is_empty());
}

#[tokio::test]
async fn duplicate_and_late_reports_are_recorded_once() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler(&dir).await;
    let sweep = s.launch(&spec(SMALL)).await.unwrap().id;
    let g = s.claim(&claim("a", 1)).await.unwrap().jobs.remove(0);

    let r0 = report(&g, "a", 0, EpisodeOutcome::Success);
    assert_eq!(s.report(&r0).await.unwrap().status, AckStatus::Recorded);
    // Retransmission (lost ack): nothing changes.
    assert_eq!(s.report(&r0).await.unwrap().status, AckStatus::Duplicate);
    let mut r0_other = r0.clone();
    r0_other.outcome = EpisodeOutcome::TaskFailure;
    r0_other.steps = g.cell.task.suite.max_steps();
    assert_eq!(
        s.report(&r0_other).await.unwrap().status,
        AckStatus::Duplicate,
        "first result wins"
    );

    // The lease lapses; the job goes to another worker, which is granted only episode 1.
    clock.advance(TTL_MS as i64 + 1);
    assert_eq!(s.expire_leases(s.now_ms()).await.unwrap(), 1);
    let g2 = s.claim(&claim("b", 1)).await.unwrap().jobs.remove(0);
    assert_eq!(g2.job_id, g.job_id);
    assert_eq!(g2.episodes, vec![1]);

    // A late result from the lapsed lease for the unrecorded episode is accepted...
    let late = report(&g, "a", 1, EpisodeOutcome::TaskFailure);
    assert_eq!(s.report(&late).await.unwrap().status, AckStatus::Recorded);
    // ...and the new lease's result for it is then a duplicate.
    let again = report(&g2, "b", 1, EpisodeOutcome::Success);
    assert_eq!(s.report(&again).await.unwrap().status, AckStatus::Duplicate);

    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(st.progress.recorded, 2);
    assert_eq!(st.progress.successes, 1);
    assert_eq!(st.progress.jobs_done, 1);
    assert_eq!(
        st.progress.jobs_leased, 0,
        "the job completed, ending the new lease too"
    );
    let page = s
        .views()
        .episodes(sweep, &faultgrid_schemas::api::EpisodeQuery::default())
        .await
        .unwrap();
    assert_eq!(page.episodes.len(), 2);
    assert_eq!(page.episodes[1].worker, "a");
    assert_eq!(page.episodes[1].outcome, EpisodeOutcome::TaskFailure);

    // A late result for an episode that is already recorded is ignored.
    assert_eq!(s.report(&late).await.unwrap().status, AckStatus::Duplicate);
    assert_eq!(
        s.views()
            .sweep_status(sweep)
            .await
            .unwrap()
            .progress
            .recorded,
        2
    );
}

#[tokio::test]
async fn within_one_batch_the_first_report_of_an_episode_wins() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let sweep = s.launch(&spec(SMALL)).await.unwrap().id;
    let g = s.claim(&claim("a", 1)).await.unwrap().jobs.remove(0);
    let crash = EpisodeOutcome::InfraError { reason: "x".into() };
    let acks = s
        .report_batch(&[
            report(&g, "a", 0, EpisodeOutcome::TaskFailure),
            report(&g, "a", 0, EpisodeOutcome::Success),
            report(&g, "a", 0, crash.clone()),
            report(&g, "a", 1, EpisodeOutcome::Success),
        ])
        .await
        .unwrap();
    let statuses: Vec<_> = acks.into_iter().map(|a| a.status).collect();
    assert_eq!(
        statuses,
        vec![
            AckStatus::Recorded,
            AckStatus::Duplicate,
            AckStatus::Duplicate,
            AckStatus::Recorded
        ]
    );
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(
        (
            st.progress.recorded,
            st.progress.successes,
            st.progress.infra_errors
        ),
        (2, 1, 0)
    );
    assert_eq!(st.progress.jobs_done, 1);
}

#[tokio::test]
async fn reports_that_do_not_match_their_lease_or_cannot_be_true_are_rejected_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler_with(
        &dir,
        SchedulerConfig {
            scene_pack: "pack-1".into(),
            lease_ttl_ms: TTL_MS,
            ..SchedulerConfig::default()
        },
    )
    .await;
    let sweep = s.launch(&spec(SMALL)).await.unwrap().id;
    let jobs = s.claim(&claim("a", 2)).await.unwrap().jobs;
    let (g, other) = (&jobs[0], &jobs[1]);
    let with = |f: &dyn Fn(&mut EpisodeReport)| {
        let mut r = report(g, "a", 0, EpisodeOutcome::Success);
        f(&mut r);
        r
    };
    let cases = [
        (
            with(&|r| r.lease_id = 999),
            "unknown lease 999",
            Rejection::Lease,
        ),
        (
            with(&|r| r.cell_id = other.cell_id.clone()),
            "is not lease",
            Rejection::Cell,
        ),
        (
            report(g, "intruder", 0, EpisodeOutcome::Success),
            "belongs to worker `a`",
            Rejection::Lease,
        ),
        (
            report(g, "a", 2, EpisodeOutcome::Success),
            "episode 2 was not granted",
            Rejection::Episode,
        ),
        (
            with(&|r| r.provenance.scene_pack = "pack-2".into()),
            "scene pack pack-2 is not the cell's pack-1",
            Rejection::Provenance,
        ),
        (
            with(&|r| r.provenance.backbone = "bc@1:abc".into()),
            "backbone bc@1:abc is not the cell's scripted",
            Rejection::Provenance,
        ),
        (
            with(&|r| r.provenance.calibrator = "cik".into()),
            "calibrator cik is not the cell's none",
            Rejection::Provenance,
        ),
        (
            with(&|r| {
                r.outcome = EpisodeOutcome::TaskFailure;
                r.steps = 1;
            }),
            "a task failure after 1 steps",
            Rejection::Implausible,
        ),
        (
            with(&|r| r.steps = 0),
            "a success after 0 steps",
            Rejection::Implausible,
        ),
        (
            with(&|r| r.steps = 301),
            "a success after 301 steps: libero_goal allows 1 to 300",
            Rejection::Implausible,
        ),
        (
            with(&|r| r.wall_time_s = 0.001),
            "100 steps in 0.001 s",
            Rejection::Implausible,
        ),
        (
            with(&|r| r.wall_time_s = f64::NAN),
            "wall_time_s",
            Rejection::Implausible,
        ),
    ];
    let mut expected = std::collections::BTreeMap::new();
    for (r, needle, kind) in &cases {
        match s.report(r).await.unwrap().status {
            AckStatus::Rejected { reason } => {
                assert!(reason.contains(needle), "{reason} lacks {needle}")
            }
            other => panic!("{needle}: {other:?}"),
        }
        *expected.entry(kind.label()).or_insert(0u64) += 1;
    }
    let counted: std::collections::BTreeMap<_, _> = s
        .rejections()
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| (k.label(), *n))
        .collect();
    assert_eq!(counted, expected);
    assert_eq!(
        s.views()
            .sweep_status(sweep)
            .await
            .unwrap()
            .progress
            .recorded,
        0,
        "a rejected report records nothing"
    );
    // The same episode, reported as it ran (a task hash instead of the pack's is fine too), is
    // recorded: nothing was taken from it.
    let honest = with(&|r| {
        r.provenance.scene_pack = "a-pack-with-more-tasks".into();
        r.metrics.task_hash = Some("pack-1".into());
        r.provenance.backbone = "scripted@7".into();
    });
    assert_eq!(s.report(&honest).await.unwrap().status, AckStatus::Recorded);
    let failed = report(g, "a", 1, EpisodeOutcome::TaskFailure);
    assert_eq!(failed.steps, 300, "a failure runs libero_goal's budget");
    assert_eq!(s.report(&failed).await.unwrap().status, AckStatus::Recorded);
}

#[tokio::test]
async fn a_worker_on_another_scene_pack_is_never_granted_the_cells_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler_with(
        &dir,
        SchedulerConfig {
            scene_pack: "pack-1".into(),
            ..SchedulerConfig::default()
        },
    )
    .await;
    s.launch(&spec(SMALL)).await.unwrap();
    let on = |packs: &[&str]| ClaimRequest {
        scene_packs: packs.iter().map(|p| (*p).to_owned()).collect(),
        ..claim("w", 8)
    };
    assert!(
        s.claim(&on(&["pack-2", "task-hash-x"]))
            .await
            .unwrap()
            .jobs
            .is_empty(),
        "a worker on another pack was granted jobs"
    );
    // Its own pack's hash, or a task's own hash, is a match; an older worker names none.
    assert_eq!(
        s.claim(&on(&["pack-2", "pack-1"]))
            .await
            .unwrap()
            .jobs
            .len(),
        8
    );
    let dir2 = tempfile::tempdir().unwrap();
    let (s2, _) = scheduler_with(&dir2, SchedulerConfig::default()).await;
    s2.launch(&spec(SMALL)).await.unwrap();
    assert_eq!(
        s2.claim(&on(&["pack-2"])).await.unwrap().jobs.len(),
        8,
        "cells addressed with unknown-pack go to any worker"
    );
}

/// With a pack, each cell is addressed with its task's own hash: the cells of a spec keep their
/// ids (and episodes) when the pack gains a task, a worker whose copy of a task differs gets none
/// of that task's jobs, and cells an earlier version addressed with the whole pack's hash are
/// moved to the same addresses, once, with their episodes.
#[tokio::test]
async fn cells_are_addressed_by_task_hash_and_keep_it_when_the_pack_grows() {
    let dir = tempfile::tempdir().unwrap();
    let pack = dir.path().join("pack");
    let small = spec(SMALL); // libero_goal 0 and 1: 4 cells, 16 episodes
    // An earlier version: every cell under the whole pack's hash `pack-a`.
    let (old, _) = scheduler_with(
        &dir,
        SchedulerConfig {
            scene_pack: "pack-a".into(),
            ..SchedulerConfig::default()
        },
    )
    .await;
    let first = old.launch(&small).await.unwrap().id;
    let g = old.claim(&claim("w", 1)).await.unwrap().jobs.remove(0);
    for &e in &g.episodes {
        old.report(&report(&g, "w", e, outcome_of(e)))
            .await
            .unwrap();
    }
    let old_ids: HashSet<String> = grid::expand(&small, "pack-a")
        .cells
        .into_iter()
        .map(|c| c.id.0)
        .collect();
    old.store().close().await;

    // Now: the same store, the pack `pack-a` on disk.
    let tasks = [("libero_goal/0", "task-g0"), ("libero_goal/1", "task-g1")];
    let manifest = write_manifest(&pack, &tasks, "pack-a");
    let (s, _) = scheduler_with(
        &dir,
        SchedulerConfig {
            pack: Some(pack.clone()),
            ..SchedulerConfig::default()
        },
    )
    .await;
    let moved = s.readdress_cells(&manifest).await.unwrap().unwrap();
    assert_eq!((moved.cells, moved.kept), (4, 0));
    assert_eq!(
        s.readdress_cells(&manifest).await.unwrap(),
        None,
        "runs once per pack"
    );
    let hash_of = |t: faultgrid_schemas::TaskId| manifest.task_hash(t).unwrap();
    let new_ids: HashSet<String> = grid::expand_with(&small, hash_of)
        .cells
        .into_iter()
        .map(|c| c.id.0)
        .collect();
    assert!(new_ids.is_disjoint(&old_ids), "the address changed");
    // The old sweep's episodes now sit under the new addresses.
    let recorded = s
        .views()
        .sweep_status(first)
        .await
        .unwrap()
        .progress
        .recorded;
    assert_eq!(recorded, g.episodes.len() as u64);
    let again = s.launch(&small).await.unwrap();
    assert_eq!(
        (
            again.new_cells,
            again.reused_cells,
            again.jobs,
            again.episodes_reused
        ),
        (0, 4, 0, recorded)
    );

    // The pack gains a task (a new whole-pack hash): the cells keep their addresses.
    let grown = write_manifest(
        &pack,
        &[tasks[0], tasks[1], ("libero_goal/2", "task-g2")],
        "pack-b",
    );
    assert_eq!(
        s.readdress_cells(&grown).await.unwrap(),
        Some(Readdressed {
            at_ms: 1_000_000,
            ..Readdressed::default()
        }),
        "no cell was under pack-b"
    );
    let grown_launch = s.launch(&small).await.unwrap();
    assert_eq!((grown_launch.new_cells, grown_launch.reused_cells), (0, 4));
    let status = s.views().sweep_status(grown_launch.id).await.unwrap();
    assert_eq!(
        status.scene_pack, "pack-b",
        "the sweep records the whole pack"
    );

    // A worker whose libero_goal/0 differs gets only libero_goal/1's jobs, under that task's hash.
    let on = |packs: &[&str]| ClaimRequest {
        scene_packs: packs.iter().map(|p| (*p).to_owned()).collect(),
        ..claim("w2", 64)
    };
    let grants = s
        .claim(&on(&["pack-c", "task-g0-edited", "task-g1"]))
        .await
        .unwrap()
        .jobs;
    assert!(!grants.is_empty());
    assert!(
        grants
            .iter()
            .all(|g| g.cell.task.index == 1 && g.cell.scene_pack == "task-g1"),
        "{grants:?}"
    );
    // Its reports name its own pack and the task's hash: recorded. A report from a copy of the
    // task that is not the cell's is refused.
    let g = &grants[0];
    let mut honest = report(g, "w2", g.episodes[0], EpisodeOutcome::Success);
    honest.provenance.scene_pack = "pack-c".into();
    honest.metrics.task_hash = Some("task-g1".into());
    let mut stale = report(g, "w2", g.episodes[1], EpisodeOutcome::Success);
    stale.provenance.scene_pack = "pack-c".into();
    stale.metrics.task_hash = Some("task-g1-old".into());
    assert_eq!(s.report(&honest).await.unwrap().status, AckStatus::Recorded);
    let ack = s.report(&stale).await.unwrap();
    assert!(
        matches!(&ack.status, AckStatus::Rejected { reason } if reason.contains("scene pack")),
        "{ack:?}"
    );
}

/// `range` took the study's meaning in issue 15, and what it meant before is `range-stiff`: a store
/// of an earlier version (`migrations/0005_range_stiff.sql` not yet applied) has its `range` cells
/// turned into `range-stiff` cells on open, with the ids their new descriptions hash to and their
/// episodes. A relaunch under `range-stiff` reuses them; one under `range` runs new cells.
#[tokio::test]
async fn range_cells_of_earlier_versions_become_range_stiff_with_their_episodes() {
    const RANGE: &str = r#"
name = "range"
suites = ["libero_goal"]
tasks = [0]
episodes = 4
shard_size = 4
joints = [1, 2]
faults = [{ kind = "none" }, { kind = "range", ratio = [0.05, 0.03] }]
backbones = ["scripted"]
"#;
    let dir = tempfile::tempdir().unwrap();
    let (old, _) = scheduler_with(&dir, SchedulerConfig::default()).await;
    let first = old.launch(&spec(RANGE)).await.unwrap().id;
    let recorded = run_to_completion(&old, "w").await;
    assert_eq!(recorded, 5 * 4);
    // Back to a store of the version before: migration 5 not applied.
    sqlx::query("DELETE FROM _sqlx_migrations WHERE version = 5")
        .execute(old.store().writer_pool())
        .await
        .unwrap();
    old.store().close().await;

    let (s, _) = scheduler_with(&dir, SchedulerConfig::default()).await;
    let pending: Option<String> =
        sqlx::query_scalar("SELECT value FROM store_meta WHERE key = 'pending/range-stiff-ids'")
            .fetch_optional(s.store().writer_pool())
            .await
            .unwrap();
    assert_eq!(pending, None, "the ids were recomputed on open");
    let stiff = spec(&RANGE.replace(r#"kind = "range""#, r#"kind = "range-stiff""#));
    async fn stiff_cells(s: &faultgrid_orchestrator::Scheduler) -> HashSet<(String, String)> {
        sqlx::query_as("SELECT id, fault FROM cells WHERE fault_kind = 'range-stiff'")
            .fetch_all(s.store().writer_pool())
            .await
            .unwrap()
            .into_iter()
            .collect()
    }
    let stored = stiff_cells(&s).await;
    let expected: HashSet<(String, String)> = grid::expand(&stiff, "unknown-pack")
        .cells
        .into_iter()
        .filter(|c| c.description.fault.kind.name() == "range-stiff")
        .map(|c| (c.id.0, c.description.fault.to_string()))
        .collect();
    assert_eq!(expected.len(), 4);
    assert_eq!(
        stored, expected,
        "each cell has the id of its new description"
    );
    // Nothing is lost or counted twice, and the old sweep still shows its episodes.
    let status = s.views().sweep_status(first).await.unwrap();
    assert_eq!(status.progress.recorded, recorded);
    let again = s.launch(&stiff).await.unwrap();
    assert_eq!(
        (again.new_cells, again.reused_cells, again.episodes_reused),
        (0, 5, recorded)
    );
    let study = s.launch(&spec(RANGE)).await.unwrap();
    assert_eq!(
        (study.new_cells, study.reused_cells, study.episodes_reused),
        (4, 1, 4),
        "only the fault-free cell is shared with the study's range"
    );
    s.store().close().await;
    // Opening again changes nothing.
    let (s, _) = scheduler_with(&dir, SchedulerConfig::default()).await;
    assert_eq!(stiff_cells(&s).await, expected);
}

#[tokio::test]
async fn infra_errors_are_retried_never_counted_and_fail_after_max_attempts() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler(&dir).await; // max_attempts = 3
    let sweep = s.launch(&spec(SMALL)).await.unwrap().id;
    let g = s.claim(&claim("a", 1)).await.unwrap().jobs.remove(0);
    let crash = EpisodeOutcome::InfraError {
        reason: "segfault in policy server".into(),
    };
    let acks = s
        .report_batch(&[
            report(&g, "a", 0, EpisodeOutcome::Success),
            report(&g, "a", 1, crash.clone()),
        ])
        .await
        .unwrap();
    assert_eq!(acks[0].status, AckStatus::Recorded);
    assert_eq!(acks[1].status, AckStatus::Requeued);
    // Retransmitted error: logged once.
    assert_eq!(
        s.report(&report(&g, "a", 1, crash.clone()))
            .await
            .unwrap()
            .status,
        AckStatus::Duplicate
    );

    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(
        (
            st.progress.recorded,
            st.progress.task_failures,
            st.progress.infra_errors
        ),
        (1, 0, 1)
    );
    let table = s.views().results(sweep, &[]).await.unwrap();
    assert_eq!(
        (
            table.rows[0].n,
            table.rows[0].successes,
            table.rows[0].infra_errors
        ),
        (1, 1, 1)
    );

    // The job is queued again with only the failed episode, after its retry backoff; then it is
    // first in line (episode 0..2).
    clock.advance(RETRY_MAX_MS);
    let mut g = s.claim(&claim("b", 1)).await.unwrap().jobs.remove(0);
    assert_eq!(g.episodes, vec![1]);
    // Two more failed attempts use up max_attempts = 3.
    for attempt in 2..=3 {
        s.report(&report(&g, "b", 1, crash.clone())).await.unwrap();
        clock.advance(RETRY_MAX_MS);
        let next = s.claim(&claim("b", 1)).await.unwrap().jobs;
        if attempt < 3 {
            g = next.into_iter().next().unwrap();
            assert_eq!(g.episodes, vec![1]);
        } else {
            assert!(
                next.iter().all(|j| j.job_id != g.job_id),
                "a failed job is not handed out"
            );
        }
    }
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(st.progress.jobs_failed, 1);
    assert_eq!(st.progress.infra_errors, 3);

    // The last claim above leased another job to `b`; hand it back.
    s.release(&LeaseRelease {
        worker: "b".into(),
        leases: vec![],
    })
    .await
    .unwrap();
    // Resume retries failed jobs.
    s.set_sweep_state(sweep, SweepAction::Resume).await.unwrap();
    assert_eq!(
        s.views()
            .sweep_status(sweep)
            .await
            .unwrap()
            .progress
            .jobs_failed,
        0
    );
    run_to_completion(&s, "c").await;
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(st.state, SweepState::Finished);
    assert_eq!(st.progress.recorded, 16);
}

/// One cell, three jobs of two episodes: J0 (0, 1), J1 (2, 3), J2 (4, 5).
const ONE_CELL: &str = r#"
name = "one-cell"
suites = ["libero_goal"]
tasks = [0]
episodes = 6
shard_size = 2
joints = [1]
faults = [{ kind = "none" }]
backbones = ["scripted"]
"#;

fn infra(reason: &str) -> EpisodeOutcome {
    EpisodeOutcome::InfraError {
        reason: reason.into(),
    }
}

/// Claims at most one job for `worker`; its episodes' first index, if any.
async fn claim_one(s: &faultgrid_orchestrator::Scheduler, worker: &str) -> Option<JobGrant> {
    s.claim(&claim(worker, 1)).await.unwrap().jobs.pop()
}

#[tokio::test]
async fn infra_error_retries_back_off_exponentially_up_to_the_cap() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler_with(
        &dir,
        SchedulerConfig {
            lease_ttl_ms: TTL_MS,
            max_attempts: 10,
            retry_backoff_ms: 1_000,
            retry_backoff_max_ms: 3_000,
            pause_after_failures: 0,
            ..SchedulerConfig::default()
        },
    )
    .await;
    let sweep = s.launch(&spec(ONE_CELL)).await.unwrap().id;
    let fail = |g: &JobGrant, worker: &str| {
        g.episodes
            .iter()
            .map(|&e| report(g, worker, e, infra("policy server down")))
            .collect::<Vec<_>>()
    };
    let j0 = claim_one(&s, "a").await.unwrap();
    assert_eq!(j0.episodes, vec![0, 1]);
    s.report_batch(&fail(&j0, "a")).await.unwrap();
    // Backing off 1 s: the next claim skips J0.
    let j1 = claim_one(&s, "a").await.unwrap();
    assert_eq!(j1.episodes, vec![2, 3]);
    clock.advance(999);
    assert!(claim_one(&s, "b").await.unwrap().episodes == vec![4, 5]);
    assert!(claim_one(&s, "b").await.is_none(), "J0 still backing off");
    clock.advance(1);
    let again = claim_one(&s, "b").await.expect("J0 is back after 1 s");
    assert_eq!(again.job_id, j0.job_id);
    // Second failed attempt: 2 s; third: 4 s and fourth: 8 s, both capped at 3 s.
    let mut held = again;
    for wait in [2_000, 3_000, 3_000] {
        assert_eq!(held.job_id, j0.job_id);
        s.report_batch(&fail(&held, "b")).await.unwrap();
        clock.advance(wait - 1);
        assert!(claim_one(&s, "b").await.is_none(), "waits {wait} ms");
        clock.advance(1);
        held = claim_one(&s, "b").await.expect("back after the wait");
    }
    assert_eq!(held.job_id, j0.job_id);
    // A lapsed lease says nothing about the job: J1 and J2 are re-queued with no backoff.
    clock.advance(TTL_MS as i64);
    s.heartbeat(&Heartbeat {
        worker: "b".into(),
        leases: vec![held.lease_id],
    })
    .await
    .unwrap();
    assert_eq!(s.expire_leases(s.now_ms()).await.unwrap(), 2);
    let after_expiry = s.claim(&claim("c", 2)).await.unwrap().jobs;
    assert_eq!(after_expiry.len(), 2);
    assert_eq!(after_expiry[0].job_id, j1.job_id);
    // Resume skips a pending backoff.
    s.report_batch(&fail(&held, "b")).await.unwrap();
    assert!(claim_one(&s, "c").await.is_none());
    s.set_sweep_state(sweep, SweepAction::Resume).await.unwrap();
    assert_eq!(claim_one(&s, "c").await.unwrap().job_id, j0.job_id);
    // Infrastructure errors never became outcomes.
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!((st.progress.recorded, st.progress.jobs_failed), (0, 0));
    assert_eq!(st.progress.infra_errors, 10);
}

/// A built-in backbone and a remote one described by its table, one task, 2 jobs each.
const TWO_BACKBONES: &str = r#"
name = "two-backbones"
suites = ["libero_goal"]
tasks = [0]
episodes = 4
shard_size = 2
joints = [1]
faults = [{ kind = "none" }]
backbones = ["scripted", "pi05"]
[backbone.pi05]
kind = "openpi"
url = "ws://gpu-host:8000"
timeout_s = 7
"#;

fn claim_of(
    worker: &str,
    max_jobs: u32,
    backbone: &str,
) -> faultgrid_schemas::messages::ClaimRequest {
    faultgrid_schemas::messages::ClaimRequest {
        backbones: vec![backbone.into()],
        ..claim(worker, max_jobs)
    }
}

#[tokio::test]
async fn a_backbone_that_keeps_failing_is_paused_until_resume() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler_with(
        &dir,
        SchedulerConfig {
            lease_ttl_ms: TTL_MS,
            max_attempts: 100,
            retry_backoff_ms: 0,
            pause_after_failures: 3,
            ..SchedulerConfig::default()
        },
    )
    .await;
    let sweep = s.launch(&spec(TWO_BACKBONES)).await.unwrap().id;
    let jobs = s.claim(&claim_of("a", 2, "pi05")).await.unwrap().jobs;
    let (p0, p2) = (&jobs[0], &jobs[1]);
    // The grant carries the spec's table: the worker learns the url from it.
    let table = p0.backbone.as_ref().expect("pi05 has a table");
    assert_eq!(table.url.as_deref(), Some("ws://gpu-host:8000"));
    assert_eq!(table.timeout_s, Some(7.0));

    // An outcome resets the count, in report order within a batch.
    s.report_batch(&[
        report(p0, "a", 0, infra("r1")),
        report(p0, "a", 1, EpisodeOutcome::TaskFailure),
    ])
    .await
    .unwrap();
    s.report_batch(&[
        report(p2, "a", 2, infra("r2")),
        report(p2, "a", 3, infra("r3")),
    ])
    .await
    .unwrap();
    assert!(
        s.views()
            .sweep_status(sweep)
            .await
            .unwrap()
            .paused_backbones
            .is_empty(),
        "2 in a row"
    );
    let jobs = s.claim(&claim_of("a", 2, "pi05")).await.unwrap().jobs;
    assert_eq!(jobs.len(), 2);
    let reason = "policy at step 0: openpi ws://gpu-host:8000 unreachable: connection refused";
    s.report(&report(&jobs[0], "a", 0, infra(reason)))
        .await
        .unwrap();
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(st.paused_backbones.len(), 1, "{st:?}");
    let paused = &st.paused_backbones[0];
    assert_eq!(paused.backbone, "pi05");
    assert_eq!(paused.consecutive_failures, 3);
    assert_eq!(paused.last_reason, reason);
    assert_eq!(paused.since_ms, s.now_ms());
    assert_eq!(st.state, SweepState::Running);

    // While paused the record stays as it was, even as in-flight leases report.
    s.report(&report(&jobs[1], "a", 2, infra("later")))
        .await
        .unwrap();
    let st = s.views().sweep_status(sweep).await.unwrap();
    assert_eq!(st.paused_backbones[0].consecutive_failures, 3);
    assert_eq!(st.paused_backbones[0].last_reason, reason);
    // Its cells are not handed out; other backbones' are.
    assert!(
        s.claim(&claim_of("a", 8, "pi05"))
            .await
            .unwrap()
            .jobs
            .is_empty()
    );
    let any = s.claim(&claim("b", 8)).await.unwrap().jobs;
    assert_eq!(any.len(), 2);
    assert!(
        any.iter()
            .all(|j| j.cell.backbone == "scripted" && j.backbone.is_none())
    );
    assert_eq!(
        s.views()
            .sweep_status(sweep)
            .await
            .unwrap()
            .progress
            .recorded,
        1
    );

    // Resume clears it; the count starts again.
    let st = s.set_sweep_state(sweep, SweepAction::Resume).await.unwrap();
    assert!(st.paused_backbones.is_empty());
    let jobs = s.claim(&claim_of("a", 8, "pi05")).await.unwrap().jobs;
    assert!(!jobs.is_empty());
    assert!(jobs.iter().all(|j| j.backbone.is_some()));
}

#[tokio::test]
async fn leases_expire_unless_renewed() {
    let dir = tempfile::tempdir().unwrap();
    let (s, clock) = scheduler(&dir).await;
    s.launch(&spec(SMALL)).await.unwrap();
    let jobs = s.claim(&claim("a", 2)).await.unwrap().jobs;
    let (kept, dropped) = (jobs[0].lease_id, jobs[1].lease_id);

    clock.advance(TTL_MS as i64 - 1);
    assert_eq!(s.expire_leases(s.now_ms()).await.unwrap(), 0, "not yet");
    let ack = s
        .heartbeat(&Heartbeat {
            worker: "a".into(),
            leases: vec![kept],
        })
        .await
        .unwrap();
    assert_eq!(ack.renewed, vec![kept]);
    clock.advance(2);
    assert_eq!(
        s.expire_leases(s.now_ms()).await.unwrap(),
        1,
        "only the unrenewed lease lapses"
    );

    let ack = s
        .heartbeat(&Heartbeat {
            worker: "a".into(),
            leases: vec![kept, dropped, 12345],
        })
        .await
        .unwrap();
    assert_eq!(ack.renewed, vec![kept]);
    assert_eq!(ack.lost, vec![dropped, 12345]);
    // Someone else's heartbeat does not renew a lease.
    let ack = s
        .heartbeat(&Heartbeat {
            worker: "b".into(),
            leases: vec![kept],
        })
        .await
        .unwrap();
    assert_eq!(ack.lost, vec![kept]);

    // The lapsed job is claimable again, ahead of later shards.
    let next = s.claim(&claim("b", 1)).await.unwrap().jobs.remove(0);
    assert_eq!(next.job_id, jobs[1].job_id);
}

#[tokio::test]
async fn release_hands_work_back_without_a_failed_attempt() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    s.launch(&spec(SMALL)).await.unwrap();
    let jobs = s.claim(&claim("a", 2)).await.unwrap().jobs;
    let ack = s
        .release(&LeaseRelease {
            worker: "a".into(),
            leases: vec![],
        })
        .await
        .unwrap();
    assert_eq!(ack.released, vec![jobs[0].lease_id, jobs[1].lease_id]);
    let again = s.claim(&claim("b", 2)).await.unwrap().jobs;
    let ids: HashSet<_> = again.iter().map(|j| j.job_id).collect();
    assert_eq!(ids, jobs.iter().map(|j| j.job_id).collect());
}

#[tokio::test]
async fn pause_resume_cancel() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let id = s.launch(&spec(SMALL)).await.unwrap().id;
    assert_eq!(
        s.set_sweep_state(id, SweepAction::Pause)
            .await
            .unwrap()
            .state,
        SweepState::Paused
    );
    assert!(s.claim(&claim("a", 8)).await.unwrap().jobs.is_empty());
    assert_eq!(
        s.set_sweep_state(id, SweepAction::Resume)
            .await
            .unwrap()
            .state,
        SweepState::Running
    );
    assert_eq!(s.claim(&claim("a", 1)).await.unwrap().jobs.len(), 1);
    assert_eq!(
        s.set_sweep_state(id, SweepAction::Cancel)
            .await
            .unwrap()
            .state,
        SweepState::Cancelled
    );
    assert!(s.claim(&claim("a", 8)).await.unwrap().jobs.is_empty());
    let e = s
        .set_sweep_state(id, SweepAction::Resume)
        .await
        .unwrap_err();
    assert!(matches!(e, Error::Conflict(_)), "{e}");
    assert!(matches!(
        s.views().sweep_status(999).await.unwrap_err(),
        Error::SweepNotFound(999)
    ));
}

#[tokio::test]
async fn overlapping_sweeps_reuse_finished_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let a = s.launch(&spec(SMALL)).await.unwrap();
    assert_eq!(run_to_completion(&s, "w").await, 16);

    // Extending with a new backbone runs only the new cells.
    let extended = SMALL.replace(
        r#"backbones = ["scripted"]"#,
        r#"backbones = ["scripted", "pi05"]"#,
    );
    let b = s.launch(&spec(&extended)).await.unwrap();
    assert_eq!((b.cells, b.new_cells, b.reused_cells), (8, 4, 4));
    assert_eq!(b.jobs, 8, "jobs only for the new cells");
    assert_eq!(b.episodes_reused, 16);
    let grant = s.claim(&claim("w", 100)).await.unwrap();
    assert!(grant.jobs.iter().all(|j| j.cell.backbone == "pi05"));
    s.release(&LeaseRelease {
        worker: "w".into(),
        leases: vec![],
    })
    .await
    .unwrap();
    assert_eq!(run_to_completion(&s, "w").await, 16);
    let st = s.views().sweep_status(b.id).await.unwrap();
    assert_eq!((st.state, st.progress.recorded), (SweepState::Finished, 32));
    assert_eq!(
        s.views()
            .sweep_status(a.id)
            .await
            .unwrap()
            .progress
            .recorded,
        16,
        "a's counts are its own cells"
    );

    // Relaunching the same spec runs nothing.
    let c = s.launch(&spec(SMALL)).await.unwrap();
    assert_eq!((c.new_cells, c.jobs, c.episodes_reused), (0, 0, 16));
    assert_eq!(
        s.views().sweep_status(c.id).await.unwrap().state,
        SweepState::Finished
    );
}

#[tokio::test]
async fn sweeps_with_fewer_episodes_count_only_their_own() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    // The long sweep's shard [0, 4) straddles the short sweep's 3 episodes.
    let long = s
        .launch(&spec(&SMALL.replace("shard_size = 2", "shard_size = 4")))
        .await
        .unwrap();
    let short = s
        .launch(&spec(&SMALL.replace("episodes = 4", "episodes = 3")))
        .await
        .unwrap();
    assert_eq!(short.jobs, 0);
    run_to_completion(&s, "w").await;
    let t = s.views().results(short.id, &[Axis::Fault]).await.unwrap();
    let n: u64 = t.rows.iter().map(|r| r.n).sum();
    assert_eq!(n, 4 * 3);
    // Episodes 0 and 2 succeed.
    assert_eq!(t.rows.iter().map(|r| r.successes).sum::<u64>(), 4 * 2);
    assert_eq!(
        s.views()
            .sweep_status(short.id)
            .await
            .unwrap()
            .progress
            .recorded,
        12
    );
    assert_eq!(
        s.views()
            .sweep_status(long.id)
            .await
            .unwrap()
            .progress
            .recorded,
        16
    );
}

#[tokio::test]
async fn results_group_by_any_subset_of_axes() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let id = s.launch(&spec(SMALL)).await.unwrap().id;
    run_to_completion(&s, "w").await;
    let t = s
        .views()
        .results(id, &[Axis::Fault, Axis::Joint])
        .await
        .unwrap();
    assert_eq!(t.rows.len(), 2);
    assert_eq!(t.rows[0].group["fault"], "lock");
    assert_eq!(t.rows[0].group["joint"], 1);
    assert_eq!(t.rows[1].group["fault"], "none");
    assert!(t.rows[1].group["joint"].is_null());
    for row in &t.rows {
        assert_eq!((row.n, row.successes), (8, 4));
        assert_eq!(row.rate, Some(0.5));
        let (lo, hi) = (row.ci95_low.unwrap(), row.ci95_high.unwrap());
        assert!(lo < 0.5 && hi > 0.5 && lo > 0.0 && hi < 1.0);
    }
    let all: Vec<Axis> = Axis::ALL.to_vec();
    assert_eq!(
        s.views().results(id, &all).await.unwrap().rows.len(),
        4,
        "one row per cell"
    );
    let total = s.views().results(id, &[]).await.unwrap();
    assert_eq!(total.rows.len(), 1);
    assert_eq!(total.rows[0].n, 16);
}

#[tokio::test]
async fn claims_filter_by_backbone() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    s.launch(&spec(&SMALL.replace(
        r#"backbones = ["scripted"]"#,
        r#"backbones = ["scripted", "pi05"]"#,
    )))
    .await
    .unwrap();
    let mut req = claim("w", 100);
    req.backbones = vec!["pi05".into()];
    let jobs = s.claim(&req).await.unwrap().jobs;
    assert_eq!(jobs.len(), 8);
    assert!(jobs.iter().all(|j| j.cell.backbone == "pi05"));
}

#[tokio::test]
async fn coalesced_claims_deal_disjoint_jobs_in_arrival_order() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    s.launch(&spec(&SMALL.replace(
        r#"backbones = ["scripted"]"#,
        r#"backbones = ["scripted", "pi05"]"#,
    )))
    .await
    .unwrap();
    let mut pi = claim("c", 3);
    pi.backbones = vec!["pi05".into()];
    let requests = vec![claim("a", 2), claim("", 1), pi, claim("b", 100)];
    let grants = s.claim_many(&requests).await.unwrap();
    assert_eq!(grants.len(), 4, "one answer per request");
    assert!(
        matches!(&grants[1], Err(Error::BadRequest(_))),
        "an empty worker is refused on its own: {:?}",
        grants[1]
    );
    let jobs = |i: usize| grants[i].as_ref().unwrap().jobs.clone();
    let (a, c, b) = (jobs(0), jobs(2), jobs(3));
    // 16 jobs: 8 scripted, 8 pi05, dealt as if one by one: `a` 2, `c` 3 of pi05, `b` the rest.
    assert_eq!(a.len(), 2);
    assert_eq!(c.len(), 3);
    assert!(c.iter().all(|j| j.cell.backbone == "pi05"));
    assert_eq!(a.len() + b.len() + c.len(), 16, "every job dealt once");
    let ids: HashSet<i64> = a.iter().chain(&b).chain(&c).map(|j| j.job_id).collect();
    assert_eq!(ids.len(), 16, "no job granted twice");
    let leases: HashSet<i64> = a.iter().chain(&b).chain(&c).map(|j| j.lease_id).collect();
    assert_eq!(leases.len(), 16, "one lease per job");
    // Arrival order within a group: `a` asked first and got the queue's head (episodes 0, 1).
    assert!(a.iter().all(|j| j.episodes == vec![0, 1]), "{a:?}");
    assert!(s.claim(&claim("d", 8)).await.unwrap().jobs.is_empty());
    // The leases belong to their own workers: `a` reporting on `b`'s lease is rejected.
    let foreign = report(&b[0], "a", b[0].episodes[0], EpisodeOutcome::Success);
    let ack = s.report(&foreign).await.unwrap();
    assert!(matches!(ack.status, AckStatus::Rejected { .. }), "{ack:?}");
}

/// A worker of an older protocol is refused at announce, saying what to do, and is not listed:
/// it would run `range` cells with the stiff limit of protocol 1.
#[tokio::test]
async fn a_worker_of_an_older_protocol_is_refused_at_announce() {
    use faultgrid_schemas::messages::{PROTOCOL_VERSION, WorkerAnnounce};
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = scheduler(&dir).await;
    let announce = |protocol| WorkerAnnounce {
        worker: format!("w{protocol}"),
        backbones: vec![],
        env_slots: 1,
        version: "0.1.0".into(),
        protocol,
    };
    for old in [0, PROTOCOL_VERSION - 1] {
        let e = s.announce(&announce(old)).await.unwrap_err();
        assert!(matches!(e, Error::Conflict(_)), "{e:?}");
        let m = e.to_string();
        assert!(
            m.contains("upgrade the worker") && m.contains("range"),
            "{m}"
        );
    }
    s.announce(&announce(PROTOCOL_VERSION)).await.unwrap();
    let workers: Vec<String> = s
        .views()
        .workers()
        .await
        .unwrap()
        .workers
        .into_iter()
        .map(|w| w.worker)
        .collect();
    assert_eq!(workers, [format!("w{PROTOCOL_VERSION}")]);
}
