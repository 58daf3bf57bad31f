//! Articulated fixtures: drawers on slide joints. A drawer is opened by grasping its handle bar
//! with the hand horizontal (pointing into the drawer, fingers above and below the bar) and
//! pulling along the slide; the same skill serves a goal atom (`Open(cabinet_top_region)`) and an
//! implicit precondition the goal never names (a bowl goes *into* a closed drawer).
//!
//! The joint is read, never written: [`FixtureJoint::resolve`] refuses the robot's own joints,
//! whose ranges and damping the faults edit, so nothing here can learn the fault.

use faultgrid_env::pack::{ArticulationAtom, RobotMeta};
use faultgrid_env::sim::{Sim, model_arrays as ma};
use mujoco_rs::mujoco_c::mjtObj;
use nalgebra::{Matrix3, Vector3};

use super::model::rotation_between;
use super::scene::{Effector, Entity, Scene};
use super::skill::{
    CLOSE_STEPS, GRASP_STAGES, PINCH_OPENING, Progress, RELEASE_STEPS, Stage, reached, seg,
    stages_from,
};
use super::{Done, Segment};
use crate::error::Result;

/// `mjtJoint::mjJNT_SLIDE`.
const SLIDE: i32 = 2;
/// `mjtJoint::mjJNT_HINGE`.
const HINGE: i32 = 3;
/// How far in front of the bar the hand lines up before sliding onto it (m).
const PRE_GRASP: f64 = 0.10;
/// The hand's pitch below horizontal while it holds a bar (rad): lifts the bottom of the palm,
/// which spans ±10 cm along the (then nearly vertical) finger axis, off what stands under the
/// drawer while it is pulled.
const PITCH: f64 = 0.26;
/// Largest action norm while pulling: the drawers' slides are damped (50 N·s/m), so a slow
/// goal barely moves them; at this the pads still hold the bar.
const PULL_SPEED: f64 = 0.5;
/// How far the hand backs away from the bar before anything else (m): turning back to pointing
/// down swings the palm's ends (10 cm along the finger axis) through an arc, which must miss
/// the drawer's front.
const BACK_OFF: f64 = 0.16;
/// How close to the grasp point the hand must be for the pads to close on the bar (m).
const ON_BAR: f64 = 0.007;
/// The hand's tilt from pointing down, toward the push, while it pushes a drawer shut (rad).
const PUSH_TILT: f64 = 0.785;
/// How far out from the handle's front face the grip site is when the tilted fingertips touch
/// it (m).
const PUSH_LEAD: f64 = 0.015;
/// Where a push starts, in front of the handle (m).
const PUSH_START: f64 = 0.06;
/// How far past the wanted joint position the hand pushes (m): it presses on the handle.
const PUSH_PAST: f64 = 0.01;
/// Largest action norm while pushing.
const PUSH_SPEED: f64 = 0.4;
/// How far past a threshold the skill drives the joint (joint units).
const MARGIN: f64 = 0.01;

/// A fixture's joint, read-only.
#[derive(Debug, Clone)]
pub(crate) struct FixtureJoint {
    pub jnt: usize,
    qadr: usize,
    pub slide: bool,
    /// The joint's range (the fixture's, which no fault touches).
    pub range: [f64; 2],
    /// The body it moves.
    pub body: usize,
}

impl FixtureJoint {
    /// The joint by name, `None` for the robot's own joints and for joints that are neither
    /// slides nor hinges.
    pub fn resolve(sim: &Sim, name: &str, robot: &RobotMeta) -> Result<Option<FixtureJoint>> {
        Ok(Self::by_id(sim, sim.id(mjtObj::mjOBJ_JOINT, name)?, robot))
    }

    fn by_id(sim: &Sim, jnt: usize, robot: &RobotMeta) -> Option<FixtureJoint> {
        let m = sim.m();
        let name = sim.name(mjtObj::mjOBJ_JOINT, jnt).unwrap_or_default();
        if robot
            .arm_joints
            .iter()
            .chain(&robot.gripper_joints)
            .any(|j| *j == name)
        {
            return None;
        }
        let kind = ma::jnt_type(m)[jnt];
        (kind == SLIDE || kind == HINGE).then(|| FixtureJoint {
            jnt,
            qadr: ma::jnt_qposadr(m)[jnt] as usize,
            slide: kind == SLIDE,
            range: [ma::jnt_bounds(m)[2 * jnt], ma::jnt_bounds(m)[2 * jnt + 1]],
            body: ma::jnt_bodyid(m)[jnt] as usize,
        })
    }

    /// The fixture joint that carries `body` (the body itself or its nearest ancestor with one).
    pub fn carrying(sim: &Sim, mut body: usize, robot: &RobotMeta) -> Option<FixtureJoint> {
        let (jb, parents) = (ma::jnt_bodyid(sim.m()), ma::body_parentid(sim.m()));
        while body != 0 {
            if let Some(j) = (0..jb.len()).find(|&j| jb[j] as usize == body) {
                return Self::by_id(sim, j, robot);
            }
            body = parents[body] as usize;
        }
        None
    }

    pub fn q(&self, sim: &Sim) -> f64 {
        sim.qpos()[self.qadr]
    }

    /// The joint axis in the world.
    pub fn axis(&self, sim: &Sim) -> Vector3<f64> {
        Vector3::from_column_slice(&sim.xaxis()[3 * self.jnt..3 * self.jnt + 3])
    }

    /// Where "open" is: the range end farther from the joint's reference position q = 0, the pose
    /// a fixture is authored in, which is closed for LIBERO's cabinets (range [−0.16, 0.01]) and
    /// microwave ([−2.09, 0]).
    pub fn open_end(&self) -> f64 {
        let [lo, hi] = self.range;
        if lo.abs() > hi.abs() { lo } else { hi }
    }

    /// The world direction a slide's body moves in as it opens.
    pub fn open_dir(&self, sim: &Sim) -> Vector3<f64> {
        self.open_end().signum() * self.axis(sim)
    }
}

/// Which side of a threshold the joint must end on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Want {
    Below(f64),
    Above(f64),
}

impl Want {
    /// From an exported rule (`lt`, `gt`, `ge`).
    pub fn of_rule(atom: &ArticulationAtom) -> Want {
        match atom.rule.op.as_str() {
            "lt" | "le" => Want::Below(atom.rule.value),
            _ => Want::Above(atom.rule.value),
        }
    }

    pub fn holds(self, q: f64) -> bool {
        match self {
            Want::Below(v) => q < v,
            Want::Above(v) => q > v,
        }
    }

    /// Where to drive the joint: past the threshold by [`MARGIN`], inside the range.
    fn goal(self, range: [f64; 2]) -> f64 {
        match self {
            Want::Below(v) => (v - MARGIN).max(range[0] + 0.002),
            Want::Above(v) => (v + MARGIN).min(range[1] - 0.002),
        }
    }

    /// +1 when the joint must increase.
    fn sign(self) -> f64 {
        match self {
            Want::Below(_) => -1.0,
            Want::Above(_) => 1.0,
        }
    }
}

/// Open a drawer (grasp its handle, pull along the slide) or close it (push the handle in with
/// the fingertips).
pub(crate) struct Drawer {
    /// The goal atom this serves, or `None` for an implicit precondition of another atom.
    atom: Option<usize>,
    joint: FixtureJoint,
    want: Want,
    /// The drawer's moving collision geoms and its handle bar among them.
    moving: Entity,
    handle: usize,
    pub at: Progress,
    /// Grasp point and hand orientation, fixed at the approach.
    grasp: Option<(Vector3<f64>, Matrix3<f64>)>,
}

impl Drawer {
    /// A drawer skill for a slide joint, or `None` when the joint is not a slide or its body has
    /// no collision geoms to grasp.
    pub fn new(sim: &Sim, atom: Option<usize>, joint: FixtureJoint, want: Want) -> Option<Drawer> {
        if !joint.slide {
            return None;
        }
        let moving = Scene::body_entity(sim, joint.body, f64::INFINITY);
        // The handle: the moving geom farthest out.
        let d = joint.open_dir(sim);
        let handle = *moving.geoms.iter().max_by(|&&a, &&b| {
            let c = |g| Scene::geom_center(sim, g).dot(&d);
            c(a).total_cmp(&c(b))
        })?;
        Some(Drawer {
            atom,
            joint,
            want,
            moving,
            handle,
            at: Progress::new(),
            grasp: None,
        })
    }

    fn holds(&self, sim: &Sim) -> bool {
        self.want.holds(self.joint.q(sim))
    }

    /// Done: the joint is past its threshold and the hand has let go and backed off.
    pub fn finished(&self, sim: &Sim, atoms: &[bool]) -> bool {
        let holds = self.atom.map_or_else(|| self.holds(sim), |a| atoms[a]);
        holds && self.at.at_rest()
    }

    /// The hand pointing into the drawer (against `d`, pitched down by [`PITCH`]) with the finger
    /// axis in the vertical plane through `d`, its sign the one nearer the hand's current pose.
    fn hand_rot(d: Vector3<f64>, now: &Matrix3<f64>) -> Matrix3<f64> {
        let h = Vector3::new(d.x, d.y, 0.0).normalize();
        let point = (-h * PITCH.cos() - Vector3::z() * PITCH.sin()).normalize();
        let up = (Vector3::z() - point * point.z).normalize();
        Self::pose(point, up, now)
    }

    /// The hand pointing along `point` with its finger axis along `finger` or against it,
    /// whichever is nearer `now` (no half turn of the wrist).
    fn pose(point: Vector3<f64>, finger: Vector3<f64>, now: &Matrix3<f64>) -> Matrix3<f64> {
        [finger, -finger]
            .into_iter()
            .map(|f| Matrix3::from_columns(&[f, point.cross(&f), point]))
            .min_by(|a, b| {
                rotation_between(now, a)
                    .norm()
                    .total_cmp(&rotation_between(now, b).norm())
            })
            .expect("BUG: two candidates")
    }

    /// Whether the skill closes the drawer (moves it against its opening direction).
    fn closes(&self, sim: &Sim) -> bool {
        (self.want.sign() * self.joint.axis(sim)).dot(&self.joint.open_dir(sim)) < 0.0
    }

    pub fn plan(&mut self, scene: &Scene, sim: &Sim, eff: &Effector) -> Vec<Segment> {
        if self.closes(sim) {
            return self.plan_push(sim, eff);
        }
        let held = scene.held(sim, &self.moving);
        let q = self.joint.q(sim);
        match self.at.stage {
            // Not on the bar yet (the arm lags the model): keep sliding before the pads close.
            Stage::Close
                if self.at.count < CLOSE_STEPS / 2
                    && self
                        .grasp
                        .is_some_and(|(g, _)| (eff.pos - g).norm() > ON_BAR) =>
            {
                self.at.reapproach()
            }
            Stage::Transport if self.holds(sim) => self.at.release(eff.pos),
            Stage::Transport if !held => self.at.retry(),
            Stage::Check => self.at.judge(self.holds(sim)),
            _ => {}
        }
        if self.at.over() {
            return Vec::new();
        }
        let d = self.joint.open_dir(sim);
        if self.at.stage == Stage::Approach || self.grasp.is_none() {
            let g = Scene::geom_center(sim, self.handle);
            self.grasp = Some((g, Self::hand_rot(d, &eff.rot)));
        }
        let (g, rot) = self.grasp.expect("BUG: set above");
        tracing::debug!(stage = ?self.at.stage, count = self.at.count, attempts = self.at.attempts, held, q,
            eef = ?eff.pos.as_slice(), grasp = ?g.as_slice(), "scripted drawer plan");
        let pull = (self.want.goal(self.joint.range) - q).abs();
        let mut out = Vec::new();
        let mut release = self.at.release_at.unwrap_or(eff.pos);
        // No settling: nothing was put down.
        for stage in stages_from(self.at.stage, &GRASP_STAGES[..5]) {
            match stage {
                Stage::Approach => {
                    let pre = g + d * PRE_GRASP;
                    // In the corridor in front of the bar: the fingers clear it vertically
                    // (pads ±2 cm around a 1.6 cm bar) and land on its 8.9 cm length; the slide
                    // onto the bar corrects the rest.
                    let along = (eff.pos - g).dot(&d);
                    let off = eff.pos - g - d * along;
                    let lined_up = (-0.01..PRE_GRASP + 0.01).contains(&along)
                        && off.z.abs() < 0.008
                        && off.xy().norm() < 0.025
                        && rotation_between(&eff.rot, &rot).norm() < 0.1;
                    if !lined_up {
                        out.push(seg(
                            Stage::Approach,
                            pre,
                            rot,
                            PINCH_OPENING,
                            1.0,
                            reached(0.008, 0.08, 0.1),
                        ));
                    }
                    out.push(seg(
                        Stage::Approach,
                        g,
                        rot,
                        PINCH_OPENING,
                        0.6,
                        reached(0.005, 0.05, 0.03),
                    ));
                }
                Stage::Close => out.push(seg(
                    Stage::Close,
                    g,
                    rot,
                    1.0,
                    0.3,
                    Done::Steps(CLOSE_STEPS),
                )),
                Stage::Transport => {
                    let from = if self.at.stage == Stage::Transport {
                        eff.pos
                    } else {
                        g
                    };
                    release = from + d * pull;
                    self.at.release_at = Some(release);
                    out.push(seg(
                        Stage::Transport,
                        release,
                        rot,
                        1.0,
                        PULL_SPEED,
                        reached(0.008, 0.1, 0.05),
                    ));
                }
                Stage::Release => out.push(seg(
                    Stage::Release,
                    release,
                    rot,
                    PINCH_OPENING,
                    0.3,
                    Done::Steps(RELEASE_STEPS),
                )),
                Stage::Retreat => out.push(seg(
                    Stage::Retreat,
                    release + d * BACK_OFF + Vector3::new(0.0, 0.0, 0.04),
                    rot,
                    PINCH_OPENING,
                    0.6,
                    reached(0.02, 0.3, 1.0),
                )),
                _ => unreachable!("BUG: only the stages listed above"),
            }
        }
        out
    }
}

impl Drawer {
    /// The hand pointing down and tilted by [`PUSH_TILT`] toward `motion` (fingertips first), the
    /// finger axis horizontal across it (along the bar), its sign the one nearer `now`.
    fn push_rot(motion: Vector3<f64>, now: &Matrix3<f64>) -> Matrix3<f64> {
        let m = Vector3::new(motion.x, motion.y, 0.0).normalize();
        let point = (m * PUSH_TILT.sin() - Vector3::z() * PUSH_TILT.cos()).normalize();
        let across = Vector3::z().cross(&m).normalize();
        Self::pose(point, across, now)
    }

    /// Close the drawer: the closed fingertips against the front of the handle, pushed in along
    /// the slide to the threshold and a little past it, re-planned from the measured q every
    /// chunk. Nothing is grasped, so a hand that slipped off simply lines up again.
    ///
    /// Pushing with the hand pointing straight down does not reach the end: its palm leads the
    /// fingers by 2 cm and meets the drawer above before the pushed one is shut. Tilted, the
    /// fingertips lead.
    fn plan_push(&mut self, sim: &Sim, eff: &Effector) -> Vec<Segment> {
        let q = self.joint.q(sim);
        let out = self.joint.open_dir(sim);
        let motion = -out;
        let bar = Scene::geom_box(sim, self.handle);
        let depth = ((bar.hi - bar.lo) / 2.0).dot(&out.abs());
        let contact = (bar.lo + bar.hi) / 2.0 + out * (depth + PUSH_LEAD);
        let along = (eff.pos - contact).dot(&out);
        let off = eff.pos - contact - out * along;
        let lined_up = (-0.01..PUSH_START + 0.01).contains(&along) && off.norm() < 0.012;
        match self.at.stage {
            Stage::Transport if self.holds(sim) => self.at.advance(Stage::Retreat, 0),
            // Slipped off the handle (or pushed past it): line up again.
            Stage::Transport if !lined_up && along > -0.01 => self.at.reapproach(),
            Stage::Check => self.at.judge(self.holds(sim)),
            _ => {}
        }
        if self.at.over() {
            return Vec::new();
        }
        let rot = match self.grasp {
            Some((_, r)) if self.at.stage != Stage::Approach => r,
            _ => Self::push_rot(motion, &eff.rot),
        };
        self.grasp = Some((contact, rot));
        tracing::debug!(stage = ?self.at.stage, count = self.at.count, attempts = self.at.attempts, q,
            eef = ?eff.pos.as_slice(), contact = ?contact.as_slice(), "scripted drawer push");
        let push = (self.want.goal(self.joint.range) - q).abs() + PUSH_PAST;
        let mut out_segs = Vec::new();
        for stage in stages_from(
            self.at.stage,
            &[Stage::Approach, Stage::Transport, Stage::Retreat],
        ) {
            match stage {
                Stage::Approach => {
                    // Over the drawer (just let go of something in it): out in front of it above
                    // its walls first, then down.
                    let pre = contact + out * PUSH_START;
                    let top = Scene::aabb(sim, &self.moving).hi.z + 0.05;
                    if !lined_up && along < 0.0 && eff.pos.z < top {
                        out_segs.push(seg(
                            Stage::Approach,
                            Vector3::new(eff.pos.x, eff.pos.y, top) + out * (PUSH_START - along),
                            rot,
                            1.0,
                            1.0,
                            reached(0.02, 0.3, 10.0),
                        ));
                    }
                    if !lined_up {
                        out_segs.push(seg(
                            Stage::Approach,
                            pre,
                            rot,
                            1.0,
                            1.0,
                            reached(0.008, 0.08, 0.1),
                        ));
                    }
                    out_segs.push(seg(
                        Stage::Approach,
                        contact,
                        rot,
                        1.0,
                        0.5,
                        reached(0.006, 0.06, 0.05),
                    ));
                }
                Stage::Transport => out_segs.push(seg(
                    Stage::Transport,
                    contact + motion * push,
                    rot,
                    1.0,
                    PUSH_SPEED,
                    reached(0.006, 0.1, 0.03),
                )),
                Stage::Retreat => out_segs.push(seg(
                    Stage::Retreat,
                    eff.pos + out * 0.08 + Vector3::new(0.0, 0.0, 0.06),
                    rot,
                    1.0,
                    0.6,
                    reached(0.02, 0.3, 1.0),
                )),
                _ => unreachable!("BUG: only the stages listed above"),
            }
        }
        out_segs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scripted::skill::Skill;
    use crate::scripted::tests::env;

    fn assert_proper_rotation(r: &Matrix3<f64>) {
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_hand_points_into_the_drawer_pitched_down_with_a_proper_rotation() {
        let d = Vector3::new(0.0, 1.0, 0.0);
        for now in [
            Matrix3::identity(),
            Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
        ] {
            let r = Drawer::hand_rot(d, &now);
            assert_proper_rotation(&r);
            let point = r.column(2);
            assert!((point.dot(&-d) - PITCH.cos()).abs() < 1e-12, "{point}");
            assert!((point.z + PITCH.sin()).abs() < 1e-12, "{point}");
            // The fingers close across the bar: the finger axis has no component along it.
            assert!(r.column(0).x.abs() < 1e-12);
        }
    }

    #[test]
    fn the_pushing_hand_leads_with_its_fingertips_and_closes_along_the_handle() {
        let motion = Vector3::new(0.0, 1.0, 0.0);
        for now in [
            Matrix3::identity(),
            Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
        ] {
            let r = Drawer::push_rot(motion, &now);
            assert_proper_rotation(&r);
            let point = r.column(2);
            // Down and forward by the tilt: the fingertips lead the palm into the push.
            assert!(
                (point.dot(&motion) - PUSH_TILT.sin()).abs() < 1e-12,
                "{point}"
            );
            assert!((point.z + PUSH_TILT.cos()).abs() < 1e-12, "{point}");
            // The finger axis is horizontal and across the push (along the handle bar).
            assert!(r.column(0).z.abs() < 1e-12 && r.column(0).dot(&motion).abs() < 1e-12);
        }
    }

    #[test]
    fn thresholds_are_passed_inside_the_range() {
        let (open, close) = (Want::Below(-0.14), Want::Above(0.0));
        assert!((open.goal([-0.16, 0.01]) + 0.15).abs() < 1e-12);
        // A limit closer than the margin: stop just short of it.
        assert!((close.goal([-0.16, 0.005]) - 0.003).abs() < 1e-12);
        assert!(open.holds(-0.141) && !open.holds(-0.139));
        assert!(close.holds(0.001) && !close.holds(0.0));
    }

    #[test]
    fn fixture_joints_resolve_and_the_robots_own_are_refused() {
        let env = env("libero_goal/0");
        let (sim, robot) = (env.sim(), &env.task().meta.robot);
        for j in robot.arm_joints.iter().chain(&robot.gripper_joints) {
            assert!(
                FixtureJoint::resolve(sim, j, robot).unwrap().is_none(),
                "{j}"
            );
        }
        let drawer = FixtureJoint::resolve(sim, "wooden_cabinet_1_middle_level", robot)
            .unwrap()
            .expect("the middle drawer's slide");
        assert!(drawer.slide);
        assert_eq!(drawer.range, [-0.16, 0.01]);
        assert_eq!(drawer.open_end(), -0.16);
        // Opening moves the drawer toward world +y (the cabinet is turned by π).
        assert!((Want::Below(-0.14).sign() * drawer.axis(sim) - Vector3::y()).norm() < 1e-6);
    }

    #[test]
    fn a_drawer_is_closed_after_what_goes_into_it_and_other_goals_keep_their_order() {
        // libero_10/3: `Close(bottom drawer)` first, `In(bowl, bottom drawer)` second.
        let env = env("libero_10/3");
        let goal = &env.task().meta.goal;
        assert!(matches!(goal[0], faultgrid_env::pack::GoalAtom::Close(_)));
        assert_eq!(Skill::order(goal, &env).unwrap(), vec![1, 0]);
        // Two moka pots and a stove that is already on: nothing is closed, nothing moves.
        let env = self::env("libero_10/8");
        let n = env.task().meta.goal.len();
        assert_eq!(
            Skill::order(&env.task().meta.goal, &env).unwrap(),
            (0..n).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_closed_drawer_the_goal_puts_something_in_is_opened_first_and_an_open_one_is_not() {
        let mut env = env("libero_10/3");
        let goal = env.task().meta.goal.clone();
        let into = goal
            .iter()
            .find(|g| matches!(g, faultgrid_env::pack::GoalAtom::InRegion { .. }))
            .expect("In(bowl, bottom drawer)");
        // LIBERO starts this drawer open: nothing to do first.
        if let Some(Skill::Drawer(d)) = Skill::precondition(into, &env).unwrap() {
            panic!(
                "an open drawer needs no opening: {} at {} (want {:?})",
                env.sim()
                    .name(mjtObj::mjOBJ_JOINT, d.joint.jnt)
                    .unwrap_or_default(),
                d.joint.q(env.sim()),
                d.want
            );
        }
        // Closed, it must be opened before the bowl can go in.
        let j = FixtureJoint::resolve(
            env.sim(),
            "white_cabinet_1_bottom_level",
            &env.task().meta.robot,
        )
        .unwrap()
        .unwrap();
        let mut qpos = env.qpos().to_vec();
        qpos[j.qadr] = 0.0;
        let qvel = env.qvel().to_vec();
        env.set_state(&qpos, &qvel).unwrap();
        match Skill::precondition(into, &env).unwrap() {
            Some(Skill::Drawer(d)) => {
                assert_eq!(d.atom, None);
                assert_eq!(d.want, Want::Below(j.range[0] + 0.015));
                assert!(!d.holds(env.sim()));
            }
            _ => panic!("expected an implicit drawer opening"),
        }
    }
}
