//! LIBERO's goal predicates, resolved to MuJoCo ids once per task and evaluated on live data.
//!
//! Positions are root-body `xpos`; "contact" means any contact pair between the two objects'
//! contact geoms (either order), as robosuite's `check_contact` does. Evaluated on the data the
//! last `mj_step` left, with no extra forward (LIBERO's `_check_success` does the same).

use std::collections::HashSet;

use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Vector3};

use crate::error::Result;
use crate::pack::{AtomObject, GoalAtom, ThresholdRule};
use crate::sim::{Sim, model_arrays};

/// A goal atom with ids in place of names.
#[derive(Debug, Clone)]
pub enum Predicate {
    /// `On(a, b)`: b below a, touching, centres within 3 cm horizontally.
    OnObject {
        /// Body of the object placed.
        a: usize,
        /// Body of the support.
        b: usize,
        /// Contact geoms of a.
        a_geoms: HashSet<i32>,
        /// Contact geoms of b.
        b_geoms: HashSet<i32>,
    },
    /// `On(a, region)`: a's centre in the slab above the region, touching the region's owner.
    OnRegion {
        /// Body of the object placed.
        a: usize,
        /// Region site.
        site: usize,
        /// Region half sizes.
        size: Vector3<f64>,
        /// a's geoms and the owner's geoms, when the region has an owner.
        contact: Option<(HashSet<i32>, HashSet<i32>)>,
    },
    /// `In(a, region)`: a's centre inside the region's (rotated) box, floor 1 cm lower.
    InRegion {
        /// Body of the object placed.
        a: usize,
        /// Region site.
        site: usize,
        /// Region half sizes.
        size: Vector3<f64>,
    },
    /// Open / Close / TurnOn / TurnOff: joint positions against a threshold.
    Articulation {
        /// qpos addresses of the joints.
        qpos: Vec<usize>,
        /// `true`: any joint passes (Open, TurnOn); `false`: all must (Close, TurnOff).
        any: bool,
        /// The comparison.
        op: Op,
        /// The threshold.
        value: f64,
    },
}

/// A threshold comparison.
#[derive(Debug, Clone, Copy)]
pub enum Op {
    /// `q < v`.
    Lt,
    /// `q > v`.
    Gt,
    /// `q >= v`.
    Ge,
}

fn geoms(sim: &Sim, o: &[String]) -> Result<HashSet<i32>> {
    o.iter()
        .map(|g| sim.id(mjtObj::mjOBJ_GEOM, g).map(|id| id as i32))
        .collect()
}

fn body(sim: &Sim, o: &AtomObject) -> Result<usize> {
    sim.id(mjtObj::mjOBJ_BODY, &o.body)
}

impl Predicate {
    /// Resolve an exported atom against a compiled scene.
    pub fn resolve(sim: &Sim, atom: &GoalAtom) -> Result<Predicate> {
        Ok(match atom {
            GoalAtom::OnObject { a, b, .. } => Predicate::OnObject {
                a: body(sim, a)?,
                b: body(sim, b)?,
                a_geoms: geoms(sim, &a.geoms)?,
                b_geoms: geoms(sim, &b.geoms)?,
            },
            GoalAtom::OnRegion {
                a,
                site,
                size,
                parent,
                ..
            } => Predicate::OnRegion {
                a: body(sim, a)?,
                site: sim.id(mjtObj::mjOBJ_SITE, site)?,
                size: Vector3::from_column_slice(size),
                contact: match parent {
                    Some(p) => Some((geoms(sim, &a.geoms)?, geoms(sim, &p.geoms)?)),
                    None => None,
                },
            },
            GoalAtom::InRegion { a, site, size, .. } => Predicate::InRegion {
                a: body(sim, a)?,
                site: sim.id(mjtObj::mjOBJ_SITE, site)?,
                size: Vector3::from_column_slice(size),
            },
            GoalAtom::Open(x) | GoalAtom::Close(x) | GoalAtom::Turnon(x) | GoalAtom::Turnoff(x) => {
                let qposadr = model_arrays::jnt_qposadr(sim.m());
                let qpos = x
                    .joints
                    .iter()
                    .map(|j| {
                        sim.id(mjtObj::mjOBJ_JOINT, j)
                            .map(|id| qposadr[id] as usize)
                    })
                    .collect::<Result<Vec<_>>>()?;
                let ThresholdRule { op, value } = &x.rule;
                let op = match op.as_str() {
                    "lt" => Op::Lt,
                    "gt" => Op::Gt,
                    _ => Op::Ge,
                };
                Predicate::Articulation {
                    qpos,
                    any: x.quantifier == "any",
                    op,
                    value: *value,
                }
            }
        })
    }

    /// The atom's truth value on the current data.
    pub fn eval(&self, sim: &Sim) -> bool {
        let xpos = |b: usize| Vector3::from_column_slice(&sim.xpos()[3 * b..3 * b + 3]);
        let site_pos = |s: usize| Vector3::from_column_slice(&sim.site_xpos()[3 * s..3 * s + 3]);
        let site_mat = |s: usize| Matrix3::from_row_slice(&sim.site_xmat()[9 * s..9 * s + 9]);
        match self {
            Predicate::OnObject {
                a,
                b,
                a_geoms,
                b_geoms,
            } => {
                let (pa, pb) = (xpos(*a), xpos(*b));
                pb.z <= pa.z
                    && in_contact(sim, b_geoms, a_geoms)
                    && ((pb.x - pa.x).powi(2) + (pb.y - pa.y).powi(2)).sqrt() < 0.03
            }
            Predicate::OnRegion {
                a,
                site,
                size,
                contact,
            } => {
                let d = site_mat(*site) * (xpos(*a) - site_pos(*site));
                let under = size.z - 0.005 < d.z
                    && d.z < size.z + 0.10
                    && d.x.abs() < size.x
                    && d.y.abs() < size.y;
                under
                    && contact
                        .as_ref()
                        .is_none_or(|(ga, gp)| in_contact(sim, gp, ga))
            }
            Predicate::InRegion { a, site, size } => {
                let total = (site_mat(*site) * size).abs();
                let c = site_pos(*site);
                let (ub, mut lb) = (c + total, c - total);
                lb.z -= 0.01;
                let p = xpos(*a);
                (0..3).all(|i| p[i] > lb[i] && p[i] < ub[i])
            }
            Predicate::Articulation {
                qpos,
                any,
                op,
                value,
            } => {
                let pass = |adr: &usize| {
                    let q = sim.qpos()[*adr];
                    match op {
                        Op::Lt => q < *value,
                        Op::Gt => q > *value,
                        Op::Ge => q >= *value,
                    }
                };
                if *any {
                    qpos.iter().any(pass)
                } else {
                    qpos.iter().all(pass)
                }
            }
        }
    }
}

/// Any contact between a geom of `g1` and a geom of `g2`, in either order.
fn in_contact(sim: &Sim, g1: &HashSet<i32>, g2: &HashSet<i32>) -> bool {
    sim.contacts().iter().any(|c| {
        let (a, b) = (c.geom1, c.geom2);
        (g1.contains(&a) && g2.contains(&b)) || (g1.contains(&b) && g2.contains(&a))
    })
}
