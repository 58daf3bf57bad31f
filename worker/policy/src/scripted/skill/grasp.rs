//! Where to grasp an object: candidate grips across a narrow side or on a wall, scored by what
//! the open fingers and the long hand would land on.

use faultgrid_env::sim::{Sim, model_arrays as ma};
use nalgebra::{Matrix3, Vector2, Vector3};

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
/// Where the fingers' outer faces sit at that opening.
const PINCH_REACH: f64 = 0.044;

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
        let mut pinch = false;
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
            pinch = true;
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
            // Not round, with walls of its own (a mug): pinch a wall at its top instead of the
            // box's sides, which lie off the wall on a mug's handle side.
            let walls = if (h1 - h2).abs() < 0.01 {
                Vec::new()
            } else {
                Self::walls(sim, &obj.geoms, top, top - low)
            };
            for (xy, u) in &walls {
                let p = Vector3::new(xy.x, xy.y, top - 0.012);
                let near = (eff.pos.xy() - xy).norm();
                cands.push((p, align_yaw(f0, *u), *u, 0.3 * near, 0.005));
            }
            let dirs = if walls.is_empty() { dirs } else { Vec::new() };
            for (u, half) in dirs {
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
                cands.push((p, align_yaw(f0, u), u, 0.3 * near, 0.005));
            }
        }
        let reach = if pinch { PINCH_REACH } else { FINGER_REACH };
        // Where the hand will be when it lets go (the object carried at the same yaw): it comes
        // down from above, so nothing may hang over its footprint there (the cabinet over a
        // drawer pulled out from under it).
        let release = self.release_height(scene, sim).map(|(target, bottom, min_z)| {
            let obj_pos = Scene::pos(sim, obj).xy();
            (target - obj_pos, bottom - low, min_z)
        });
        let release_blocked = |p: &Vector3<f64>, u: &Vector2<f64>| -> bool {
            release.is_some_and(|(shift, lift, min_z)| {
                let g = p.xy() + shift;
                let z = (p.z + lift).max(min_z);
                scene
                    .overhang(
                        sim,
                        (g - u * HAND_REACH, g + u * HAND_REACH),
                        HAND_HALF_WIDTH,
                        z,
                        &[&self.object],
                    )
                    .is_some()
            })
        };
        let blocked = |p: &Vector3<f64>, u: &Vector2<f64>| -> bool {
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
        cands
            .into_iter()
            .map(|(p, yaw, u, cost, tol)| {
                let b = blocked(&p, &u);
                let r = release_blocked(&p, &u);
                let score = cost
                    + 0.2 * yaw.abs()
                    + if b { 10.0 } else { 0.0 }
                    + if r { 5.0 } else { 0.0 };
                tracing::trace!(p = ?p.as_slice(), yaw, blocked = b, release_blocked = r, score, "grasp candidate");
                (p, yaw, score, tol)
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(point, yaw, _, tol)| Grasp {
                point,
                yaw,
                opening: if pinch { PINCH_OPENING } else { -1.0 },
                above: top + 0.015,
                tol,
            })
            .expect("BUG: an object has two horizontal axes, so there are candidates")
    }
}

impl PickPlace {
    /// The object's walls that reach its top: thin (at most [`MAX_WALL`] thick), as tall as most
    /// of the object (so not a handle's bars), their top within 2 cm of the object's. Each as the
    /// wall's centre (horizontal) and its thin axis, which the fingers close along.
    fn walls(sim: &Sim, geoms: &[usize], top: f64, height: f64) -> Vec<(Vector2<f64>, Vector2<f64>)> {
        geoms
            .iter()
            .filter_map(|&g| {
                let aabb = &ma::geom_aabb(sim.m())[6 * g..6 * g + 6];
                let r = Matrix3::from_row_slice(&sim.geom_xmat()[9 * g..9 * g + 9]);
                let h = Vector3::from_column_slice(&aabb[3..]);
                let c = Vector3::from_column_slice(&sim.geom_xpos()[3 * g..3 * g + 3])
                    + r * Vector3::from_column_slice(&aabb[..3]);
                let up = (0..3)
                    .max_by(|&a, &b| r.column(a).z.abs().total_cmp(&r.column(b).z.abs()))
                    .expect("BUG: three axes");
                let (a, b) = match up {
                    0 => (1, 2),
                    1 => (0, 2),
                    _ => (0, 1),
                };
                let (thin, wide) = if h[a] <= h[b] { (a, b) } else { (b, a) };
                let ext_z = (r.abs() * h).z;
                let u = r.column(thin).xy();
                (h[thin] <= MAX_WALL / 2.0
                    && h[wide] >= h[thin]
                    && 2.0 * ext_z >= 0.6 * height
                    && c.z + ext_z >= top - 0.02
                    && u.norm() > 0.5)
                    .then(|| (c.xy(), u.normalize()))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
