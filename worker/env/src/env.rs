//! [`LiberoEnv`]: one LIBERO task in MuJoCo, reset to an init state, stepped with 7-D actions.

use faultgrid_schemas::FaultSpec;
use mujoco_rs::mujoco_c::mjtObj;
use mujoco_rs::prelude::MjModel;
use nalgebra::{Matrix3, SVector, Vector3};
use serde::Serialize;

use crate::controller::{ArmState, Gripper, OscPose, quat2axisangle};
use crate::error::{EnvError, Result};
use crate::faults::FaultInjector;
use crate::pack::{GoalAtom, TaskData};
use crate::predicates::Predicate;
use crate::render::{Image, Renderer};
use crate::sim::{Sim, model_arrays as ma};

/// Model indices of the robot, resolved once.
#[derive(Debug, Clone)]
struct RobotIds {
    arm_qpos: [usize; 7],
    arm_dof: [usize; 7],
    arm_act: [usize; 7],
    grip_qpos: [usize; 2],
    grip_act: [usize; 2],
    eef_site: usize,
    hand_body: usize,
    /// The arm joints' limits `[min, max]` as compiled (the healthy robot: a range fault edits
    /// the model later, at reset).
    arm_limits: [[f64; 2]; 7],
}

/// What a policy sees (robosuite's observation keys), plus privileged object state for the
/// built-in backbones.
#[derive(Debug, Clone, Serialize)]
pub struct Observation {
    /// `robot0_eef_pos`: grip-site position.
    pub eef_pos: [f64; 3],
    /// `robot0_eef_quat`: hand orientation (x, y, z, w).
    pub eef_quat: [f64; 4],
    /// Axis-angle of `eef_quat` as LIBERO's evaluators compute it.
    pub eef_axis_angle: [f64; 3],
    /// `robot0_gripper_qpos`: the two finger joints.
    pub gripper_qpos: [f64; 2],
    /// Arm joint positions.
    pub joint_pos: [f64; 7],
    /// Arm joint velocities.
    pub joint_vel: [f64; 7],
    /// Privileged: every object and fixture root body, position and (w, x, y, z) orientation.
    pub bodies: Vec<BodyPose>,
}

impl Observation {
    /// The 8-float policy state openpi and OpenVLA-OFT send: eef pos, axis-angle, gripper qpos.
    pub fn policy_state(&self) -> [f64; 8] {
        let mut s = [0.0; 8];
        s[..3].copy_from_slice(&self.eef_pos);
        s[3..6].copy_from_slice(&self.eef_axis_angle);
        s[6..].copy_from_slice(&self.gripper_qpos);
        s
    }
}

/// A body's pose.
#[derive(Debug, Clone, Serialize)]
pub struct BodyPose {
    /// BDDL name of the object or fixture.
    pub name: String,
    /// Position.
    pub pos: [f64; 3],
    /// Orientation (w, x, y, z), MuJoCo order.
    pub quat: [f64; 4],
}

/// The outcome of one control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepResult {
    /// Every goal atom holds.
    pub success: bool,
    /// Control steps taken since reset, this one included.
    pub steps: u32,
}

/// One LIBERO task in MuJoCo.
pub struct LiberoEnv {
    task: TaskData,
    sim: Sim,
    osc: OscPose,
    gripper: Gripper,
    predicates: Vec<Predicate>,
    ids: RobotIds,
    bodies: Vec<(String, usize)>,
    fault: Option<FaultInjector>,
    /// robosuite's `new_update == False` right after reset (quirk 1 in [`crate::controller`]).
    use_reset_state: bool,
    steps: u32,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    /// `(row, col, address in d.M)` of the arm's 7×7 inertia block.
    mass_index: Vec<(usize, usize, usize)>,
    /// The camera renderer, made on the first [`LiberoEnv::camera_images`] call: only
    /// backbones that look at images pay for a GL context.
    renderer: Option<Renderer>,
    /// Sites LIBERO shows or hides at run time, with the visibility rule (see
    /// [`LiberoEnv::update_site_visibility`]).
    vis_sites: Vec<(usize, SiteRule)>,
}

/// When LIBERO shows a site.
#[derive(Debug, Clone, Copy)]
enum SiteRule {
    /// robosuite's `visualize(False)` at reset: robot and gripper sites are hidden.
    Hidden,
    /// A stove's burner shows while goal atom `atom` (a TurnOn) holds, as LIBERO's `turn_on`
    /// toggles it whenever the goal is checked; with no such atom it stays hidden.
    WhileAtom { atom: usize, holds: bool },
}

/// LIBERO's camera names (robosuite's `camera_names` in both evaluators), in this order.
pub const CAMERAS: [&str; 2] = ["agentview", "robot0_eye_in_hand"];

/// The evaluators' render size (`camera_heights = camera_widths = 256`).
pub const CAMERA_SIZE: usize = 256;

/// The two LIBERO camera views as both evaluators feed them to a policy: 256×256 RGB, rotated
/// 180° from robosuite's raw render (`img[::-1, ::-1]`). Resizing to the policy's input size is
/// the backbone's business (openpi and OpenVLA-OFT resize differently).
#[derive(Debug, Clone)]
pub struct CameraImages {
    /// `agentview` (third-person, in front of the robot).
    pub agentview: Image,
    /// `robot0_eye_in_hand` (the wrist camera).
    pub wrist: Image,
}

impl LiberoEnv {
    /// Compile the task's scene and build the env (about a second: textures load).
    pub fn new(task: TaskData) -> Result<LiberoEnv> {
        let sim = Sim::load(&task.scene)?;
        Self::with_sim(task, sim)
    }

    /// Build from an already compiled model of this task (workers cache compiled models).
    pub fn from_model(task: TaskData, model: MjModel) -> Result<LiberoEnv> {
        Self::with_sim(task, Sim::from_model(model))
    }

    fn with_sim(task: TaskData, mut sim: Sim) -> Result<LiberoEnv> {
        let meta = &task.meta;
        if sim.m().nq as usize != meta.nq || sim.m().nv as usize != meta.nv {
            return Err(EnvError::Malformed {
                path: task.scene.clone(),
                why: format!(
                    "model has nq={} nv={}, task.json says {} {}",
                    sim.m().nq,
                    sim.m().nv,
                    meta.nq,
                    meta.nv
                ),
            });
        }
        let r = &meta.robot;
        let joint = |sim: &Sim, n: &str| sim.id(mjtObj::mjOBJ_JOINT, n);
        let mut ids = RobotIds {
            arm_qpos: [0; 7],
            arm_dof: [0; 7],
            arm_act: [0; 7],
            grip_qpos: [0; 2],
            grip_act: [0; 2],
            eef_site: sim.id(mjtObj::mjOBJ_SITE, &r.eef_site)?,
            hand_body: sim.id(mjtObj::mjOBJ_BODY, &r.hand_body)?,
            arm_limits: [[0.0; 2]; 7],
        };
        if r.arm_joints.len() != 7 || r.gripper_joints.len() != 2 {
            return Err(EnvError::Malformed {
                path: task.scene.clone(),
                why: "expected a 7-joint arm and 2 fingers".into(),
            });
        }
        for i in 0..7 {
            let j = joint(&sim, &r.arm_joints[i])?;
            ids.arm_qpos[i] = ma::jnt_qposadr(sim.m())[j] as usize;
            ids.arm_dof[i] = ma::jnt_dofadr(sim.m())[j] as usize;
            ids.arm_act[i] = sim.id(mjtObj::mjOBJ_ACTUATOR, &r.arm_actuators[i])?;
            let range = ma::jnt_range(sim.m_mut());
            ids.arm_limits[i] = [range[2 * j], range[2 * j + 1]];
        }
        let mut grip_range = [[0.0; 2]; 2];
        for i in 0..2 {
            let j = joint(&sim, &r.gripper_joints[i])?;
            ids.grip_qpos[i] = ma::jnt_qposadr(sim.m())[j] as usize;
            ids.grip_act[i] = sim.id(mjtObj::mjOBJ_ACTUATOR, &r.gripper_actuators[i])?;
            let c = ma::actuator_ctrlrange(sim.m_mut());
            grip_range[i] = [c[2 * ids.grip_act[i]], c[2 * ids.grip_act[i] + 1]];
        }
        let predicates = meta
            .goal
            .iter()
            .map(|a| Predicate::resolve(&sim, a))
            .collect::<Result<Vec<_>>>()?;
        let bodies = meta
            .objects
            .iter()
            .chain(meta.fixtures.iter())
            .map(|(name, e)| Ok((name.clone(), sim.id(mjtObj::mjOBJ_BODY, &e.body)?)))
            .collect::<Result<Vec<_>>>()?;
        let nv = meta.nv;
        let mass_index = sim.mass_block_index(&ids.arm_dof);
        if mass_index.len() != 28 {
            return Err(EnvError::Malformed {
                path: task.scene.clone(),
                why: format!(
                    "the arm's inertia block has {} stored entries, expected 28",
                    mass_index.len()
                ),
            });
        }
        let vis_sites = visualisation_sites(&sim, &meta.goal);
        Ok(LiberoEnv {
            osc: OscPose::new(&meta.controller),
            gripper: Gripper::new(r.gripper_speed, grip_range),
            predicates,
            ids,
            bodies,
            fault: None,
            use_reset_state: true,
            steps: 0,
            jacp: vec![0.0; 3 * nv],
            jacr: vec![0.0; 3 * nv],
            mass_index,
            renderer: None,
            vis_sites,
            sim,
            task,
        })
    }

    /// The task.
    pub fn task(&self) -> &TaskData {
        &self.task
    }

    /// The simulation, for inspection.
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    /// The compiled model with no fault applied (for caching and copying into other envs).
    pub fn healthy_model(&mut self) -> MjModel {
        if let Some(f) = self.fault.as_mut() {
            f.restore(&mut self.sim);
        }
        let m = self.sim.clone_model();
        if let Some(f) = self.fault.as_mut() {
            f.update(&mut self.sim, self.steps);
        }
        m
    }

    /// The active fault, if any.
    pub fn fault(&self) -> Option<&FaultInjector> {
        self.fault.as_ref()
    }

    /// Start an episode: LIBERO's `reset()` then `set_init_state(init_states[init])`, then the
    /// fault (active from step 0 unless its schedule says otherwise).
    pub fn reset(&mut self, init: usize, fault: FaultSpec) -> Result<Observation> {
        let count = self.task.init_states.len();
        let state = self
            .task
            .init_states
            .get(init)
            .ok_or_else(|| EnvError::InitOutOfRange {
                task: self.task.id.to_string(),
                index: init,
                count,
            })?;
        if let Some(mut old) = self.fault.take() {
            old.restore(&mut self.sim);
        }
        let (nq, nv) = (self.task.meta.nq, self.task.meta.nv);
        self.sim.reset_data();
        // The layout [time, qpos, qvel] was checked at load.
        let time = state[0];
        self.sim.qpos_mut().copy_from_slice(&state[1..1 + nq]);
        self.sim
            .qvel_mut()
            .copy_from_slice(&state[1 + nq..1 + nq + nv]);
        self.sim.set_time(time);
        self.sim.forward();
        self.osc.reset();
        self.gripper.reset();
        self.use_reset_state = true;
        self.steps = 0;
        let mut injector = FaultInjector::new(&mut self.sim, &self.task.meta.robot, fault)?;
        injector.update(&mut self.sim, 0);
        self.fault = Some(injector);
        Ok(self.observation())
    }

    /// Set an arbitrary state and recompute derived quantities (`mj_forward`), for probes.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<()> {
        let (nq, nv) = (self.task.meta.nq, self.task.meta.nv);
        if qpos.len() != nq || qvel.len() != nv {
            return Err(EnvError::Malformed {
                path: self.task.scene.clone(),
                why: format!(
                    "state of {}+{} values, model has nq={nq} nv={nv}",
                    qpos.len(),
                    qvel.len()
                ),
            });
        }
        self.sim.qpos_mut().copy_from_slice(qpos);
        self.sim.qvel_mut().copy_from_slice(qvel);
        self.sim.forward();
        Ok(())
    }

    fn read_arm_state(&mut self) -> ArmState {
        let ids = &self.ids;
        self.sim
            .jac_site(ids.eef_site, &mut self.jacp, &mut self.jacr);
        let nv = self.task.meta.nv;
        let (qpos, qvel) = (self.sim.qpos(), self.sim.qvel());
        let sp = self.sim.site_xpos();
        let sm = self.sim.site_xmat();
        let s = ids.eef_site;
        // robosuite's get_site_xvelp/xvelr: the full Jacobian times the full qvel.
        let vel = |jac: &[f64]| {
            Vector3::from_fn(|r, _| (0..nv).fold(0.0, |acc, k| acc + jac[r * nv + k] * qvel[k]))
        };
        ArmState {
            ee_pos: Vector3::from_column_slice(&sp[3 * s..3 * s + 3]),
            ee_ori: Matrix3::from_row_slice(&sm[9 * s..9 * s + 9]),
            ee_pos_vel: vel(&self.jacp),
            ee_ori_vel: vel(&self.jacr),
            q: SVector::from_fn(|i, _| qpos[ids.arm_qpos[i]]),
            qd: SVector::from_fn(|i, _| qvel[ids.arm_dof[i]]),
            jp: nalgebra::SMatrix::from_fn(|r, c| self.jacp[r * nv + ids.arm_dof[c]]),
            jr: nalgebra::SMatrix::from_fn(|r, c| self.jacr[r * nv + ids.arm_dof[c]]),
            mass: self.arm_mass(),
        }
    }

    /// The arm block of the joint-space inertia, gathered from MuJoCo's sparse `M`.
    fn arm_mass(&self) -> nalgebra::SMatrix<f64, 7, 7> {
        let vals = self.sim.mass_sparse();
        let mut mass = nalgebra::SMatrix::<f64, 7, 7>::zeros();
        for &(r, c, adr) in &self.mass_index {
            mass[(r, c)] = vals[adr];
            mass[(c, r)] = vals[adr];
        }
        mass
    }

    /// The grip site's Jacobian over the arm's joints at the current state: rows 0..3
    /// translational (m/rad), rows 3..6 rotational (rad/rad), as the OSC controller uses it.
    pub fn arm_jacobian(&self) -> nalgebra::SMatrix<f64, 6, 7> {
        let nv = self.task.meta.nv;
        let (mut jacp, mut jacr) = (vec![0.0; 3 * nv], vec![0.0; 3 * nv]);
        self.sim.jac_site(self.ids.eef_site, &mut jacp, &mut jacr);
        nalgebra::SMatrix::from_fn(|r, c| {
            let k = self.ids.arm_dof[c];
            if r < 3 {
                jacp[r * nv + k]
            } else {
                jacr[(r - 3) * nv + k]
            }
        })
    }

    /// The arm's joint-space inertia (7×7) at the current state, as the OSC controller uses it.
    pub fn arm_inertia(&self) -> nalgebra::SMatrix<f64, 7, 7> {
        self.arm_mass()
    }

    /// Make this env continue exactly where `other` (an env of the same task) is now: state,
    /// controller and gripper state, step count. The fault is *not* copied: an env reset with
    /// `none` becomes a fault-free twin of a faulted one (the J-PARC teacher's synchronised
    /// fault-free replan).
    pub fn sync_from(&mut self, other: &LiberoEnv) -> Result<()> {
        if other.task.hash != self.task.hash {
            return Err(EnvError::Malformed {
                path: self.task.scene.clone(),
                why: format!(
                    "cannot synchronise with an env of another task ({} vs {})",
                    other.task.id, self.task.id
                ),
            });
        }
        self.sim.qpos_mut().copy_from_slice(other.sim.qpos());
        self.sim.qvel_mut().copy_from_slice(other.sim.qvel());
        self.sim.ctrl_mut().copy_from_slice(other.sim.ctrl());
        self.sim
            .qacc_warmstart_mut()
            .copy_from_slice(other.sim.qacc_warmstart());
        self.sim.set_time(other.sim.time());
        self.osc = other.osc.clone();
        self.gripper = other.gripper.clone();
        self.use_reset_state = other.use_reset_state;
        self.steps = other.steps;
        self.sim.forward();
        Ok(())
    }

    /// The arm block of `mj_fullM`, the slow way (tests check [`LiberoEnv::arm_mass`] against it).
    pub fn arm_mass_dense(&self) -> [[f64; 7]; 7] {
        let nv = self.task.meta.nv;
        let mut full = vec![0.0; nv * nv];
        self.sim.full_m(&mut full);
        std::array::from_fn(|r| {
            std::array::from_fn(|c| full[self.ids.arm_dof[r] * nv + self.ids.arm_dof[c]])
        })
    }

    /// [`LiberoEnv::arm_mass`] as arrays.
    pub fn arm_mass_sparse(&self) -> [[f64; 7]; 7] {
        let m = self.arm_mass();
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
    }

    /// One control step of a 7-D action `[dx, dy, dz, droll, dpitch, dyaw, gripper]` in [−1, 1]
    /// (clipped as robosuite clips), exactly as LIBERO's `env.step`.
    pub fn step(&mut self, action: &[f64]) -> Result<StepResult> {
        let Ok(a) = <[f64; 7]>::try_from(action) else {
            return Err(EnvError::BadAction(action.to_vec()));
        };
        if a.iter().any(|x| !x.is_finite()) {
            return Err(EnvError::BadAction(action.to_vec()));
        }
        if let Some(f) = self.fault.as_mut() {
            f.update(&mut self.sim, self.steps);
        }
        let arm: [f64; 6] = a[..6].try_into().expect("BUG: 7-vector has 6 arm entries");
        for sub in 0..self.task.meta.controller.control_substeps {
            self.sim.step1();
            let state = if self.use_reset_state {
                self.osc.reset_state().clone()
            } else {
                self.read_arm_state()
            };
            if sub == 0 {
                self.osc.set_goal(&arm, &state);
            }
            let bias = self.sim.qfrc_bias();
            let bias = SVector::<f64, 7>::from_fn(|i, _| bias[self.ids.arm_dof[i]]);
            let tau = self.osc.torques(&state, &bias);
            self.use_reset_state = false;
            let grip = self.gripper.substep(a[6]);
            let ctrl = self.sim.ctrl_mut();
            for i in 0..7 {
                ctrl[self.ids.arm_act[i]] = tau[i];
            }
            ctrl[self.ids.grip_act[0]] = grip[0];
            ctrl[self.ids.grip_act[1]] = grip[1];
            self.sim.step2();
        }
        self.steps += 1;
        if self
            .sim
            .qpos()
            .iter()
            .chain(self.sim.qvel())
            .any(|x| !x.is_finite())
        {
            return Err(EnvError::Diverged { step: self.steps });
        }
        Ok(StepResult {
            success: self.success(),
            steps: self.steps,
        })
    }

    /// Control steps since reset.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Every goal atom holds.
    pub fn success(&self) -> bool {
        self.predicates.iter().all(|p| p.eval(&self.sim))
    }

    /// Each goal atom's value.
    pub fn atoms(&self) -> Vec<bool> {
        self.predicates.iter().map(|p| p.eval(&self.sim)).collect()
    }

    /// Full qpos.
    pub fn qpos(&self) -> &[f64] {
        self.sim.qpos()
    }

    /// Full qvel.
    pub fn qvel(&self) -> &[f64] {
        self.sim.qvel()
    }

    /// The arm joints' dof indices (columns of a Jacobian, entries of qvel).
    pub fn arm_dofs(&self) -> [usize; 7] {
        self.ids.arm_dof
    }

    /// The arm joints' limits `[min, max]` (rad) of the healthy robot, whatever fault is active.
    pub fn arm_joint_limits(&self) -> [[f64; 2]; 7] {
        self.ids.arm_limits
    }

    /// Arm joint positions.
    pub fn arm_q(&self) -> [f64; 7] {
        std::array::from_fn(|i| self.sim.qpos()[self.ids.arm_qpos[i]])
    }

    /// Arm joint velocities.
    pub fn arm_qd(&self) -> [f64; 7] {
        std::array::from_fn(|i| self.sim.qvel()[self.ids.arm_dof[i]])
    }

    /// The arm torques the controller commanded in the last substep (`ctrl`, before MuJoCo's
    /// limits).
    pub fn arm_torque_cmd(&self) -> [f64; 7] {
        std::array::from_fn(|i| self.sim.ctrl()[self.ids.arm_act[i]])
    }

    /// The joint-space constraint force on each arm joint after the last substep: zero on a
    /// free joint, the reaction of a lock or a (faulted) range limit where one holds it.
    pub fn arm_constraint_force(&self) -> [f64; 7] {
        std::array::from_fn(|i| self.sim.qfrc_constraint()[self.ids.arm_dof[i]])
    }

    /// Grip-site position.
    pub fn eef_pos(&self) -> [f64; 3] {
        let s = self.ids.eef_site;
        self.sim.site_xpos()[3 * s..3 * s + 3]
            .try_into()
            .expect("BUG: 3 coordinates")
    }

    /// The hand body's orientation (w, x, y, z), MuJoCo order; `observation().eef_quat` is the
    /// same rotation in robosuite's (x, y, z, w).
    pub fn hand_quat(&self) -> [f64; 4] {
        let h = self.ids.hand_body;
        self.sim.xquat()[4 * h..4 * h + 4]
            .try_into()
            .expect("BUG: 4 coordinates")
    }

    /// The two finger joints' positions (`robot0_gripper_qpos`).
    pub fn gripper_q(&self) -> [f64; 2] {
        let q = self.sim.qpos();
        [q[self.ids.grip_qpos[0]], q[self.ids.grip_qpos[1]]]
    }

    /// Render both LIBERO cameras of the current state (see [`CameraImages`]). The first call
    /// makes the EGL context and uploads the scene (~0.1–0.5 s); it fails with the packages to
    /// install on a machine without an EGL vendor.
    pub fn camera_images(&mut self) -> Result<CameraImages> {
        if self.renderer.is_none() {
            self.renderer = Some(Renderer::new(
                &self.sim,
                &CAMERAS,
                CAMERA_SIZE,
                CAMERA_SIZE,
            )?);
        }
        self.update_site_visibility();
        let r = self.renderer.as_mut().expect("BUG: set just above");
        let mut agentview = Image::new(0, 0);
        let mut wrist = Image::new(0, 0);
        r.render_rotated(&mut self.sim, 0, &mut agentview)?;
        r.render_rotated(&mut self.sim, 1, &mut wrist)?;
        Ok(CameraImages { agentview, wrist })
    }

    /// The renderer and the simulation together, for callers that want raw frames (tests,
    /// benches). Makes the renderer as [`LiberoEnv::camera_images`] does.
    pub fn renderer(&mut self) -> Result<(&mut Renderer, &mut Sim)> {
        if self.renderer.is_none() {
            self.renderer = Some(Renderer::new(
                &self.sim,
                &CAMERAS,
                CAMERA_SIZE,
                CAMERA_SIZE,
            )?);
        }
        self.update_site_visibility();
        Ok((
            self.renderer.as_mut().expect("BUG: set just above"),
            &mut self.sim,
        ))
    }

    /// Show and hide sites as LIBERO's env has them now (render-only: `site_rgba` has no effect
    /// on physics). The sign of a site's alpha is its visibility, as robosuite toggles it.
    fn update_site_visibility(&mut self) {
        let states: Vec<(usize, bool)> = self
            .vis_sites
            .iter()
            .map(|&(site, rule)| {
                let show = match rule {
                    SiteRule::Hidden => false,
                    SiteRule::WhileAtom { atom, holds } => {
                        self.predicates[atom].eval(&self.sim) == holds
                    }
                };
                (site, show)
            })
            .collect();
        let rgba = ma::site_rgba(self.sim.m_mut());
        for (site, show) in states {
            let a = &mut rgba[4 * site + 3];
            *a = if show { a.abs() } else { -a.abs() };
        }
    }

    /// The observation after the last step (or reset).
    pub fn observation(&self) -> Observation {
        let sim = &self.sim;
        let h = self.ids.hand_body;
        let xq = &sim.xquat()[4 * h..4 * h + 4];
        let eef_quat = [xq[1], xq[2], xq[3], xq[0]];
        let pose = |b: usize| {
            (
                sim.xpos()[3 * b..3 * b + 3]
                    .try_into()
                    .expect("BUG: 3 coordinates"),
                sim.xquat()[4 * b..4 * b + 4]
                    .try_into()
                    .expect("BUG: 4 coordinates"),
            )
        };
        Observation {
            eef_pos: self.eef_pos(),
            eef_quat,
            eef_axis_angle: quat2axisangle(eef_quat),
            gripper_qpos: self.gripper_q(),
            joint_pos: self.arm_q(),
            joint_vel: std::array::from_fn(|i| sim.qvel()[self.ids.arm_dof[i]]),
            bodies: self
                .bodies
                .iter()
                .map(|(name, b)| {
                    let (pos, quat) = pose(*b);
                    BodyPose {
                        name: name.clone(),
                        pos,
                        quat,
                    }
                })
                .collect(),
        }
    }
}

/// The sites LIBERO hides at reset or toggles with a stove's state (see [`SiteRule`]).
fn visualisation_sites(sim: &Sim, goal: &[GoalAtom]) -> Vec<(usize, SiteRule)> {
    let nsite = sim.m().nsite as usize;
    (0..nsite)
        .filter_map(|s| {
            let name = sim.name(mjtObj::mjOBJ_SITE, s)?;
            if name.starts_with("robot0_") || name.starts_with("gripper0_") {
                return Some((s, SiteRule::Hidden));
            }
            let stove = name.strip_suffix("_burner")?;
            let rule = goal
                .iter()
                .enumerate()
                .find_map(|(i, atom)| match atom {
                    GoalAtom::Turnon(x) if x.args.first().is_some_and(|o| o == stove) => {
                        Some(SiteRule::WhileAtom {
                            atom: i,
                            holds: true,
                        })
                    }
                    GoalAtom::Turnoff(x) if x.args.first().is_some_and(|o| o == stove) => {
                        Some(SiteRule::WhileAtom {
                            atom: i,
                            holds: false,
                        })
                    }
                    _ => None,
                })
                .unwrap_or(SiteRule::Hidden);
            Some((s, rule))
        })
        .collect()
}
