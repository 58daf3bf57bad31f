//! The scene pack: LIBERO tasks exported by `exporter/export_libero.py`, read without Python.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use faultgrid_schemas::TaskId;
use serde::Deserialize;

use crate::error::{EnvError, Result};
use crate::npy;

use faultgrid_schemas::pack::MissingTasks;
pub use faultgrid_schemas::pack::{EXPORTER_VERSION, ManifestTask, PackManifest as Manifest};

/// An exported scene pack on disk.
#[derive(Debug, Clone)]
pub struct ScenePack {
    root: PathBuf,
    manifest: Manifest,
}

impl ScenePack {
    /// Where the pack is looked for ([`faultgrid_schemas::pack::default_dir`]): `explicit`, else
    /// `$FAULTGRID_PACK`, else the link `make setup` leaves at `$FAULTGRID_CACHE/pack` (default
    /// `~/.cache/faultgrid/pack`).
    pub fn default_path(explicit: Option<&Path>) -> PathBuf {
        faultgrid_schemas::pack::default_dir(explicit)
    }

    /// Open the pack at [`ScenePack::default_path`].
    pub fn open_default(explicit: Option<&Path>) -> Result<Self> {
        Self::open(&Self::default_path(explicit))
    }

    /// Open a pack directory.
    pub fn open(root: &Path) -> Result<Self> {
        let path = root.join("manifest.json");
        if !path.is_file() {
            return Err(EnvError::PackMissing {
                path: root.to_owned(),
            });
        }
        let text = std::fs::read_to_string(&path).map_err(|source| EnvError::Io {
            path: path.clone(),
            source,
        })?;
        let manifest =
            Manifest::from_json(&text).map_err(|why| EnvError::Malformed { path, why })?;
        Ok(ScenePack {
            root: root.to_owned(),
            manifest,
        })
    }

    /// The pack directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The MuJoCo version the pack was exported against.
    pub fn mujoco_version(&self) -> &str {
        self.manifest
            .versions
            .get("mujoco")
            .map_or("unknown", String::as_str)
    }

    /// Exported tasks, in suite and index order.
    pub fn tasks(&self) -> Vec<TaskId> {
        let mut v: Vec<TaskId> = self
            .manifest
            .tasks
            .keys()
            .filter_map(|k| k.parse().ok())
            .collect();
        v.sort();
        v
    }

    /// The task's content hash, the identity every result of it carries.
    pub fn task_hash(&self, task: TaskId) -> Result<&str> {
        self.manifest
            .tasks
            .get(&task.to_string())
            .map(|t| t.hash.as_str())
            .ok_or_else(|| self.not_in_pack(task))
    }

    /// `task` is missing, or listed but not completely exported (no `DONE`).
    fn not_in_pack(&self, task: TaskId) -> EnvError {
        EnvError::TasksNotInPack(MissingTasks {
            tasks: vec![task],
            pack: self.root.clone(),
            command: faultgrid_schemas::pack::export_command_for(&[task], &self.root),
        })
    }

    /// Fails at once, naming every one of `tasks` the pack lacks and the command that exports
    /// them, before a command starts on the first.
    pub fn require(&self, tasks: &[TaskId]) -> Result<()> {
        match self
            .manifest
            .missing_from(tasks.iter().copied(), &self.root)
        {
            None => Ok(()),
            Some(m) => Err(EnvError::TasksNotInPack(m)),
        }
    }

    /// The task's directory.
    pub fn task_dir(&self, task: TaskId) -> Result<PathBuf> {
        let dir = self
            .root
            .join("tasks")
            .join(task.suite.as_str())
            .join(task.index.to_string());
        if !self.manifest.tasks.contains_key(&task.to_string()) || !dir.join("DONE").is_file() {
            return Err(self.not_in_pack(task));
        }
        Ok(dir)
    }

    /// Load a task's metadata and init states.
    pub fn load_task(&self, task: TaskId) -> Result<TaskData> {
        let dir = self.task_dir(task)?;
        let meta: TaskMeta = read_json(&dir.join("task.json"))?;
        let init = npy::read_f64(&dir.join("init_states.npy"))?;
        let bad = |why: String| EnvError::Malformed {
            path: dir.join("init_states.npy"),
            why,
        };
        let [rows, cols] = init.shape[..] else {
            return Err(bad(format!("expected a 2-D array, shape {:?}", init.shape)));
        };
        if cols != 1 + meta.nq + meta.nv {
            return Err(bad(format!(
                "rows of {cols}, expected 1 + nq + nv = {}",
                1 + meta.nq + meta.nv
            )));
        }
        let init_states = init
            .data
            .chunks_exact(cols)
            .map(<[f64]>::to_vec)
            .collect::<Vec<_>>();
        debug_assert_eq!(init_states.len(), rows);
        Ok(TaskData {
            id: task,
            hash: self.task_hash(task)?.to_owned(),
            scene: dir.join("scene.xml"),
            meta,
            init_states,
        })
    }

    /// LIBERO's own rollouts and predicate probes for a task: the parity oracle.
    pub fn load_reference(&self, task: TaskId) -> Result<Reference> {
        read_json(&self.task_dir(task)?.join("reference.json"))
    }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| EnvError::Io {
        path: path.into(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| EnvError::Malformed {
        path: path.into(),
        why: e.to_string(),
    })
}

/// Everything needed to build an env for one task.
#[derive(Debug, Clone)]
pub struct TaskData {
    /// The task.
    pub id: TaskId,
    /// Its content hash from the manifest.
    pub hash: String,
    /// The scene XML.
    pub scene: PathBuf,
    /// Metadata from `task.json`.
    pub meta: TaskMeta,
    /// `[time, qpos, qvel]` per init state.
    pub init_states: Vec<Vec<f64>>,
}

/// `task.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct TaskMeta {
    /// The suite.
    pub suite: String,
    /// Index in the suite.
    pub index: u32,
    /// LIBERO's task name.
    pub name: String,
    /// The instruction given to the policy.
    pub language: String,
    /// BDDL problem file, relative to LIBERO's bddl_files.
    pub bddl_file: String,
    /// Number of init states.
    pub num_init_states: usize,
    /// `nq` of the model.
    pub nq: usize,
    /// `nv` of the model.
    pub nv: usize,
    /// The goal: a conjunction of atoms.
    pub goal: Vec<GoalAtom>,
    /// Movable objects by BDDL name.
    pub objects: BTreeMap<String, Entity>,
    /// Fixtures by BDDL name.
    pub fixtures: BTreeMap<String, Entity>,
    /// The objects the task is about.
    pub obj_of_interest: Vec<String>,
    /// Robot names and indices.
    pub robot: RobotMeta,
    /// OSC_POSE parameters and the state cached at reset.
    pub controller: ControllerMeta,
    /// Evaluator step budget after the wait steps.
    pub max_steps: u32,
    /// Evaluator wait steps before the policy acts.
    pub wait_steps: u32,
}

/// An object or fixture.
#[derive(Debug, Clone, Deserialize)]
pub struct Entity {
    /// Root body name.
    pub body: String,
    /// Its joints.
    pub joints: Vec<String>,
    /// LIBERO category.
    pub category: String,
}

/// A goal atom with every name resolved by the exporter.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "predicate", rename_all = "snake_case")]
pub enum GoalAtom {
    /// `On(a, b)` with `b` an object.
    OnObject {
        /// BDDL arguments.
        args: Vec<String>,
        /// The object placed.
        a: AtomObject,
        /// The object it must rest on.
        b: AtomObject,
    },
    /// `On(a, region)`.
    OnRegion {
        /// BDDL arguments.
        args: Vec<String>,
        /// The object placed.
        a: AtomObject,
        /// The region's site.
        site: String,
        /// The region's half sizes as LIBERO holds them.
        size: [f64; 3],
        /// The object the region belongs to, if any: `a` must touch it.
        parent: Option<AtomParent>,
    },
    /// `In(a, region)`.
    InRegion {
        /// BDDL arguments.
        args: Vec<String>,
        /// The object placed.
        a: AtomObject,
        /// The region's site.
        site: String,
        /// The region's half sizes.
        size: [f64; 3],
        /// The region's owner (unused by LIBERO's In check, kept for display).
        parent: Option<AtomParent>,
    },
    /// `Open(x)`: any joint passes the threshold.
    Open(ArticulationAtom),
    /// `Close(x)`: all joints pass.
    Close(ArticulationAtom),
    /// `TurnOn(x)`: any joint passes.
    Turnon(ArticulationAtom),
    /// `TurnOff(x)`: all joints pass.
    Turnoff(ArticulationAtom),
}

/// An object argument of a goal atom.
#[derive(Debug, Clone, Deserialize)]
pub struct AtomObject {
    /// BDDL name.
    pub name: String,
    /// Root body.
    pub body: String,
    /// Contact geoms.
    pub geoms: Vec<String>,
}

/// The object a region belongs to.
#[derive(Debug, Clone, Deserialize)]
pub struct AtomParent {
    /// BDDL name.
    pub name: String,
    /// Its contact geoms.
    pub geoms: Vec<String>,
}

/// An articulation check.
#[derive(Debug, Clone, Deserialize)]
pub struct ArticulationAtom {
    /// BDDL arguments.
    pub args: Vec<String>,
    /// Joints compared.
    pub joints: Vec<String>,
    /// `any` or `all`.
    pub quantifier: String,
    /// The comparison.
    pub rule: ThresholdRule,
}

/// `q <op> value`.
#[derive(Debug, Clone, Deserialize)]
pub struct ThresholdRule {
    /// `lt`, `gt` or `ge`.
    pub op: String,
    /// The threshold.
    pub value: f64,
}

/// Robot names.
#[derive(Debug, Clone, Deserialize)]
pub struct RobotMeta {
    /// `robot0_joint1..7`.
    pub arm_joints: Vec<String>,
    /// `robot0_torq_j1..7`.
    pub arm_actuators: Vec<String>,
    /// Finger joints.
    pub gripper_joints: Vec<String>,
    /// Finger actuators.
    pub gripper_actuators: Vec<String>,
    /// The end-effector site the controller tracks.
    pub eef_site: String,
    /// The body whose orientation the policy sees.
    pub hand_body: String,
    /// Arm configuration at reset.
    pub init_qpos: Vec<f64>,
    /// Gripper speed per substep.
    pub gripper_speed: f64,
}

/// OSC_POSE parameters as robosuite configured them.
#[derive(Debug, Clone, Deserialize)]
pub struct ControllerMeta {
    /// Stiffness, 6.
    pub kp: [f64; 6],
    /// Damping, 6.
    pub kd: [f64; 6],
    /// Action clip low.
    pub input_min: [f64; 6],
    /// Action clip high.
    pub input_max: [f64; 6],
    /// Scaled delta low.
    pub output_min: [f64; 6],
    /// Scaled delta high.
    pub output_max: [f64; 6],
    /// Null-space joint stiffness.
    pub nullspace_kp: f64,
    /// Null-space target configuration.
    pub initial_joint: [f64; 7],
    /// Torque clip [low, high].
    pub torque_limits: [[f64; 7]; 2],
    /// MuJoCo steps per control step.
    pub control_substeps: u32,
    /// The controller's cached state after `reset()`.
    pub reset_state: ControllerResetState,
}

/// The controller state robosuite caches at `reset()`; the first substep of an episode uses it.
#[derive(Debug, Clone, Deserialize)]
#[allow(missing_docs)]
pub struct ControllerResetState {
    pub ee_pos: [f64; 3],
    pub ee_ori_mat: [f64; 9],
    pub ee_pos_vel: [f64; 3],
    pub ee_ori_vel: [f64; 3],
    pub joint_pos: [f64; 7],
    pub joint_vel: [f64; 7],
    pub j_pos: Vec<f64>,
    pub j_ori: Vec<f64>,
    pub mass_matrix: Vec<f64>,
    pub goal_pos: [f64; 3],
    pub goal_ori: [f64; 9],
}

/// `reference.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct Reference {
    /// LIBERO rollouts.
    pub rollouts: Vec<ReferenceRollout>,
    /// Probe states and LIBERO's verdicts.
    pub probes: Vec<Probe>,
}

/// A rollout recorded from LIBERO's `env.step`.
#[derive(Debug, Clone, Deserialize)]
pub struct ReferenceRollout {
    /// The init state index.
    pub init: usize,
    /// Actions applied.
    pub actions: Vec<[f64; 7]>,
    /// qpos after each action.
    pub qpos: Vec<Vec<f64>>,
    /// Grip-site position after each action.
    pub eef_pos: Vec<[f64; 3]>,
    /// `check_success()` after each action.
    pub success: Vec<bool>,
    /// Each goal atom after each action.
    pub atoms: Vec<Vec<bool>>,
}

/// A state and LIBERO's verdict on each goal atom.
#[derive(Debug, Clone, Deserialize)]
pub struct Probe {
    /// qpos.
    pub qpos: Vec<f64>,
    /// qvel.
    pub qvel: Vec<f64>,
    /// Each goal atom.
    pub atoms: Vec<bool>,
    /// The conjunction.
    pub success: bool,
}
