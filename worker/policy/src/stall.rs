//! The stall watch: which [`StallRule`]s hold at each control step of an episode
//! (`faultgrid_schemas::stall` defines them). Every episode measures [`STALL_PROBES`] without
//! acting on them; an episode run with a rule of its own ends when that rule holds.

use std::collections::{BTreeMap, VecDeque};

use faultgrid_schemas::stall::{STALL_ANGLE_RAD, STALL_FINGER_M, StallRule};

/// What the watch compares between steps.
#[derive(Debug, Clone, PartialEq)]
pub struct StallSample {
    /// Grip-site position.
    pub eef: [f64; 3],
    /// Hand orientation, (w, x, y, z).
    pub quat: [f64; 4],
    /// Sum of the two finger joints.
    pub fingers: f64,
    /// Each goal atom's value.
    pub atoms: Vec<bool>,
}

impl StallSample {
    /// Whether `self` (a later sample) is still where `start` was, by `rule`.
    fn still_since(&self, start: &StallSample, rule: &StallRule) -> bool {
        let d2: f64 = (0..3).map(|i| (self.eef[i] - start.eef[i]).powi(2)).sum();
        d2 < rule.radius_m().powi(2)
            && quat_angle(&self.quat, &start.quat) < STALL_ANGLE_RAD
            && (self.fingers - start.fingers).abs() < STALL_FINGER_M
            && self.atoms == start.atoms
    }
}

/// The angle (radians) of the rotation between two unit quaternions.
fn quat_angle(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    2.0 * dot.abs().min(1.0).acos()
}

/// Watches an episode's samples, one per control step, for a set of rules.
#[derive(Debug, Clone)]
pub struct StallWatch {
    rules: Vec<StallRule>,
    /// The last `max window + 1` samples, oldest first.
    recent: VecDeque<StallSample>,
    /// Per rule, the first step it held at.
    first: BTreeMap<StallRule, u32>,
    longest: usize,
}

impl StallWatch {
    /// A watch for `rules`.
    pub fn new(rules: &[StallRule]) -> StallWatch {
        let longest = rules.iter().map(|r| r.window as usize).max().unwrap_or(0);
        StallWatch {
            rules: rules.to_vec(),
            recent: VecDeque::with_capacity(longest + 1),
            first: BTreeMap::new(),
            longest,
        }
    }

    /// Records the sample after control step `step` (0 = the state the policy first sees) and
    /// returns the rules that hold from this step on for the first time.
    pub fn observe(&mut self, step: u32, sample: StallSample) -> Vec<StallRule> {
        if self.recent.len() == self.longest + 1 {
            self.recent.pop_front();
        }
        self.recent.push_back(sample);
        let mut fired = Vec::new();
        for rule in &self.rules {
            if self.first.contains_key(rule) {
                continue;
            }
            let w = rule.window as usize;
            let n = self.recent.len();
            if n < w + 1 {
                continue;
            }
            let start = &self.recent[n - 1 - w];
            if self
                .recent
                .range(n - w..)
                .all(|s| s.still_since(start, rule))
            {
                self.first.insert(*rule, step);
                fired.push(*rule);
            }
        }
        fired
    }

    /// Whether `rule` has held at some step so far.
    pub fn held(&self, rule: &StallRule) -> bool {
        self.first.contains_key(rule)
    }

    /// Per rule that held, the first step it held at.
    pub fn into_first(self) -> BTreeMap<StallRule, u32> {
        self.first
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> StallSample {
        StallSample {
            eef: [x, 0.0, 0.0],
            quat: [1.0, 0.0, 0.0, 0.0],
            fingers: 0.04,
            atoms: vec![false],
        }
    }

    #[test]
    fn a_rule_holds_once_the_arm_stayed_within_its_radius_for_its_window() {
        let rule: StallRule = "w3-r10mm".parse().unwrap();
        let mut watch = StallWatch::new(&[rule]);
        // Moving 2 cm a step for steps 0..=4, then creeping 1 mm a step.
        let path = [0.0, 0.02, 0.04, 0.06, 0.08, 0.081, 0.082, 0.083, 0.084];
        let fired: Vec<u32> = path
            .iter()
            .enumerate()
            .filter_map(|(t, &x)| (!watch.observe(t as u32, at(x)).is_empty()).then_some(t as u32))
            .collect();
        // Step 7 is the first whose last 3 steps (5..=7) stayed within 10 mm of step 4.
        assert_eq!(fired, [7], "fires once, at the first step it holds");
        assert_eq!(watch.into_first()[&rule], 7);
    }

    #[test]
    fn turning_the_hand_moving_the_fingers_or_an_atom_changing_is_progress() {
        let rule: StallRule = "w2-r10mm".parse().unwrap();
        let changes: [fn(&mut StallSample, usize); 3] = [
            |s, t| {
                let a = 0.03 * t as f64;
                s.quat = [(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()];
            },
            |s, t| s.fingers = 0.04 - 0.0006 * t as f64,
            |s, t| s.atoms = vec![t >= 2],
        ];
        for change in changes {
            let mut watch = StallWatch::new(&[rule]);
            let mut fired = false;
            for t in 0..3 {
                let mut s = at(0.0);
                change(&mut s, t);
                fired |= !watch.observe(t as u32, s).is_empty();
            }
            assert!(
                !fired,
                "progress within the window keeps the rule from holding"
            );
        }
        let mut watch = StallWatch::new(&[rule]);
        let fired: Vec<bool> = (0..3)
            .map(|t| !watch.observe(t, at(0.0)).is_empty())
            .collect();
        assert_eq!(
            fired,
            [false, false, true],
            "the same window without progress holds"
        );
    }
}
