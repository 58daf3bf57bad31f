//! Skills: one per goal atom. Each turns the current state into segments (see the module docs
//! of [`super`]); a small stage machine says where it stands, re-checked against the state at
//! every chunk.

use faultgrid_env::LiberoEnv;
use faultgrid_env::pack::GoalAtom;
use faultgrid_env::sim::{Sim, model_arrays as ma};
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Vector2, Vector3};

use super::articulate::{Drawer, FixtureJoint, Want};
use super::scene::{Effector, Entity, Scene};
use super::{Done, Segment};
use crate::error::Result;
use grasp::Grasp;

mod goal;
mod grasp;

/// Steps the gripper closes before lifting (the command needs 8 to go from open to closed).
pub(crate) const CLOSE_STEPS: u32 = 10;
/// Steps the gripper opens before retreating.
pub(crate) const RELEASE_STEPS: u32 = 6;
/// Grid step and margin of the search for a free release point in a region (m).
const SLOT_STEP: f64 = 0.005;
const SLOT_MARGIN: f64 = 0.005;
/// Steps to let a released object settle before judging the atom.
const SETTLE_STEPS: u32 = 6;
/// Grasp attempts before giving up on an atom.
const MAX_ATTEMPTS: u32 = 4;
/// Gripper state for pinching a wall or rim: half open (fingers 2 cm from the grip site), so the
/// outer finger fits between a bowl and a drawer's wall.
pub(crate) const PINCH_OPENING: f64 = 0.0;
/// How far short of a drawer's far end counts as open for an implicit precondition (m): the
/// drawers' slides span 0.17 m and LIBERO calls them open 0.02 m short of the end.
const OPEN_ENOUGH: f64 = 0.015;

/// Where a pick-and-place skill stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stage {
    /// Above the grasp point, then down to it, hand open.
    Approach,
    /// Closing on the object.
    Close,
    /// Lift, carry over the target, lower.
    Transport,
    /// Opening.
    Release,
    /// Moving up and away.
    Retreat,
    /// Waiting for the object to come to rest.
    Settle,
    /// Judge: the atom holds, or try again.
    Check,
    /// Nothing to do.
    Idle,
}

/// Where a grasping skill stands, kept between chunks: its stage, the steps spent in it, the
/// attempts so far and where the last transport (or pull) planned to let go.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Progress {
    pub stage: Stage,
    pub count: u32,
    pub attempts: u32,
    pub release_at: Option<Vector3<f64>>,
}

impl Progress {
    pub fn new() -> Progress {
        Progress {
            stage: Stage::Approach,
            count: 0,
            attempts: 0,
            release_at: None,
        }
    }

    /// Back to the approach for another attempt.
    pub fn retry(&mut self) {
        self.attempts += 1;
        self.stage = Stage::Approach;
        self.count = 0;
        self.release_at = None;
    }

    /// Back to the approach within the same attempt (the descent was not over yet).
    pub fn reapproach(&mut self) {
        self.stage = Stage::Approach;
        self.count = 0;
    }

    /// Let go here.
    pub fn release(&mut self, at: Vector3<f64>) {
        self.stage = Stage::Release;
        self.count = 0;
        self.release_at = Some(at);
    }

    /// The judging stage: done if the atom holds, else another attempt.
    pub fn judge(&mut self, holds: bool) {
        if holds {
            self.stage = Stage::Idle;
        } else {
            self.retry();
        }
    }

    /// Nothing more to plan: done, or out of attempts.
    pub fn over(&self) -> bool {
        self.attempts > MAX_ATTEMPTS || self.stage == Stage::Idle
    }

    /// Not in the middle of moving something.
    pub fn at_rest(&self) -> bool {
        matches!(self.stage, Stage::Approach | Stage::Check | Stage::Idle)
    }

    pub fn count_in(&self, stage: Stage) -> u32 {
        if self.stage == stage { self.count } else { 0 }
    }

    pub fn advance(&mut self, stage: Stage, count: u32) {
        self.stage = stage;
        self.count = count;
    }
}

/// The stages of a skill that grasps something, in order.
pub(crate) const GRASP_STAGES: [Stage; 6] = [
    Stage::Approach,
    Stage::Close,
    Stage::Transport,
    Stage::Release,
    Stage::Retreat,
    Stage::Settle,
];

/// `stages` from `stage` on; none when `stage` is not among them (`Check`, `Idle`).
pub(crate) fn stages_from(stage: Stage, stages: &[Stage]) -> &[Stage] {
    let from = stages
        .iter()
        .position(|s| *s == stage)
        .unwrap_or(stages.len());
    &stages[from..]
}

/// What an object must end up on or in.
#[derive(Debug, Clone)]
enum Target {
    /// On another object (`On(a, b)`, b an object): b's name.
    Object(String),
    /// On a region (`On(a, region)`): whatever is under the release point is the support. The
    /// release point is the region's centre moved by `slot` (world, horizontal; zero unless
    /// several objects share the region, [`Skill::share_regions`]).
    OnRegion {
        site: usize,
        size: Vector2<f64>,
        slot: Vector2<f64>,
    },
    /// Turn a knob (`TurnOn`/`TurnOff` of a hinge about the vertical): grasp it, twist the hand
    /// by this yaw (rad), let go.
    Twist { turn: f64 },
    /// In a region (`In(a, region)`).
    InRegion {
        site: usize,
        size: Vector3<f64>,
        parent: Option<String>,
    },
}

/// A skill for one goal atom.
pub(crate) enum Skill {
    /// Pick an object and place it (boxed: it is large and skills are few).
    PickPlace(Box<PickPlace>),
    /// Pull a drawer open or push it shut (a goal atom, or a drawer that must open before
    /// something goes in).
    Drawer(Box<Drawer>),
    /// An atom this expert has no skill for: it holds still (the episode fails honestly).
    Unsupported { atom: usize },
}

/// Pick `object`, put it on or in `target`.
pub(crate) struct PickPlace {
    atom: usize,
    /// The entity (object or fixture) by BDDL name; it is left out of obstacle checks.
    object: String,
    /// The part actually grasped when it is not the whole entity (a fixture's knob).
    handle: Option<Entity>,
    target: Target,
    at: Progress,
    /// Grasp chosen in the last approach.
    grasp: Option<Grasp>,
    /// Where grasps that let go during the transport held the object, relative to its centre
    /// then: the next attempts grasp elsewhere.
    slipped: Vec<Vector2<f64>>,
}

impl Skill {
    pub fn for_atom(atom: usize, goal: &GoalAtom, scene: &Scene, env: &LiberoEnv) -> Result<Skill> {
        let sim = env.sim();
        let site = |name: &str| sim.id(mjtObj::mjOBJ_SITE, name);
        let (object, target) = match goal {
            GoalAtom::OnObject { a, b, .. } => (a.name.clone(), Target::Object(b.name.clone())),
            GoalAtom::OnRegion {
                a, site: s, size, ..
            } => (
                a.name.clone(),
                Target::OnRegion {
                    site: site(s)?,
                    size: Vector2::new(size[0], size[1]),
                    slot: Vector2::zeros(),
                },
            ),
            GoalAtom::InRegion {
                a,
                site: s,
                size,
                parent,
                ..
            } => (
                a.name.clone(),
                Target::InRegion {
                    site: site(s)?,
                    size: Vector3::from_column_slice(size),
                    parent: parent.as_ref().map(|p| p.name.clone()),
                },
            ),
            GoalAtom::Turnon(x) | GoalAtom::Turnoff(x) => {
                return Ok(Self::twist(atom, x, scene, sim)?.unwrap_or(Skill::Unsupported { atom }));
            }
            GoalAtom::Open(x) | GoalAtom::Close(x) => {
                let robot = &env.task().meta.robot;
                let drawer = match x.joints.first() {
                    Some(j) => FixtureJoint::resolve(sim, j, robot)?
                        .and_then(|joint| Drawer::new(sim, Some(atom), joint, Want::of_rule(x))),
                    None => None,
                };
                return Ok(
                    drawer.map_or(Skill::Unsupported { atom }, |d| Skill::Drawer(Box::new(d)))
                );
            }
        };
        if scene.entity(&object).is_none() {
            return Ok(Skill::Unsupported { atom });
        }
        Ok(Skill::PickPlace(Box::new(PickPlace {
            atom,
            object,
            handle: None,
            target,
            at: Progress::new(),
            grasp: None,
            slipped: Vec::new(),
        })))
    }

    /// A knob on a vertical hinge: grasp its top part and twist past the threshold.
    fn twist(
        atom: usize,
        x: &faultgrid_env::pack::ArticulationAtom,
        scene: &Scene,
        sim: &Sim,
    ) -> Result<Option<Skill>> {
        let Some(joint) = x.joints.first() else {
            return Ok(None);
        };
        let j = sim.id(mjtObj::mjOBJ_JOINT, joint)?;
        let body = faultgrid_env::sim::model_arrays::jnt_bodyid(sim.m())[j] as usize;
        let Some(owner) = x.args.first().filter(|n| scene.entity(n).is_some()) else {
            return Ok(None);
        };
        // Turn toward the threshold: increase q for `ge`/`gt`, decrease for `lt`. The hinge is
        // assumed vertical (the stoves'); q grows with yaw about +z.
        let sign = if x.rule.op == "lt" { -1.0 } else { 1.0 };
        let turn = sign * (x.rule.value.abs() + 0.25).min(1.2);
        Ok(Some(Skill::PickPlace(Box::new(PickPlace {
            atom,
            object: owner.clone(),
            handle: Some(Scene::body_entity(sim, body, 0.02)),
            target: Target::Twist { turn },
            at: Progress::new(),
            grasp: None,
            slipped: Vec::new(),
        }))))
    }

    /// The atom holds and the skill is not in the middle of moving the object.
    pub fn finished(&self, sim: &Sim, atoms: &[bool]) -> bool {
        match self {
            Skill::Drawer(d) => d.finished(sim, atoms),
            Skill::PickPlace(p) => atoms[p.atom] && p.at.at_rest(),
            Skill::Unsupported { atom } => atoms[*atom],
        }
    }

    /// Segments from the current state; empty when there is nothing to do.
    pub fn plan(
        &mut self,
        scene: &Scene,
        sim: &Sim,
        eff: &Effector,
        atoms: &[bool],
    ) -> Vec<Segment> {
        match self {
            Skill::PickPlace(p) => p.plan(scene, sim, eff, atoms),
            Skill::Drawer(d) => d.plan(scene, sim, eff),
            Skill::Unsupported { .. } => Vec::new(),
        }
    }

    /// Steps already spent in `stage` (for timed stages carried across chunks).
    pub fn count_in(&self, stage: Stage) -> u32 {
        match self {
            Skill::PickPlace(p) => p.at.count_in(stage),
            Skill::Drawer(d) => d.at.count_in(stage),
            Skill::Unsupported { .. } => 0,
        }
    }

    /// Record where the chunk's rollout left the plan.
    pub fn advance(&mut self, stage: Stage, count: u32) {
        match self {
            Skill::PickPlace(p) => p.at.advance(stage, count),
            Skill::Drawer(d) => d.at.advance(stage, count),
            Skill::Unsupported { .. } => {}
        }
    }
}

/// Where in a region (centre `c`, half extents `half`) to let the object go with its bottom
/// at `bottom`: it is lowered from above, so nothing may reach above `bottom` within its
/// footprint (a drawer's front wall, the cabinet front over a drawer pulled out from under
/// it, what is already in a basket). The point with the most room, up to the object's
/// radius and a margin, nearest the centre.
pub(crate) fn slot(
    scene: &Scene,
    sim: &Sim,
    (object, entity): (&str, &Entity),
    (c, half): (Vector2<f64>, Vector2<f64>),
    bottom: f64,
) -> Vector2<f64> {
    let b = Scene::aabb(sim, entity);
    let want = 0.5 * (b.hi - b.lo).xy().max() + SLOT_MARGIN;
    let reach = half.max() + want;
    // What stands in the way somewhere over the region.
    let walls: Vec<usize> = scene
        .entities()
        .filter(|(n, _)| n.as_str() != object)
        .flat_map(|(_, e)| e.geoms.iter().copied())
        .filter(|&g| {
            let (d, top) = Scene::footprint_distance(sim, g, c);
            top > bottom && d < reach
        })
        .collect();
    let room = |p: Vector2<f64>| {
        walls
            .iter()
            .map(|&g| Scene::footprint_distance(sim, g, p).0)
            .fold(want, f64::min)
    };
    let steps = |h: f64| (h / SLOT_STEP).floor().max(0.0) as i32;
    let (nx, ny) = (steps(half.x), steps(half.y));
    let mut slots: Vec<Vector2<f64>> = (-nx..=nx)
        .flat_map(|i| (-ny..=ny).map(move |j| Vector2::new(i as f64, j as f64) * SLOT_STEP))
        .collect();
    slots.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
    let mut best = (c, f64::NEG_INFINITY);
    for o in slots {
        if best.1 >= want {
            break;
        }
        let r = room(c + o);
        if r > best.1 + 1e-9 {
            best = (c + o, r);
        }
    }
    best.0
}

pub(crate) fn seg(
    stage: Stage,
    target: Vector3<f64>,
    rot: Matrix3<f64>,
    grip: f64,
    vmax: f64,
    done: Done,
) -> Segment {
    Segment {
        stage,
        target,
        rot,
        grip,
        vmax,
        done,
    }
}

pub(crate) fn reached(tol: f64, rot_tol: f64, speed: f64) -> Done {
    Done::Reached {
        tol,
        rot_tol,
        speed,
    }
}

impl PickPlace {
    /// A knob to turn rather than an object to move.
    fn twists(&self) -> bool {
        matches!(self.target, Target::Twist { .. })
    }

    fn entity<'s>(&'s self, scene: &'s Scene) -> &'s Entity {
        self.handle.as_ref().unwrap_or_else(|| {
            scene
                .entity(&self.object)
                .expect("BUG: the skill was only built for objects the scene has")
        })
    }

    fn plan(&mut self, scene: &Scene, sim: &Sim, eff: &Effector, atoms: &[bool]) -> Vec<Segment> {
        let obj = self.entity(scene).clone();
        let obj = &obj;
        let held = scene.held(sim, obj);
        // A knob is turned, not carried: one finger still on it keeps turning it (both touch
        // when the twist starts; one slips off as it turns, libero_10/2).
        let in_hand = held || (self.twists() && scene.touched(sim, obj));
        // Re-check the stage against the state.
        let far_from_grasp = self
            .grasp
            .is_some_and(|g| (eff.pos - g.point).norm() > 0.012);
        match self.at.stage {
            // The model thought the descent was over; the arm is not there yet.
            Stage::Close if self.at.count < CLOSE_STEPS / 2 && far_from_grasp => {
                self.at.reapproach()
            }
            Stage::Transport if !in_hand => {
                if let Some(g) = self.grasp {
                    let centre = Scene::oriented_box(sim, obj).center.xy();
                    self.slipped.push(g.point.xy() - centre);
                }
                self.at.retry()
            }
            // Lowered as far as it goes (resting on the support sooner than planned): let go.
            Stage::Transport
                if self
                    .at
                    .release_at
                    .is_some_and(|r| (eff.pos - r).norm() < 0.025 && eff.vel.norm() < 0.02) =>
            {
                self.at.release(eff.pos)
            }
            Stage::Check => self.at.judge(atoms[self.atom]),
            _ => {}
        }
        if self.at.over() {
            return Vec::new();
        }
        let mut out = Vec::new();
        if matches!(self.at.stage, Stage::Approach) || self.grasp.is_none() {
            self.grasp = Some(self.choose_grasp(scene, sim, eff));
        }
        let chosen = self.grasp.expect("BUG: set above when missing");
        let (grasp, yaw) = (chosen.point, chosen.yaw);
        // Once twisted, let go and leave with the hand where the twist left it.
        let yaw_after = match self.target {
            Target::Twist { turn } => yaw + turn,
            _ => yaw,
        };
        let obj_pos = Scene::pos(sim, obj);
        let obj_box = Scene::aabb(sim, obj);
        // The object relative to the grip site: measured when held, predicted from the grasp.
        let (offset, bottom) = if held && self.at.stage != Stage::Approach {
            (obj_pos - eff.pos, obj_box.lo.z - eff.pos.z)
        } else {
            (obj_pos - grasp, obj_box.lo.z - grasp.z)
        };
        tracing::debug!(
            stage = ?self.at.stage,
            count = self.at.count,
            attempts = self.at.attempts,
            held,
            eef = ?eff.pos.as_slice(),
            obj = ?obj_pos.as_slice(),
            grasp = ?grasp.as_slice(),
            yaw,
            "scripted plan"
        );
        let mut release = self.at.release_at.unwrap_or(eff.pos);
        for stage in stages_from(self.at.stage, &GRASP_STAGES) {
            match stage {
                Stage::Approach => self.approach(scene, sim, eff, &chosen, &mut out),
                Stage::Close => out.push(seg(
                    Stage::Close,
                    grasp,
                    scene.down(yaw),
                    1.0,
                    0.3,
                    Done::Steps(CLOSE_STEPS),
                )),
                Stage::Transport if self.twists() => {
                    let Target::Twist { turn } = self.target else {
                        unreachable!("BUG: matched above")
                    };
                    out.push(seg(
                        Stage::Transport,
                        grasp,
                        scene.down(yaw + turn),
                        1.0,
                        0.3,
                        reached(0.03, 0.06, 1.0),
                    ));
                    release = grasp;
                    self.at.release_at = Some(release);
                }
                Stage::Transport => {
                    let start = if self.at.stage == Stage::Transport {
                        eff.pos
                    } else {
                        grasp
                    };
                    let obj_now = start + offset;
                    release =
                        self.transport(scene, sim, start, obj_now, offset, bottom, yaw, &mut out);
                    self.at.release_at = Some(release);
                }
                Stage::Release => out.push(seg(
                    Stage::Release,
                    release,
                    scene.down(yaw_after),
                    -1.0,
                    0.3,
                    Done::Steps(RELEASE_STEPS),
                )),
                Stage::Retreat => out.push(seg(
                    Stage::Retreat,
                    release + Vector3::new(0.0, 0.0, 0.08),
                    scene.down(yaw_after),
                    -1.0,
                    0.6,
                    reached(0.02, 0.3, 1.0),
                )),
                Stage::Settle => out.push(seg(
                    Stage::Settle,
                    release + Vector3::new(0.0, 0.0, 0.08),
                    scene.down(yaw_after),
                    -1.0,
                    0.6,
                    Done::Steps(SETTLE_STEPS),
                )),
                _ => unreachable!("BUG: only the stages listed above"),
            }
        }
        out
    }

    /// Rise if low, move above the grasp point at a safe height while turning to the grasp yaw,
    /// then descend onto it.
    fn approach(
        &self,
        scene: &Scene,
        sim: &Sim,
        eff: &Effector,
        g: &Grasp,
        out: &mut Vec<Segment>,
    ) {
        let (grasp, yaw, opening) = (g.point, g.yaw, g.opening);
        let clear = scene
            .clearance(sim, eff.pos.xy(), grasp.xy(), 0.05, &[])
            .unwrap_or(grasp.z);
        let hover = (grasp.z + 0.08).max(clear + 0.05);
        let xy_err = (eff.pos.xy() - grasp.xy()).norm();
        // Already centred and below the object's top: finish the descent.
        let descending = xy_err < 2.0 * g.tol && eff.pos.z < g.above - 0.005;
        if !descending {
            if xy_err > 0.03 && eff.pos.z < hover - 0.03 {
                out.push(seg(
                    Stage::Approach,
                    Vector3::new(eff.pos.x, eff.pos.y, hover),
                    scene.down(yaw),
                    opening,
                    1.0,
                    reached(0.03, 10.0, 10.0),
                ));
            }
            if xy_err > 0.03 {
                out.push(seg(
                    Stage::Approach,
                    Vector3::new(grasp.x, grasp.y, hover),
                    scene.down(yaw),
                    opening,
                    1.0,
                    reached(0.015, 0.1, 0.15),
                ));
            }
            // Centre precisely just above the object, then go straight down.
            out.push(seg(
                Stage::Approach,
                Vector3::new(grasp.x, grasp.y, g.above),
                scene.down(yaw),
                opening,
                0.6,
                reached(g.tol, 0.05, 0.05),
            ));
        }
        out.push(seg(
            Stage::Approach,
            grasp,
            scene.down(yaw),
            opening,
            0.5,
            reached(0.006, 0.05, 0.03),
        ));
    }

    /// Lift to a height that clears everything between here and the target, carry, lower to
    /// the release height. Returns the planned release point of the grip site.
    #[allow(clippy::too_many_arguments)]
    fn transport(
        &self,
        scene: &Scene,
        sim: &Sim,
        eef: Vector3<f64>,
        obj_now: Vector3<f64>,
        offset: Vector3<f64>,
        bottom: f64,
        yaw: f64,
        out: &mut Vec<Segment>,
    ) -> Vector3<f64> {
        let obj = self.entity(scene);
        let ob = Scene::oriented_box(sim, obj);
        let radius = ob.half.x.max(ob.half.y).max(ob.half.z).min(0.06) + 0.02;
        let (target, release_bottom, min_eef_z) = self.place(scene, sim);
        let clear = scene
            .clearance(sim, obj_now.xy(), target, radius, &[&self.object])
            .unwrap_or(release_bottom);
        let carry_bottom = clear.max(release_bottom) + 0.04;
        let carry_z = carry_bottom - bottom;
        let over = Vector3::new(target.x - offset.x, target.y - offset.y, carry_z);
        let lower = Vector3::new(over.x, over.y, (release_bottom - bottom).max(min_eef_z));
        let xy_err = (obj_now.xy() - target).norm();
        let obj_bottom_now = eef.z + bottom;
        let lowering = xy_err < 0.04 && obj_bottom_now < carry_bottom - 0.02;
        if xy_err > 0.015 && !lowering {
            if obj_bottom_now < carry_bottom - 0.02 {
                out.push(seg(
                    Stage::Transport,
                    Vector3::new(eef.x, eef.y, carry_z),
                    scene.down(yaw),
                    1.0,
                    0.8,
                    reached(0.02, 10.0, 10.0),
                ));
            }
            out.push(seg(
                Stage::Transport,
                over,
                scene.down(yaw),
                1.0,
                1.0,
                reached(0.01, 0.3, 0.1),
            ));
        }
        out.push(seg(
            Stage::Transport,
            lower,
            scene.down(yaw),
            1.0,
            0.5,
            reached(0.006, 0.3, 0.05),
        ));
        lower
    }

    /// Where the object goes: target point (horizontal), the height its bottom is released at,
    /// and the lowest the grip site may go (keeps the hand above a container's rim).
    fn place(&self, scene: &Scene, sim: &Sim) -> (Vector2<f64>, f64, f64) {
        let site = |s: usize| {
            (
                Vector3::from_column_slice(&sim.site_xpos()[3 * s..3 * s + 3]),
                Matrix3::from_row_slice(&sim.site_xmat()[9 * s..9 * s + 9]),
            )
        };
        let support = |p: Vector2<f64>, below: f64| -> Option<f64> {
            scene
                .entities()
                .filter(|(n, _)| **n != self.object)
                .flat_map(|(_, e)| e.geoms.iter())
                .filter_map(|&g| Scene::geom_top_at(sim, g, p, 0.0))
                .filter(|&top| top < below)
                .reduce(f64::max)
        };
        match &self.target {
            Target::Twist { .. } => {
                // A twist puts nothing anywhere: "place" where it is.
                let p = Scene::pos(sim, self.entity(scene));
                (p.xy(), p.z, f64::NEG_INFINITY)
            }
            Target::Object(b) => {
                let e = scene
                    .entity(b)
                    .expect("BUG: goal objects are entities of the scene");
                let p = Scene::pos(sim, e).xy();
                let top = e
                    .geoms
                    .iter()
                    .filter_map(|&g| Scene::geom_top_at(sim, g, p, 0.005))
                    .reduce(f64::max)
                    .unwrap_or_else(|| Scene::aabb(sim, e).hi.z);
                (p, top + 0.012, f64::NEG_INFINITY)
            }
            Target::OnRegion { site: s, slot, .. } => {
                let (c, _) = site(*s);
                let p = c.xy() + slot;
                let top = support(p, c.z + 0.3).unwrap_or(c.z).max(c.z);
                (p, top + 0.012, f64::NEG_INFINITY)
            }
            Target::InRegion {
                site: s,
                size,
                parent,
            } => {
                let (c, r) = site(*s);
                let h = (r * size).abs();
                let floor = support(c.xy(), c.z).unwrap_or(c.z - h.z);
                // The container's rim: the parent's top, or, where the region lies on a part of
                // it with a body of its own (a drawer), that part's top.
                let body = ma::site_bodyid(sim.m())[*s] as usize;
                let container = parent.as_ref().and_then(|p| scene.entity(p));
                let part = container
                    .filter(|e| e.body != body)
                    .map(|_| Scene::body_entity(sim, body, f64::INFINITY))
                    .filter(|part| !part.geoms.is_empty());
                let rim = part
                    .as_ref()
                    .or(container)
                    .map_or(f64::NEG_INFINITY, |e| Scene::aabb(sim, e).hi.z);
                let bottom = (floor + 0.015).max(c.z - 0.5 * h.z);
                // Into a drawer: where the cabinet over it and its front wall leave room.
                let at = match part {
                    Some(_) => {
                        let obj = (self.object.as_str(), self.entity(scene));
                        slot(scene, sim, obj, (c.xy(), h.xy()), bottom)
                    }
                    None => c.xy(),
                };
                (at, bottom, rim - 0.04)
            }
        }
    }
}
