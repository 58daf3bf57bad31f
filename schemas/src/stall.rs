//! Stalled episodes: [`StallRule`], when an episode has made no progress for long enough that it
//! may end early as a task failure (issue 17), and [`STALL_PROBES`], the rules every episode
//! measures (without acting on them) so that a rule can be validated on full-length runs before
//! anyone turns it on.
//!
//! A rule `w{W}-r{R}mm` holds at control step `t ≥ W` when, over steps `t − W ..= t`, the grip
//! site stayed within `R` mm of where it was at `t − W`, the hand turned less than
//! [`STALL_ANGLE_RAD`], the fingers' opening changed less than [`STALL_FINGER_M`], and no goal
//! atom changed value. The string form is part of what a result row records, so it round-trips.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;

/// The hand may turn less than this over a stalled window (radians, about 2.9°).
pub const STALL_ANGLE_RAD: f64 = 0.05;

/// The fingers' opening (the sum of both finger joints) may change less than this (m).
pub const STALL_FINGER_M: f64 = 0.001;

/// The longest window a rule may name: longer than most LIBERO step budgets would make the rule
/// meaningless.
pub const MAX_STALL_WINDOW: u32 = 200;

/// The rules every episode measures: windows 20..100 steps, radii 5, 10 and 20 mm.
pub const STALL_PROBES: [StallRule; 15] = {
    let mut out = [StallRule {
        window: 0,
        radius_mm: 0,
    }; 15];
    let windows = [20, 40, 60, 80, 100];
    let radii = [5, 10, 20];
    let mut i = 0;
    while i < 15 {
        out[i] = StallRule {
            window: windows[i / 3],
            radius_mm: radii[i % 3],
        };
        i += 1;
    }
    out
};

/// [`StallRule`]'s string form as a JSON Schema pattern: window 1..=200, radius 1..=1000 mm.
pub const STALL_RULE_PATTERN: &str =
    "^w([1-9]|[1-9][0-9]|1[0-9][0-9]|200)-r([1-9]|[1-9][0-9]|[1-9][0-9][0-9]|1000)mm$";

/// When an episode counts as stalled (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StallRule {
    /// Control steps without progress, 1..=[`MAX_STALL_WINDOW`].
    pub window: u32,
    /// How far the grip site may wander meanwhile, millimetres (1..=1000).
    pub radius_mm: u32,
}

impl StallRule {
    /// The grip-site radius in metres.
    pub fn radius_m(&self) -> f64 {
        f64::from(self.radius_mm) / 1000.0
    }
}

/// A malformed [`StallRule`] string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("stall rule {given:?}: {reason} (expected w<steps>-r<mm>mm, e.g. w60-r10mm)")]
pub struct StallRuleError {
    given: String,
    reason: &'static str,
}

impl FromStr for StallRule {
    type Err = StallRuleError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason| StallRuleError {
            given: s.to_owned(),
            reason,
        };
        let (w, r) = s
            .strip_prefix('w')
            .and_then(|rest| rest.split_once("-r"))
            .ok_or_else(|| err("not of the form w<steps>-r<mm>mm"))?;
        let r = r
            .strip_suffix("mm")
            .ok_or_else(|| err("the radius ends in mm"))?;
        let canonical =
            |d: &str| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()) && !d.starts_with('0');
        if !canonical(w) || !canonical(r) {
            return Err(err(
                "window and radius are positive integers without leading zeros",
            ));
        }
        let window: u32 = w.parse().map_err(|_| err("window too large"))?;
        let radius_mm: u32 = r.parse().map_err(|_| err("radius too large"))?;
        if window > MAX_STALL_WINDOW {
            return Err(err("window beyond 200 steps"));
        }
        if radius_mm > 1000 {
            return Err(err("radius beyond 1000 mm"));
        }
        Ok(StallRule { window, radius_mm })
    }
}

impl fmt::Display for StallRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "w{}-r{}mm", self.window, self.radius_mm)
    }
}

impl JsonSchema for StallRule {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "StallRule".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "A stall rule, `w<steps>-r<mm>mm` (window 1..=200 control steps, radius 1..=1000 mm).",
            "type": "string",
            "pattern": STALL_RULE_PATTERN,
        })
    }
}

/// The schema of an optional stall rule, inline (no `$ref`): a rule string or `null`.
pub fn optional_rule_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": ["string", "null"],
        "pattern": STALL_RULE_PATTERN,
    })
}

/// The schema of a map keyed by stall rule (`Measurements::stalled_at`), or `null`.
pub fn stalled_at_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": ["object", "null"],
        "propertyNames": { "pattern": STALL_RULE_PATTERN },
        "additionalProperties": { "type": "integer", "format": "uint32", "minimum": 0 },
    })
}

crate::serde_as_string!(StallRule);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_round_trip_and_malformed_ones_say_the_form() {
        for rule in STALL_PROBES {
            assert_eq!(rule.to_string().parse::<StallRule>().unwrap(), rule);
        }
        assert_eq!(STALL_PROBES[0].to_string(), "w20-r5mm");
        assert_eq!(STALL_PROBES[14].to_string(), "w100-r20mm");
        for bad in [
            "w60r10mm",
            "w60-r10",
            "w0-r10mm",
            "w060-r10mm",
            "w201-r10mm",
            "w60-r1001mm",
            "x60-r10mm",
            "w-r10mm",
        ] {
            let e = bad.parse::<StallRule>().unwrap_err().to_string();
            assert!(e.contains("w<steps>-r<mm>mm"), "{bad}: {e}");
        }
    }
}
