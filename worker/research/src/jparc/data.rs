//! J-PARC training data: paired reference and teacher rollouts, and the dataset file.
//!
//! For each task, init state and training joint: one fault-free reference rollout of the
//! backbone (shared by the joints) and one `lock:jK` rollout from the same init state driven by
//! the thresholded teacher ([`faultgrid_policy::calibrator::jparc::teacher`]). Every step is logged ([`StepRow`]). The
//! residual calibrator trains on the successful teacher rollouts; the regime encoder on all of
//! them, reference rollouts labelled fault-free.
//!
//! A DAgger round (beyond the study, [`CollectOptions::drive`]) adds, after each successful
//! teacher rollout, one from the same init state under the same lock driven by a calibrator
//! trained earlier, each step labelled with the teacher's action at the state the calibrator
//! reached; the residual trains on those too ([`Rollout::driven`]).
//!
//! A dataset is a directory: `dataset.json` ([`DatasetMeta`]: the rollouts and where their rows
//! are) and `rows.safetensors` (per-step arrays `base`, `exec`, `state`, `eef`, `reference`
//! of shape `[N, ·]`, `label` only where a row's label is not `exec` (DAgger rows), and
//! `chunk_base [C, K, 7]` with `chunk_row [C]`).

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor};
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{TaskId, TeacherRule};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use faultgrid_policy::backbone::{Action, Backbone, ChunkConfig};
use faultgrid_policy::calibrator::Calibrator;
use faultgrid_policy::calibrator::jparc::teacher::{StepRow, TAU_DEMO};
use faultgrid_policy::calibrator::jparc::tokens::STATE_DIM;
use faultgrid_policy::collect::{
    DATASET_FORMAT, decode_rows, reference_rollout, teacher_rollout, waypoints,
};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::pool::run_on_envs;

/// The study's training joints (j1 and j3 excluded: near-infeasible under a lock).
pub const TRAIN_JOINTS: [u8; 5] = [0, 2, 4, 5, 6];

/// What to collect.
#[derive(Clone)]
pub struct CollectOptions {
    /// Tasks.
    pub tasks: Vec<TaskId>,
    /// Init states.
    pub inits: Vec<usize>,
    /// Locked joints.
    pub joints: Vec<u8>,
    /// `τ_demo` (m).
    pub tau: f64,
    /// How the teacher turns deviations into targets (the study's by default).
    pub rule: TeacherRule,
    /// Worker threads, one env each.
    pub jobs: usize,
    /// A DAgger round (issue 15, beyond the study): after each successful teacher rollout, one
    /// more from the same init state under the same lock driven by this calibrator (its name
    /// and the calibrator), every step labelled with the teacher's action there.
    pub drive: Option<(String, Arc<dyn Calibrator>)>,
}

/// One logged rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    /// Task.
    pub task: String,
    /// Init state.
    pub init: usize,
    /// `none` (reference) or `lock:jK` (teacher).
    pub fault: String,
    /// The locked joint, for teacher rollouts.
    pub joint: Option<u8>,
    /// Driven by [`DatasetMeta::drive`] and labelled by the teacher (a DAgger rollout) rather
    /// than driven by the teacher; absent in datasets without DAgger rollouts.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub driven: bool,
    /// Whether the task was solved.
    pub success: bool,
    /// Rows `[start, end)` in the row arrays.
    pub rows: [usize; 2],
    /// Chunks `[start, end)` in `chunk_base`.
    pub chunks: [usize; 2],
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Format version.
    pub format: u32,
    /// `name@version` of the backbone that produced the base actions.
    pub backbone: String,
    /// Scene pack content hash.
    pub scene_pack: String,
    /// `τ_demo` used.
    pub tau: f64,
    /// The teacher's rule; absent (the study's) in datasets of the study's teacher, so their
    /// `dataset.json` is what it always was.
    #[serde(default, skip_serializing_if = "TeacherRule::is_paper")]
    pub teacher: TeacherRule,
    /// The calibrator that drove the DAgger rollouts (`jparc@<checkpoint>`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drive: Option<String>,
    /// Chunk length `K` of every stored base chunk.
    pub chunk_len: usize,
    /// Every rollout, in collection order.
    pub rollouts: Vec<Rollout>,
}

/// A dataset in memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its description.
    pub meta: DatasetMeta,
    /// Every row.
    pub rows: Vec<StepRow>,
    /// Row index of each chunk's first step.
    pub chunk_row: Vec<usize>,
}

const META_FILE: &str = "dataset.json";
const ROWS_FILE: &str = "rows.safetensors";

struct Job {
    task: usize,
    init: usize,
}

/// One logged rollout: fault, locked joint, driven (DAgger), success, rows.
type Logged = (String, Option<u8>, bool, bool, Vec<StepRow>);

/// Collect the paired rollouts on `opts.jobs` threads. `bar` advances once per rollout.
pub fn collect(
    pack: &ScenePack,
    backbone: &dyn Backbone,
    opts: &CollectOptions,
    bar: &ProgressBar,
) -> Result<Dataset> {
    if opts.tasks.is_empty() || opts.inits.is_empty() || opts.joints.is_empty() {
        return Err(WorkerError::CalibratorConfig(
            "collect needs at least one task, init state and joint".into(),
        ));
    }
    let chunk = backbone.chunk().unwrap_or(ChunkConfig::STUDY);
    let jobs: Vec<Job> = (0..opts.tasks.len())
        .flat_map(|task| opts.inits.iter().map(move |&init| Job { task, init }))
        .collect();
    let kept = AtomicUsize::new(0);
    let results = run_on_envs(
        pack,
        &jobs,
        |j| opts.tasks[j.task],
        opts.jobs,
        |task| {
            Ok((
                LiberoEnv::new(task.clone())?,
                Arc::new(Mutex::new(LiberoEnv::new(task)?)),
            ))
        },
        |(env, twin), job| rollouts_for(env, twin, backbone, job.init, chunk, opts, bar, &kept),
    )?;
    let id = backbone.identity();
    let mut ds = Dataset {
        meta: DatasetMeta {
            format: DATASET_FORMAT,
            backbone: format!("{}@{}", id.name, id.version),
            scene_pack: pack.manifest().pack_hash.clone(),
            tau: opts.tau,
            teacher: opts.rule,
            drive: opts.drive.as_ref().map(|(name, _)| name.clone()),
            chunk_len: chunk.chunk_len,
            rollouts: Vec::new(),
        },
        rows: Vec::new(),
        chunk_row: Vec::new(),
    };
    for (job, logged) in jobs.iter().zip(results) {
        for (fault, joint, driven, success, rows) in logged {
            let task = opts.tasks[job.task].to_string();
            ds.push_rollout(task, job.init, fault, joint, driven, success, rows);
        }
    }
    Ok(ds)
}

#[allow(clippy::too_many_arguments)]
fn rollouts_for(
    env: &mut LiberoEnv,
    twin: &Arc<Mutex<LiberoEnv>>,
    backbone: &dyn Backbone,
    init: usize,
    chunk: ChunkConfig,
    opts: &CollectOptions,
    bar: &ProgressBar,
    kept: &AtomicUsize,
) -> Result<Vec<Logged>> {
    let (r, rows) = reference_rollout(env, backbone, init, chunk);
    bar.inc(1);
    if let Some(e) = r.error {
        return Err(WorkerError::CalibratorConfig(format!(
            "reference rollout of {} init {init} failed to run ({}: {}); fix that before collecting",
            r.task, e.stage, e.reason
        )));
    }
    let reference = waypoints(&rows, r.metrics.final_eef_pos);
    let mut out = vec![("none".to_owned(), None, false, r.success, rows)];
    let per_joint = opts.rollouts_per_joint();
    if !r.success {
        // No fault-free trajectory to follow: the teacher has nothing to teach here.
        bar.inc((per_joint * opts.joints.len()) as u64);
        return Ok(out);
    }
    for &j in &opts.joints {
        let (r, rows) = teacher_rollout(
            env, twin, backbone, init, chunk, j, &reference, opts.tau, opts.rule, None,
        )?;
        bar.inc(1);
        if r.success {
            kept.fetch_add(1, Ordering::Relaxed);
        }
        bar.set_message(format!(
            "{} successful teacher rollouts",
            kept.load(Ordering::Relaxed)
        ));
        let taught = r.success;
        out.push((r.fault.to_string(), Some(j), false, r.success, rows));
        if let Some((_, drive)) = &opts.drive {
            // Only where the teacher solved it: its labels lead somewhere from this init.
            if taught {
                let (r, rows) = teacher_rollout(
                    env,
                    twin,
                    backbone,
                    init,
                    chunk,
                    j,
                    &reference,
                    opts.tau,
                    opts.rule,
                    Some(Arc::clone(drive)),
                )?;
                out.push((r.fault.to_string(), Some(j), true, r.success, rows));
            }
            bar.inc(1);
        }
    }
    Ok(out)
}

impl Dataset {
    /// Assemble a dataset from the `jparc-teacher` episodes of a sweep: `(task, init, joint,
    /// attachment)` for each, in any order (sorted here so the result does not depend on which
    /// worker finished first). Each (task, init) reference is kept once.
    pub fn from_episodes(
        backbone: String,
        scene_pack: String,
        mut episodes: Vec<(String, usize, u8, serde_json::Value)>,
    ) -> Result<Dataset> {
        episodes.sort_by(|a, b| (&a.0, a.1, a.2).cmp(&(&b.0, b.1, b.2)));
        let mut ds = Dataset {
            meta: DatasetMeta {
                format: DATASET_FORMAT,
                backbone,
                scene_pack,
                tau: TAU_DEMO,
                teacher: TeacherRule::PAPER,
                drive: None,
                chunk_len: ChunkConfig::STUDY.chunk_len,
                rollouts: Vec::new(),
            },
            rows: Vec::new(),
            chunk_row: Vec::new(),
        };
        let mut last_ref: Option<(String, usize)> = None;
        let mut rule: Option<TeacherRule> = None;
        for (task, init, joint, att) in episodes {
            ds.meta.tau = att["tau"].as_f64().unwrap_or(TAU_DEMO);
            let this: TeacherRule = match att["rule"].as_str() {
                None => TeacherRule::PAPER,
                Some(r) => r.parse()?,
            };
            if rule.is_some_and(|r| r != this) {
                return Err(WorkerError::CalibratorConfig(format!(
                    "the sweep's teacher episodes were collected under two rules ({} and {this}): \
                     one dataset is one teacher; collect each rule in its own sweep",
                    rule.expect("BUG: checked")
                )));
            }
            rule = Some(this);
            ds.meta.teacher = this;
            if let Some(k) = att["chunk_len"].as_u64() {
                ds.meta.chunk_len = k as usize;
            }
            let push =
                |ds: &mut Dataset, part: &serde_json::Value, fault: String, joint| -> Result<()> {
                    let rows = decode_rows(&part["rows"])?;
                    let success = part["success"].as_bool().unwrap_or(false);
                    ds.push_rollout(task.clone(), init, fault, joint, false, success, rows);
                    Ok(())
                };
            if last_ref.as_ref() != Some(&(task.clone(), init)) {
                push(&mut ds, &att["reference"], "none".into(), None)?;
                last_ref = Some((task.clone(), init));
            }
            if !att["teacher"].is_null() {
                push(
                    &mut ds,
                    &att["teacher"],
                    format!("lock:j{joint}"),
                    Some(joint),
                )?;
            }
        }
        Ok(ds)
    }

    /// Append one rollout's rows.
    #[allow(clippy::too_many_arguments)]
    fn push_rollout(
        &mut self,
        task: String,
        init: usize,
        fault: String,
        joint: Option<u8>,
        driven: bool,
        success: bool,
        rows: Vec<StepRow>,
    ) {
        let (r0, c0) = (self.rows.len(), self.chunk_row.len());
        for (k, row) in rows.into_iter().enumerate() {
            if row.chunk.is_some() {
                self.chunk_row.push(r0 + k);
            }
            self.rows.push(row);
        }
        self.meta.rollouts.push(Rollout {
            task,
            init,
            fault,
            joint,
            driven,
            success,
            rows: [r0, self.rows.len()],
            chunks: [c0, self.chunk_row.len()],
        });
    }

    /// Append a copy of `from`'s rollout `r` (its rows, renumbered here).
    fn copy_rollout(&mut self, from: &Dataset, r: &Rollout) {
        let rows = from.rows[r.rows[0]..r.rows[1]].to_vec();
        self.push_rollout(
            r.task.clone(),
            r.init,
            r.fault.clone(),
            r.joint,
            r.driven,
            r.success,
            rows,
        );
    }

    /// Write `dataset.json` and `rows.safetensors` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let io = |p: &Path| {
            let p = p.to_owned();
            move |source| WorkerError::Io { path: p, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let n = self.rows.len();
        let cpu = &Device::Cpu;
        let flat = |f: &dyn Fn(&StepRow) -> Vec<f64>, w: usize| -> Result<Tensor> {
            let v: Vec<f64> = self.rows.iter().flat_map(f).collect();
            Ok(Tensor::from_vec(v, (n, w), cpu)?)
        };
        let k = self.meta.chunk_len;
        let mut chunk_base = Vec::with_capacity(self.chunk_row.len() * k * 7);
        for &r in &self.chunk_row {
            let c = self.rows[r]
                .chunk
                .as_ref()
                .expect("BUG: chunk rows hold a chunk");
            for i in 0..k {
                chunk_base.extend_from_slice(c.get(i).unwrap_or(c.last().expect("BUG: non-empty")));
            }
        }
        let mut t: HashMap<String, Tensor> = HashMap::new();
        t.insert("base".into(), flat(&|r| r.base.to_vec(), 7)?);
        t.insert("exec".into(), flat(&|r| r.exec.to_vec(), 7)?);
        // Labels only where some differ from what ran (DAgger rows): every other dataset's
        // files are what they always were.
        if self.rows.iter().any(|r| r.label != r.exec) {
            t.insert("label".into(), flat(&|r| r.label.to_vec(), 7)?);
        }
        t.insert("state".into(), flat(&|r| r.state.to_vec(), STATE_DIM)?);
        t.insert("eef".into(), flat(&|r| r.eef.to_vec(), 3)?);
        t.insert("reference".into(), flat(&|r| r.reference.to_vec(), 3)?);
        t.insert(
            "chunk_base".into(),
            Tensor::from_vec(chunk_base, (self.chunk_row.len(), k, 7), cpu)?,
        );
        t.insert(
            "chunk_row".into(),
            Tensor::from_vec(
                self.chunk_row.iter().map(|&r| r as u32).collect::<Vec<_>>(),
                self.chunk_row.len(),
                cpu,
            )?,
        );
        let rows = dir.join(ROWS_FILE);
        candle_core::safetensors::save(&t, &rows)?;
        let meta = dir.join(META_FILE);
        std::fs::write(
            &meta,
            serde_json::to_vec_pretty(&self.meta).expect("BUG: serialisable"),
        )
        .map_err(io(&meta))?;
        Ok(())
    }

    /// Read a dataset written by [`Dataset::save`].
    pub fn load(dir: &Path) -> Result<Dataset> {
        let meta_path = dir.join(META_FILE);
        let rows_path = dir.join(ROWS_FILE);
        let missing = |p: &Path| {
            WorkerError::CalibratorConfig(format!(
                "no J-PARC dataset at {} ({} missing): collect one with `faultgrid calibrator collect --out {}`",
                dir.display(),
                p.display(),
                dir.display()
            ))
        };
        let bytes = std::fs::read(&meta_path).map_err(|_| missing(&meta_path))?;
        let meta: DatasetMeta =
            serde_json::from_slice(&bytes).map_err(|e| WorkerError::CalibratorCorrupt {
                path: meta_path.clone(),
                why: e.to_string(),
            })?;
        if !rows_path.is_file() {
            return Err(missing(&rows_path));
        }
        let corrupt = |why: String| WorkerError::CalibratorCorrupt {
            path: rows_path.clone(),
            why,
        };
        let t = candle_core::safetensors::load(&rows_path, &Device::Cpu)
            .map_err(|e| corrupt(e.to_string()))?;
        let get = |name: &str, w: usize| -> Result<Vec<Vec<f64>>> {
            let x = t
                .get(name)
                .ok_or_else(|| corrupt(format!("tensor `{name}` missing")))?;
            if x.dims().len() != 2 || x.dims()[1] != w {
                return Err(corrupt(format!("tensor `{name}` has shape {:?}", x.dims())));
            }
            Ok(x.to_dtype(DType::F64)?.to_vec2()?)
        };
        let (base, exec, state, eef, reference) = (
            get("base", 7)?,
            get("exec", 7)?,
            get("state", STATE_DIM)?,
            get("eef", 3)?,
            get("reference", 3)?,
        );
        let label = match t.get("label") {
            None => exec.clone(),
            Some(_) => get("label", 7)?,
        };
        let chunk_row: Vec<usize> = t
            .get("chunk_row")
            .ok_or_else(|| corrupt("tensor `chunk_row` missing".into()))?
            .to_vec1::<u32>()?
            .into_iter()
            .map(|r| r as usize)
            .collect();
        let chunk_base: Vec<Vec<Vec<f64>>> = t
            .get("chunk_base")
            .ok_or_else(|| corrupt("tensor `chunk_base` missing".into()))?
            .to_dtype(DType::F64)?
            .to_vec3()?;
        let n = base.len();
        if [
            exec.len(),
            label.len(),
            state.len(),
            eef.len(),
            reference.len(),
        ]
        .iter()
        .any(|&m| m != n)
            || chunk_base.len() != chunk_row.len()
            || chunk_row.iter().any(|&r| r >= n)
        {
            return Err(corrupt("row arrays disagree in length".into()));
        }
        let arr = |v: &[f64]| -> Action { v.try_into().expect("BUG: checked width") };
        let mut rows: Vec<StepRow> = (0..n)
            .map(|i| StepRow {
                base: arr(&base[i]),
                exec: arr(&exec[i]),
                label: arr(&label[i]),
                state: state[i].as_slice().try_into().expect("BUG: checked width"),
                eef: eef[i].as_slice().try_into().expect("BUG: checked width"),
                reference: reference[i]
                    .as_slice()
                    .try_into()
                    .expect("BUG: checked width"),
                chunk: None,
            })
            .collect();
        for (c, &r) in chunk_row.iter().enumerate() {
            rows[r].chunk = Some(chunk_base[c].iter().map(|a| arr(a)).collect());
        }
        Ok(Dataset {
            meta,
            rows,
            chunk_row,
        })
    }

    /// The rollouts of the tasks `keep` accepts (rows and chunks renumbered), for training on a
    /// part of a larger collection: the rollouts are the ones collected, bit for bit.
    pub fn restrict(&self, keep: impl Fn(&str) -> bool) -> Dataset {
        let mut out = Dataset {
            meta: DatasetMeta {
                rollouts: Vec::new(),
                ..self.meta.clone()
            },
            rows: Vec::new(),
            chunk_row: Vec::new(),
        };
        for r in self.meta.rollouts.iter().filter(|r| keep(&r.task)) {
            out.copy_rollout(self, r);
        }
        out
    }

    /// Add `other`'s rollouts (`calibrator train --data A --data B`): both must come from the same
    /// backbone, scene pack, chunk length, tube and teacher rule, and from one driving
    /// calibrator at most. A rollout already here (same task, init, fault, driven or not) is
    /// skipped: collections are deterministic, so it is the same rollout collected again (the
    /// teacher rollouts a DAgger round repeats).
    pub fn merge(&mut self, other: Dataset) -> Result<()> {
        let (a, b) = (&self.meta, &other.meta);
        let differ = |what: &str, x: String, y: String| {
            WorkerError::CalibratorConfig(format!(
                "cannot train on both datasets: their {what} differ ({x} and {y}); collect them \
                 with the same backbone, scene pack and teacher"
            ))
        };
        if a.backbone != b.backbone {
            return Err(differ("backbones", a.backbone.clone(), b.backbone.clone()));
        }
        if a.scene_pack != b.scene_pack {
            return Err(differ(
                "scene packs",
                a.scene_pack.clone(),
                b.scene_pack.clone(),
            ));
        }
        if a.chunk_len != b.chunk_len || a.tau != b.tau || a.teacher != b.teacher {
            return Err(differ(
                "chunk length, tube or teacher rule",
                format!("{}, {}, {}", a.chunk_len, a.tau, a.teacher),
                format!("{}, {}, {}", b.chunk_len, b.tau, b.teacher),
            ));
        }
        match (&a.drive, &b.drive) {
            (Some(x), Some(y)) if x != y => {
                return Err(differ("driving calibrators", x.clone(), y.clone()));
            }
            (None, Some(y)) => self.meta.drive = Some(y.clone()),
            _ => {}
        }
        let key = |r: &Rollout| (r.task.clone(), r.init, r.fault.clone(), r.driven);
        let mut have: std::collections::HashSet<_> = self.meta.rollouts.iter().map(key).collect();
        for r in &other.meta.rollouts {
            if have.insert(key(r)) {
                self.copy_rollout(&other, r);
            }
        }
        Ok(())
    }

    /// Successful teacher rollouts (driven by the teacher, not DAgger ones).
    pub fn kept_teacher(&self) -> impl Iterator<Item = &Rollout> {
        self.meta
            .rollouts
            .iter()
            .filter(|r| r.joint.is_some() && r.success && !r.driven)
    }

    /// DAgger rollouts: driven by [`DatasetMeta::drive`], labelled by the teacher.
    pub fn driven(&self) -> impl Iterator<Item = &Rollout> {
        self.meta.rollouts.iter().filter(|r| r.driven)
    }
}

impl CollectOptions {
    /// Locked-joint rollouts per (task, init, joint) at most: the teacher's, and with a driver
    /// the DAgger one after it.
    pub fn rollouts_per_joint(&self) -> usize {
        if self.drive.is_some() { 2 } else { 1 }
    }

    /// Every rollout a collection may run (the progress bar's length): per task and init a
    /// reference, then [`Self::rollouts_per_joint`] per joint.
    pub fn rollouts(&self) -> usize {
        self.tasks.len() * self.inits.len() * (1 + self.rollouts_per_joint() * self.joints.len())
    }

    /// The study's defaults on `tasks` and `inits`.
    pub fn study(tasks: Vec<TaskId>, inits: Vec<usize>, jobs: usize) -> CollectOptions {
        CollectOptions {
            tasks,
            inits,
            joints: TRAIN_JOINTS.to_vec(),
            tau: TAU_DEMO,
            rule: TeacherRule::PAPER,
            jobs,
            drive: None,
        }
    }
}
