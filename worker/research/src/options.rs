//! What the research commands share: which backbone and calibrator run and how they chunk
//! ([`RunOptions`]), on which tasks ([`TaskSelection`]), and their progress bars and JSON-lines
//! result files.

use std::io::Write;

use faultgrid_env::ScenePack;
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, Suite, TaskId};
use indicatif::{ProgressBar, ProgressStyle};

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

/// A progress bar over `len` units of `what` on stderr.
pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} (eta {{eta}}) {{msg}}"
        ))
        .expect("BUG: the template is valid"),
    );
    bar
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
