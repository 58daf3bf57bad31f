//! What the scripted expert reads from the simulation: object extents, obstacle heights,
//! contacts with the fingers, the end effector's pose and velocity. Ids are resolved once per
//! episode; every query reads the live data, so plans follow what the (possibly faulted) body did.

use std::collections::BTreeMap;

use faultgrid_env::sim::{Sim, model_arrays as ma};
use faultgrid_env::{LiberoEnv, TaskData};
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

use crate::error::Result;

/// The Panda gripper's finger bodies (robosuite names): left then right, each with its tip.
const FINGER_BODIES: [[&str; 2]; 2] = [
    ["gripper0_leftfinger", "gripper0_finger_joint1_tip"],
    ["gripper0_rightfinger", "gripper0_finger_joint2_tip"],
];

/// An axis-aligned box in world coordinates.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Aabb {
    pub lo: Vector3<f64>,
    pub hi: Vector3<f64>,
}

impl Aabb {
    fn empty() -> Aabb {
        Aabb {
            lo: Vector3::repeat(f64::INFINITY),
            hi: Vector3::repeat(f64::NEG_INFINITY),
        }
    }

    fn merge(&mut self, o: &Aabb) {
        self.lo = self.lo.inf(&o.lo);
        self.hi = self.hi.sup(&o.hi);
    }
}

/// An object's box in its own body frame, placed in the world: tighter than the world AABB for
/// rotated objects and it gives the axes a grasp aligns with.
#[derive(Debug, Clone, Copy)]
pub(crate) struct OrientedBox {
    /// Centre in the world.
    pub center: Vector3<f64>,
    /// The body's axes in the world (columns).
    pub axes: Matrix3<f64>,
    /// Half extents along those axes.
    pub half: Vector3<f64>,
}

/// A movable object or a fixture: its root body and collision geoms.
#[derive(Debug, Clone)]
pub(crate) struct Entity {
    pub body: usize,
    pub geoms: Vec<usize>,
}

/// The end effector now (grip site), as the controller sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Effector {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub rot: Matrix3<f64>,
    pub ang_vel: Vector3<f64>,
}

/// Ids resolved once per episode.
pub(crate) struct Scene {
    eef_site: usize,
    nv: usize,
    fingers: [Vec<usize>; 2],
    entities: BTreeMap<String, Entity>,
    /// Grip-site orientation at the controller's reset configuration: "gripper pointing down".
    pub home_rot: Matrix3<f64>,
}

fn collides(m: &faultgrid_env::sim::Sim, g: usize) -> bool {
    ma::geom_contype(m.m())[g] != 0 || ma::geom_conaffinity(m.m())[g] != 0
}

impl Scene {
    pub fn new(task: &TaskData, env: &LiberoEnv) -> Result<Scene> {
        let sim = env.sim();
        let meta = &task.meta;
        let ngeom = sim.m().ngeom as usize;
        let geom_body = ma::geom_bodyid(sim.m());
        let mut entities = BTreeMap::new();
        for (name, e) in meta.objects.iter().chain(meta.fixtures.iter()) {
            let body = sim.id(mjtObj::mjOBJ_BODY, &e.body)?;
            let geoms = (0..ngeom)
                .filter(|&g| collides(sim, g) && is_descendant(sim, geom_body[g] as usize, body))
                .collect();
            entities.insert(name.clone(), Entity { body, geoms });
        }
        let mut fingers: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
        for (i, names) in FINGER_BODIES.iter().enumerate() {
            for n in names {
                let b = sim.id(mjtObj::mjOBJ_BODY, n)?;
                fingers[i]
                    .extend((0..ngeom).filter(|&g| geom_body[g] as usize == b && collides(sim, g)));
            }
        }
        let home_rot = Matrix3::from_row_slice(&meta.controller.reset_state.ee_ori_mat);
        Ok(Scene {
            eef_site: sim.id(mjtObj::mjOBJ_SITE, &meta.robot.eef_site)?,
            nv: meta.nv,
            fingers,
            entities,
            home_rot,
        })
    }

    /// The collision geoms of one body's subtree (a fixture's moving part, e.g. a knob), keeping
    /// only those whose tops are within `top_band` of the highest (the part a hand can reach).
    pub fn body_entity(sim: &Sim, body: usize, top_band: f64) -> Entity {
        let geom_body = ma::geom_bodyid(sim.m());
        let geoms: Vec<usize> = (0..sim.m().ngeom as usize)
            .filter(|&g| collides(sim, g) && is_descendant(sim, geom_body[g] as usize, body))
            .collect();
        let top = geoms
            .iter()
            .map(|&g| Self::geom_box(sim, g).hi.z)
            .fold(f64::NEG_INFINITY, f64::max);
        Entity {
            body,
            geoms: geoms
                .into_iter()
                .filter(|&g| Self::geom_box(sim, g).hi.z >= top - top_band)
                .collect(),
        }
    }

    /// The hand pointing down, turned by `yaw` about world z from home.
    pub fn down(&self, yaw: f64) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).into_inner() * self.home_rot
    }

    pub fn entity(&self, name: &str) -> Option<&Entity> {
        self.entities.get(name)
    }

    pub fn entities(&self) -> impl Iterator<Item = (&String, &Entity)> {
        self.entities.iter()
    }

    /// Grip-site pose and velocity (velocities as robosuite computes them: J · qvel).
    pub fn effector(&self, sim: &Sim, jacp: &mut [f64], jacr: &mut [f64]) -> Effector {
        let s = self.eef_site;
        sim.jac_site(s, jacp, jacr);
        let qvel = sim.qvel();
        let nv = self.nv;
        let mul = |j: &[f64]| {
            Vector3::from_fn(|r, _| (0..nv).map(|k| j[r * nv + k] * qvel[k]).sum::<f64>())
        };
        Effector {
            pos: Vector3::from_column_slice(&sim.site_xpos()[3 * s..3 * s + 3]),
            vel: mul(jacp),
            rot: Matrix3::from_row_slice(&sim.site_xmat()[9 * s..9 * s + 9]),
            ang_vel: mul(jacr),
        }
    }

    /// World AABB of one geom (from its local bounding box).
    pub fn geom_box(sim: &Sim, g: usize) -> Aabb {
        let (c, r, h, _) = Self::geom_obb(sim, g);
        let h = r.abs() * h;
        Aabb {
            lo: c - h,
            hi: c + h,
        }
    }

    /// World centre of one geom's bounding box.
    pub fn geom_center(sim: &Sim, g: usize) -> Vector3<f64> {
        let b = Self::geom_box(sim, g);
        (b.lo + b.hi) / 2.0
    }

    /// Geom `g`'s oriented bounding box in the world: centre, axes (columns), half extents, and
    /// which axis is closest to vertical (it spans the height; the other two the footprint).
    pub fn geom_obb(sim: &Sim, g: usize) -> (Vector3<f64>, Matrix3<f64>, Vector3<f64>, usize) {
        let aabb = &ma::geom_aabb(sim.m())[6 * g..6 * g + 6];
        let rg = Matrix3::from_row_slice(&sim.geom_xmat()[9 * g..9 * g + 9]);
        let h = Vector3::from_column_slice(&aabb[3..]);
        let c = Vector3::from_column_slice(&sim.geom_xpos()[3 * g..3 * g + 3])
            + rg * Vector3::from_column_slice(&aabb[..3]);
        let up = (0..3)
            .max_by(|&a, &b| rg.column(a).z.abs().total_cmp(&rg.column(b).z.abs()))
            .expect("BUG: three axes");
        (c, rg, h, up)
    }

    /// Where `p` lies against geom `g`'s footprint: along each horizontal box axis, its distance
    /// from the box's centre and the box's half extent; and the height of the geom's top.
    fn footprint_offsets(sim: &Sim, g: usize, p: Vector2<f64>) -> ([(f64, f64); 2], f64) {
        let (c, rg, h, up) = Self::geom_obb(sim, g);
        let d = Vector3::new(p.x - c.x, p.y - c.y, 0.0);
        let mut out = [(0.0, 0.0); 2];
        for (i, k) in (0..3).filter(|&k| k != up).enumerate() {
            let axis = rg.column(k);
            let n = axis.xy().norm().max(1e-9);
            out[i] = ((d.dot(&axis) / n).abs(), h[k]);
        }
        (out, c.z + (rg.abs() * h).z)
    }

    /// Whether geom `g`'s oriented box, grown by `r` horizontally, lies over or under the point
    /// `p`, and if so the height of its top. Oriented rather than axis-aligned: a fixture turned
    /// by 25° has walls whose world AABBs cover the whole drawer between them.
    pub fn geom_top_at(sim: &Sim, g: usize, p: Vector2<f64>, r: f64) -> Option<f64> {
        let (off, top) = Self::footprint_offsets(sim, g, p);
        off.iter().all(|&(d, h)| d <= h + r).then_some(top)
    }

    /// Horizontal distance from `p` to geom `g`'s oriented footprint (0 inside it), and the
    /// height of its top.
    pub fn footprint_distance(sim: &Sim, g: usize, p: Vector2<f64>) -> (f64, f64) {
        let (off, top) = Self::footprint_offsets(sim, g, p);
        let out: f64 = off.iter().map(|&(d, h)| (d - h).max(0.0).powi(2)).sum();
        (out.sqrt(), top)
    }

    /// World AABB of an entity's collision geoms.
    pub fn aabb(sim: &Sim, e: &Entity) -> Aabb {
        let mut b = Aabb::empty();
        for &g in &e.geoms {
            b.merge(&Self::geom_box(sim, g));
        }
        b
    }

    /// Body position of an entity.
    pub fn pos(sim: &Sim, e: &Entity) -> Vector3<f64> {
        Vector3::from_column_slice(&sim.xpos()[3 * e.body..3 * e.body + 3])
    }

    /// The entity's box in its body frame.
    pub fn oriented_box(sim: &Sim, e: &Entity) -> OrientedBox {
        let q = &sim.xquat()[4 * e.body..4 * e.body + 4];
        let rb = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
            .to_rotation_matrix()
            .into_inner();
        let pb = Self::pos(sim, e);
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for &g in &e.geoms {
            let aabb = &ma::geom_aabb(sim.m())[6 * g..6 * g + 6];
            let rg = Matrix3::from_row_slice(&sim.geom_xmat()[9 * g..9 * g + 9]);
            let c = Vector3::from_column_slice(&sim.geom_xpos()[3 * g..3 * g + 3])
                + rg * Vector3::from_column_slice(&aabb[..3]);
            let local_c = rb.transpose() * (c - pb);
            let local_h = (rb.transpose() * rg).abs() * Vector3::from_column_slice(&aabb[3..]);
            lo = lo.inf(&(local_c - local_h));
            hi = hi.sup(&(local_c + local_h));
        }
        OrientedBox {
            center: pb + rb * ((lo + hi) / 2.0),
            axes: rb,
            half: (hi - lo) / 2.0,
        }
    }

    /// Highest top of any collision geom of any object or fixture (except `exclude`) whose
    /// footprint, grown by `radius`, meets the horizontal segment `a`–`b`.
    pub fn clearance(
        &self,
        sim: &Sim,
        a: Vector2<f64>,
        b: Vector2<f64>,
        radius: f64,
        exclude: &[&str],
    ) -> Option<f64> {
        self.clearance_below(sim, a, b, radius, exclude, f64::INFINITY)
    }

    /// [`Scene::clearance`] counting only geoms whose bottom is below `ceiling`: what hangs
    /// higher (an open drawer over a bowl) passes over a hand whose top is at `ceiling`.
    pub fn clearance_below(
        &self,
        sim: &Sim,
        a: Vector2<f64>,
        b: Vector2<f64>,
        radius: f64,
        exclude: &[&str],
        ceiling: f64,
    ) -> Option<f64> {
        let n = ((b - a).norm() / 0.01).ceil().max(1.0) as usize;
        let mut top: Option<f64> = None;
        for (name, e) in &self.entities {
            if exclude.contains(&name.as_str()) {
                continue;
            }
            for &g in &e.geoms {
                if ceiling < f64::INFINITY && Self::geom_box(sim, g).lo.z >= ceiling {
                    continue;
                }
                let hit = (0..=n)
                    .filter_map(|i| {
                        Self::geom_top_at(sim, g, a + (b - a) * (i as f64 / n as f64), radius)
                    })
                    .reduce(f64::max);
                if let Some(z) = hit {
                    top = Some(top.map_or(z, |t: f64| t.max(z)));
                }
            }
        }
        top
    }

    /// The lowest bottom, above `z`, of any geom (except `exclude`) whose footprint grown by
    /// `radius` meets the segment `a`–`b`: the underside of what hangs over a hand there.
    pub fn overhang(
        &self,
        sim: &Sim,
        (a, b): (Vector2<f64>, Vector2<f64>),
        radius: f64,
        z: f64,
        exclude: &[&str],
    ) -> Option<f64> {
        let n = ((b - a).norm() / 0.01).ceil().max(1.0) as usize;
        self.entities
            .iter()
            .filter(|(name, _)| !exclude.contains(&name.as_str()))
            .flat_map(|(_, e)| e.geoms.iter())
            .filter_map(|&g| {
                let lo = Self::geom_box(sim, g).lo.z;
                let over = lo > z
                    && (0..=n).any(|i| {
                        Self::geom_top_at(sim, g, a + (b - a) * (i as f64 / n as f64), radius)
                            .is_some()
                    });
                over.then_some(lo)
            })
            .reduce(f64::min)
    }

    /// Whether any geom of `a` touches any geom of `b`.
    pub fn touching(sim: &Sim, a: &[usize], b: &[usize]) -> bool {
        sim.contacts().iter().any(|c| {
            let (g1, g2) = (c.geom1 as usize, c.geom2 as usize);
            (a.contains(&g1) && b.contains(&g2)) || (a.contains(&g2) && b.contains(&g1))
        })
    }

    /// At least one finger touches the entity.
    pub fn touched(&self, sim: &Sim, e: &Entity) -> bool {
        self.fingers
            .iter()
            .any(|f| Self::touching(sim, f, &e.geoms))
    }

    /// Both fingers touch the entity: it is in the hand.
    pub fn held(&self, sim: &Sim, e: &Entity) -> bool {
        self.fingers
            .iter()
            .all(|f| Self::touching(sim, f, &e.geoms))
    }
}

/// Whether body `b` is `ancestor` or below it (fixtures hang off the world body, so their root
/// body is the world's; walking parents finds their subtree).
fn is_descendant(sim: &Sim, mut b: usize, ancestor: usize) -> bool {
    let parents = ma::body_parentid(sim.m());
    while b != 0 {
        if b == ancestor {
            return true;
        }
        b = parents[b] as usize;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    /// libero_goal/0 with its middle drawer pulled out over the table in front of the cabinet.
    #[test]
    fn an_open_drawer_hangs_over_the_table_and_a_low_hand_passes_under_it() {
        let mut env = crate::scripted::tests::env("libero_goal/0");
        let j = env
            .sim()
            .id(mjtObj::mjOBJ_JOINT, "wooden_cabinet_1_middle_level")
            .unwrap();
        let adr = ma::jnt_qposadr(env.sim().m())[j] as usize;
        let (mut qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
        let scene = Scene::new(env.task(), &env).unwrap();
        // Closed: the drawer's front (y ≈ −0.16) is 5 cm short of this strip.
        let strip = (Vector2::new(-0.0, -0.10), Vector2::new(0.08, -0.10));
        assert_eq!(scene.overhang(env.sim(), strip, 0.01, 0.95, &[]), None);
        qpos[adr] = -0.15;
        env.set_state(&qpos, &qvel).unwrap();
        let sim = env.sim();
        let under = scene
            .overhang(sim, strip, 0.01, 0.95, &[])
            .expect("the pulled-out drawer is over the strip");
        assert!((0.97..1.0).contains(&under), "drawer bottom at {under}");
        // Everything counts for a tall hand; for a hand whose top is under the drawer, nothing above
        // the table is in the way (the table itself is no entity).
        let tall = scene.clearance(sim, strip.0, strip.1, 0.01, &[]).unwrap();
        assert!(tall > under, "{tall} vs {under}");
        let low = scene.clearance_below(sim, strip.0, strip.1, 0.01, &[], under - 0.001);
        assert!(low.is_none_or(|t| t < 0.95), "under the drawer: {low:?}");
    }
}
