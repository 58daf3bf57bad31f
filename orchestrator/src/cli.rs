//! The orchestrator's command line: `serve`, `sweep ...` and `results ...`.
//!
//! The `faultgrid` binary flattens [`Command`] into its own subcommands and calls [`run`] (or
//! [`run_blocking`] from a synchronous `main`); `src/bin/faultgrid-orchestrator.rs` is the same
//! code behind a [`Cli`] of its own, for tests that need a separate process.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use faultgrid_client::Client;
use faultgrid_schemas::api::{Axis, FigureKind, ResultsTable, SweepState, SweepStatus};
use faultgrid_schemas::sweep::SweepSpec;

use crate::clock::SystemClock;
use crate::error::{Error, Result};
use crate::server::{self, ServeConfig};
use crate::{Scheduler, SchedulerConfig, Store};

/// A stand-alone command line for the orchestrator (the `faultgrid-orchestrator` test binary).
#[derive(Debug, Parser)]
#[command(
    name = "faultgrid-orchestrator",
    version,
    about = "faultgrid's orchestrator"
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The orchestrator's subcommands, for `#[command(flatten)]` into the `faultgrid` CLI.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Start the orchestrator: SQLite store, scheduler and HTTP API.
    Serve(ServeArgs),
    /// Launch and steer sweeps through a running orchestrator.
    #[command(subcommand)]
    Sweep(SweepCommand),
    /// Read a sweep's results through a running orchestrator.
    #[command(subcommand)]
    Results(ResultsCommand),
}

/// `serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The SQLite database file (created if missing).
    #[arg(long, default_value = "faultgrid.db")]
    pub db: PathBuf,
    /// Address to serve the HTTP API on (loopback by default; port 0 picks one).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub http: SocketAddr,
    /// Require `Authorization: Bearer <TOKEN>` on every mutating endpoint.
    #[arg(long, env = "FAULTGRID_TOKEN")]
    pub token: Option<String>,
    /// Scene pack hash written into new cells' content addresses.
    #[arg(long, default_value = "unknown-pack")]
    pub scene_pack: String,
    /// Lease length in milliseconds; workers heartbeat well within it.
    #[arg(long, default_value_t = 60_000)]
    pub lease_ttl_ms: u64,
    /// Failed attempts (lapsed leases, infrastructure errors) before a job is marked failed.
    #[arg(long, default_value_t = 5)]
    pub max_attempts: u32,
    /// A job re-queued after infrastructure errors waits this many ms × 2^(failed attempts − 1)
    /// before it is handed out again (0: at once).
    #[arg(long, default_value_t = 2_000)]
    pub retry_backoff_ms: u64,
    /// The longest such wait, in ms.
    #[arg(long, default_value_t = 300_000)]
    pub retry_backoff_max_ms: u64,
    /// Pause a backbone after this many infrastructure errors in a row (no success or task
    /// failure between them): its cells are not handed out until `sweep resume` (0: never).
    #[arg(long, default_value_t = 10)]
    pub pause_backbone_after: u32,
    /// Where workers meet the orchestrator on Zenoh.
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Where the orchestrator meets its workers on Zenoh.
#[derive(Debug, Clone, Args)]
pub struct BusArgs {
    /// Zenoh endpoint to listen on for workers (`tcp/0.0.0.0:7447` to accept other hosts);
    /// ignored in `client` mode, where everything goes through the router.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. a `zenohd` router shared by several deployments.
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// Zenoh mode: `router` (workers connect here directly) or `peer`/`client` (behind zenohd).
    #[arg(long, default_value = "router")]
    pub zenoh_mode: faultgrid_bus::Mode,
    /// Key-expression namespace, so several deployments can share one router.
    #[arg(long, default_value = "faultgrid")]
    pub namespace: String,
    /// Serve HTTP only (workers then use the HTTP worker protocol, if at all).
    #[arg(long)]
    pub no_zenoh: bool,
}

impl BusArgs {
    /// The bus configuration these flags describe.
    pub fn config(&self) -> faultgrid_bus::BusConfig {
        faultgrid_bus::BusConfig {
            mode: self.zenoh_mode,
            listen: if self.zenoh_mode == faultgrid_bus::Mode::Client {
                vec![]
            } else {
                self.zenoh_listen.clone()
            },
            connect: self.zenoh_connect.clone(),
            namespace: self.namespace.clone(),
            multicast_scouting: false,
        }
    }
}

/// Where the API is, for the client subcommands.
#[derive(Debug, Clone, Args)]
pub struct ApiArgs {
    /// Base URL of the orchestrator's API.
    #[arg(long, env = "FAULTGRID_API", default_value = "http://127.0.0.1:7878")]
    pub api: String,
    /// Bearer token, when the orchestrator was started with one.
    #[arg(long, env = "FAULTGRID_TOKEN")]
    pub token: Option<String>,
}

/// `sweep ...`.
#[derive(Debug, Subcommand)]
pub enum SweepCommand {
    /// Launch the sweep described by a TOML (or JSON) spec file.
    Launch {
        /// The spec file.
        spec: PathBuf,
        /// Stay and show progress until the sweep finishes.
        #[arg(long)]
        follow: bool,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// List sweeps.
    List {
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Show a sweep's state and progress.
    Status {
        /// Sweep id.
        id: i64,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Resume a paused sweep: retry its failed jobs, skip retry backoffs, and un-pause its
    /// backbones that kept failing.
    Resume {
        /// Sweep id.
        id: i64,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Pause a sweep: no new jobs are handed out.
    Pause {
        /// Sweep id.
        id: i64,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Cancel a sweep for good.
    Cancel {
        /// Sweep id.
        id: i64,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
}

/// `results ...`.
#[derive(Debug, Subcommand)]
pub enum ResultsCommand {
    /// Print the success table of a sweep.
    Table {
        /// Sweep id.
        id: i64,
        /// Comma-separated axes: suite, task, fault, level, joint, backbone, calibrator,
        /// release_at.
        #[arg(long, default_value = "fault,joint")]
        group_by: String,
        /// Print CSV instead of an aligned table.
        #[arg(long)]
        csv: bool,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
    /// Draw a figure of a sweep's results as SVG or PNG (the dashboard shows the same ones).
    ///
    /// Kinds: `heatmap` (success per joint × fault level, one panel per backbone and
    /// calibrator); `friction-curve` (success against friction scale per joint, fault-free at
    /// 1); `accumulation` (success against the step a fault is released at, from a spec entry
    /// like `{ kind = "lock", release_at = [20, 40, 80] }`, fault-free at 0, the whole-episode
    /// lock dotted); `sensitivity` (the study's usage-weighted end-effector sensitivity per
    /// joint from successful fault-free episodes, beside lock success). Success rates carry
    /// Wilson 95% intervals; every mark's numbers are in its `data-*` attributes.
    #[command(verbatim_doc_comment)]
    Plot {
        /// Sweep id.
        id: i64,
        /// heatmap, friction-curve, accumulation or sensitivity.
        #[arg(long, value_parser = parse_figure_kind)]
        kind: FigureKind,
        /// Where to write it; the extension (.svg or .png) picks the format.
        #[arg(long)]
        out: PathBuf,
        /// API.
        #[command(flatten)]
        api: ApiArgs,
    },
}

fn parse_figure_kind(s: &str) -> std::result::Result<FigureKind, String> {
    s.parse()
}

/// Runs a command on the current tokio runtime.
pub async fn run(command: Command) -> Result<()> {
    match command {
        Command::Serve(args) => serve(args).await,
        Command::Sweep(cmd) => sweep(cmd).await,
        Command::Results(ResultsCommand::Table {
            id,
            group_by,
            csv,
            api,
        }) => {
            Axis::parse_list(&group_by).map_err(|e| Error::BadRequest(e.to_string()))?;
            let table = client(&api).results(id, &group_by).await?;
            if csv {
                print!("{}", crate::api::sweeps::results_to_csv(&table));
            } else {
                print!("{}", render_table(&table));
            }
            Ok(())
        }
        Command::Results(ResultsCommand::Plot { id, kind, out, api }) => {
            let format = faultgrid_plot::Format::of_path(&out)?;
            let bytes = client(&api).figure(id, kind, format.as_str()).await?;
            std::fs::write(&out, &bytes).map_err(|source| Error::Io {
                path: out.display().to_string(),
                source,
            })?;
            println!(
                "wrote {} ({kind} of sweep {id}, {:.1} kB)",
                out.display(),
                bytes.len() as f64 / 1000.0
            );
            Ok(())
        }
    }
}

/// Runs a command on a new multi-threaded tokio runtime (for a synchronous `main`).
pub fn run_blocking(command: Command) -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|source| Error::Io {
            path: "tokio runtime".into(),
            source,
        })?
        .block_on(run(command))
}

fn client(api: &ApiArgs) -> Client {
    Client::new(&api.api, api.token.clone())
}

async fn serve(args: ServeArgs) -> Result<()> {
    let store = Store::open(&args.db).await?;
    let scheduler = Scheduler::new(
        store,
        Arc::new(SystemClock),
        SchedulerConfig {
            scene_pack: args.scene_pack,
            lease_ttl_ms: args.lease_ttl_ms,
            max_attempts: args.max_attempts,
            retry_backoff_ms: args.retry_backoff_ms,
            retry_backoff_max_ms: args.retry_backoff_max_ms,
            pause_after_failures: args.pause_backbone_after,
            ..SchedulerConfig::default()
        },
    );
    let listener = tokio::net::TcpListener::bind(args.http)
        .await
        .map_err(|source| Error::Io {
            path: format!("binding {}", args.http),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| Error::Io {
        path: "listener".into(),
        source,
    })?;
    // Tests and scripts read this line to learn the port when --http ends in :0.
    println!(
        "faultgrid orchestrator listening on http://{addr} (db {})",
        args.db.display()
    );
    let _ = std::io::stdout().flush();
    let reap_interval = Duration::from_millis((args.lease_ttl_ms / 4).clamp(50, 5_000));
    let config = ServeConfig {
        token: args.token,
        reap_interval,
        ..ServeConfig::default()
    };
    // One signal stops both the HTTP server and the bus; each drains on its own.
    let (stop_tx, stop) = faultgrid_bus::stop_signal();
    let stopped = || stop.wait();
    let bus = if args.bus.no_zenoh {
        None
    } else {
        let bus_config = args.bus.config();
        let keys = bus_config.keys();
        let opening = {
            let bus_config = bus_config.clone();
            async move { faultgrid_bus::open(&bus_config).await }
        };
        if bus_config.mode == faultgrid_bus::Mode::Router {
            // Listening only: fails at once if the endpoint is taken.
            let session = opening.await.map_err(|e| Error::Bus(e.to_string()))?;
            println!(
                "faultgrid orchestrator on zenoh {:?} (mode router, namespace {})",
                bus_config.listen, bus_config.namespace
            );
            let _ = std::io::stdout().flush();
            Some(tokio::spawn(crate::bus::run(
                scheduler.clone(),
                session,
                keys,
                stopped(),
            )))
        } else {
            // Through a router that may not be up yet: keep serving HTTP while Zenoh connects.
            println!(
                "faultgrid orchestrator joining zenoh through {:?} (mode {:?}, namespace {})",
                bus_config.connect, bus_config.mode, bus_config.namespace
            );
            let _ = std::io::stdout().flush();
            let (scheduler, stop) = (scheduler.clone(), stop.clone());
            Some(tokio::spawn(async move {
                let session = tokio::select! {
                    s = opening => s?,
                    () = stop.wait() => return Ok(()),
                };
                tracing::info!("connected to the zenoh router");
                crate::bus::run(scheduler, session, keys, stop.wait()).await
            }))
        }
    };
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = stop_tx.send(true);
    });
    let served = server::run(listener, scheduler, config, stopped()).await;
    if let Some(bus) = bus {
        let _ = bus.await;
    }
    served
}

pub use faultgrid_bus::shutdown_signal;

async fn sweep(cmd: SweepCommand) -> Result<()> {
    match cmd {
        SweepCommand::Launch { spec, follow, api } => {
            let text = std::fs::read_to_string(&spec).map_err(|source| Error::Io {
                path: spec.display().to_string(),
                source,
            })?;
            let parsed = if spec.extension().is_some_and(|e| e == "json") {
                SweepSpec::from_json_str(&text)
            } else {
                SweepSpec::from_toml_str(&text)
            }?;
            let c = client(&api);
            let r = c.launch(&parsed).await?;
            println!(
                "sweep {} `{}`: {} cells ({} new, {} reused), {} skipped, {} jobs, {} episodes ({} already recorded)",
                r.id,
                r.name,
                r.cells,
                r.new_cells,
                r.reused_cells,
                r.skipped_cells,
                r.jobs,
                r.episodes,
                r.episodes_reused
            );
            for s in &r.skipped {
                println!(
                    "  skipped {} cells of {} × {}: {}",
                    s.cells, s.calibrator, s.fault, s.reason
                );
            }
            if follow {
                follow_progress(&c, r.id).await?;
            }
            Ok(())
        }
        SweepCommand::List { api } => {
            for s in client(&api).list().await?.sweeps {
                println!("{}", status_line(&s));
            }
            Ok(())
        }
        SweepCommand::Status { id, api } => {
            let s = client(&api).status(id).await?;
            println!("{}", status_line(&s));
            let p = &s.progress;
            println!(
                "  jobs: {} queued, {} leased, {} done, {} failed; infra errors: {}",
                p.jobs_queued, p.jobs_leased, p.jobs_done, p.jobs_failed, p.infra_errors
            );
            Ok(())
        }
        SweepCommand::Resume { id, api } => act(&api, id, "resume").await,
        SweepCommand::Pause { id, api } => act(&api, id, "pause").await,
        SweepCommand::Cancel { id, api } => act(&api, id, "cancel").await,
    }
}

async fn act(api: &ApiArgs, id: i64, action: &str) -> Result<()> {
    let s = client(api).act(id, action).await?;
    println!("{}", status_line(&s));
    Ok(())
}

fn status_line(s: &SweepStatus) -> String {
    let p = &s.progress;
    let mut line = format!(
        "sweep {} `{}`: {} — {}/{} episodes recorded ({} successes, {} task failures)",
        s.id,
        s.name,
        s.state.as_str(),
        p.recorded,
        p.episodes_total,
        p.successes,
        p.task_failures
    );
    for b in &s.paused_backbones {
        line.push_str(&format!(
            "\n  backbone `{}` paused since {} after {} infrastructure errors in a row; last: {}\n  \
             fix it, then `faultgrid sweep resume {}`",
            b.backbone,
            format_ms(b.since_ms),
            b.consecutive_failures,
            b.last_reason,
            s.id
        ));
    }
    line
}

/// Unix ms as `YYYY-MM-DD HH:MM:SS UTC`.
fn format_ms(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

async fn follow_progress(c: &Client, id: i64) -> Result<()> {
    let status = c.status(id).await?;
    let bar = indicatif::ProgressBar::new(status.progress.episodes_total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} episodes {msg}",
        )
        .expect("BUG: the template is valid"),
    );
    loop {
        let s = c.status(id).await?;
        let p = &s.progress;
        bar.set_position(p.recorded);
        bar.set_message(format!(
            "{} ok, {} failed, {} infra errors, {} jobs leased",
            p.successes, p.task_failures, p.infra_errors, p.jobs_leased
        ));
        if matches!(s.state, SweepState::Finished | SweepState::Cancelled) {
            bar.finish();
            println!("{}", status_line(&s));
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// An aligned text table of `table`.
pub fn render_table(table: &ResultsTable) -> String {
    let mut header: Vec<String> = table
        .group_by
        .iter()
        .map(|a| a.as_str().to_owned())
        .collect();
    header.extend(["n", "succ", "rate", "95% CI", "infra"].map(String::from));
    let mut rows = vec![header];
    for r in &table.rows {
        let mut row: Vec<String> = table
            .group_by
            .iter()
            .map(|a| match &r.group[a.as_str()] {
                serde_json::Value::Null => "-".to_owned(),
                serde_json::Value::String(s) => s.clone(),
                v => v.to_string(),
            })
            .collect();
        row.push(r.n.to_string());
        row.push(r.successes.to_string());
        row.push(r.rate.map_or("-".into(), |v| format!("{:.1}%", v * 100.0)));
        row.push(match (r.ci95_low, r.ci95_high) {
            (Some(lo), Some(hi)) => format!("[{:.1}, {:.1}]", lo * 100.0, hi * 100.0),
            _ => "-".into(),
        });
        row.push(r.infra_errors.to_string());
        rows.push(row);
    }
    let widths: Vec<usize> = (0..rows[0].len())
        .map(|i| rows.iter().map(|r| r[i].chars().count()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for row in rows {
        let cells: Vec<String> = row
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unix_ms_format_as_utc() {
        assert_eq!(format_ms(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(format_ms(1_765_526_460_000), "2025-12-12 08:01:00 UTC");
        assert_eq!(format_ms(951_782_400_000), "2000-02-29 00:00:00 UTC");
    }
}
