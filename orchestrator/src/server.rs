//! Serving: the API on a listener, the lease reaper beside it, and a drain on shutdown.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::Scheduler;
use crate::api::{self, ApiContext, Counters};
use crate::error::{Error, Result};

/// How the server runs.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Bearer token for mutating endpoints; `None` leaves them open.
    pub token: Option<String>,
    /// How often lapsed leases are looked for.
    pub reap_interval: Duration,
    /// How long in-flight requests may take to finish after shutdown is signalled.
    pub drain_timeout: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            token: None,
            reap_interval: Duration::from_secs(1),
            drain_timeout: Duration::from_secs(10),
        }
    }
}

/// Serves the API on `listener` until `shutdown` resolves, then stops accepting, lets in-flight
/// requests finish (up to `drain_timeout`), stops the reaper and closes the store.
///
/// Lapsed leases are expired once at start (the previous process may have died holding them) and
/// then every `reap_interval`.
pub async fn run(
    listener: TcpListener,
    scheduler: Scheduler,
    config: ServeConfig,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let counters = Arc::new(Counters::default());
    let ctx = ApiContext {
        scheduler: scheduler.clone(),
        views: scheduler.views().clone(),
        token: config.token.as_deref().map(Arc::from),
        counters: counters.clone(),
    };
    let (stop_tx, stop_rx) = watch::channel(false);

    let reaper = tokio::spawn(reap(
        scheduler.clone(),
        counters,
        config.reap_interval,
        stop_rx.clone(),
    ));

    let mut serve_stop = stop_rx.clone();
    let serve = axum::serve(listener, api::router(ctx)).with_graceful_shutdown(async move {
        let _ = serve_stop.wait_for(|stop| *stop).await;
    });
    let mut serve = tokio::spawn(async move { serve.await });

    let outcome = tokio::select! {
        // The server stopped on its own: an accept error.
        done = &mut serve => Some(done),
        () = shutdown => None,
    };
    let _ = stop_tx.send(true);
    let served = match outcome {
        Some(done) => done,
        None => match tokio::time::timeout(config.drain_timeout, &mut serve).await {
            Ok(done) => done,
            Err(_) => {
                tracing::warn!(
                    "requests still in flight after {:?}; closing anyway",
                    config.drain_timeout
                );
                serve.abort();
                Ok(Ok(()))
            }
        },
    };
    let _ = reaper.await;
    scheduler.store().close().await;
    match served {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(Error::Io {
            path: "HTTP listener".into(),
            source: e,
        }),
        Err(join) => Err(Error::Io {
            path: "HTTP server task".into(),
            source: std::io::Error::other(join.to_string()),
        }),
    }
}

async fn reap(
    scheduler: Scheduler,
    counters: Arc<Counters>,
    every: Duration,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        match scheduler.expire_leases(scheduler.now_ms()).await {
            Ok(0) => {}
            Ok(n) => {
                tracing::info!(
                    leases = n,
                    "lapsed leases expired; their jobs are queued again"
                );
                Counters::add(&counters.leases_expired, n);
            }
            Err(e) => tracing::error!(error = %e, "expiring leases failed; retrying"),
        }
        tokio::select! {
            () = tokio::time::sleep(every) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
    }
}
