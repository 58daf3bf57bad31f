//! Goal-level planning: which skills a goal needs beyond its atoms (a drawer to open first), the
//! order they are worked in, and the slots of objects that share a region.

use std::collections::BTreeMap;

use faultgrid_env::LiberoEnv;
use faultgrid_env::pack::GoalAtom;
use faultgrid_env::sim::{Sim, model_arrays as ma};
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Vector2};

use super::super::articulate::{Drawer, FixtureJoint, Want};
use super::super::scene::{Entity, Scene};
use super::{OPEN_ENOUGH, Skill, Target};
use crate::error::Result;

/// Room left between the footprints of objects that share a region.
const SHARE_GAP: f64 = 0.01;
/// How far inside a shared region's edge an object's body position must stay.
const SHARE_MARGIN: f64 = 0.01;

/// A region's half size, and the skills putting something on it with their objects.
type Shared = (Vector2<f64>, Vec<(usize, Entity)>);

impl Skill {
    /// Objects put on one region (libero_10/8's two moka pots on the stove) get a slot each, so
    /// that the first one placed leaves the next room: side by side along the region axis where
    /// their footprints take the smallest share of the region, [`SHARE_GAP`] apart, each on the
    /// side it starts from. A group that does not fit keeps the centre.
    pub fn share_regions(skills: &mut [Skill], scene: &Scene, sim: &Sim) {
        let mut by_site: BTreeMap<usize, Shared> = BTreeMap::new();
        for (i, skill) in skills.iter().enumerate() {
            if let Skill::PickPlace(p) = skill
                && let Target::OnRegion { site, size, .. } = p.target
            {
                let group = &mut by_site.entry(site).or_insert((size, Vec::new())).1;
                group.push((i, p.entity(scene).clone()));
            }
        }
        for (site, (size, objects)) in by_site.into_iter().filter(|(_, g)| g.1.len() > 1) {
            let rot = Matrix3::from_row_slice(&sim.site_xmat()[9 * site..9 * site + 9]);
            let best = (0..2)
                .filter_map(|k| {
                    let axis = rot.column(k).xy();
                    let u = axis.try_normalize(1e-9)?;
                    // Each object's footprint along u, relative to its body position.
                    let mut spans: Vec<(f64, f64, f64, usize)> = objects
                        .iter()
                        .map(|(i, e)| {
                            let b = Scene::aabb(sim, e);
                            let at = Scene::pos(sim, e).xy().dot(&u);
                            let corners = [
                                Vector2::new(b.lo.x, b.lo.y),
                                Vector2::new(b.lo.x, b.hi.y),
                                Vector2::new(b.hi.x, b.lo.y),
                                Vector2::new(b.hi.x, b.hi.y),
                            ];
                            let along = corners.map(|c| c.dot(&u));
                            let lo = along.iter().copied().fold(f64::INFINITY, f64::min) - at;
                            let hi = along.iter().copied().fold(f64::NEG_INFINITY, f64::max) - at;
                            (at, lo, hi, *i)
                        })
                        .collect();
                    spans.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let total: f64 = spans.iter().map(|(_, lo, hi, _)| hi - lo).sum::<f64>()
                        + SHARE_GAP * (spans.len() - 1) as f64;
                    let mut edge = -total / 2.0;
                    let mut slots = Vec::with_capacity(spans.len());
                    for &(_, lo, hi, i) in &spans {
                        let off = edge - lo;
                        if off.abs() > size[k] - SHARE_MARGIN {
                            return None;
                        }
                        slots.push((i, u * off));
                        edge += hi - lo + SHARE_GAP;
                    }
                    Some((total / (2.0 * size[k]), slots))
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            for (i, off) in best.map(|b| b.1).unwrap_or_default() {
                if let Skill::PickPlace(p) = &mut skills[i]
                    && let Target::OnRegion { slot, .. } = &mut p.target
                {
                    *slot = off;
                }
            }
        }
    }

    /// The order the goal's atoms are worked on: the goal's own, except that closing a fixture
    /// (`Close`, `Turnoff`) whose joint moves another atom's region comes after that atom
    /// (libero_10/3 names "close the drawer" first and "the bowl in the drawer" second).
    pub fn order(goal: &[GoalAtom], env: &LiberoEnv) -> Result<Vec<usize>> {
        let sim = env.sim();
        let carriers = goal
            .iter()
            .map(|g| Ok(carrier(g, env)?.map(|j| j.jnt)))
            .collect::<Result<Vec<_>>>()?;
        let mut key = Vec::with_capacity(goal.len());
        for (i, g) in goal.iter().enumerate() {
            let after = match g {
                GoalAtom::Close(x) | GoalAtom::Turnoff(x) => {
                    let joints = x
                        .joints
                        .iter()
                        .map(|j| sim.id(mjtObj::mjOBJ_JOINT, j))
                        .collect::<std::result::Result<Vec<_>, _>>()?;
                    (0..goal.len())
                        .filter(|&k| carriers[k].is_some_and(|j| joints.contains(&j)))
                        .max()
                        .filter(|&k| k > i)
                }
                _ => None,
            };
            key.push(after.map_or((i, 0), |k| (k, 1)));
        }
        let mut order: Vec<usize> = (0..goal.len()).collect();
        order.sort_by_key(|&i| key[i]);
        Ok(order)
    }

    /// An implicit precondition of a goal atom: the drawer its region lies in is closed and must
    /// be opened first (LIBERO's "open the top drawer and put the bowl inside" names only the
    /// `In`). "Open" is [`FixtureJoint::open_end`], give or take [`OPEN_ENOUGH`].
    pub fn precondition(goal: &GoalAtom, env: &LiberoEnv) -> Result<Option<Skill>> {
        let sim = env.sim();
        let Some(joint) = carrier(goal, env)? else {
            return Ok(None);
        };
        let (q, end) = (joint.q(sim), joint.open_end());
        if (q - end).abs() < 2.0 * OPEN_ENOUGH {
            return Ok(None);
        }
        let want = if end < q {
            Want::Below(end + OPEN_ENOUGH)
        } else {
            Want::Above(end - OPEN_ENOUGH)
        };
        Ok(Drawer::new(sim, None, joint, want).map(|d| Skill::Drawer(Box::new(d))))
    }
}

/// The fixture joint that moves an atom's region (a drawer's slide), for `On`/`In` atoms.
fn carrier(goal: &GoalAtom, env: &LiberoEnv) -> Result<Option<FixtureJoint>> {
    let sim = env.sim();
    let site = match goal {
        GoalAtom::InRegion { site, .. } | GoalAtom::OnRegion { site, .. } => site,
        _ => return Ok(None),
    };
    let body = ma::site_bodyid(sim.m())[sim.id(mjtObj::mjOBJ_SITE, site)?] as usize;
    Ok(FixtureJoint::carrying(sim, body, &env.task().meta.robot))
}
