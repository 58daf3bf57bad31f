//! J-PARC data collection on the runtime: the rollouts its data are made of, and how a worker ships them: the fault-free
//! reference rollout of the backbone, the teacher's locked-joint rollout toward it, and their
//! logged rows encoded bit-exactly as an episode attachment (`jparc-teacher` sweeps).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use faultgrid_env::{LiberoEnv, TaskData};
use faultgrid_schemas::{FaultKind, FaultSpec, TaskId, TeacherRule};

use crate::backbone::{Action, Backbone, ChunkConfig};
use crate::calibrator::jparc::teacher::{Logger, StepRow, TeacherSetup};
use crate::calibrator::jparc::tokens::STATE_DIM;
use crate::calibrator::{
    Calibrator, CalibratorEpisode, CalibratorIdentity, CalibratorStart, WithFinish,
};
use crate::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use crate::error::{Result, WorkerError};

/// Format version of a dataset and of a teacher attachment.
pub const DATASET_FORMAT: u32 = 1;

/// One `lock:jK` rollout from `init` driven by the teacher toward `reference` (the grip site
/// before each step of a fault-free rollout, then after its last); its result and logged rows.
/// With `drive`, that calibrator drives instead (a DAgger round) and the teacher's actions are
/// the rows' labels.
#[allow(clippy::too_many_arguments)]
pub fn teacher_rollout(
    env: &mut LiberoEnv,
    twin: &Arc<Mutex<LiberoEnv>>,
    backbone: &dyn Backbone,
    init: usize,
    chunk: ChunkConfig,
    joint: u8,
    reference: &[[f64; 3]],
    tau: f64,
    rule: TeacherRule,
    drive: Option<Arc<dyn Calibrator>>,
) -> Result<(EpisodeResult, Vec<StepRow>)> {
    twin.lock()
        .expect("BUG: no panics while held")
        .reset(init, FaultSpec::NONE)?;
    let sink = Arc::new(Mutex::new(Vec::new()));
    let logger = Logger {
        sink: Arc::clone(&sink),
        teacher: Some(TeacherSetup {
            reference: reference.to_vec(),
            twin: Arc::clone(twin),
            tau,
            rule,
        }),
        drive,
    };
    let spec = EpisodeSpec {
        init,
        fault: FaultSpec::new(FaultKind::Lock, joint),
        chunk,
        record_trajectory: false,
        stop_stalled: None,
    };
    let r = run_episode_with(env, backbone, &logger, &spec);
    drop(logger);
    let rows = std::mem::take(&mut *sink.lock().expect("BUG: no panics while held"));
    Ok((r, rows))
}

/// A fault-free rollout from `init`, logged; its result and rows.
pub fn reference_rollout(
    env: &mut LiberoEnv,
    backbone: &dyn Backbone,
    init: usize,
    chunk: ChunkConfig,
) -> (EpisodeResult, Vec<StepRow>) {
    let sink = Arc::new(Mutex::new(Vec::new()));
    let r = run_episode_with(
        env,
        backbone,
        &Logger {
            sink: Arc::clone(&sink),
            teacher: None,
            drive: None,
        },
        &EpisodeSpec {
            init,
            fault: FaultSpec::NONE,
            chunk,
            record_trajectory: false,
            stop_stalled: None,
        },
    );
    let rows = std::mem::take(&mut *sink.lock().expect("BUG: no panics while held"));
    (r, rows)
}

/// The reference waypoints of a fault-free rollout's rows: the grip site before each step, then
/// where it ended.
pub fn waypoints(rows: &[StepRow], final_eef: [f64; 3]) -> Vec<[f64; 3]> {
    let mut w: Vec<[f64; 3]> = rows.iter().map(|r| r.eef).collect();
    w.push(final_eef);
    w
}

/// What a worker attaches to a `jparc-teacher` episode: the reference rollout and the teacher
/// rollout it ran, rows encoded by [`encode_rows`].
pub const ATTACHMENT: &str = "jparc_teacher";

/// The J-PARC teacher as a calibrator (`jparc-teacher`): J-PARC's data collection run as
/// ordinary sweep episodes.
///
/// For an episode under `lock:jK` from init state `i` it first rolls the episode's backbone out
/// fault-free from `i` on a twin env of the task (the reference), then drives the locked episode
/// itself with the thresholded teacher toward the reference's grip-site path ([`Logger`] with a
/// [`TeacherSetup`]), replanning on the same twin once the reference runs out. When the reference
/// fails there is nothing to follow: the locked episode runs the base actions untouched and the
/// teacher part of the attachment is `null`. The episode's result carries both logged rollouts
/// as the [`ATTACHMENT`] (rows by [`encode_rows`]); `faultgrid calibrator collect --from-sweep`
/// assembles them into a dataset.
///
/// It is told the fault (it must know the locked joint), so its results are data, not a method
/// to compare.
pub struct Teacher {
    tau: f64,
    rule: TeacherRule,
    /// One fault-free twin per task, reused across episodes (they are reset before each use).
    twins: Mutex<HashMap<TaskId, Arc<Mutex<LiberoEnv>>>>,
}

impl Teacher {
    /// Its name in specs.
    pub const NAME: &'static str = "jparc-teacher";

    /// A teacher with tube radius `tau` (m) and `rule`.
    pub fn new(tau: f64, rule: TeacherRule) -> Teacher {
        Teacher {
            tau,
            rule,
            twins: Mutex::new(HashMap::new()),
        }
    }

    fn twin(&self, task: &TaskData) -> Result<Arc<Mutex<LiberoEnv>>> {
        let mut twins = self.twins.lock().expect("BUG: no panics while held");
        if let Some(t) = twins.get(&task.id) {
            return Ok(Arc::clone(t));
        }
        let twin = Arc::new(Mutex::new(LiberoEnv::new(task.clone())?));
        twins.insert(task.id, Arc::clone(&twin));
        Ok(twin)
    }
}

impl Calibrator for Teacher {
    fn identity(&self) -> CalibratorIdentity {
        CalibratorIdentity {
            name: Self::NAME.into(),
            // What produced the rows: the study's teacher has nothing to name, a rule beyond it
            // is named here (`speed,window=8`).
            checkpoint: if self.rule.is_paper() {
                "none".into()
            } else {
                self.rule.to_string()
            },
        }
    }

    fn uses_oracle_fault(&self) -> bool {
        true
    }

    fn start_episode(&self, start: &CalibratorStart<'_>) -> Result<Box<dyn CalibratorEpisode>> {
        if start.fault.kind != FaultKind::Lock {
            return Err(WorkerError::CalibratorInapplicable {
                calibrator: Self::NAME.into(),
                fault: start.fault.to_string(),
                why: "the teacher collects locked-joint rollouts".into(),
            });
        }
        let twin = self.twin(start.task)?;
        let (rr, rows_ref) = {
            let mut t = twin.lock().expect("BUG: no panics while held");
            reference_rollout(&mut t, start.backbone, start.init, start.chunk)
        };
        if let Some(e) = &rr.error {
            return Err(WorkerError::CalibratorConfig(format!(
                "the fault-free reference rollout failed to run ({}: {})",
                e.stage, e.reason
            )));
        }
        let reference = rr
            .success
            .then(|| waypoints(&rows_ref, rr.metrics.final_eef_pos));
        if reference.is_some() {
            twin.lock()
                .expect("BUG: no panics while held")
                .reset(start.init, FaultSpec::NONE)?;
        }
        let sink = Arc::new(Mutex::new(Vec::new()));
        let teaching = reference.is_some();
        let logger = Logger {
            sink: Arc::clone(&sink),
            teacher: reference.map(|reference| TeacherSetup {
                reference,
                twin,
                tau: self.tau,
                rule: self.rule,
            }),
            drive: None,
        };
        let mut attachment = serde_json::json!({
            "format": DATASET_FORMAT,
            "tau": self.tau,
            "chunk_len": start.chunk.chunk_len,
            "reference": {"success": rr.success, "rows": encode_rows(&rows_ref)},
        });
        if !self.rule.is_paper() {
            attachment["rule"] = self.rule.to_string().into();
        }
        Ok(Box::new(WithFinish::new(
            logger.start_episode(start)?,
            move |success| {
                let mut att = std::mem::take(&mut attachment);
                att["teacher"] = if teaching {
                    let rows =
                        std::mem::take(&mut *sink.lock().expect("BUG: no panics while held"));
                    serde_json::json!({"success": success, "rows": encode_rows(&rows)})
                } else {
                    serde_json::Value::Null
                };
                vec![(ATTACHMENT.to_owned(), att)]
            },
        )))
    }
}

fn b64(v: impl Iterator<Item = f64>) -> String {
    use base64::Engine;
    let bytes: Vec<u8> = v.flat_map(f64::to_le_bytes).collect();
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn unb64(s: &str, what: &str) -> Result<Vec<f64>> {
    use base64::Engine;
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(s)
        .map_err(|e| WorkerError::CalibratorConfig(format!("attachment `{what}`: {e}")))?;
    if bytes.len() % 8 != 0 {
        return Err(WorkerError::CalibratorConfig(format!(
            "attachment `{what}`: {} bytes is not a whole number of f64",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("BUG: 8 bytes")))
        .collect())
}

/// Rows as compact JSON: each per-step field a base64 run of little-endian f64 (bit-exact),
/// chunks by the row they start at.
pub fn encode_rows(rows: &[StepRow]) -> serde_json::Value {
    let chunk_at: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].chunk.is_some())
        .collect();
    let mut v = serde_json::json!({
        "n": rows.len(),
        "base": b64(rows.iter().flat_map(|r| r.base)),
        "exec": b64(rows.iter().flat_map(|r| r.exec)),
        "state": b64(rows.iter().flat_map(|r| r.state)),
        "eef": b64(rows.iter().flat_map(|r| r.eef)),
        "reference": b64(rows.iter().flat_map(|r| r.reference)),
        "chunk_at": chunk_at,
        "chunk_len": chunk_at.first().map_or(0, |&i| rows[i].chunk.as_ref().map_or(0, Vec::len)),
        "chunks": b64(chunk_at.iter().flat_map(|&i| rows[i].chunk.iter().flatten().flatten().copied().collect::<Vec<_>>())),
    });
    // Labels only where they differ from what ran (DAgger rows), so every other attachment is
    // what it always was.
    if rows.iter().any(|r| r.label != r.exec) {
        v["label"] = b64(rows.iter().flat_map(|r| r.label)).into();
    }
    v
}

/// The inverse of [`encode_rows`].
pub fn decode_rows(v: &serde_json::Value) -> Result<Vec<StepRow>> {
    let bad = |why: &str| WorkerError::CalibratorConfig(format!("attachment rows: {why}"));
    let n = v["n"].as_u64().ok_or_else(|| bad("no `n`"))? as usize;
    let field = |name: &str, w: usize| -> Result<Vec<f64>> {
        let x = unb64(v[name].as_str().ok_or_else(|| bad(name))?, name)?;
        if x.len() != n * w {
            return Err(bad(&format!(
                "`{name}` holds {} values, expected {}",
                x.len(),
                n * w
            )));
        }
        Ok(x)
    };
    let (base, exec, state, eef, reference) = (
        field("base", 7)?,
        field("exec", 7)?,
        field("state", STATE_DIM)?,
        field("eef", 3)?,
        field("reference", 3)?,
    );
    let label = if v["label"].is_null() {
        exec.clone()
    } else {
        field("label", 7)?
    };
    let at: Vec<usize> = v["chunk_at"]
        .as_array()
        .ok_or_else(|| bad("no `chunk_at`"))?
        .iter()
        .map(|x| {
            x.as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| bad("chunk_at"))
        })
        .collect::<Result<_>>()?;
    let k = v["chunk_len"]
        .as_u64()
        .ok_or_else(|| bad("no `chunk_len`"))? as usize;
    let chunks = unb64(v["chunks"].as_str().ok_or_else(|| bad("chunks"))?, "chunks")?;
    if chunks.len() != at.len() * k * 7 || at.iter().any(|&i| i >= n) {
        return Err(bad("chunks do not fit"));
    }
    let arr = |x: &[f64]| -> Action { x.try_into().expect("BUG: sliced to 7") };
    let mut rows: Vec<StepRow> = (0..n)
        .map(|i| StepRow {
            base: arr(&base[7 * i..7 * i + 7]),
            exec: arr(&exec[7 * i..7 * i + 7]),
            label: arr(&label[7 * i..7 * i + 7]),
            state: state[STATE_DIM * i..STATE_DIM * (i + 1)]
                .try_into()
                .expect("BUG: sliced"),
            eef: eef[3 * i..3 * i + 3].try_into().expect("BUG: sliced"),
            reference: reference[3 * i..3 * i + 3].try_into().expect("BUG: sliced"),
            chunk: None,
        })
        .collect();
    for (c, &i) in at.iter().enumerate() {
        let flat = &chunks[c * k * 7..(c + 1) * k * 7];
        rows[i].chunk = Some(flat.chunks(7).map(arr).collect());
    }
    Ok(rows)
}
