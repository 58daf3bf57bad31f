//! `faultgrid results export SWEEP --format lerobot --out DIR`: a sweep's recorded episodes as a
//! LeRobot dataset, format v3.0 (what PyPI `lerobot` 0.6 reads and writes), loadable with
//! `LeRobotDataset("local/NAME", root=DIR)`.
//!
//! # Where the frames come from
//! A recorded episode has a stored [`StepTrace`]: its executed actions, joint states and fault
//! schedule. The exporter replays those actions in the scene pack from the episode's init state
//! under its fault ([`replay_trace`]: checked against the traced joint positions at every step and
//! against the traced outcome at the end, so no policy runs and a remote backbone need not be up)
//! and renders both LIBERO cameras, as the policy sees them, every `stride` control steps. Frame
//! `k` is the state action `k·stride` was taken from, with that action: LeRobot's convention.
//!
//! # Layout (v3.0)
//! ```text
//! meta/info.json                             fps = 20 / stride, features, totals, path templates
//! meta/stats.json                            min, max, mean, std, count, q01 … q99 per feature
//! meta/tasks.parquet                         task_index, task (the pandas index)
//! meta/episodes/chunk-000/file-000.parquet   per episode: length, tasks, where its rows and
//!                                            videos are, its stats, and faultgrid/<axis>
//! meta/faultgrid.json                        which sweep, orchestrator, pack and stride made it
//! data/chunk-CCC/file-FFF.parquet            per frame (EPISODES_PER_DATA_FILE episodes a file)
//! videos/<camera>/chunk-CCC/file-FFF.mp4     one H.264 MP4 per episode and camera
//! ```
//! Per frame: `observation.images.image` (agentview) and `observation.images.image2` (the wrist
//! camera): LeRobot's LIBERO keys (`lerobot.envs.libero`), as the policy sees them (rotated 180°,
//! what LeRobot's `LiberoProcessorStep` and openpi make of the raw frames, and how LeRobot's
//! LIBERO datasets store them), videos of 256 × 256; `observation.state` (LIBERO's 8-D policy
//! state: grip-site position, axis-angle, the two finger joints), `observation.joint_pos` and
//! `observation.joint_vel` (arm, rad and rad/s), `observation.fault_active` (whether the fault
//! acts during this action), `action` (executed, after the calibrator, as the trace stored it),
//! `base_action` (the backbone's, before the calibrator), and LeRobot's `timestamp`,
//! `frame_index`, `episode_index`, `index`, `task_index`. Per episode, every column of the Parquet export
//! prefixed `faultgrid/` (fault, fault_kind, joint, level, outcome, success, cell_id, …).

use std::path::{Path, PathBuf};
use std::time::Instant;

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_policy::record::video::{STEP_MS, VideoWriter};
use faultgrid_policy::record::{replay_trace, trace_from_bytes};
use faultgrid_schemas::TaskId;
use faultgrid_schemas::api::EpisodeRecord;
use faultgrid_schemas::record::{MediaAddress, MediaKind, StepTrace};
use serde_json::{Value, json};

mod stats;

use super::table::{Column, Leaves, Values, col, write_parquet};
use super::{SweepSource, episode_columns};
use crate::options;
use stats::{PixelHistogram, Stats, vector_stats};

/// The format version written (`codebase_version`).
pub const CODEBASE_VERSION: &str = "v3.0";

/// Episodes per data file (one file is well under LeRobot's 100 MB default at any length).
pub const EPISODES_PER_DATA_FILE: usize = 200;

/// Files per chunk directory (LeRobot's default).
pub const CHUNKS_SIZE: usize = 1000;

/// The two cameras, agentview then wrist, under LeRobot's LIBERO keys.
pub const CAMERAS: [&str; 2] = ["observation.images.image", "observation.images.image2"];

/// Control rate of LIBERO, Hz.
const CONTROL_HZ: u32 = 1000 / STEP_MS;

/// How to export.
#[derive(Debug, Clone)]
pub struct LerobotOptions {
    /// The dataset's directory (must not exist, or be empty).
    pub out: PathBuf,
    /// A frame every `stride` control steps; divides 20 (fps = 20 / stride).
    pub stride: u32,
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct LerobotSummary {
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Episodes of the sweep left out: not recorded.
    pub not_recorded: usize,
    /// The dataset's fps.
    pub fps: u32,
    /// Bytes written.
    pub bytes: u64,
    /// Seconds replaying and rendering.
    pub render_s: f64,
    /// Seconds encoding videos.
    pub encode_s: f64,
    /// The largest difference between a replayed and a traced joint position (rad).
    pub max_q_error: f64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> WorkerError + '_ {
    move |source| WorkerError::Io {
        path: path.to_owned(),
        source,
    }
}

/// [`options::write_file`] into a directory made on the way; the bytes written.
fn write_file(path: &Path, bytes: &[u8]) -> Result<u64> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    options::write_file(path, bytes)?;
    Ok(bytes.len() as u64)
}

/// `chunk-CCC/file-FFF` of file number `n`.
fn chunk_file(n: usize) -> (usize, usize) {
    (n / CHUNKS_SIZE, n % CHUNKS_SIZE)
}

fn data_path(n: usize) -> String {
    let (c, f) = chunk_file(n);
    format!("data/chunk-{c:03}/file-{f:03}.parquet")
}

fn video_path(camera: &str, episode: usize) -> String {
    let (c, f) = chunk_file(episode);
    format!("videos/{camera}/chunk-{c:03}/file-{f:03}.mp4")
}

/// A numeric per-frame feature: its LeRobot key, dtype, dimension names and size.
struct Feature {
    key: &'static str,
    dtype: &'static str,
    names: Option<&'static [&'static str]>,
    dims: usize,
}

const fn feature(
    key: &'static str,
    dtype: &'static str,
    names: Option<&'static [&'static str]>,
    dims: usize,
) -> Feature {
    Feature {
        key,
        dtype,
        names,
        dims,
    }
}

const JOINTS: &[&str] = &["j0", "j1", "j2", "j3", "j4", "j5", "j6"];
const ACTION: &[&str] = &["x", "y", "z", "roll", "pitch", "yaw", "gripper"];
const STATE: &[&str] = &[
    "eef_x",
    "eef_y",
    "eef_z",
    "axis_angle_x",
    "axis_angle_y",
    "axis_angle_z",
    "gripper_q0",
    "gripper_q1",
];

/// The per-frame features, in the order a frame's values are pushed (see [`export_lerobot`]).
const FEATURES: [Feature; 11] = [
    feature("observation.state", "float32", Some(STATE), 8),
    feature("observation.joint_pos", "float32", Some(JOINTS), 7),
    feature("observation.joint_vel", "float32", Some(JOINTS), 7),
    feature("observation.fault_active", "bool", None, 1),
    feature("action", "float32", Some(ACTION), 7),
    feature("base_action", "float32", Some(ACTION), 7),
    feature("timestamp", "float32", None, 1),
    feature("frame_index", "int64", None, 1),
    feature("episode_index", "int64", None, 1),
    feature("index", "int64", None, 1),
    feature("task_index", "int64", None, 1),
];

/// Frames: per feature (in [`FEATURES`] order) one row per frame.
#[derive(Debug, Default)]
struct Frames {
    rows: Vec<Vec<Vec<f64>>>,
    images: [PixelHistogram; 2],
}

impl Frames {
    fn new() -> Frames {
        Frames {
            rows: vec![Vec::new(); FEATURES.len()],
            images: Default::default(),
        }
    }

    fn len(&self) -> usize {
        self.rows[0].len()
    }

    fn append(&mut self, other: Frames) {
        for (mine, theirs) in self.rows.iter_mut().zip(other.rows) {
            mine.extend(theirs);
        }
        for (mine, theirs) in self.images.iter_mut().zip(&other.images) {
            mine.merge(theirs);
        }
    }

    /// Per feature, its stats (cameras first).
    fn stats(&self) -> Vec<(&'static str, Stats)> {
        let mut out: Vec<(&'static str, Stats)> = CAMERAS
            .iter()
            .zip(&self.images)
            .map(|(k, h)| (*k, h.stats()))
            .collect();
        for (f, rows) in FEATURES.iter().zip(&self.rows) {
            out.push((f.key, vector_stats(rows)));
        }
        out
    }

    /// A data file's columns: frames `range`.
    fn columns(&self, range: std::ops::Range<usize>) -> Vec<Column> {
        FEATURES
            .iter()
            .zip(&self.rows)
            .map(|(f, rows)| {
                let rows = &rows[range.clone()];
                let values = match (f.dtype, f.dims) {
                    ("bool", 1) => Values::Bool(rows.iter().map(|r| Some(r[0] != 0.0)).collect()),
                    ("int64", 1) => Values::I64(rows.iter().map(|r| Some(r[0] as i64)).collect()),
                    ("float32", 1) => Values::F32(rows.iter().map(|r| Some(r[0] as f32)).collect()),
                    _ => Values::Tensor {
                        shape: vec![f.dims],
                        leaves: Leaves::F32(rows.iter().flatten().map(|x| *x as f32).collect()),
                    },
                };
                col(f.key, values)
            })
            .collect()
    }
}

/// The Hugging Face `datasets` features of the data files (their `huggingface` metadata), so a
/// vector reads back as a fixed-length sequence.
fn hf_features() -> Value {
    let mut o = serde_json::Map::new();
    for f in &FEATURES {
        let value = json!({ "dtype": f.dtype, "_type": "Value" });
        o.insert(
            f.key.into(),
            if f.dims == 1 {
                value
            } else {
                json!({ "feature": value, "length": f.dims, "_type": "List" })
            },
        );
    }
    json!({ "info": { "features": o } })
}

fn info_json(fps: u32, episodes: usize, frames: usize, tasks: usize) -> Value {
    let mut feats = serde_json::Map::new();
    for camera in CAMERAS {
        feats.insert(
            camera.into(),
            json!({
                "dtype": "video",
                "shape": [faultgrid_env::env::CAMERA_SIZE, faultgrid_env::env::CAMERA_SIZE, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": faultgrid_env::env::CAMERA_SIZE,
                    "video.width": faultgrid_env::env::CAMERA_SIZE,
                    "video.codec": "h264",
                    "video.pix_fmt": "yuv420p",
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": false,
                    "is_depth_map": false,
                },
            }),
        );
    }
    for f in &FEATURES {
        feats.insert(
            f.key.into(),
            json!({ "dtype": f.dtype, "shape": [f.dims], "names": f.names }),
        );
    }
    json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "panda",
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": { "train": format!("0:{episodes}") },
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": feats,
    })
}

/// pandas' metadata for `tasks.parquet`: `task` is the frame's index, as LeRobot reads it.
fn tasks_pandas_metadata() -> String {
    json!({
        "index_columns": ["task"],
        "column_indexes": [{ "name": null, "field_name": null, "pandas_type": "unicode",
                             "numpy_type": "object", "metadata": { "encoding": "UTF-8" } }],
        "columns": [
            { "name": "task_index", "field_name": "task_index", "pandas_type": "int64",
              "numpy_type": "int64", "metadata": null },
            { "name": "task", "field_name": "task", "pandas_type": "unicode",
              "numpy_type": "object", "metadata": null },
        ],
        "attributes": {},
        "creator": { "library": "faultgrid", "version": env!("CARGO_PKG_VERSION") },
        "pandas_version": "2.3.3",
    })
    .to_string()
}

/// Where one episode's rows and videos are, for its `meta/episodes` row.
struct EpisodeMeta {
    task: String,
    length: usize,
    data_file: usize,
    from_index: usize,
    stats: Vec<(&'static str, Stats)>,
}

fn episodes_table(rows: &[EpisodeRecord], metas: &[EpisodeMeta], fps: u32) -> Result<Vec<u8>> {
    let n = metas.len();
    let ints = |f: &dyn Fn(usize, &EpisodeMeta) -> usize| {
        Values::I64(
            metas
                .iter()
                .enumerate()
                .map(|(i, m)| Some(f(i, m) as i64))
                .collect(),
        )
    };
    let mut columns = vec![
        col("episode_index", ints(&|i, _| i)),
        col(
            "tasks",
            Values::Tensor {
                shape: vec![1],
                leaves: Leaves::Str(metas.iter().map(|m| m.task.clone()).collect()),
            },
        ),
        col("length", ints(&|_, m| m.length)),
        col("data/chunk_index", ints(&|_, m| chunk_file(m.data_file).0)),
        col("data/file_index", ints(&|_, m| chunk_file(m.data_file).1)),
        col("dataset_from_index", ints(&|_, m| m.from_index)),
        col("dataset_to_index", ints(&|_, m| m.from_index + m.length)),
    ];
    for camera in CAMERAS {
        columns.push(col(
            &format!("videos/{camera}/chunk_index"),
            ints(&|i, _| chunk_file(i).0),
        ));
        columns.push(col(
            &format!("videos/{camera}/file_index"),
            ints(&|i, _| chunk_file(i).1),
        ));
        columns.push(col(
            &format!("videos/{camera}/from_timestamp"),
            Values::F64(vec![Some(0.0); n]),
        ));
        columns.push(col(
            &format!("videos/{camera}/to_timestamp"),
            Values::F64(
                metas
                    .iter()
                    .map(|m| Some(m.length as f64 / f64::from(fps)))
                    .collect(),
            ),
        ));
    }
    // Per-episode stats, in the order of the first episode's.
    if let Some(first) = metas.first() {
        for (f, (key, stats)) in first.stats.iter().enumerate() {
            for (s, (name, _)) in stats.values.iter().enumerate() {
                columns.push(col(
                    &format!("stats/{key}/{name}"),
                    Values::Tensor {
                        shape: stats.shape.clone(),
                        leaves: Leaves::F64(
                            metas
                                .iter()
                                .flat_map(|m| m.stats[f].1.values[s].1.iter().copied())
                                .collect(),
                        ),
                    },
                ));
            }
            columns.push(col(
                &format!("stats/{key}/count"),
                Values::Tensor {
                    shape: vec![1],
                    leaves: Leaves::I64(metas.iter().map(|m| m.stats[f].1.count).collect()),
                },
            ));
        }
    }
    columns.push(col(
        "meta/episodes/chunk_index",
        Values::I64(vec![Some(0); n]),
    ));
    columns.push(col(
        "meta/episodes/file_index",
        Values::I64(vec![Some(0); n]),
    ));
    for mut c in episode_columns(rows)? {
        c.name = format!("faultgrid/{}", c.name);
        columns.push(c);
    }
    write_parquet(&columns, n, &[])
}

/// Writes the LeRobot dataset of `source`'s recorded episodes at `opts.out` (see the module
/// docs), rendering them in `pack`, with a progress bar on stderr.
pub fn export_lerobot(
    source: &SweepSource,
    pack: &ScenePack,
    opts: &LerobotOptions,
) -> Result<LerobotSummary> {
    if opts.stride == 0 || !CONTROL_HZ.is_multiple_of(opts.stride) {
        return Err(WorkerError::Export(format!(
            "--stride {}: LeRobot's fps is a whole number, so the stride divides LIBERO's {CONTROL_HZ} Hz \
             control rate (1, 2, 4, 5, 10 or 20)",
            opts.stride
        )));
    }
    let fps = CONTROL_HZ / opts.stride;
    let out = &opts.out;
    if out.exists() && std::fs::read_dir(out).map_err(io(out))?.next().is_some() {
        return Err(WorkerError::Export(format!(
            "{} exists and is not empty: name a new directory (an export never overwrites one)",
            out.display()
        )));
    }
    let (name, rows) = source.episodes()?;
    let all = rows.len();
    let mut recorded: Vec<(EpisodeRecord, MediaAddress)> = rows
        .into_iter()
        .filter_map(|e| {
            let trace = e
                .media
                .iter()
                .find(|m| m.kind == MediaKind::Trace)?
                .sha256
                .clone();
            Some((e, trace))
        })
        .collect();
    if recorded.is_empty() {
        return Err(WorkerError::Export(format!(
            "sweep {} `{name}` has no recorded episodes ({all} stored): a sweep records the \
             episodes its spec's `record` names (\"failures\", \"all\" or \"sample:K\"); launch \
             one with it, or record single episodes with `faultgrid env run --video --trace`",
            source.sweep
        )));
    }
    let pack_hash = &pack.manifest().pack_hash;
    if let Some((e, _)) = recorded
        .iter()
        .find(|(e, _)| e.provenance.scene_pack != *pack_hash)
    {
        return Err(WorkerError::Export(format!(
            "episode {} of cell {} ran on scene pack {}, this pack is {pack_hash}: its replay \
             would not be the episode; pass --pack with the pack the sweep ran on",
            e.episode, e.cell_id, e.provenance.scene_pack
        )));
    }
    // The same sweep exports the same dataset, whatever order its episodes were stored in.
    recorded.sort_by(|(a, _), (b, _)| (&a.cell_id.0, a.episode).cmp(&(&b.cell_id.0, b.episode)));
    let (rows, traces): (Vec<EpisodeRecord>, Vec<MediaAddress>) = recorded.into_iter().unzip();
    let total_frames: usize = rows
        .iter()
        .map(|e| e.steps.div_ceil(opts.stride) as usize)
        .sum();
    let bar = options::bar(total_frames, "frames");
    bar.set_message(format!("exporting sweep {} to LeRobot", source.sweep));

    let mut env: Option<LiberoEnv> = None;
    // Task texts in order of first appearance; a text's position is its task_index.
    let mut task_order: Vec<String> = Vec::new();
    let mut metas: Vec<EpisodeMeta> = Vec::new();
    // Every frame: the data files are ranges of it, the overall stats its whole.
    let mut all_frames = Frames::new();
    let (mut bytes, mut render_s, mut encode_s) = (0u64, 0.0, 0.0);
    let mut max_q_error = 0.0f64;
    // Where the data file being filled starts.
    let mut file_start = 0;
    let writer = || {
        let side = faultgrid_env::env::CAMERA_SIZE;
        VideoWriter::sized(side, side, STEP_MS * opts.stride, 1)
    };
    for (ep, (row, address)) in rows.iter().zip(&traces).enumerate() {
        let trace: StepTrace = trace_from_bytes(&source.call(source.client().media(address))?)?;
        let task_id: TaskId = trace.task;
        if env.as_ref().is_none_or(|e| e.task().id != task_id) {
            env = Some(LiberoEnv::new(pack.load_task(task_id)?)?);
        }
        let env = env.as_mut().expect("BUG: set just above");
        let text = env.task().meta.language.clone();
        let task_index = match task_order.iter().position(|t| *t == text) {
            Some(i) => i,
            None => {
                task_order.push(text.clone());
                task_order.len() - 1
            }
        };
        let index = all_frames.len();
        let mut frames = Frames::new();
        let mut writers = [writer()?, writer()?];
        let stride = opts.stride as usize;
        let t0 = Instant::now();
        let mut episode_encode = 0.0;
        let replayed = replay_trace(env, &trace, |i, env| {
            if i % stride != 0 {
                return Ok(());
            }
            let images = env.camera_images()?;
            let e0 = Instant::now();
            for (k, img) in [&images.agentview, &images.wrist].into_iter().enumerate() {
                writers[k].push(&img.rgb, 1)?;
                frames.images[k].add(&img.rgb);
            }
            episode_encode += e0.elapsed().as_secs_f64();
            let obs = env.observation();
            let k = frames.len();
            // In `FEATURES` order.
            let values: [Vec<f64>; FEATURES.len()] = [
                obs.policy_state().to_vec(),
                obs.joint_pos.to_vec(),
                obs.joint_vel.to_vec(),
                vec![f64::from(u8::from(trace.fault_active[i]))],
                trace.action[i].map(f64::from).to_vec(),
                trace.base_action[i].map(f64::from).to_vec(),
                // The f32 LeRobot stores, exactly k / fps in f32.
                vec![f64::from(k as f32 / fps as f32)],
                vec![k as f64],
                vec![ep as f64],
                vec![(index + k) as f64],
                vec![task_index as f64],
            ];
            for (f, v) in values.into_iter().enumerate() {
                frames.rows[f].push(v);
            }
            bar.inc(1);
            Ok(())
        })
        .map_err(|e| {
            WorkerError::Export(format!(
                "episode {} of cell {} ({}): {e}",
                row.episode, row.cell_id, row.fault
            ))
        })?;
        max_q_error = max_q_error.max(replayed.max_q_error);
        render_s += t0.elapsed().as_secs_f64() - episode_encode;
        let e0 = Instant::now();
        for (camera, w) in CAMERAS.iter().zip(writers) {
            bytes += write_file(&out.join(video_path(camera, ep)), &w.finish()?)?;
        }
        encode_s += episode_encode + e0.elapsed().as_secs_f64();
        let data_file = ep / EPISODES_PER_DATA_FILE;
        metas.push(EpisodeMeta {
            task: text,
            length: frames.len(),
            data_file,
            from_index: index,
            stats: frames.stats(),
        });
        all_frames.append(frames);
        if (ep + 1) % EPISODES_PER_DATA_FILE == 0 || ep + 1 == rows.len() {
            let range = file_start..all_frames.len();
            let table = write_parquet(
                &all_frames.columns(range.clone()),
                range.len(),
                &[("huggingface".into(), hf_features().to_string())],
            )?;
            bytes += write_file(&out.join(data_path(data_file)), &table)?;
            file_start = range.end;
        }
    }
    bar.finish_and_clear();
    let index = all_frames.len();

    bytes += write_file(
        &out.join("meta/episodes/chunk-000/file-000.parquet"),
        &episodes_table(&rows, &metas, fps)?,
    )?;
    let tasks_table = write_parquet(
        &[
            col(
                "task_index",
                Values::I64((0..task_order.len()).map(|i| Some(i as i64)).collect()),
            ),
            col(
                "task",
                Values::Str(task_order.iter().cloned().map(Some).collect()),
            ),
        ],
        task_order.len(),
        &[("pandas".into(), tasks_pandas_metadata())],
    )?;
    bytes += write_file(&out.join("meta/tasks.parquet"), &tasks_table)?;
    let stats: serde_json::Map<String, Value> = all_frames
        .stats()
        .into_iter()
        .map(|(k, s)| (k.to_owned(), s.json()))
        .collect();
    let pretty = |v: &Value| serde_json::to_vec_pretty(v).expect("BUG: JSON serialises");
    bytes += write_file(&out.join("meta/stats.json"), &pretty(&Value::Object(stats)))?;
    bytes += write_file(
        &out.join("meta/info.json"),
        &pretty(&info_json(fps, metas.len(), index, task_order.len())),
    )?;
    bytes += write_file(
        &out.join("meta/faultgrid.json"),
        &pretty(&json!({
            "sweep": source.sweep,
            "name": name,
            "api": source.api,
            "scene_pack": pack_hash,
            "stride": opts.stride,
            "episodes_not_recorded": all - metas.len(),
            "exported_by": format!("faultgrid {}", env!("CARGO_PKG_VERSION")),
        })),
    )?;
    let summary = LerobotSummary {
        episodes: metas.len(),
        frames: index,
        not_recorded: all - metas.len(),
        fps,
        bytes,
        render_s,
        encode_s,
        max_q_error,
    };
    println!(
        "wrote {} (LeRobot {CODEBASE_VERSION}: {} episodes of sweep {} `{name}`, {} frames at {fps} fps; \
         {} episodes were not recorded; {:.1} MB; rendering {:.1} s, encoding {:.1} s; replay within \
         {:.1e} rad of the traces)",
        out.display(),
        summary.episodes,
        source.sweep,
        summary.frames,
        summary.not_recorded,
        bytes as f64 / 1e6,
        render_s,
        encode_s,
        max_q_error
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_data_files_features_describe_vectors_as_fixed_lists() {
        let f = hf_features();
        assert_eq!(f["info"]["features"]["action"]["length"], json!(7));
        assert_eq!(
            f["info"]["features"]["timestamp"],
            json!({ "dtype": "float32", "_type": "Value" })
        );
        let info = info_json(5, 2, 30, 1);
        assert_eq!(info["fps"], json!(5));
        assert_eq!(
            info["features"]["observation.images.image"]["info"]["video.fps"],
            json!(5)
        );
        assert_eq!(info["splits"]["train"], json!("0:2"));
    }

    #[test]
    fn files_are_numbered_in_chunks() {
        assert_eq!(
            video_path(CAMERAS[0], 0),
            "videos/observation.images.image/chunk-000/file-000.mp4"
        );
        assert_eq!(data_path(1001), "data/chunk-001/file-001.parquet");
    }
}
