//! The worker crate's one error type.

use std::path::PathBuf;

use faultgrid_env::EnvError;

/// Everything that can go wrong setting up or running an episode outside the physics itself.
///
/// Failures *during* an episode (a diverging simulation, a policy that returns garbage) are not
/// errors of the runner: the episode runner records them as an infrastructure error of the
/// episode, with their reason.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The env failed (pack missing, task not exported, bad init index, divergence, ...).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A backbone or calibrator spelling that names nothing.
    #[error(transparent)]
    Component(#[from] faultgrid_schemas::ComponentError),
    /// A calibrator that does not apply to the cell's fault (CIK under friction).
    #[error("calibrator `{calibrator}` does not apply to fault `{fault}`: {why}")]
    CalibratorInapplicable {
        /// The calibrator.
        calibrator: String,
        /// The fault.
        fault: String,
        /// Why not.
        why: String,
    },
    /// No J-PARC checkpoint where one was looked for.
    #[error(
        "no J-PARC checkpoint at {dir} ({missing} is missing): train one with \
         `faultgrid calibrator collect`, `train-encoder` and `train --out {dir}` (worker/JPARC.md), \
         or name one with `jparc:PATH` or FAULTGRID_JPARC",
        dir = .dir.display()
    )]
    CalibratorMissing {
        /// The checkpoint directory.
        dir: PathBuf,
        /// The file not found there.
        missing: String,
    },
    /// A J-PARC checkpoint or dataset file exists but is not what it should be.
    #[error("{path}: not a usable J-PARC file ({why})", path = .path.display())]
    CalibratorCorrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// A J-PARC configuration or data set-up that cannot work.
    #[error("J-PARC: {0}")]
    CalibratorConfig(String),
    /// Chunk length and replan steps do not fit together.
    #[error(
        "chunk length {chunk_len} with replan every {replan_steps} steps: need 1 <= replan_steps <= chunk_len \
         (the study uses --chunk 8 --replan-steps 8)"
    )]
    BadChunkConfig {
        /// Actions per chunk.
        chunk_len: usize,
        /// Actions executed before the next query.
        replan_steps: usize,
    },
    /// A backbone returned a chunk of the wrong length.
    #[error("backbone `{backbone}` returned {got} actions, the chunk length is {expected}")]
    BadChunk {
        /// The backbone.
        backbone: String,
        /// Actions returned.
        got: usize,
        /// Actions expected.
        expected: usize,
    },
    /// An episode's recording could not be made (its replay departed from the run, the encoder
    /// failed). The episode's outcome stands; only the video and trace are missing.
    #[error("recording the episode: {0}")]
    Record(String),
    /// A sweep's results could not be exported (`results export`).
    #[error("exporting: {0}")]
    Export(String),
    /// A backbone needs privileged state and the runner gave it none.
    #[error("backbone `{0}` plans from privileged state but was queried without the env")]
    NeedsPrivilegedState(String),
    /// The backbone cannot plan this task at all (a goal it has no skill for).
    #[error("backbone `{backbone}` cannot plan {task}: {why}")]
    Unsupported {
        /// The backbone.
        backbone: String,
        /// The task.
        task: String,
        /// What it lacks.
        why: String,
    },
    /// A remote policy server failed: unreachable, too slow, an error reply, or actions of the
    /// wrong shape or not finite. Always an infrastructure error of the episode.
    #[error("policy server {server}: {reason}")]
    Remote {
        /// `<kind> <url>`.
        server: String,
        /// What went wrong.
        reason: String,
    },
    /// A remote backbone's configuration is unusable.
    #[error("remote backbone: {0}")]
    BadRemote(String),
    /// A backbone needs camera images and the runner gave it none.
    #[error("backbone `{0}` needs camera images but was queried without them")]
    NeedsImages(String),
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// No `bc` checkpoint where one was looked for.
    #[error(
        "no bc checkpoint at {dir} ({missing} is missing): `make bc` (in a faultgrid checkout) \
         exports what it needs and trains the default one, or train one with \
         `{retrain} --out {dir}`, or name one with `--backbone bc:PATH` or FAULTGRID_BC",
        dir = .dir.display(), retrain = BC_RETRAIN
    )]
    BcMissing {
        /// The checkpoint directory.
        dir: PathBuf,
        /// The file not found there.
        missing: String,
    },
    /// A checkpoint file exists but cannot be read as what it should be.
    #[error(
        "{path}: not a readable bc checkpoint file ({why}); retrain with `{retrain}`",
        path = .path.display(), retrain = BC_RETRAIN
    )]
    BcCorrupt {
        /// The file.
        path: PathBuf,
        /// The parser's complaint.
        why: String,
    },
    /// A checkpoint's weights do not fit its config.
    #[error(
        "{path}: tensor {tensor}: expected {expected}, found {found}; the weights and config.json \
         do not belong together: retrain with `{retrain}`",
        path = .path.display(), retrain = BC_RETRAIN
    )]
    BcShape {
        /// The weights file.
        path: PathBuf,
        /// The tensor (or tensors).
        tensor: String,
        /// What the config implies.
        expected: String,
        /// What the file holds.
        found: String,
    },
    /// A checkpoint's config describes another observation layout or format than this code.
    #[error(
        "{path}: {why}; the checkpoint was made by another version of the bc code: \
         retrain with `{retrain}`",
        path = .path.display(), retrain = BC_RETRAIN
    )]
    BcLayout {
        /// The config file.
        path: PathBuf,
        /// What differs.
        why: String,
    },
    /// The `bc` checkpoint was not trained on this task (its task one-hot has no slot for it).
    #[error(
        "the bc checkpoint was not trained on {task} (trained on: {trained}); train one that \
         includes it with `faultgrid backbone train-bc --tasks {task},...`"
    )]
    BcUntrainedTask {
        /// The task asked for.
        task: String,
        /// The checkpoint's tasks.
        trained: String,
    },
    /// A line of a results file (`--out` of an eval) that is not an episode result.
    #[error(
        "{path}:{line}: not an episode result ({why}); `calibrator compare` reads the --out \
         files of `calibrator eval` and `backbone eval`",
        path = .path.display()
    )]
    Results {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What did not parse.
        why: String,
    },
    /// One episode twice under one arm (two result files of the same run, say).
    #[error(
        "{task} init {init} under {fault} appears twice for `{arm}`: an episode is counted once; \
         pass each run's results once"
    )]
    DuplicateEpisode {
        /// The task.
        task: String,
        /// Init state.
        init: usize,
        /// The fault.
        fault: String,
        /// The arm (calibrator or backbone).
        arm: String,
    },
    /// A tensor operation failed (inference or training).
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// The command that makes a `bc` checkpoint, named by every error about a missing or unusable one.
pub const BC_RETRAIN: &str = "faultgrid backbone train-bc --suites libero_spatial,libero_object";

/// Result alias for the policy crate.
pub type Result<T, E = WorkerError> = std::result::Result<T, E>;
