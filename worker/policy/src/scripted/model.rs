//! A model of how the grip site answers OSC_POSE delta actions, used to roll a chunk forward
//! open-loop: robosuite's operational-space law makes the site behave (ideally) like a unit mass
//! pulled by `kp (goal − x) − kd ẋ`, with the goal set once per action to `x + 0.05 a` (and the
//! orientation goal to `R(0.5 a_rot) R`). Contacts, loads and faults are what it leaves out;
//! re-planning every chunk from the real state absorbs them.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::backbone::Action;

/// Output scale of the position delta (m per unit action).
pub(crate) const POS_SCALE: f64 = 0.05;
/// Output scale of the rotation delta (rad per unit action).
pub(crate) const ROT_SCALE: f64 = 0.5;

/// The task's controller, as far as the model needs it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct OscGains {
    /// Stiffness (position, rotation).
    pub kp: [f64; 2],
    /// Damping (position, rotation).
    pub kd: [f64; 2],
    /// MuJoCo steps per control step.
    pub substeps: u32,
    /// MuJoCo timestep.
    pub dt: f64,
}

/// The modelled end effector.
#[derive(Debug, Clone)]
pub(crate) struct SiteModel {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub rot: Matrix3<f64>,
    pub ang_vel: Vector3<f64>,
    goal_rot: Matrix3<f64>,
    kp: [f64; 2],
    kd: [f64; 2],
    substeps: u32,
    dt: f64,
}

impl SiteModel {
    /// A model at the observed state.
    pub fn new(
        (pos, vel): (Vector3<f64>, Vector3<f64>),
        (rot, ang_vel): (Matrix3<f64>, Vector3<f64>),
        gains: &OscGains,
    ) -> SiteModel {
        SiteModel {
            pos,
            vel,
            rot,
            ang_vel,
            goal_rot: rot,
            kp: gains.kp,
            kd: gains.kd,
            substeps: gains.substeps,
            dt: gains.dt,
        }
    }

    /// Advance by one control step under `a`.
    pub fn step(&mut self, a: &Action) {
        let goal = self.pos + POS_SCALE * Vector3::new(a[0], a[1], a[2]);
        let d = ROT_SCALE * Vector3::new(a[3], a[4], a[5]);
        if d != Vector3::zeros() {
            self.goal_rot = Rotation3::new(d).into_inner() * self.rot;
        }
        for _ in 0..self.substeps {
            let acc = self.kp[0] * (goal - self.pos) - self.kd[0] * self.vel;
            self.vel += self.dt * acc;
            self.pos += self.dt * self.vel;
            // robosuite's orientation_error: ½ Σ current_i × goal_i over the columns.
            let e = (0..3).fold(Vector3::zeros(), |acc, i| {
                acc + self.rot.column(i).cross(&self.goal_rot.column(i))
            }) * 0.5;
            let alpha = self.kp[1] * e - self.kd[1] * self.ang_vel;
            self.ang_vel += self.dt * alpha;
            self.rot = Rotation3::new(self.dt * self.ang_vel).into_inner() * self.rot;
        }
    }
}

/// The rotation vector taking `from` to `to` in the world frame (`to = R(v) from`).
pub(crate) fn rotation_between(from: &Matrix3<f64>, to: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix(&(to * from.transpose())).scaled_axis()
}
