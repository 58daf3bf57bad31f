//! The orchestrator's side of the Zenoh bus: the worker protocol's queryables, and liveliness
//! watching. A thin adapter: every request goes straight to one [`Scheduler`] method, except that
//! the claims (and the report batches) waiting at their key are coalesced into one scheduler
//! call, i.e. one SQLite transaction, however many workers asked at once.
//!
//! A worker whose liveliness token disappears (process killed, host cut off, session closed) has
//! all its active leases released at once, so its unfinished episodes go back to the queue
//! without waiting for the lease to lapse. Episodes it already reported stay recorded.

use std::future::Future;

use faultgrid_bus::{Keys, serve, serve_batched};
use faultgrid_schemas::messages::{
    ClaimRequest, Heartbeat, LeaseRelease, ReportBatch, ReportBatchAck, WorkerAnnounce,
};
use faultgrid_schemas::record::MediaUpload;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::scheduler::Scheduler;

/// The most requests coalesced into one scheduler call.
pub const MAX_BATCH: usize = 128;

/// Serve the worker protocol on `session` until `shutdown` resolves.
pub async fn run(
    scheduler: Scheduler,
    session: Session,
    keys: Keys,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), faultgrid_bus::BusError> {
    run_batched(scheduler, session, keys, MAX_BATCH, shutdown).await
}

/// [`run`], coalescing at most `max_batch` claims or report batches per scheduler call;
/// `max_batch = 1` serves them one by one (the bench's baseline).
pub async fn run_batched(
    scheduler: Scheduler,
    session: Session,
    keys: Keys,
    max_batch: usize,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), faultgrid_bus::BusError> {
    let (stop_tx, stop) = faultgrid_bus::stop_signal();
    let stopped = || stop.wait();
    let err = |e: crate::Error| e.to_string();
    let mut tasks = tokio::task::JoinSet::new();

    // One task per RPC key: `serve` (one request at a time) or `serve_batched` (every request
    // waiting at the key in one handler call), the handler calling one scheduler method.
    macro_rules! queryable {
        ($name:literal, $serve:ident($($max:expr)?), |$s:ident, $r:ident: $req:ty| $body:expr) => {{
            let (session, key, sched, stop) = (
                session.clone(),
                keys.rpc($name),
                scheduler.clone(),
                stopped(),
            );
            tasks.spawn(async move {
                $serve(
                    &session,
                    &key,
                    $($max,)?
                    move |$r: $req| {
                        let $s = sched.clone();
                        async move { $body }
                    },
                    stop,
                )
                .await
            });
        }};
    }
    queryable!("announce", serve(), |s, r: WorkerAnnounce| s
        .announce(&r)
        .await
        .map_err(err));
    queryable!(
        "claim",
        serve_batched(max_batch),
        |s, r: Vec<ClaimRequest>| {
            match s.claim_many(&r).await {
                Ok(grants) => grants.into_iter().map(|g| g.map_err(err)).collect(),
                Err(e) => vec![Err(e.to_string()); r.len()],
            }
        }
    );
    queryable!(
        "report",
        serve_batched(max_batch),
        |s, r: Vec<ReportBatch>| {
            let sizes: Vec<usize> = r.iter().map(|b| b.reports.len()).collect();
            let all: Vec<_> = r.into_iter().flat_map(|b| b.reports).collect();
            match s.report_batch(&all).await {
                Ok(acks) => {
                    let mut acks = acks.into_iter();
                    sizes
                        .iter()
                        .map(|&n| {
                            Ok(ReportBatchAck {
                                acks: acks.by_ref().take(n).collect(),
                            })
                        })
                        .collect()
                }
                Err(e) => vec![Err(e.to_string()); sizes.len()],
            }
        }
    );
    queryable!("heartbeat", serve(), |s, r: Heartbeat| s
        .heartbeat(&r)
        .await
        .map_err(err));
    queryable!("release", serve(), |s, r: LeaseRelease| s
        .release(&r)
        .await
        .map_err(err));
    queryable!("media", serve(), |s, r: MediaUpload| s
        .store_media(&r)
        .await
        .map_err(err));

    // Liveliness: a worker that vanishes gets its leases released.
    let watcher = session
        .liveliness()
        .declare_subscriber(keys.workers())
        .history(true)
        .await
        .map_err(|e| faultgrid_bus::BusError::Zenoh(e.to_string()))?;
    let (sched, stop, wkeys) = (scheduler.clone(), stopped(), keys.clone());
    tasks.spawn(async move {
        tokio::pin!(stop);
        loop {
            let sample = tokio::select! {
                s = watcher.recv_async() => match s { Ok(s) => s, Err(_) => break },
                () = &mut stop => break,
            };
            let Some(worker) = wkeys.worker_id(sample.key_expr().as_str()).map(str::to_owned) else {
                continue;
            };
            match sample.kind() {
                SampleKind::Put => tracing::info!(worker, "worker joined"),
                SampleKind::Delete => {
                    match sched.worker_left(&worker).await {
                        Ok(ack) => tracing::info!(worker, released = ?ack.released, "worker left; leases re-queued"),
                        Err(e) => tracing::warn!(worker, error = %e, "worker left; releasing its leases failed"),
                    }
                }
            }
        }
        Ok(())
    });

    shutdown.await;
    let _ = stop_tx.send(true);
    while let Some(done) = tasks.join_next().await {
        if let Ok(Err(e)) = done {
            tracing::warn!(error = %e, "bus task ended with an error");
        }
    }
    Ok(())
}
