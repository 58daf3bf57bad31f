//! The client commands, `faultgrid sweep …` and `faultgrid results …`: each asks a running
//! orchestrator through `faultgrid-client` and prints its answer.

use std::path::Path;
use std::time::Duration;

use faultgrid_client::Client;
use faultgrid_schemas::api::{Axis, CellStates, FigureKind, ResultsTable, SweepState, SweepStatus};
use faultgrid_schemas::sweep::SweepSpec;

use crate::SweepAction;
use crate::error::{Error, Result};

/// Where a running orchestrator's API is.
#[derive(Debug, Clone)]
pub struct ApiEndpoint {
    /// Base URL, e.g. `http://127.0.0.1:7878`.
    pub url: String,
    /// Bearer token for the mutating endpoints, when the orchestrator was started with one.
    pub token: Option<String>,
}

impl ApiEndpoint {
    fn client(&self) -> Client {
        Client::new(&self.url, self.token.clone())
    }
}

/// `sweep launch`: launch the sweep of a TOML (or, by its `.json` extension, JSON) spec file
/// and print what it made; with `follow`, show progress until the sweep ends; with `dry_run`,
/// print what it would make and write nothing (an error when the orchestrator would refuse its
/// size).
pub async fn sweep_launch(
    api: &ApiEndpoint,
    spec: &Path,
    follow: bool,
    dry_run: bool,
) -> Result<()> {
    let text = std::fs::read_to_string(spec).map_err(|source| Error::Io {
        path: spec.display().to_string(),
        source,
    })?;
    let parsed = if spec.extension().is_some_and(|e| e == "json") {
        SweepSpec::from_json_str(&text)
    } else {
        SweepSpec::from_toml_str(&text)
    }?;
    let c = api.client();
    if dry_run {
        let p = c.plan(&parsed).await?;
        println!(
            "dry run of `{}` (nothing written): {} cells, {} skipped, {} episodes, at most {} jobs; \
             this orchestrator accepts up to {} episodes per launch",
            p.name, p.cells, p.skipped_cells, p.episodes, p.jobs_at_most, p.max_launch_episodes
        );
        if !p.within_limit {
            return Err(Error::BadRequest(format!(
                "a launch of {} episodes would be refused (limit {}): shrink the grid, or start \
                 `faultgrid serve` with --max-launch-episodes N",
                p.episodes, p.max_launch_episodes
            )));
        }
        return Ok(());
    }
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

/// `sweep list`: one status line per sweep.
pub async fn sweep_list(api: &ApiEndpoint) -> Result<()> {
    for s in api.client().list().await?.sweeps {
        println!("{}", status_line(&s));
    }
    Ok(())
}

/// `sweep status`: a sweep's status line and its jobs.
pub async fn sweep_status(api: &ApiEndpoint, id: i64) -> Result<()> {
    let s = api.client().status(id).await?;
    println!("{}", status_line(&s));
    let p = &s.progress;
    println!(
        "  jobs: {} queued, {} leased, {} done, {} failed; infra errors: {}",
        p.jobs_queued, p.jobs_leased, p.jobs_done, p.jobs_failed, p.infra_errors
    );
    if let Some(st) = &s.stopping {
        let reasons: Vec<String> = st
            .stopped
            .iter()
            .map(|c| format!("{} {}", c.cells, c.reason.as_str()))
            .collect();
        println!(
            "  stopping: {} cells open, stopped: {} ({} episodes saved); `faultgrid sweep cells {}` lists them",
            st.open,
            if reasons.is_empty() {
                "none".into()
            } else {
                reasons.join(", ")
            },
            st.episodes_saved,
            s.id
        );
    }
    Ok(())
}

/// Which cells `sweep cells` lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellFilter {
    /// Every cell.
    All,
    /// Cells a stopping rule has not stopped.
    Open,
    /// Stopped cells.
    Stopped,
}

impl From<(bool, bool)> for CellFilter {
    /// `(--open, --stopped)`.
    fn from((open, stopped): (bool, bool)) -> CellFilter {
        match (open, stopped) {
            (true, _) => CellFilter::Open,
            (_, true) => CellFilter::Stopped,
            _ => CellFilter::All,
        }
    }
}

/// `sweep cells`: one line per cell: task, fault, backbone, calibrator, episodes, successes, and
/// where and why it stopped.
pub async fn sweep_cells(api: &ApiEndpoint, id: i64, filter: CellFilter) -> Result<()> {
    let cells = api.client().cells(id).await?;
    print!("{}", render_cells(&cells, filter));
    Ok(())
}

/// The `sweep cells` table.
pub fn render_cells(cells: &CellStates, filter: CellFilter) -> String {
    let mut rows = vec![
        [
            "task",
            "fault",
            "backbone",
            "calibrator",
            "n",
            "successes",
            "stopped",
            "interval",
            "vs fault-free",
        ]
        .map(String::from),
    ];
    let pair = |(lo, hi): (f64, f64)| format!("[{lo:+.2}, {hi:+.2}]");
    for c in &cells.cells {
        let keep = match filter {
            CellFilter::All => true,
            CellFilter::Open => c.stop.is_none(),
            CellFilter::Stopped => c.stop.is_some(),
        };
        if !keep {
            continue;
        }
        let (stopped, interval, versus) = match &c.stop {
            Some(s) => (
                format!("{} at {}", s.reason.as_str(), s.n),
                format!("[{:.2}, {:.2}]", s.interval.0, s.interval.1),
                s.versus_fault_free.map(pair).unwrap_or_default(),
            ),
            None if c.looked > 0 => (
                format!("open (looked at {})", c.looked),
                String::new(),
                String::new(),
            ),
            None => ("open".into(), String::new(), String::new()),
        };
        rows.push([
            c.task.clone(),
            c.fault.clone(),
            c.backbone.clone(),
            c.calibrator.clone(),
            c.n.to_string(),
            c.successes.to_string(),
            stopped,
            interval,
            versus,
        ]);
    }
    aligned(rows.iter().map(|r| r.as_slice()))
}

/// What `sweep diff` compares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DiffArms {
    /// Sweep B against sweep A.
    Sweeps(i64, i64),
    /// In one sweep, backbone B against backbone A.
    Backbones(i64, String, String),
    /// In one sweep, calibrator B against calibrator A.
    Calibrators(i64, String, String),
}

/// Every recorded episode of sweep `id` (all pages), optionally of one backbone or calibrator.
async fn all_episodes(
    client: &Client,
    id: i64,
    backbone: Option<&str>,
    calibrator: Option<&str>,
) -> Result<Vec<faultgrid_schemas::api::EpisodeRecord>> {
    let query = faultgrid_schemas::api::EpisodeQuery {
        backbone: backbone.map(str::to_owned),
        calibrator: calibrator.map(str::to_owned),
        limit: Some(faultgrid_schemas::api::EpisodeQuery::MAX_LIMIT),
        ..Default::default()
    };
    Ok(client.all_episodes(id, &query).await?)
}

/// `sweep diff`: prints the comparison and returns the number of regressions (B worse than A,
/// Holm-corrected, per cell or fault family), which the binary turns into its exit code.
pub async fn sweep_diff(api: &ApiEndpoint, arms: &DiffArms, all: bool) -> Result<usize> {
    use crate::diff::{Varying, diff, render_diff};
    let c = api.client();
    let (a, b, varying, names) = match arms {
        DiffArms::Sweeps(x, y) => (
            all_episodes(&c, *x, None, None).await?,
            all_episodes(&c, *y, None, None).await?,
            Varying::Sweep,
            (format!("sweep {x}"), format!("sweep {y}")),
        ),
        DiffArms::Backbones(id, x, y) => (
            all_episodes(&c, *id, Some(x), None).await?,
            all_episodes(&c, *id, Some(y), None).await?,
            Varying::Backbone,
            (format!("backbone {x}"), format!("backbone {y}")),
        ),
        DiffArms::Calibrators(id, x, y) => (
            all_episodes(&c, *id, None, Some(x)).await?,
            all_episodes(&c, *id, None, Some(y)).await?,
            Varying::Calibrator,
            (format!("calibrator {x}"), format!("calibrator {y}")),
        ),
    };
    let d = diff(&a, &b, varying);
    print!("{}", render_diff(&d, &names.0, &names.1, all));
    Ok(d.regressions())
}

/// `sweep pause | resume | cancel`: change a sweep's state and print its status line.
pub async fn sweep_act(api: &ApiEndpoint, id: i64, action: SweepAction) -> Result<()> {
    let path = match action {
        SweepAction::Pause => "pause",
        SweepAction::Resume => "resume",
        SweepAction::Cancel => "cancel",
    };
    let s = api.client().act(id, path).await?;
    println!("{}", status_line(&s));
    Ok(())
}

/// `results table`: a sweep's success table grouped by `group_by` (comma-separated axes), as
/// aligned text or CSV.
pub async fn results_table(api: &ApiEndpoint, id: i64, group_by: &str, csv: bool) -> Result<()> {
    Axis::parse_list(group_by).map_err(|e| Error::BadRequest(e.to_string()))?;
    let table = api.client().results_with(id, group_by, true).await?;
    if csv {
        print!("{}", crate::api::sweeps::results_to_csv(&table));
    } else {
        print!("{}", render_table(&table));
    }
    Ok(())
}

/// `results plot`: a figure of a sweep's results, drawn by the orchestrator, written to `out`
/// (whose extension, `.svg` or `.png`, picks the format).
pub async fn results_plot(api: &ApiEndpoint, id: i64, kind: FigureKind, out: &Path) -> Result<()> {
    let format = faultgrid_plot::Format::of_path(out)?;
    let bytes = api.client().figure(id, kind, format.as_str()).await?;
    std::fs::write(out, &bytes).map_err(|source| Error::Io {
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
    header.extend(
        [
            "n",
            "succ",
            "rate",
            "95% CI",
            "cell mean",
            "infra",
            "vs fault-free (paired)",
        ]
        .map(String::from),
    );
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
        row.push(
            r.cell_mean_rate
                .map_or("-".into(), |v| format!("{:.1}%", v * 100.0)),
        );
        row.push(
            r.cell_mean_rate
                .map_or("-".into(), |v| format!("{:.1}%", v * 100.0)),
        );
        row.push(r.infra_errors.to_string());
        row.push(r.versus_fault_free.as_ref().map_or("-".into(), |d| {
            let p = if d.p_value < 0.001 {
                "p < 0.001".to_owned()
            } else {
                format!("p = {:.3}", d.p_value)
            };
            format!(
                "{:+.1} [{:+.1}, {:+.1}] {p}, {} pairs",
                d.delta * 100.0,
                d.ci95_low * 100.0,
                d.ci95_high * 100.0,
                d.pairs
            )
        }));
        rows.push(row);
    }
    aligned(rows.iter().map(|r| r.as_slice()))
}

/// Rows of text as left-aligned columns two spaces apart, one line each (trailing space trimmed).
fn aligned<'a>(rows: impl Iterator<Item = &'a [String]> + Clone) -> String {
    let columns = rows.clone().map(<[String]>::len).max().unwrap_or(0);
    let widths: Vec<usize> = (0..columns)
        .map(|i| {
            rows.clone()
                .filter_map(|r| r.get(i))
                .map(|c| c.chars().count())
                .max()
                .unwrap_or(0)
        })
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
