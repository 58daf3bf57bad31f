//! The CLI's client commands (`faultgrid_orchestrator::commands`, which `faultgrid sweep …`
//! calls) and `faultgrid-client` against the real server on 127.0.0.1:0: `--token` on write
//! commands (right, missing, wrong), and the typed episode pages.

#[path = "common_support.rs"]
mod support;

use std::path::PathBuf;
use std::sync::Arc;

use faultgrid_client::{Client, ClientError, EpisodeQuery};
use faultgrid_orchestrator::clock::ManualClock;
use faultgrid_orchestrator::commands::{self, ApiEndpoint};
use faultgrid_orchestrator::server::{self, ServeConfig};
use faultgrid_orchestrator::{Error, Scheduler, SweepAction};
use faultgrid_schemas::api::SweepState;
use faultgrid_schemas::messages::EpisodeOutcome;
use support::{RETRY_MAX_MS, SMALL, claim, outcome_of, report, run_to_completion, scheduler, spec};
use tokio::sync::oneshot;

const TOKEN: &str = "s3cret-token";

/// The real server over a fresh store, with `token`; the scheduler beside it for set-up and
/// for reading back what the CLI did.
struct Served {
    base: String,
    scheduler: Scheduler,
    clock: Arc<ManualClock>,
    stop: Option<oneshot::Sender<()>>,
    done: tokio::task::JoinHandle<faultgrid_orchestrator::Result<()>>,
    dir: tempfile::TempDir,
}

impl Served {
    async fn start(token: Option<&str>) -> Served {
        let dir = tempfile::tempdir().unwrap();
        let (scheduler, clock) = scheduler(&dir).await;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let (stop, stopped) = oneshot::channel();
        let config = ServeConfig {
            token: token.map(str::to_owned),
            ..ServeConfig::default()
        };
        let done = tokio::spawn(server::run(
            listener,
            scheduler.clone(),
            config,
            async move {
                let _ = stopped.await;
            },
        ));
        Served {
            base,
            scheduler,
            clock,
            stop: Some(stop),
            done,
            dir,
        }
    }

    fn api(&self, token: Option<&str>) -> ApiEndpoint {
        ApiEndpoint {
            url: self.base.clone(),
            token: token.map(str::to_owned),
        }
    }

    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        self.done.await.unwrap().unwrap();
    }
}

/// A 401 from the API, with the message that says which header to send.
fn assert_unauthorized(e: &Error, what: &str) {
    assert!(
        matches!(
            e,
            Error::Client(ClientError::Api { status: 401, body }) if body.code == "unauthorized"
        ),
        "{what}: {e:?}"
    );
    assert!(
        e.to_string().contains(
            "orchestrator answered 401: this endpoint needs `Authorization: Bearer <token>`"
        ),
        "{what}: {e}"
    );
}

#[tokio::test]
async fn cli_write_commands_need_the_servers_token() {
    let s = Served::start(Some(TOKEN)).await;
    let file: PathBuf = s.dir.path().join("small.toml");
    std::fs::write(&file, SMALL).unwrap();
    let launch = |token: Option<&str>| {
        let (api, file) = (s.api(token), file.clone());
        async move { commands::sweep_launch(&api, &file, false, false).await }
    };

    // Without a token, and with a wrong one (also one that shares the right one's prefix):
    // refused, and nothing is launched.
    let e = launch(None).await.unwrap_err();
    assert_unauthorized(&e, "no token");
    for wrong in ["wrong", "s3cret", "s3cret-token-and-more"] {
        let e = launch(Some(wrong)).await.unwrap_err();
        assert_unauthorized(&e, wrong);
    }
    assert!(
        s.scheduler
            .views()
            .list_sweeps()
            .await
            .unwrap()
            .sweeps
            .is_empty(),
        "a refused launch launched"
    );

    // With the right token: launched.
    launch(Some(TOKEN)).await.unwrap();
    let sweeps = s.scheduler.views().list_sweeps().await.unwrap().sweeps;
    assert_eq!(sweeps.len(), 1);
    let id = sweeps[0].id;
    assert_eq!(sweeps[0].name, "small");

    // Reads need no token.
    commands::sweep_status(&s.api(None), id).await.unwrap();

    // pause: refused without the token (the sweep keeps running), done with it.
    let pause = |token: Option<&str>| {
        let api = s.api(token);
        async move { commands::sweep_act(&api, id, SweepAction::Pause).await }
    };
    let e = pause(None).await.unwrap_err();
    assert_unauthorized(&e, "pause without token");
    let e = pause(Some("wrong")).await.unwrap_err();
    assert_unauthorized(&e, "pause with a wrong token");
    let state = |s: &Served| {
        let views = s.scheduler.views().clone();
        async move { views.sweep_status(id).await.unwrap().state }
    };
    assert_eq!(state(&s).await, SweepState::Running);
    pause(Some(TOKEN)).await.unwrap();
    assert_eq!(state(&s).await, SweepState::Paused);
    commands::sweep_act(&s.api(Some(TOKEN)), id, SweepAction::Resume)
        .await
        .unwrap();
    assert_eq!(state(&s).await, SweepState::Running);
    s.stop().await;
}

#[tokio::test]
async fn the_client_reads_typed_episode_pages() {
    let s = Served::start(None).await;
    let id = s.scheduler.launch(&spec(SMALL)).await.unwrap().id;
    // One infrastructure error first, then everything to completion.
    let grant = s.scheduler.claim(&claim("w1", 1)).await.unwrap();
    let job = &grant.jobs[0];
    let infra = EpisodeOutcome::InfraError {
        reason: "policy server gone".into(),
    };
    s.scheduler
        .report(&report(job, "w1", job.episodes[0], infra))
        .await
        .unwrap();
    for &e in &job.episodes[1..] {
        s.scheduler
            .report(&report(job, "w1", e, outcome_of(e)))
            .await
            .unwrap();
    }
    // Past the retry backoff of the job that logged the error.
    s.clock.advance(RETRY_MAX_MS);
    run_to_completion(&s.scheduler, "w2").await;

    let client = Client::new(&s.base, None);
    let views = s.scheduler.views();
    let all = views.episodes(id, &EpisodeQuery::default()).await.unwrap();
    assert_eq!(all.episodes.len(), 16, "every episode of SMALL");

    // The default query is the API's default page, the same records the views read.
    assert_eq!(
        client.episodes(id, &EpisodeQuery::default()).await.unwrap(),
        all
    );
    // Pages of 3 follow the cursor and add up to the whole list, each record once.
    let first = client
        .episodes(
            id,
            &EpisodeQuery {
                limit: Some(3),
                ..EpisodeQuery::default()
            },
        )
        .await
        .unwrap();
    assert_eq!(first.episodes[..], all.episodes[..3]);
    assert_eq!(first.next_after, Some(all.episodes[2].id));
    let paged = client
        .all_episodes(
            id,
            &EpisodeQuery {
                limit: Some(3),
                ..EpisodeQuery::default()
            },
        )
        .await
        .unwrap();
    assert_eq!(paged, all.episodes);

    // Every filter the API has, through the query string, against the views reading the same
    // query directly.
    let cases: Vec<EpisodeQuery> = vec![
        EpisodeQuery {
            outcome: Some("success".into()),
            fault: Some("lock".into()),
            joint: Some(1),
            ..EpisodeQuery::default()
        },
        EpisodeQuery {
            task: Some("libero_goal/1".into()),
            suite: Some("libero_goal".into()),
            backbone: Some("scripted".into()),
            calibrator: Some("none".into()),
            worker: Some("w2".into()),
            level: Some(None),
            release_at: Some(None),
            ..EpisodeQuery::default()
        },
        EpisodeQuery {
            cell: Some(job.cell_id.0.clone()),
            ..EpisodeQuery::default()
        },
        EpisodeQuery {
            outcome: Some("infra_error".into()),
            ..EpisodeQuery::default()
        },
    ];
    for query in cases {
        let want = views.episodes(id, &query).await.unwrap();
        assert!(!want.episodes.is_empty(), "{query:?} matches something");
        assert!(
            want.episodes.len() < all.episodes.len(),
            "{query:?} filters"
        );
        assert_eq!(
            client.episodes(id, &query).await.unwrap(),
            want,
            "{query:?}"
        );
    }
    let logged = client
        .episodes(
            id,
            &EpisodeQuery {
                outcome: Some("infra_error".into()),
                ..EpisodeQuery::default()
            },
        )
        .await
        .unwrap();
    assert_eq!(logged.episodes.len(), 1);
    assert_eq!(
        logged.episodes[0].outcome,
        EpisodeOutcome::InfraError {
            reason: "policy server gone".into()
        }
    );

    // The server's checks come back as typed API errors.
    let e = client
        .episodes(
            id,
            &EpisodeQuery {
                outcome: Some("meh".into()),
                ..EpisodeQuery::default()
            },
        )
        .await
        .unwrap_err();
    assert!(
        matches!(&e, ClientError::Api { status: 400, body } if body.message.contains("bad outcome `meh`")),
        "{e:?}"
    );
    let e = client
        .episodes(999, &EpisodeQuery::default())
        .await
        .unwrap_err();
    assert!(matches!(&e, ClientError::Api { status: 404, .. }), "{e:?}");
    s.stop().await;
}

#[tokio::test]
async fn sweep_diff_finds_a_calibrator_that_breaks_locked_episodes_and_gates_on_it() {
    let s = Served::start(None).await;
    let two = SMALL
        .replace(
            "backbones = [\"scripted\"]",
            "backbones = [\"scripted\"]\ncalibrators = [\"none\", \"cik\"]",
        )
        .replace("episodes = 4", "episodes = 20")
        .replace("shard_size = 2", "shard_size = 10");
    let id = s.scheduler.launch(&spec(&two)).await.unwrap().id;
    // cik fails every locked episode that none solves; both agree everywhere else.
    loop {
        let grant = s.scheduler.claim(&claim("w1", 8)).await.unwrap();
        if grant.jobs.is_empty() {
            break;
        }
        let reports: Vec<_> = grant
            .jobs
            .iter()
            .flat_map(|g| {
                let broken =
                    g.cell.calibrator.to_string() == "cik" && g.cell.fault.to_string() != "none";
                g.episodes.iter().map(move |&e| {
                    let o = if broken {
                        EpisodeOutcome::TaskFailure
                    } else {
                        outcome_of(e)
                    };
                    report(g, "w1", e, o)
                })
            })
            .collect();
        s.scheduler.report_batch(&reports).await.unwrap();
    }
    let arms = commands::DiffArms::Calibrators(id, "none".into(), "cik".into());
    let regressions = commands::sweep_diff(&s.api(None), &arms, true)
        .await
        .unwrap();
    // Per task, none solves 10 of 20 locked episodes and cik none: 10 discordant pairs one way
    // (p = 0.002, 0.008 after Holm over the 4 cells), 20 in the lock family: both cells and the
    // family regressed; the fault-free cells agree.
    assert_eq!(regressions, 3);
    let diffed = {
        let a = all(&s, id, "none").await;
        let b = all(&s, id, "cik").await;
        faultgrid_orchestrator::diff::diff(
            &a,
            &b,
            faultgrid_orchestrator::diff::Varying::Calibrator,
        )
    };
    let lock = diffed.families.iter().find(|f| f.name == "lock").unwrap();
    assert_eq!(
        (lock.pairs.n(), lock.pairs.only_a, lock.pairs.only_b),
        (40, 20, 0)
    );
    assert!((lock.p - 2.0 * 0.5f64.powi(20)).abs() < 1e-15);
    for cell in &diffed.cells {
        if cell.name.contains("lock") {
            // Holm over the 4 compared cells (2 fault-free, 2 locked): 4 × p for the smallest.
            assert!(
                (cell.p_holm - 4.0 * 2.0 * 0.5f64.powi(10)).abs() < 1e-12,
                "{cell:?}"
            );
        }
    }
    let none = diffed.families.iter().find(|f| f.name == "none").unwrap();
    assert_eq!((none.pairs.only_a, none.pairs.only_b), (0, 0));
    // The same sweep against itself: every cell is the same cell.
    let same = commands::sweep_diff(&s.api(None), &commands::DiffArms::Sweeps(id, id), false)
        .await
        .unwrap();
    assert_eq!(same, 0);
    s.stop().await;
}

async fn all(s: &Served, id: i64, calibrator: &str) -> Vec<faultgrid_schemas::api::EpisodeRecord> {
    let client = Client::new(&s.base, None);
    client
        .episodes(
            id,
            &EpisodeQuery {
                calibrator: Some(calibrator.into()),
                limit: Some(1000),
                ..Default::default()
            },
        )
        .await
        .unwrap()
        .episodes
}
