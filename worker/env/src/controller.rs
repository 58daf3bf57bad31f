//! robosuite 1.4.0's OSC_POSE controller and the Panda gripper, as LIBERO configures them.
//!
//! Each control step runs `substeps` (25) MuJoCo steps. Every substep reads the arm state after
//! the position/velocity stages (`mj_step1`), computes operational-space torques plus gravity
//! compensation (`qfrc_bias`) and null-space torques toward `initial_joint`, clips them to the
//! actuator ranges, moves the gripper command one notch, and finishes the step (`mj_step2`).
//! robosuite calls `mj_forward` and then `mj_step`; splitting the step gives the same numbers
//! without the duplicate forward pass.
//!
//! Quirks copied on purpose (each changes trajectories measurably):
//! 1. robosuite caches the arm state at `reset()` and `set_init_state` does not refresh it, so the
//!    first substep of an episode uses the ee pose, Jacobian, mass matrix and joint state of the
//!    reset configuration ([`ControllerResetState`]), with `qfrc_bias` of the live state.
//! 2. The orientation goal starts as the reset configuration's orientation and only changes when
//!    a rotation component of the action is exactly non-zero.
//! 3. The rotation delta goes through robosuite's `quat2mat`, which computes in float32.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::pack::{ControllerMeta, ControllerResetState};

type Vector6 = SVector<f64, 6>;
type Vector7 = SVector<f64, 7>;
type Matrix7 = SMatrix<f64, 7, 7>;
type Matrix3x7 = SMatrix<f64, 3, 7>;
type Matrix6x7 = SMatrix<f64, 6, 7>;
type Matrix6 = SMatrix<f64, 6, 6>;

/// The arm state the controller works from (robosuite's `Controller.update()`).
#[derive(Debug, Clone)]
pub struct ArmState {
    /// End-effector site position.
    pub ee_pos: Vector3<f64>,
    /// End-effector site orientation.
    pub ee_ori: Matrix3<f64>,
    /// Site linear velocity.
    pub ee_pos_vel: Vector3<f64>,
    /// Site angular velocity.
    pub ee_ori_vel: Vector3<f64>,
    /// Arm joint positions.
    pub q: Vector7,
    /// Arm joint velocities.
    pub qd: Vector7,
    /// Translational Jacobian of the site, arm columns.
    pub jp: Matrix3x7,
    /// Rotational Jacobian of the site, arm columns.
    pub jr: Matrix3x7,
    /// Arm block of the joint-space inertia matrix.
    pub mass: Matrix7,
}

impl ArmState {
    /// The state robosuite cached at reset.
    pub fn from_reset(r: &ControllerResetState) -> ArmState {
        ArmState {
            ee_pos: Vector3::from_column_slice(&r.ee_pos),
            ee_ori: Matrix3::from_row_slice(&r.ee_ori_mat),
            ee_pos_vel: Vector3::from_column_slice(&r.ee_pos_vel),
            ee_ori_vel: Vector3::from_column_slice(&r.ee_ori_vel),
            q: Vector7::from_column_slice(&r.joint_pos),
            qd: Vector7::from_column_slice(&r.joint_vel),
            jp: Matrix3x7::from_row_slice(&r.j_pos),
            jr: Matrix3x7::from_row_slice(&r.j_ori),
            mass: Matrix7::from_row_slice(&r.mass_matrix),
        }
    }
}

/// OSC_POSE with fixed impedance, delta actions, decoupled position and orientation.
#[derive(Debug, Clone)]
pub struct OscPose {
    kp: Vector6,
    kd: Vector6,
    input_min: Vector6,
    input_max: Vector6,
    action_scale: Vector6,
    action_input_transform: Vector6,
    action_output_transform: Vector6,
    nullspace_kp: f64,
    initial_joint: Vector7,
    torque_low: Vector7,
    torque_high: Vector7,
    reset_state: ArmState,
    reset_goal_pos: Vector3<f64>,
    reset_goal_ori: Matrix3<f64>,
    /// The goal position of the current action.
    pub goal_pos: Vector3<f64>,
    /// The goal orientation, kept across actions with zero rotation.
    pub goal_ori: Matrix3<f64>,
}

impl OscPose {
    /// The controller as the exporter recorded it.
    pub fn new(meta: &ControllerMeta) -> OscPose {
        let v6 = |a: &[f64; 6]| Vector6::from_column_slice(a);
        let (in_min, in_max, out_min, out_max) = (
            v6(&meta.input_min),
            v6(&meta.input_max),
            v6(&meta.output_min),
            v6(&meta.output_max),
        );
        let r = &meta.reset_state;
        let mut osc = OscPose {
            kp: v6(&meta.kp),
            kd: v6(&meta.kd),
            input_min: in_min,
            input_max: in_max,
            // robosuite: |out_max - out_min| / |in_max - in_min|, and the two midpoints.
            action_scale: (out_max - out_min)
                .abs()
                .component_div(&(in_max - in_min).abs()),
            action_input_transform: (in_max + in_min) / 2.0,
            action_output_transform: (out_max + out_min) / 2.0,
            nullspace_kp: meta.nullspace_kp,
            initial_joint: Vector7::from_column_slice(&meta.initial_joint),
            torque_low: Vector7::from_column_slice(&meta.torque_limits[0]),
            torque_high: Vector7::from_column_slice(&meta.torque_limits[1]),
            reset_state: ArmState::from_reset(r),
            reset_goal_pos: Vector3::from_column_slice(&r.goal_pos),
            reset_goal_ori: Matrix3::from_row_slice(&r.goal_ori),
            goal_pos: Vector3::zeros(),
            goal_ori: Matrix3::identity(),
        };
        osc.reset();
        osc
    }

    /// Back to the goals robosuite holds right after `reset()`.
    pub fn reset(&mut self) {
        self.goal_pos = self.reset_goal_pos;
        self.goal_ori = self.reset_goal_ori;
    }

    /// The state cached at reset (quirk 1).
    pub fn reset_state(&self) -> &ArmState {
        &self.reset_state
    }

    /// robosuite's `set_goal` for a new 6-D arm action, from the state `s`.
    pub fn set_goal(&mut self, arm_action: &[f64; 6], s: &ArmState) {
        let a = Vector6::from_column_slice(arm_action).zip_zip_map(
            &self.input_min,
            &self.input_max,
            |a, lo, hi| a.clamp(lo, hi),
        );
        let delta = (a - self.action_input_transform).component_mul(&self.action_scale)
            + self.action_output_transform;
        // math.isclose(x, 0.0) with default tolerances is exact equality with zero.
        if delta.fixed_rows::<3>(3).iter().any(|&x| x != 0.0) {
            let rot = quat2mat_f32(axisangle2quat([delta[3], delta[4], delta[5]]));
            self.goal_ori = rot * s.ee_ori;
        }
        self.goal_pos = s.ee_pos + delta.fixed_rows::<3>(0);
    }

    /// robosuite's `run_controller` plus the torque clip: arm torques for state `s`.
    pub fn torques(&self, s: &ArmState, qfrc_bias: &Vector7) -> Vector7 {
        let pos_err = self.goal_pos - s.ee_pos;
        let force = pos_err.component_mul(&self.kp.fixed_rows::<3>(0))
            - s.ee_pos_vel.component_mul(&self.kd.fixed_rows::<3>(0));
        let ori_err = orientation_error(&self.goal_ori, &s.ee_ori);
        let torque = ori_err.component_mul(&self.kp.fixed_rows::<3>(3))
            - s.ee_ori_vel.component_mul(&self.kd.fixed_rows::<3>(3));

        let m_inv = s.mass.try_inverse().unwrap_or_else(|| pinv7(&s.mass));
        let mut j_full = Matrix6x7::zeros();
        j_full.fixed_rows_mut::<3>(0).copy_from(&s.jp);
        j_full.fixed_rows_mut::<3>(3).copy_from(&s.jr);
        let lambda_full: Matrix6 = pinv6(&(j_full * m_inv * j_full.transpose()));
        let lambda_pos: Matrix3<f64> = pinv3(&(s.jp * m_inv * s.jp.transpose()));
        let lambda_ori: Matrix3<f64> = pinv3(&(s.jr * m_inv * s.jr.transpose()));
        let jbar = m_inv * j_full.transpose() * lambda_full;
        let nullspace = Matrix7::identity() - jbar * j_full;

        let mut wrench = Vector6::zeros();
        wrench
            .fixed_rows_mut::<3>(0)
            .copy_from(&(lambda_pos * force));
        wrench
            .fixed_rows_mut::<3>(3)
            .copy_from(&(lambda_ori * torque));
        let mut tau = j_full.transpose() * wrench + qfrc_bias;

        let kv = self.nullspace_kp.sqrt() * 2.0;
        let pose_torques = s.mass * ((self.initial_joint - s.q) * self.nullspace_kp - s.qd * kv);
        tau += nullspace.transpose() * pose_torques;
        tau.zip_zip_map(&self.torque_low, &self.torque_high, |t, lo, hi| {
            t.clamp(lo, hi)
        })
    }
}

macro_rules! pinv_fn {
    ($name:ident, $n:literal) => {
        /// numpy's `pinv` (singular values below 1e-15 × the largest are dropped). The matrices
        /// here are symmetric positive definite away from singular arm poses, where the inverse
        /// is the pseudo-inverse: take it by Cholesky (cheap), and fall back to the SVD when the
        /// factorisation fails or the matrix is badly conditioned.
        fn $name(m: &SMatrix<f64, $n, $n>) -> SMatrix<f64, $n, $n> {
            if let Some(ch) = m.cholesky() {
                let l = ch.l_dirty();
                let (lo, hi) = l
                    .diagonal()
                    .iter()
                    .fold((f64::INFINITY, 0.0f64), |(lo, hi), &d| {
                        (lo.min(d), hi.max(d))
                    });
                // cond(m) ≈ (hi / lo)²; stay well inside double precision.
                if lo > 0.0 && hi / lo < 1e5 {
                    return ch.inverse();
                }
            }
            let svd = m.svd(true, true);
            let cutoff = 1e-15 * svd.singular_values.max();
            svd.pseudo_inverse(cutoff)
                .expect("BUG: pinv cutoff is non-negative")
        }
    };
}
pinv_fn!(pinv3, 3);
pinv_fn!(pinv6, 6);
pinv_fn!(pinv7, 7);

/// robosuite's `orientation_error(desired, current)`.
pub fn orientation_error(desired: &Matrix3<f64>, current: &Matrix3<f64>) -> Vector3<f64> {
    let mut e = Vector3::zeros();
    for i in 0..3 {
        e += current.column(i).cross(&desired.column(i));
    }
    e * 0.5
}

/// robosuite's `axisangle2quat`: (x, y, z, w). numpy's norm of a 3-vector is BLAS `ddot`, whose
/// kernel here accumulates with fused multiply-adds; reproduced so goals match bit for bit.
pub fn axisangle2quat(v: [f64; 3]) -> [f64; 4] {
    let angle = v[2].mul_add(v[2], v[1].mul_add(v[1], v[0] * v[0])).sqrt();
    if angle == 0.0 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let s = (angle / 2.0).sin();
    [
        v[0] / angle * s,
        v[1] / angle * s,
        v[2] / angle * s,
        (angle / 2.0).cos(),
    ]
}

/// robosuite's numba-compiled `quat2mat` for an (x, y, z, w) quaternion, bit for bit: the
/// quaternion is cast to float32, its squared norm is float32 squares summed in float64 (BLAS
/// `sdot`), the scale is applied in float64 and rounded back to float32, the outer product is
/// float32; diagonal entries are then formed in float64, off-diagonal sums in float32.
pub fn quat2mat_f32(q: [f64; 4]) -> Matrix3<f64> {
    let q32 = [q[3] as f32, q[0] as f32, q[1] as f32, q[2] as f32];
    let n = q32.iter().fold(0.0f64, |acc, &x| acc + (x * x) as f64) as f32;
    if (n as f64) < f64::EPSILON * 4.0 {
        return Matrix3::identity();
    }
    let s = (2.0 / n as f64).sqrt();
    let q: [f32; 4] = std::array::from_fn(|i| (q32[i] as f64 * s) as f32);
    let o = |i: usize, j: usize| q[i] * q[j];
    let diag = |a: f32, b: f32| 1.0 - a as f64 - b as f64;
    let r = [
        [
            diag(o(2, 2), o(3, 3)),
            (o(1, 2) - o(3, 0)) as f64,
            (o(1, 3) + o(2, 0)) as f64,
        ],
        [
            (o(1, 2) + o(3, 0)) as f64,
            diag(o(1, 1), o(3, 3)),
            (o(2, 3) - o(1, 0)) as f64,
        ],
        [
            (o(1, 3) - o(2, 0)) as f64,
            (o(2, 3) + o(1, 0)) as f64,
            diag(o(1, 1), o(2, 2)),
        ],
    ];
    Matrix3::from_fn(|i, j| r[i][j])
}

/// robosuite's `quat2axisangle` for an (x, y, z, w) quaternion (no antipodal normalisation,
/// as LIBERO's evaluators send it).
pub fn quat2axisangle(q: [f64; 4]) -> [f64; 3] {
    let w = q[3].clamp(-1.0, 1.0);
    let den = (1.0 - w * w).sqrt();
    if den == 0.0 {
        return [0.0; 3];
    }
    let k = 2.0 * w.acos() / den;
    [q[0] * k, q[1] * k, q[2] * k]
}

/// The Panda gripper: one command notch per substep toward open (−1) or closed (+1).
#[derive(Debug, Clone)]
pub struct Gripper {
    /// robosuite's `current_action`, per finger.
    pub state: [f64; 2],
    speed: f64,
    bias: [f64; 2],
    weight: [f64; 2],
}

impl Gripper {
    /// A gripper whose finger actuators have these control ranges.
    pub fn new(speed: f64, ctrlrange: [[f64; 2]; 2]) -> Gripper {
        let bias = [
            0.5 * (ctrlrange[0][1] + ctrlrange[0][0]),
            0.5 * (ctrlrange[1][1] + ctrlrange[1][0]),
        ];
        let weight = [
            0.5 * (ctrlrange[0][1] - ctrlrange[0][0]),
            0.5 * (ctrlrange[1][1] - ctrlrange[1][0]),
        ];
        Gripper {
            state: [0.0; 2],
            speed,
            bias,
            weight,
        }
    }

    /// Open-loop state back to 0, as at reset.
    pub fn reset(&mut self) {
        self.state = [0.0; 2];
    }

    /// One substep of command `g`; returns the two finger controls.
    pub fn substep(&mut self, g: f64) -> [f64; 2] {
        let sign = if g > 0.0 {
            1.0
        } else if g < 0.0 {
            -1.0
        } else {
            0.0
        };
        for (i, dir) in [-1.0, 1.0].into_iter().enumerate() {
            self.state[i] = (self.state[i] + dir * self.speed * sign).clamp(-1.0, 1.0);
        }
        [
            self.bias[0] + self.weight[0] * self.state[0],
            self.bias[1] + self.weight[1] * self.state[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_helpers_agree() {
        let q = axisangle2quat([0.1, -0.2, 0.3]);
        let aa = quat2axisangle(q);
        for (a, b) in aa.iter().zip([0.1, -0.2, 0.3]) {
            assert!((a - b).abs() < 1e-12);
        }
        let r = quat2mat_f32(q);
        // A rotation: orthonormal to float32 precision.
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        assert!(err < 1e-6, "{err}");
        assert_eq!(axisangle2quat([0.0; 3]), [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(quat2axisangle([0.0, 0.0, 0.0, 1.0]), [0.0; 3]);
    }

    #[test]
    fn orientation_error_is_the_rotation_vector_for_small_angles() {
        let r = quat2mat_f32(axisangle2quat([0.0, 0.0, 0.01]));
        let e = orientation_error(&r, &Matrix3::identity());
        assert!(
            (e[2] - 0.01).abs() < 1e-6 && e[0].abs() < 1e-7 && e[1].abs() < 1e-7,
            "{e:?}"
        );
    }

    #[test]
    fn gripper_moves_one_notch_per_substep_and_saturates() {
        let mut g = Gripper::new(0.01, [[0.0, 0.04], [-0.04, 0.0]]);
        let c = g.substep(1.0);
        assert_eq!(g.state, [-0.01, 0.01]);
        assert!((c[0] - (0.02 - 0.0002)).abs() < 1e-15 && (c[1] - (-0.02 + 0.0002)).abs() < 1e-15);
        for _ in 0..500 {
            g.substep(-0.3);
        }
        assert_eq!(g.state, [1.0, -1.0]);
        g.substep(0.0);
        assert_eq!(g.state, [1.0, -1.0]);
    }
}
