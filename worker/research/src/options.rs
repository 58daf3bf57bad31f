//! What the research commands share: which backbone and calibrator run and how they chunk
//! ([`RunOptions`]), on which tasks ([`TaskSelection`]), and their progress bars and JSON-lines
//! result files.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use faultgrid_env::ScenePack;
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, Suite, TaskId};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

use faultgrid_policy::backbone::{Backbone, ChunkConfig};
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::registry::{self, BackboneOptions};

/// What runs each episode: the backbone, the calibrator between it and the robot, and how
/// actions are chunked.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The backbone (policy).
    pub backbone: BackboneSpec,
    /// The calibrator between backbone and robot.
    pub calibrator: CalibratorSpec,
    /// Actions per policy query (built-in backbones; remote ones use their evaluator's).
    pub chunk: usize,
    /// Actions executed before the next query; `None`: 8, or a remote backbone's evaluator's.
    pub replan_steps: Option<usize>,
    /// Remote backbones: seconds per policy query before the episode is an infrastructure
    /// error.
    pub timeout_s: Option<f64>,
    /// Remote backbones: the environment variable holding the openpi API key.
    pub api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key.
    pub unnorm_key: Option<String>,
}

/// A run's backbone, calibrator and chunking, as [`RunOptions`] name them.
pub(crate) type Resolved = (Box<dyn Backbone>, Box<dyn Calibrator>, ChunkConfig);

impl RunOptions {
    /// Build the backbone and the calibrator, and check the chunking.
    pub(crate) fn resolve(&self) -> Result<Resolved> {
        let calibrator = registry::calibrator(&self.calibrator)?;
        let options = BackboneOptions {
            timeout_s: self.timeout_s,
            replan_steps: self.replan_steps,
            api_key: registry::api_key(self.api_key_env.as_deref())?,
            unnorm_key: self.unnorm_key.clone(),
        };
        let backbone = registry::backbone(&self.backbone, &options)?;
        let chunk = match backbone.chunk() {
            Some(c) => c,
            None => ChunkConfig::new(self.chunk, self.replan_steps.unwrap_or(8))?,
        };
        Ok((backbone, calibrator, chunk))
    }
}

/// Which tasks a command runs on: explicit tasks, then every task of each suite in the pack.
#[derive(Debug, Clone, Default)]
pub struct TaskSelection {
    /// Suites, each standing for every one of its tasks in the scene pack.
    pub suites: Vec<Suite>,
    /// Explicit tasks, run before the suites' tasks.
    pub tasks: Vec<TaskId>,
}

impl TaskSelection {
    /// The selected tasks, `tasks` first, then every task of each suite; a task the pack does not
    /// hold is an error, before anything runs, that names the command exporting it.
    pub fn resolve(&self, pack: &ScenePack) -> Result<Vec<TaskId>> {
        let mut out = self.tasks.clone();
        for suite in &self.suites {
            out.extend((0..suite.num_tasks()).map(|index| TaskId {
                suite: *suite,
                index,
            }));
        }
        pack.require(&out)?;
        Ok(out)
    }
}

/// A progress bar over `len` units of `what` on stderr. When stderr is not a terminal (a run
/// under `nohup`, a CI log), where indicatif would draw nothing, the bar's line is printed to
/// stderr at most once every [`LOG_EVERY`] instead ([`LogLines`]).
pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} (eta {{eta}}) {{msg}}"
        ))
        .expect("BUG: the template is valid"),
    );
    if !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::term_like_with_hz(
            Box::new(LogLines::default()),
            1,
        ));
    }
    bar
}

/// How often a progress line goes to a log.
pub(crate) const LOG_EVERY: Duration = Duration::from_secs(30);

/// A line-oriented "terminal" for progress bars in logs: of what indicatif draws, it prints each
/// non-blank line as a line of its own on stderr, the first at once and then at most one every
/// [`LOG_EVERY`]; cursor moves and clears are dropped.
#[derive(Debug, Default)]
struct LogLines {
    last: Mutex<Option<Instant>>,
}

impl LogLines {
    /// The line to print for what indicatif wrote at `now`: none for blank writes (cursor
    /// returns, padding) and within [`LOG_EVERY`] of the last one printed.
    fn due<'a>(&self, s: &'a str, now: Instant) -> Option<&'a str> {
        let line = s.trim();
        if line.is_empty() {
            return None;
        }
        let mut last = self.last.lock().expect("BUG: no panics while held");
        if last.is_some_and(|t| now.duration_since(t) < LOG_EVERY) {
            return None;
        }
        *last = Some(now);
        Some(line)
    }
}

impl TermLike for LogLines {
    fn width(&self) -> u16 {
        160
    }

    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.write_str(s)
    }

    fn write_str(&self, s: &str) -> std::io::Result<()> {
        if let Some(line) = self.due(s, Instant::now()) {
            eprintln!("{line}");
        }
        Ok(())
    }

    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }

    fn flush(&self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Write `bytes` to `path`; the error names the path.
pub(crate) fn write_file(path: &std::path::Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| WorkerError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Write one JSON value a line to `path`.
pub(crate) fn write_jsonl(
    path: &std::path::Path,
    rows: impl Iterator<Item = serde_json::Value>,
) -> Result<()> {
    let io = |source| WorkerError::Io {
        path: path.to_owned(),
        source,
    };
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    for v in rows {
        writeln!(f, "{v}").map_err(io)?;
    }
    f.flush().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_gets_the_first_progress_line_and_then_one_per_interval() {
        let log = LogLines::default();
        let t0 = Instant::now();
        assert_eq!(log.due("\r", t0), None, "a cursor return is no line");
        assert_eq!(log.due("   ", t0), None, "padding is no line");
        assert_eq!(log.due("## 1/10 episodes ", t0), Some("## 1/10 episodes"));
        assert_eq!(log.due("## 2/10 episodes", t0 + LOG_EVERY / 2), None);
        assert_eq!(
            log.due("## 3/10 episodes", t0 + LOG_EVERY),
            Some("## 3/10 episodes")
        );
        assert_eq!(
            log.due("## 4/10 episodes", t0 + LOG_EVERY + LOG_EVERY / 3),
            None
        );
    }
}
