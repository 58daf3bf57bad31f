//! What the `bc` policy sees: a fixed-length feature vector built from the observation and the
//! privileged object poses, everything expressed in the robot base frame.
//!
//! The layout is versioned ([`OBS_LAYOUT`]) and every feature has a name
//! ([`ObsLayout::names`]); a checkpoint stores both and loading compares them with this code, so
//! a checkpoint trained on another layout is refused instead of silently fed the wrong numbers.
//! Change anything here (order, frame, a feature's meaning) and bump [`OBS_LAYOUT`].
//!
//! Layout `bc-obs-v1`, in order:
//! - the hand: grip-site position (3), hand orientation as the first two columns of its rotation
//!   matrix (6), finger joints (2), arm joint positions (7) and velocities (7);
//! - the active goal atom (the first that does not hold, else the last): the object it moves
//!   (position 3, position relative to the grip site 3, orientation 6) and where it must go
//!   (position 3, relative to the object 3, relative to the grip site 3). For an articulation
//!   atom both are the articulated body;
//! - the fraction of goal atoms that hold (1);
//! - every object and fixture of the task in the pack's order, padded to [`MAX_BODIES`] slots:
//!   position (3) and a presence flag (1);
//! - a one-hot of the task among the checkpoint's training tasks.

use faultgrid_env::pack::GoalAtom;
use faultgrid_env::sim::{Sim, model_arrays as ma};
use faultgrid_env::{LiberoEnv, Observation};
use faultgrid_schemas::TaskId;
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Isometry3, Matrix3, Point3, Quaternion, UnitQuaternion, Vector3};

use crate::error::{Result, WorkerError};

/// Version of the feature layout; a checkpoint records it and must match.
pub const OBS_LAYOUT: &str = "bc-obs-v1";

/// Object and fixture slots (libero_spatial and libero_object tasks have 7 bodies).
pub const MAX_BODIES: usize = 10;

/// The robot's base body (robosuite's name); its frame is the one features are expressed in.
const BASE_BODY: &str = "robot0_base";

/// Names of the task-independent features, in order (see the module doc).
fn fixed_names() -> Vec<String> {
    let mut n = Vec::new();
    let mut push = |prefix: &str, parts: &[&str]| {
        for p in parts {
            n.push(format!("{prefix}.{p}"));
        }
    };
    let xyz = ["x", "y", "z"];
    let rot6 = ["r00", "r10", "r20", "r01", "r11", "r21"];
    push("eef_pos", &xyz);
    push("eef_rot", &rot6);
    push("gripper_qpos", &["left", "right"]);
    push("joint_pos", &["j0", "j1", "j2", "j3", "j4", "j5", "j6"]);
    push("joint_vel", &["j0", "j1", "j2", "j3", "j4", "j5", "j6"]);
    push("target_pos", &xyz);
    push("target_minus_eef", &xyz);
    push("target_rot", &rot6);
    push("dest_pos", &xyz);
    push("dest_minus_target", &xyz);
    push("dest_minus_eef", &xyz);
    push("goal", &["atoms_done"]);
    for i in 0..MAX_BODIES {
        push(&format!("body{i}"), &["x", "y", "z", "present"]);
    }
    n
}

/// The feature layout for a set of training tasks (the one-hot part depends on them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObsLayout {
    /// The tasks of the one-hot, in order.
    pub tasks: Vec<TaskId>,
}

impl ObsLayout {
    /// Every feature's name, in order: what a checkpoint's config lists.
    pub fn names(&self) -> Vec<String> {
        let mut n = fixed_names();
        n.extend(self.tasks.iter().map(|t| format!("task.{t}")));
        n
    }

    /// Length of a feature vector.
    pub fn dim(&self) -> usize {
        fixed_names().len() + self.tasks.len()
    }
}

/// Where an atom's object is and where it must go, resolved to model ids once per episode.
#[derive(Debug, Clone, Copy)]
enum AtomIds {
    /// Object body onto or into a destination body's position.
    ToBody { object: usize, dest: usize },
    /// Object body into a region site.
    ToSite { object: usize, site: usize },
    /// An articulated body (drawer, knob) that moves in place.
    Articulated { body: usize },
}

/// Computes feature vectors for one task's episodes (ids resolved once).
#[derive(Debug, Clone)]
pub struct FeatureExtractor {
    base: usize,
    atoms: Vec<AtomIds>,
    bodies: Vec<usize>,
    task_slot: usize,
    n_tasks: usize,
    dim: usize,
}

impl FeatureExtractor {
    /// Resolve the ids of `env`'s task; the task must be one of `layout.tasks`.
    pub fn new(layout: &ObsLayout, env: &LiberoEnv) -> Result<FeatureExtractor> {
        let task = env.task();
        let task_slot = layout
            .tasks
            .iter()
            .position(|t| *t == task.id)
            .ok_or_else(|| WorkerError::BcUntrainedTask {
                task: task.id.to_string(),
                trained: layout
                    .tasks
                    .iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        let sim = env.sim();
        let body = |name: &str| sim.id(mjtObj::mjOBJ_BODY, name).map_err(WorkerError::from);
        let atoms = task
            .meta
            .goal
            .iter()
            .map(|atom| {
                Ok(match atom {
                    GoalAtom::OnObject { a, b, .. } => AtomIds::ToBody {
                        object: body(&a.body)?,
                        dest: body(&b.body)?,
                    },
                    GoalAtom::OnRegion { a, site, .. } | GoalAtom::InRegion { a, site, .. } => {
                        AtomIds::ToSite {
                            object: body(&a.body)?,
                            site: sim.id(mjtObj::mjOBJ_SITE, site)?,
                        }
                    }
                    GoalAtom::Open(x)
                    | GoalAtom::Close(x)
                    | GoalAtom::Turnon(x)
                    | GoalAtom::Turnoff(x) => {
                        let joint = x.joints.first().ok_or_else(|| WorkerError::Unsupported {
                            backbone: "bc".into(),
                            task: task.id.to_string(),
                            why: "an articulation atom without joints".into(),
                        })?;
                        let j = sim.id(mjtObj::mjOBJ_JOINT, joint)?;
                        AtomIds::Articulated {
                            body: ma::jnt_bodyid(sim.m())[j] as usize,
                        }
                    }
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let bodies = task
            .meta
            .objects
            .values()
            .chain(task.meta.fixtures.values())
            .take(MAX_BODIES)
            .map(|e| body(&e.body))
            .collect::<Result<Vec<_>>>()?;
        Ok(FeatureExtractor {
            base: body(BASE_BODY)?,
            atoms,
            bodies,
            task_slot,
            n_tasks: layout.tasks.len(),
            dim: layout.dim(),
        })
    }

    /// The feature vector for `obs`, the env's current observation (object poses are read from
    /// `env`).
    pub fn features(&self, obs: &Observation, env: &LiberoEnv) -> Vec<f64> {
        let sim = env.sim();
        let base = body_pose(sim, self.base);
        let to_base = base.inverse();
        let pos = |p: Vector3<f64>| to_base.transform_point(&Point3::from(p)).coords;
        let dir = |v: Vector3<f64>| to_base.rotation.transform_vector(&v);
        let rot6 = |r: &Matrix3<f64>| {
            let r = to_base.rotation.to_rotation_matrix().matrix() * r;
            [
                r[(0, 0)],
                r[(1, 0)],
                r[(2, 0)],
                r[(0, 1)],
                r[(1, 1)],
                r[(2, 1)],
            ]
        };
        let mut f = Vec::with_capacity(self.dim);
        let eef = Vector3::from(obs.eef_pos);
        f.extend(pos(eef).iter());
        // eef_quat is (x, y, z, w).
        let q = obs.eef_quat;
        let hand = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
        f.extend(rot6(hand.to_rotation_matrix().matrix()));
        f.extend(obs.gripper_qpos);
        f.extend(obs.joint_pos);
        f.extend(obs.joint_vel);

        let holds = env.atoms();
        let active = holds
            .iter()
            .position(|h| !h)
            .unwrap_or(self.atoms.len().saturating_sub(1));
        let (target, dest) = match self.atoms.get(active) {
            Some(&AtomIds::ToBody { object, dest }) => (
                body_pose(sim, object),
                body_pose(sim, dest).translation.vector,
            ),
            Some(&AtomIds::ToSite { object, site }) => (
                body_pose(sim, object),
                Vector3::from_column_slice(&sim.site_xpos()[3 * site..3 * site + 3]),
            ),
            Some(&AtomIds::Articulated { body }) => {
                let p = body_pose(sim, body);
                let d = p.translation.vector;
                (p, d)
            }
            // No goal atoms: nothing to move; the hand stands in for both.
            None => (Isometry3::translation(eef.x, eef.y, eef.z), eef),
        };
        let t = target.translation.vector;
        f.extend(pos(t).iter());
        f.extend(dir(t - eef).iter());
        f.extend(rot6(target.rotation.to_rotation_matrix().matrix()));
        f.extend(pos(dest).iter());
        f.extend(dir(dest - t).iter());
        f.extend(dir(dest - eef).iter());
        let done = holds.iter().filter(|h| **h).count();
        f.push(done as f64 / holds.len().max(1) as f64);

        for i in 0..MAX_BODIES {
            match self.bodies.get(i) {
                Some(&b) => {
                    f.extend(pos(body_pose(sim, b).translation.vector).iter());
                    f.push(1.0);
                }
                None => f.extend([0.0; 4]),
            }
        }
        f.extend((0..self.n_tasks).map(|i| f64::from(u8::from(i == self.task_slot))));
        debug_assert_eq!(f.len(), self.dim, "BUG: the layout names every feature");
        f
    }
}

/// A body's world pose.
fn body_pose(sim: &Sim, b: usize) -> Isometry3<f64> {
    let p = &sim.xpos()[3 * b..3 * b + 3];
    let q = &sim.xquat()[4 * b..4 * b + 4];
    Isometry3::from_parts(
        Vector3::new(p[0], p[1], p[2]).into(),
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_cover_the_layout() {
        let layout = ObsLayout {
            tasks: vec![
                "libero_spatial/0".parse().unwrap(),
                "libero_object/3".parse().unwrap(),
            ],
        };
        let names = layout.names();
        assert_eq!(names.len(), layout.dim());
        assert_eq!(names.last().unwrap(), "task.libero_object/3");
        let unique: std::collections::BTreeSet<_> = names.iter().collect();
        assert_eq!(unique.len(), names.len(), "feature names are unique");
    }
}
