//! A thin, allocation-free layer over the MuJoCo C API (through `mujoco-rs`): the env's hot loop
//! calls `mj_step1`, `mj_jacSite`, `mj_fullM` and `mj_step2` directly into preallocated buffers.
//!
//! Every `unsafe` block here reads or writes arrays whose lengths come from the same `mjModel`
//! that sized them, which is the invariant that makes the slices valid.

use std::ffi::CString;
use std::path::Path;

use mujoco_rs::mujoco_c::{self as c, mjContact, mjData, mjModel, mjtObj};
use mujoco_rs::prelude::{MjData, MjModel};

use crate::error::{EnvError, Result};

/// A compiled model and its data.
pub struct Sim {
    data: MjData<Box<MjModel>>,
}

/// The MuJoCo library version linked at run time, e.g. `3.17.0`.
pub fn mujoco_version() -> String {
    // SAFETY: mj_versionString returns a static NUL-terminated string.
    unsafe { std::ffi::CStr::from_ptr(c::mj_versionString()) }
        .to_string_lossy()
        .into_owned()
}

macro_rules! arrays {
    ($($(#[$doc:meta])* $name:ident, $name_mut:ident : $field:ident [$len:expr];)*) => {$(
        $(#[$doc])*
        pub fn $name(&self) -> &[f64] {
            let (m, d) = (self.m(), self.d());
            // SAFETY: MuJoCo allocates `$field` with exactly this many entries for this model.
            unsafe { std::slice::from_raw_parts(d.$field, ($len)(m)) }
        }
        $(#[$doc])*
        pub fn $name_mut(&mut self) -> &mut [f64] {
            let n = ($len)(self.m());
            // SAFETY: as above; `&mut self` makes the borrow exclusive.
            unsafe { std::slice::from_raw_parts_mut(self.d_mut().$field, n) }
        }
    )*};
}

impl Sim {
    /// Compile a scene.
    pub fn load(scene: &Path) -> Result<Sim> {
        let model = MjModel::from_xml(scene).map_err(|e| EnvError::ModelLoad {
            path: scene.to_owned(),
            why: format!("{e:?}"),
        })?;
        Ok(Sim::from_model(model))
    }

    /// Data for an already compiled model (workers copy a cached model instead of recompiling).
    pub fn from_model(model: MjModel) -> Sim {
        Sim {
            data: MjData::new(Box::new(model)),
        }
    }

    /// A deep copy of the model as it is now (faults included).
    pub fn clone_model(&self) -> MjModel {
        self.data.model().clone()
    }

    /// The wrapped mujoco-rs data (for fields this layer does not expose).
    pub fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }

    /// Set the simulation time.
    pub fn set_time(&mut self, t: f64) {
        self.d_mut().time = t;
    }

    /// The raw model.
    pub fn m(&self) -> &mjModel {
        self.data.model().ffi()
    }

    /// The raw data.
    pub fn d(&self) -> &mjData {
        self.data.ffi()
    }

    /// The raw data pointer for C calls that take `mjData*` (the renderer's `mjv_updateScene`).
    pub(crate) fn d_mut_ptr(&mut self) -> *mut mjData {
        self.d_mut()
    }

    fn d_mut(&mut self) -> &mut mjData {
        // SAFETY: the env only writes state arrays (qpos, qvel, ctrl) within their bounds.
        unsafe { self.data.ffi_mut() }
    }

    /// The model for mutation (faults change joint ranges, friction, damping, force ranges).
    pub fn m_mut(&mut self) -> &mut mjModel {
        // SAFETY: faults only overwrite per-joint/per-dof/per-actuator parameters in place; no
        // sizes change, so the MjData stays consistent with the model.
        unsafe { self.data.model_mut().ffi_mut() }
    }

    arrays! {
        /// Joint positions.
        qpos, qpos_mut: qpos[|m: &mjModel| m.nq as usize];
        /// Joint velocities.
        qvel, qvel_mut: qvel[|m: &mjModel| m.nv as usize];
        /// Actuator controls.
        ctrl, ctrl_mut: ctrl[|m: &mjModel| m.nu as usize];
        /// The constraint solver's warm start (copied with the state so a synchronised copy
        /// continues as the original would).
        qacc_warmstart, qacc_warmstart_mut: qacc_warmstart[|m: &mjModel| m.nv as usize];
        /// Bias forces (Coriolis, centrifugal, gravity).
        qfrc_bias, qfrc_bias_mut: qfrc_bias[|m: &mjModel| m.nv as usize];
        /// Joint-space actuator forces (the controls after MuJoCo's force and control limits).
        qfrc_actuator, qfrc_actuator_mut: qfrc_actuator[|m: &mjModel| m.nv as usize];
        /// Joint-space constraint forces (joint limits, equality constraints, contacts): what a
        /// lock or a range fault pushes back with.
        qfrc_constraint, qfrc_constraint_mut: qfrc_constraint[|m: &mjModel| m.nv as usize];
        /// Body positions, 3 per body.
        xpos, xpos_mut: xpos[|m: &mjModel| 3 * m.nbody as usize];
        /// Body orientations (w, x, y, z), 4 per body.
        xquat, xquat_mut: xquat[|m: &mjModel| 4 * m.nbody as usize];
        /// Site positions, 3 per site.
        site_xpos, site_xpos_mut: site_xpos[|m: &mjModel| 3 * m.nsite as usize];
        /// Site orientations, row-major 3×3 per site.
        site_xmat, site_xmat_mut: site_xmat[|m: &mjModel| 9 * m.nsite as usize];
    }

    /// Geom positions, 3 per geom (read-only; for planners that need object extents).
    pub fn geom_xpos(&self) -> &[f64] {
        let (m, d) = (self.m(), self.d());
        // SAFETY: MuJoCo allocates geom_xpos with 3 × ngeom entries for this model.
        unsafe { std::slice::from_raw_parts(d.geom_xpos, 3 * m.ngeom as usize) }
    }

    /// Geom orientations, row-major 3×3 per geom (read-only).
    pub fn geom_xmat(&self) -> &[f64] {
        let (m, d) = (self.m(), self.d());
        // SAFETY: MuJoCo allocates geom_xmat with 9 × ngeom entries for this model.
        unsafe { std::slice::from_raw_parts(d.geom_xmat, 9 * m.ngeom as usize) }
    }

    /// Joint axes in the world, 3 per joint (read-only; a fixture's slide or hinge direction).
    pub fn xaxis(&self) -> &[f64] {
        let (m, d) = (self.m(), self.d());
        // SAFETY: MuJoCo allocates xaxis with 3 × njnt entries for this model.
        unsafe { std::slice::from_raw_parts(d.xaxis, 3 * m.njnt as usize) }
    }

    /// Joint anchors in the world, 3 per joint (read-only; a hinge's pivot).
    pub fn xanchor(&self) -> &[f64] {
        let (m, d) = (self.m(), self.d());
        // SAFETY: MuJoCo allocates xanchor with 3 × njnt entries for this model.
        unsafe { std::slice::from_raw_parts(d.xanchor, 3 * m.njnt as usize) }
    }

    /// Simulation time.
    pub fn time(&self) -> f64 {
        self.d().time
    }

    /// Contacts found by the last collision pass.
    pub fn contacts(&self) -> &[mjContact] {
        let d = self.d();
        // SAFETY: `contact` holds `ncon` valid entries after collision.
        unsafe { std::slice::from_raw_parts(d.contact, d.ncon.max(0) as usize) }
    }

    /// An object's id by name.
    pub fn id(&self, kind: mjtObj, name: &str) -> Result<usize> {
        let label = match kind {
            mjtObj::mjOBJ_BODY => "body",
            mjtObj::mjOBJ_SITE => "site",
            mjtObj::mjOBJ_JOINT => "joint",
            mjtObj::mjOBJ_GEOM => "geom",
            mjtObj::mjOBJ_ACTUATOR => "actuator",
            mjtObj::mjOBJ_CAMERA => "camera",
            _ => "object",
        };
        let unknown = || EnvError::UnknownName {
            kind: label,
            name: name.to_owned(),
        };
        let cname = CString::new(name).map_err(|_| unknown())?;
        // SAFETY: valid model pointer and NUL-terminated name.
        let id = unsafe { c::mj_name2id(self.m(), kind as i32, cname.as_ptr()) };
        usize::try_from(id).map_err(|_| unknown())
    }

    /// An object's name by id (`None` for unnamed objects).
    pub fn name(&self, kind: mjtObj, id: usize) -> Option<String> {
        // SAFETY: valid model pointer; MuJoCo returns NULL for out-of-range ids or no name, else a
        // NUL-terminated string inside the model's name buffer.
        let p = unsafe { c::mj_id2name(self.m(), kind as i32, id as i32) };
        // SAFETY: checked non-NULL; the string lives as long as the model borrowed by `self`.
        (!p.is_null()).then(|| {
            unsafe { std::ffi::CStr::from_ptr(p) }
                .to_string_lossy()
                .into_owned()
        })
    }

    /// `mj_resetData`: zeros state, warm start and controls, as a fresh robosuite sim has.
    pub fn reset_data(&mut self) {
        let m: *const mjModel = self.m();
        // SAFETY: model and data belong together.
        unsafe { c::mj_resetData(m, self.d_mut()) }
    }

    /// `mj_forward`.
    pub fn forward(&mut self) {
        let m: *const mjModel = self.m();
        // SAFETY: model and data belong together.
        unsafe { c::mj_forward(m, self.d_mut()) }
    }

    /// `mj_step`.
    pub fn step(&mut self) {
        let m: *const mjModel = self.m();
        // SAFETY: model and data belong together.
        unsafe { c::mj_step(m, self.d_mut()) }
    }

    /// `mj_step1`: position and velocity stages (kinematics, inertia, bias forces).
    pub fn step1(&mut self) {
        let m: *const mjModel = self.m();
        // SAFETY: model and data belong together.
        unsafe { c::mj_step1(m, self.d_mut()) }
    }

    /// `mj_step2`: actuation, acceleration, constraints, integration.
    pub fn step2(&mut self) {
        let m: *const mjModel = self.m();
        // SAFETY: model and data belong together.
        unsafe { c::mj_step2(m, self.d_mut()) }
    }

    /// Site Jacobians into `jacp` and `jacr`, each row-major 3×nv.
    pub fn jac_site(&self, site: usize, jacp: &mut [f64], jacr: &mut [f64]) {
        let nv = self.m().nv as usize;
        assert!(
            jacp.len() == 3 * nv && jacr.len() == 3 * nv,
            "BUG: Jacobian buffers must be 3×nv"
        );
        // SAFETY: buffers are 3×nv as MuJoCo requires; site id came from mj_name2id.
        unsafe {
            c::mj_jacSite(
                self.m(),
                self.d(),
                jacp.as_mut_ptr(),
                jacr.as_mut_ptr(),
                site as i32,
            )
        }
    }

    /// Where the entries of the inertia matrix restricted to `dofs` live in the sparse `d.M`:
    /// `(row, col, address)` for every stored entry with both dofs in the set, lower triangle.
    /// Lets the controller gather its 7×7 block without building the dense nv×nv matrix.
    pub fn mass_block_index(&self, dofs: &[usize]) -> Vec<(usize, usize, usize)> {
        let m = self.m();
        let nv = m.nv as usize;
        // SAFETY: the CSR description arrays have nv rows and nM entries.
        let (rownnz, rowadr, colind) = unsafe {
            (
                std::slice::from_raw_parts(m.M_rownnz, nv),
                std::slice::from_raw_parts(m.M_rowadr, nv),
                std::slice::from_raw_parts(m.M_colind, m.nM as usize),
            )
        };
        let mut out = Vec::new();
        for (r, &row) in dofs.iter().enumerate() {
            let start = rowadr[row] as usize;
            let cols = &colind[start..start + rownnz[row] as usize];
            for (k, &col) in cols.iter().enumerate() {
                if let Some(c) = dofs.iter().position(|&d| d == col as usize) {
                    out.push((r, c, start + k));
                }
            }
        }
        out
    }

    /// The sparse inertia values `d.M` (layout from [`Sim::mass_block_index`]).
    pub fn mass_sparse(&self) -> &[f64] {
        let (m, d) = (self.m(), self.d());
        // SAFETY: d.M holds nM values.
        unsafe { std::slice::from_raw_parts(d.M, m.nM as usize) }
    }

    /// The dense nv×nv inertia matrix into `dst`.
    pub fn full_m(&self, dst: &mut [f64]) {
        let nv = self.m().nv as usize;
        assert!(
            dst.len() == nv * nv,
            "BUG: mass matrix buffer must be nv×nv"
        );
        // SAFETY: dst is nv×nv; qM is current after step1/forward.
        unsafe { c::mj_fullM(self.m(), self.d(), dst.as_mut_ptr()) }
    }
}

/// Raw model arrays the faults edit.
pub mod model_arrays {
    use super::mjModel;

    macro_rules! model_slice {
        ($($name:ident : $field:ident, $ty:ty, $len:expr;)*) => {$(
            /// Mutable view of the model array.
            pub fn $name(m: &mut mjModel) -> &mut [$ty] {
                let n = ($len)(&*m);
                // SAFETY: MuJoCo sized the array by the same model counts.
                unsafe { std::slice::from_raw_parts_mut(m.$field, n) }
            }
        )*};
    }

    model_slice! {
        jnt_range: jnt_range, f64, |m: &mjModel| 2 * m.njnt as usize;
        jnt_limited: jnt_limited, bool, |m: &mjModel| m.njnt as usize;
        jnt_solref: jnt_solref, f64, |m: &mjModel| 2 * m.njnt as usize;
        jnt_solimp: jnt_solimp, f64, |m: &mjModel| 5 * m.njnt as usize;
        dof_frictionloss: dof_frictionloss, f64, |m: &mjModel| m.nv as usize;
        dof_damping: dof_damping, f64, |m: &mjModel| m.nv as usize;
        actuator_forcerange: actuator_forcerange, f64, |m: &mjModel| 2 * m.nu as usize;
        actuator_forcelimited: actuator_forcelimited, bool, |m: &mjModel| m.nu as usize;
        actuator_ctrlrange: actuator_ctrlrange, f64, |m: &mjModel| 2 * m.nu as usize;
        actuator_gear: actuator_gear, f64, |m: &mjModel| 6 * m.nu as usize;
        site_rgba: site_rgba, f32, |m: &mjModel| 4 * m.nsite as usize;
    }

    /// Joint qpos addresses.
    pub fn jnt_qposadr(m: &mjModel) -> &[i32] {
        // SAFETY: njnt entries.
        unsafe { std::slice::from_raw_parts(m.jnt_qposadr, m.njnt as usize) }
    }

    /// Joint types (`mjtJoint`: 0 free, 1 ball, 2 slide, 3 hinge).
    pub fn jnt_type(m: &mjModel) -> &[i32] {
        // SAFETY: njnt entries.
        unsafe { std::slice::from_raw_parts(m.jnt_type, m.njnt as usize) }
    }

    /// Joint ranges, 2 per joint, read-only (faults write them through [`jnt_range`]).
    pub fn jnt_bounds(m: &mjModel) -> &[f64] {
        // SAFETY: 2 × njnt entries.
        unsafe { std::slice::from_raw_parts(m.jnt_range, 2 * m.njnt as usize) }
    }

    /// Site → the body it is attached to.
    pub fn site_bodyid(m: &mjModel) -> &[i32] {
        // SAFETY: nsite entries.
        unsafe { std::slice::from_raw_parts(m.site_bodyid, m.nsite as usize) }
    }

    /// Joint dof addresses.
    pub fn jnt_dofadr(m: &mjModel) -> &[i32] {
        // SAFETY: njnt entries.
        unsafe { std::slice::from_raw_parts(m.jnt_dofadr, m.njnt as usize) }
    }

    /// Geom → body.
    pub fn geom_bodyid(m: &mjModel) -> &[i32] {
        // SAFETY: ngeom entries.
        unsafe { std::slice::from_raw_parts(m.geom_bodyid, m.ngeom as usize) }
    }

    /// Joint → the body it moves.
    pub fn jnt_bodyid(m: &mjModel) -> &[i32] {
        // SAFETY: njnt entries.
        unsafe { std::slice::from_raw_parts(m.jnt_bodyid, m.njnt as usize) }
    }

    /// Body → parent body (the world body is its own parent).
    pub fn body_parentid(m: &mjModel) -> &[i32] {
        // SAFETY: nbody entries.
        unsafe { std::slice::from_raw_parts(m.body_parentid, m.nbody as usize) }
    }

    /// Geom collision type bits (0 with `conaffinity` 0 for visual-only geoms).
    pub fn geom_contype(m: &mjModel) -> &[i32] {
        // SAFETY: ngeom entries.
        unsafe { std::slice::from_raw_parts(m.geom_contype, m.ngeom as usize) }
    }

    /// Geom collision affinity bits.
    pub fn geom_conaffinity(m: &mjModel) -> &[i32] {
        // SAFETY: ngeom entries.
        unsafe { std::slice::from_raw_parts(m.geom_conaffinity, m.ngeom as usize) }
    }

    /// Geom bounding boxes in the geom frame, `(centre[3], half size[3])` per geom.
    pub fn geom_aabb(m: &mjModel) -> &[f64] {
        // SAFETY: 6 × ngeom entries.
        unsafe { std::slice::from_raw_parts(m.geom_aabb, 6 * m.ngeom as usize) }
    }
}
