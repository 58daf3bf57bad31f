//! Where to grasp an object: candidate grips across a narrow side or on a wall, scored by what
//! the open fingers and the long hand would land on.

use faultgrid_env::sim::Sim;
use nalgebra::{Vector2, Vector3};

use super::super::scene::{Effector, Scene};
use super::{PINCH_OPENING, PickPlace};

/// Widest object (m) the Panda's fingers close around; wider ones are grasped by a wall or rim.
const MAX_GRASP_WIDTH: f64 = 0.07;
/// The outer faces of fully open fingers are about this far from the grip site along the finger
/// axis (the finger bodies are 2.4 cm thicker than their pads).
const FINGER_REACH: f64 = 0.064;
/// The hand's ends along the finger axis, from the grip site (m).
const HAND_REACH: f64 = 0.105;
/// The hand's half width across the finger axis (m).
const HAND_HALF_WIDTH: f64 = 0.03;
/// The hand's underside above the grip site (m).
const HAND_CLEARANCE: f64 = 0.03;
/// The top of the hand's palm above the grip site (m); the wrist above it is narrower.
const PALM_TOP: f64 = 0.123;
/// The deepest a wall is pinched below its top (m): the pads are 1.6 cm tall.
const MAX_PINCH_DEPTH: f64 = 0.03;
/// The thickest wall pinched as a wall (m).
const MAX_WALL: f64 = 0.012;
/// The thickest bar closed around (m), and what holding one costs against a wall (a handle
/// holds the object off centre).
const MAX_BAR: f64 = 0.04;
const BAR_COST: f64 = 0.5;
/// Where the fingers' outer faces sit at that opening.
const PINCH_REACH: f64 = 0.044;

/// What a grasp within [`SLIPPED_RADIUS`] of one that let go of the object costs: more than any
/// unblocked grasp's cost, less than a blocked one's.
const SLIPPED_COST: f64 = 1.0;
const SLIPPED_RADIUS: f64 = 0.015;

/// What pinching a wall on the +f0 side costs over the -f0 side (0.01: 3.3 cm of nearness).
const SIDE_COST: f64 = 0.01;

/// A grasp candidate: point, yaw, finger axis, cost, centring tolerance.
type Candidate = (Vector3<f64>, f64, Vector2<f64>, f64, f64);

/// A grasp: where the grip site goes, turned how, with the fingers open how far.
#[derive(Debug, Clone, Copy)]
pub(super) struct Grasp {
    pub point: Vector3<f64>,
    pub yaw: f64,
    /// Gripper state while approaching (−1 fully open).
    pub opening: f64,
    /// A height just above the object's top: the last stop before the final descent.
    pub above: f64,
    /// How well the fingers must be centred before going down (the room either side).
    pub tol: f64,
}

/// The yaw that turns the home finger axis `f0` parallel to `u` (either sign), in (−π/2, π/2].
fn align_yaw(f0: Vector2<f64>, u: Vector2<f64>) -> f64 {
    let mut d = u.y.atan2(u.x) - f0.y.atan2(f0.x);
    while d > std::f64::consts::FRAC_PI_2 {
        d -= std::f64::consts::PI;
    }
    while d <= -std::f64::consts::FRAC_PI_2 {
        d += std::f64::consts::PI;
    }
    d
}

impl PickPlace {
    /// Grasp point and yaw from the object's box: straddle it across a side narrow enough for
    /// the fingers, or, for wide objects (bowls, plates), pinch the wall on one side. Candidates
    /// whose open fingers would land on something are avoided; then the least yaw wins.
    pub(super) fn choose_grasp(&self, scene: &Scene, sim: &Sim, eff: &Effector) -> Grasp {
        let obj = self.entity(scene);
        let ob = Scene::oriented_box(sim, obj);
        let aabb = Scene::aabb(sim, obj);
        let up = (0..3)
            .max_by(|&a, &b| {
                ob.axes
                    .column(a)
                    .z
                    .abs()
                    .total_cmp(&ob.axes.column(b).z.abs())
            })
            .expect("BUG: three axes");
        let f0 = scene.home_rot.column(0).xy().normalize();
        let (top, low) = (aabb.hi.z, aabb.lo.z);
        let mut cands: Vec<Candidate> = Vec::new();
        // The gripper state each pinch-stage candidate approaches with (by index).
        let mut opening: Vec<f64> = Vec::new();
        let horizontal: Vec<(Vector2<f64>, f64)> = (0..3)
            .filter(|&k| k != up)
            .map(|k| {
                let d = ob.axes.column(k).xy();
                let n = d.norm().max(1e-9);
                (d / n, ob.half[k] * n.max(0.0))
            })
            .collect();
        // Across each horizontal side, and turned up to 30° off it where the object still fits
        // between the fingers (lets the hand's long ends miss a neighbour).
        // Also off centre along the other side (a long box held near one end keeps the hand
        // clear of a neighbour).
        for (k, &(u, half)) in horizontal.iter().enumerate() {
            let (v, other) = horizontal[1 - k];
            let slide = (other - 0.015).max(0.0);
            for (shift, tilt) in [-1.0f64, -0.5, 0.0, 0.5, 1.0].into_iter().flat_map(|s| {
                [0.0f64, 0.17, -0.17, 0.35, -0.35, 0.52, -0.52]
                    .into_iter()
                    .map(move |t| (s * slide, t))
            }) {
                let width = 2.0 * (half * tilt.cos().abs() + other * tilt.sin().abs());
                if width > MAX_GRASP_WIDTH {
                    continue;
                }
                let d = nalgebra::Rotation2::new(tilt) * u;
                let z = (top - 0.025).max(low + 0.012).min(top - 0.004);
                let c = ob.center.xy() + v * shift;
                let p = Vector3::new(c.x, c.y, z);
                let room = 0.5 * (MAX_GRASP_WIDTH + 0.002 - width);
                if room < 0.005 && tilt != 0.0 {
                    continue;
                }
                let tol = (0.6 * room).clamp(0.003, 0.01);
                let cost = 0.3 * tilt.abs() + 3.0 * shift.abs();
                cands.push((p, align_yaw(f0, d), d, cost, tol));
            }
        }
        if cands.is_empty() {
            let (h1, h2) = (horizontal[0].1, horizontal[1].1);
            // Round (bowls, plates): any direction, at the inscribed radius. Otherwise the sides.
            let dirs: Vec<(Vector2<f64>, f64)> = if (h1 - h2).abs() < 0.01 {
                (0..16)
                    .map(|k| {
                        let a = f0.y.atan2(f0.x) + k as f64 * std::f64::consts::PI / 8.0;
                        (Vector2::new(a.cos(), a.sin()), h1.min(h2))
                    })
                    .collect()
            } else {
                horizontal
                    .iter()
                    .flat_map(|&(u, h)| [(u, h), (-u, h)])
                    .collect()
            };
            // Not round, with parts of its own (a mug's walls, a moka pot's handle): pinch a
            // wall at its top, or close around a bar, instead of the box's sides, which lie off
            // the walls on a mug's handle side. A part whose fingers would meet the object's own
            // other geoms (a moka pot's wall, lined inside by its core) is avoided.
            let parts = if (h1 - h2).abs() < 0.01 {
                Vec::new()
            } else {
                Self::parts(sim, &obj.geoms, top, top - low)
            };
            for part in &parts {
                let p = Vector3::new(part.center.x, part.center.y, part.top - 0.012);
                let near = (eff.pos.xy() - part.center).norm();
                let reach = if part.bar { FINGER_REACH } else { PINCH_REACH };
                let own = Self::own_blocked(sim, &obj.geoms, part, p, reach);
                let cost = 0.3 * near
                    + if part.bar { BAR_COST } else { 0.0 }
                    + if own { 10.0 } else { 0.0 };
                cands.push((p, align_yaw(f0, part.across), part.across, cost, 0.005));
                opening.push(if part.bar { -1.0 } else { PINCH_OPENING });
            }
            let walls = &parts;
            let dirs = if walls.is_empty() { dirs } else { Vec::new() };
            for (u, half) in dirs {
                opening.push(PINCH_OPENING);
                let xy = ob.center.xy() + u * (half - 0.006);
                let mut p = Vector3::new(xy.x, xy.y, top - 0.012);
                // Something hanging over the hand (a drawer pulled out above a bowl): pinch the
                // wall lower so the top of the palm passes under it.
                let footprint = (xy - u * HAND_REACH, xy + u * HAND_REACH);
                if let Some(under) =
                    scene.overhang(sim, footprint, HAND_HALF_WIDTH, p.z, &[&self.object])
                {
                    p.z = p.z.min(under - PALM_TOP - 0.004).max(top - MAX_PINCH_DEPTH);
                }
                let near = (eff.pos.xy() - xy).norm();
                // Both ends of the finger axis need no turn; without a preference the nearer
                // wins and flips with the object's position between init states, and a policy
                // cloned from this expert averages the two (libero_spatial/2). Prefer the wall on
                // the -f0 side unless the other is [`SIDE_COST`] / 0.3 nearer.
                let side = SIDE_COST * u.dot(&f0);
                cands.push((p, align_yaw(f0, u), u, 0.3 * near + side, 0.005));
            }
        }
        let blocked = |p: &Vector3<f64>, u: &Vector2<f64>, reach: f64| -> bool {
            [1.0, -1.0].iter().any(|s| {
                let (inner, outer) = (p.xy() + u * (*s * 0.02), p.xy() + u * (*s * reach));
                let fingers = scene
                    .clearance(sim, inner, outer, 0.01, &[&self.object])
                    .is_some_and(|t| t > p.z - 0.012);
                // The hand is long along the finger axis and starts a few cm above the pads.
                let (h0, h1) = (p.xy() + u * (*s * reach), p.xy() + u * (*s * HAND_REACH));
                let hand = scene
                    .clearance_below(
                        sim,
                        h0,
                        h1,
                        HAND_HALF_WIDTH,
                        &[&self.object],
                        p.z + PALM_TOP,
                    )
                    .is_some_and(|t| t > p.z + HAND_CLEARANCE);
                fingers || hand
            })
        };
        let straddles = cands.len() - opening.len();
        cands
            .into_iter()
            .enumerate()
            .map(|(i, (p, yaw, u, cost, tol))| {
                let open = if i < straddles {
                    -1.0
                } else {
                    opening[i - straddles]
                };
                let reach = if open < 0.0 {
                    FINGER_REACH
                } else {
                    PINCH_REACH
                };
                let b = blocked(&p, &u, reach);
                let slipped = self
                    .slipped
                    .iter()
                    .any(|&s| (p.xy() - ob.center.xy() - s).norm() < SLIPPED_RADIUS);
                let score = cost
                    + 0.2 * yaw.abs()
                    + if b { 10.0 } else { 0.0 }
                    + if slipped { SLIPPED_COST } else { 0.0 };
                tracing::trace!(p = ?p.as_slice(), yaw, blocked = b, score, "grasp candidate");
                (p, yaw, score, tol, open)
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(point, yaw, _, tol, opening)| Grasp {
                point,
                yaw,
                opening,
                above: top + 0.015,
                tol,
            })
            .expect("BUG: an object has two horizontal axes, so there are candidates")
    }
}

/// A part of an object the fingers can hold by itself.
struct Part {
    /// The part's geom.
    geom: usize,
    /// Its centre (horizontal), top and half thickness along `across`.
    center: Vector2<f64>,
    top: f64,
    half: f64,
    /// The horizontal axis the fingers close along.
    across: Vector2<f64>,
    /// A bar (closed around, fingers fully open) rather than a wall (pinched at its top).
    bar: bool,
}

impl PickPlace {
    /// The object's parts: walls (thin, at most [`MAX_WALL`], as tall as most of the object, their
    /// top within 2 cm of the object's) and bars (at most [`MAX_BAR`] thick, the rest: a
    /// handle's).
    fn parts(sim: &Sim, geoms: &[usize], top: f64, height: f64) -> Vec<Part> {
        geoms
            .iter()
            .filter_map(|&g| {
                let (c, r, h, up) = Scene::geom_obb(sim, g);
                let (a, b) = match up {
                    0 => (1, 2),
                    1 => (0, 2),
                    _ => (0, 1),
                };
                let (thin, wide) = if h[a] <= h[b] { (a, b) } else { (b, a) };
                let ext_z = (r.abs() * h).z;
                let u = r.column(thin).xy();
                if u.norm() < 0.5 || h[wide] < h[thin] {
                    return None;
                }
                let wall = h[thin] <= MAX_WALL / 2.0
                    && 2.0 * ext_z >= 0.6 * height
                    && c.z + ext_z >= top - 0.02;
                let bar = !wall && h[thin] <= MAX_BAR / 2.0 && ext_z >= 0.01;
                (wall || bar).then(|| Part {
                    geom: g,
                    center: c.xy(),
                    top: c.z + ext_z,
                    half: h[thin],
                    across: u.normalize(),
                    bar,
                })
            })
            .collect()
    }

    /// Whether the fingers holding `part` at `p` (outer faces `reach` out along its axis) or the
    /// palm above them would meet another geom of the same object.
    fn own_blocked(sim: &Sim, geoms: &[usize], part: &Part, p: Vector3<f64>, reach: f64) -> bool {
        let u = part.across;
        let samples = |a: Vector2<f64>, b: Vector2<f64>| {
            (0..=8).map(move |i| a + (b - a) * (f64::from(i) / 8.0))
        };
        geoms.iter().filter(|&&g| g != part.geom).any(|&g| {
            [1.0, -1.0].iter().any(|s| {
                let fingers = samples(
                    p.xy() + u * (*s * (part.half + 0.004)),
                    p.xy() + u * (*s * reach),
                )
                .filter_map(|x| Scene::geom_top_at(sim, g, x, 0.003))
                .any(|t| t > p.z - 0.02);
                let palm = samples(p.xy(), p.xy() + u * (*s * HAND_REACH))
                    .filter_map(|x| Scene::geom_top_at(sim, g, x, HAND_HALF_WIDTH))
                    .any(|t| t > p.z + HAND_CLEARANCE);
                fingers || palm
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scripted::skill::Skill;
    use crate::scripted::tests::env;

    /// libero_goal/5's plate, pinched at its rim: once a grasp has let go, the next one is at
    /// another place on the rim, and a second slip moves it on again.
    #[test]
    fn a_grasp_that_let_go_is_not_tried_again_at_the_same_place() {
        let env = env("libero_goal/5");
        let scene = Scene::new(env.task(), &env).unwrap();
        let goal = env.task().meta.goal[0].clone();
        let Skill::PickPlace(mut skill) = Skill::for_atom(0, &goal, &scene, &env).unwrap() else {
            panic!("the plate is picked and placed");
        };
        let sim = env.sim();
        let nv = sim.m().nv as usize;
        let (mut jacp, mut jacr) = (vec![0.0; 3 * nv], vec![0.0; 3 * nv]);
        let eff = scene.effector(sim, &mut jacp, &mut jacr);
        let centre = Scene::oriented_box(sim, scene.entity(&skill.object).unwrap())
            .center
            .xy();
        let first = skill.choose_grasp(&scene, sim, &eff);
        // Deterministic: asked again, the same grasp.
        assert_eq!(skill.choose_grasp(&scene, sim, &eff).point, first.point);
        skill.slipped.push(first.point.xy() - centre);
        let second = skill.choose_grasp(&scene, sim, &eff);
        let moved = (second.point.xy() - first.point.xy()).norm();
        assert!(
            moved >= SLIPPED_RADIUS,
            "the same place again: {moved} m away"
        );
        // Still a rim pinch of this plate, not a blocked candidate.
        assert!(
            ((second.point.xy() - centre).norm() - (first.point.xy() - centre).norm()).abs()
                < 0.005
        );
        skill.slipped.push(second.point.xy() - centre);
        let third = skill.choose_grasp(&scene, sim, &eff);
        for earlier in [first.point, second.point] {
            assert!((third.point.xy() - earlier.xy()).norm() >= SLIPPED_RADIUS);
        }
    }

    #[test]
    fn align_yaw_takes_the_shorter_turn_either_sign() {
        let f0 = Vector2::new(0.0, 1.0);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(align_yaw(f0, Vector2::new(0.0, 1.0)), 0.0));
        assert!(close(align_yaw(f0, Vector2::new(0.0, -1.0)), 0.0));
        assert!(close(
            align_yaw(f0, Vector2::new(-1.0, 0.0)).abs(),
            std::f64::consts::FRAC_PI_2
        ));
        let d = align_yaw(f0, Vector2::new(1.0, 1.0).normalize());
        assert!(close(d, -std::f64::consts::FRAC_PI_4), "{d}");
    }
}
