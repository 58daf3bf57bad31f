//! Joint faults: what is done to the robot body, as a value and as a string.
//!
//! Grammar (joints are 0-based `j0`..`j6`, as in the study):
//! ```text
//! fault     := body [ "@" start ".." [ end ] ]
//! body      := "none"
//!            | "lock:" joint
//!            | "range:" joint ":" ratio
//!            | "range-stiff:" joint ":" ratio
//!            | "friction:" joint ":" scale { ":" key "=" number }
//! key       := "damping_scale" | "damping_offset" | "frictionloss_offset" | "forcerange_scale"
//! ```
//! A schedule `@A..B` makes the fault active from control step `A` (inclusive) to `B` (exclusive),
//! counted from the first action with the evaluator's wait steps included; `@A..` has no end.

use std::fmt;
use std::str::FromStr;

/// Number of arm joints of the Franka Panda.
pub const ARM_JOINTS: u8 = 7;

/// What happens to the faulted joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// No fault.
    None,
    /// The joint holds its onset position.
    Lock,
    /// The joint's range shrinks to `ratio` of its original span, centred on its onset position
    /// and clipped to the original limits; nothing else changes, so the new limits keep the
    /// model's own limit impedance. This is the study's definition (its appendix).
    Range {
        /// Fraction of the original span left, in (0, 1].
        ratio: f64,
    },
    /// [`FaultKind::Range`] with the limit also made as stiff as MuJoCo allows, so a narrow band
    /// binds instead of springing. This is what `range` meant before issue 15
    /// (`docs/COMPATIBILITY.md`).
    RangeStiff {
        /// Fraction of the original span left, in (0, 1].
        ratio: f64,
    },
    /// Dry friction (and optionally damping and actuator strength) of the joint change.
    Friction {
        /// Multiplier on the joint's `frictionloss`.
        scale: f64,
        /// Multiplier on the joint's damping (default 1).
        damping_scale: f64,
        /// Added to the joint's damping after scaling (default 0).
        damping_offset: f64,
        /// Added to the joint's `frictionloss` after scaling (default 0).
        frictionloss_offset: f64,
        /// Multiplier on the joint actuator's force range (default 1).
        forcerange_scale: f64,
    },
}

impl FaultKind {
    /// The kind's name: `none`, `lock`, `range`, `range-stiff` or `friction`.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::None => "none",
            FaultKind::Lock => "lock",
            FaultKind::Range { .. } => "range",
            FaultKind::RangeStiff { .. } => "range-stiff",
            FaultKind::Friction { .. } => "friction",
        }
    }

    /// A friction fault with only the frictionloss scale changed.
    pub fn friction(scale: f64) -> Self {
        FaultKind::Friction {
            scale,
            damping_scale: 1.0,
            damping_offset: 0.0,
            frictionloss_offset: 0.0,
            forcerange_scale: 1.0,
        }
    }
}

/// When a fault is active, in control steps from the first action (wait steps included).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schedule {
    /// First active step.
    pub start: u32,
    /// First step no longer active; `None` for the rest of the episode.
    pub end: Option<u32>,
}

impl Schedule {
    /// Whether the fault is active during control step `step`.
    pub fn is_active(&self, step: u32) -> bool {
        step >= self.start && self.end.is_none_or(|end| step < end)
    }
}

/// A joint fault: which joint, what, and when.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// What is done to the joint.
    pub kind: FaultKind,
    /// The 0-based arm joint; `None` only for [`FaultKind::None`].
    pub joint: Option<u8>,
    /// When it is active; `None` for the whole episode.
    pub schedule: Option<Schedule>,
}

impl FaultSpec {
    /// The healthy robot.
    pub const NONE: FaultSpec = FaultSpec {
        kind: FaultKind::None,
        joint: None,
        schedule: None,
    };

    /// A fault on `joint` active for the whole episode.
    pub fn new(kind: FaultKind, joint: u8) -> Self {
        FaultSpec {
            kind,
            joint: Some(joint),
            schedule: None,
        }
    }

    /// Whether the fault changes the robot at control step `step`.
    pub fn is_active(&self, step: u32) -> bool {
        !matches!(self.kind, FaultKind::None) && self.schedule.is_none_or(|s| s.is_active(step))
    }

    /// The fault's severity as one number for grouping results: ratio for range, scale for
    /// friction, none for lock and the healthy robot.
    pub fn level(&self) -> Option<f64> {
        match self.kind {
            FaultKind::Range { ratio } | FaultKind::RangeStiff { ratio } => Some(ratio),
            FaultKind::Friction { scale, .. } => Some(scale),
            FaultKind::None | FaultKind::Lock => None,
        }
    }
}

/// Why a fault string was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultSpecError {
    /// The kind is not one of none, lock, range, range-stiff, friction.
    #[error(
        "unknown fault kind `{0}`: expected none, lock:jK, range:jK:RATIO, range-stiff:jK:RATIO or friction:jK:SCALE"
    )]
    UnknownKind(String),
    /// Missing or extra `:`-separated fields.
    #[error("fault `{input}`: {why}")]
    Shape {
        /// The whole input.
        input: String,
        /// What is wrong with it.
        why: String,
    },
    /// The joint is not `j0`..`j6`.
    #[error("bad joint `{0}`: expected j0..j6 (0-based arm joints of the Panda)")]
    Joint(String),
    /// A number failed to parse or is out of its range.
    #[error("bad {field} `{value}`: {why}")]
    Value {
        /// Which number.
        field: &'static str,
        /// What was given.
        value: String,
        /// The rule it breaks.
        why: &'static str,
    },
    /// The schedule is not `@A..B` with A < B.
    #[error("bad schedule `{0}`: expected @START..END (END > START) or @START..")]
    Schedule(String),
}

fn parse_joint(s: &str) -> Result<u8, FaultSpecError> {
    let n = s
        .strip_prefix('j')
        .and_then(|n| n.parse::<u8>().ok())
        .filter(|&n| n < ARM_JOINTS)
        .ok_or_else(|| FaultSpecError::Joint(s.to_owned()))?;
    Ok(n)
}

fn parse_number(
    field: &'static str,
    s: &str,
    valid: fn(f64) -> bool,
    why: &'static str,
) -> Result<f64, FaultSpecError> {
    let v: f64 = s.parse().map_err(|_| FaultSpecError::Value {
        field,
        value: s.to_owned(),
        why: "not a number",
    })?;
    if !v.is_finite() || !valid(v) {
        return Err(FaultSpecError::Value {
            field,
            value: s.to_owned(),
            why,
        });
    }
    Ok(v)
}

fn parse_schedule(s: &str) -> Result<Schedule, FaultSpecError> {
    let bad = || FaultSpecError::Schedule(format!("@{s}"));
    let (a, b) = s.split_once("..").ok_or_else(bad)?;
    let start: u32 = a.parse().map_err(|_| bad())?;
    let end = if b.is_empty() {
        None
    } else {
        Some(b.parse::<u32>().map_err(|_| bad())?)
    };
    if end.is_some_and(|end| end <= start) {
        return Err(bad());
    }
    Ok(Schedule { start, end })
}

impl FromStr for FaultSpec {
    type Err = FaultSpecError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let shape = |why: &str| FaultSpecError::Shape {
            input: input.to_owned(),
            why: why.to_owned(),
        };
        let (body, schedule) = match input.split_once('@') {
            Some((body, sched)) => (body, Some(parse_schedule(sched)?)),
            None => (input, None),
        };
        let mut parts = body.split(':');
        let kind = parts.next().unwrap_or_default();
        let rest: Vec<&str> = parts.collect();
        let spec = match kind {
            "none" => {
                if !rest.is_empty() {
                    return Err(shape("`none` takes no joint or level"));
                }
                if schedule.is_some() {
                    return Err(shape("`none` takes no schedule"));
                }
                FaultSpec::NONE
            }
            "lock" => match rest.as_slice() {
                [j] => FaultSpec::new(FaultKind::Lock, parse_joint(j)?),
                _ => return Err(shape("expected lock:jK")),
            },
            "range" | "range-stiff" => match rest.as_slice() {
                [j, r] => {
                    let ratio = parse_number(
                        "range ratio",
                        r,
                        |v| v > 0.0 && v <= 1.0,
                        "must be in (0, 1]",
                    )?;
                    let kind = if kind == "range" {
                        FaultKind::Range { ratio }
                    } else {
                        FaultKind::RangeStiff { ratio }
                    };
                    FaultSpec::new(kind, parse_joint(j)?)
                }
                _ => return Err(shape(&format!("expected {kind}:jK:RATIO"))),
            },
            "friction" => match rest.as_slice() {
                [j, s, extras @ ..] => {
                    let joint = parse_joint(j)?;
                    let scale = parse_number("friction scale", s, |v| v >= 0.0, "must be >= 0")?;
                    let mut kind = FaultKind::friction(scale);
                    let FaultKind::Friction {
                        damping_scale,
                        damping_offset,
                        frictionloss_offset,
                        forcerange_scale,
                        ..
                    } = &mut kind
                    else {
                        unreachable!("BUG: FaultKind::friction builds a Friction")
                    };
                    for extra in extras {
                        let (key, value) = extra
                            .split_once('=')
                            .ok_or_else(|| shape("friction options are key=value"))?;
                        let non_neg = |v: f64| v >= 0.0;
                        match key {
                            "damping_scale" => {
                                *damping_scale =
                                    parse_number("damping_scale", value, non_neg, "must be >= 0")?
                            }
                            "damping_offset" => {
                                *damping_offset =
                                    parse_number("damping_offset", value, non_neg, "must be >= 0")?
                            }
                            "frictionloss_offset" => {
                                *frictionloss_offset = parse_number(
                                    "frictionloss_offset",
                                    value,
                                    non_neg,
                                    "must be >= 0",
                                )?
                            }
                            "forcerange_scale" => {
                                *forcerange_scale = parse_number(
                                    "forcerange_scale",
                                    value,
                                    |v| v > 0.0,
                                    "must be > 0",
                                )?
                            }
                            _ => {
                                return Err(shape(&format!(
                                    "unknown friction option `{key}`: expected damping_scale, damping_offset, frictionloss_offset or forcerange_scale"
                                )));
                            }
                        }
                    }
                    FaultSpec::new(kind, joint)
                }
                _ => return Err(shape("expected friction:jK:SCALE")),
            },
            other => return Err(FaultSpecError::UnknownKind(other.to_owned())),
        };
        Ok(FaultSpec { schedule, ..spec })
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let j = self.joint.unwrap_or(0);
        match self.kind {
            FaultKind::None => f.write_str("none")?,
            FaultKind::Lock => write!(f, "lock:j{j}")?,
            FaultKind::Range { ratio } => write!(f, "range:j{j}:{ratio}")?,
            FaultKind::RangeStiff { ratio } => write!(f, "range-stiff:j{j}:{ratio}")?,
            FaultKind::Friction {
                scale,
                damping_scale,
                damping_offset,
                frictionloss_offset,
                forcerange_scale,
            } => {
                write!(f, "friction:j{j}:{scale}")?;
                if damping_scale != 1.0 {
                    write!(f, ":damping_scale={damping_scale}")?;
                }
                if damping_offset != 0.0 {
                    write!(f, ":damping_offset={damping_offset}")?;
                }
                if frictionloss_offset != 0.0 {
                    write!(f, ":frictionloss_offset={frictionloss_offset}")?;
                }
                if forcerange_scale != 1.0 {
                    write!(f, ":forcerange_scale={forcerange_scale}")?;
                }
            }
        }
        if let Some(Schedule { start, end }) = self.schedule {
            write!(f, "@{start}..")?;
            if let Some(end) = end {
                write!(f, "{end}")?;
            }
        }
        Ok(())
    }
}

crate::serde_as_string!(FaultSpec);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_strings_round_trip() {
        for s in [
            "none",
            "lock:j0",
            "lock:j6@0..40",
            "range:j3:0.05",
            "range-stiff:j3:0.05@0..40",
            "friction:j1:300",
            "friction:j1:300:damping_scale=2:forcerange_scale=0.5",
            "friction:j2:150@10..",
        ] {
            let f: FaultSpec = s.parse().unwrap_or_else(|e| panic!("{s}: {e}"));
            assert_eq!(f.to_string(), s);
        }
    }

    #[test]
    fn parses_fields() {
        let f: FaultSpec = "range:j3:0.05@5..9".parse().unwrap();
        assert_eq!(f.joint, Some(3));
        assert_eq!(f.kind, FaultKind::Range { ratio: 0.05 });
        assert!(!f.is_active(4));
        assert!(f.is_active(5));
        assert!(f.is_active(8));
        assert!(!f.is_active(9));
        assert!(!FaultSpec::NONE.is_active(0));
    }

    #[test]
    fn rejects_with_reasons() {
        let cases = [
            ("lock:j7", "j0..j6"),
            ("lock", "expected lock:jK"),
            ("lock:1", "bad joint"),
            ("range:j1:0", "(0, 1]"),
            ("range:j1:1.5", "(0, 1]"),
            ("range:j1", "expected range:jK:RATIO"),
            ("range-stiff:j1", "expected range-stiff:jK:RATIO"),
            ("range-stiff:j1:0", "(0, 1]"),
            ("friction:j1:-3", ">= 0"),
            ("friction:j1:abc", "not a number"),
            ("friction:j1:3:foo=1", "unknown friction option"),
            ("friction:j1:3:forcerange_scale=0", "> 0"),
            ("stuck:j1", "unknown fault kind"),
            ("lock:j1@5..5", "bad schedule"),
            ("lock:j1@x..5", "bad schedule"),
            ("none:j1", "takes no joint"),
            ("range:j1:nan", "(0, 1]"),
        ];
        for (s, needle) in cases {
            let e = s.parse::<FaultSpec>().expect_err(s).to_string();
            assert!(e.contains(needle), "{s}: `{e}` lacks `{needle}`");
        }
    }

    #[test]
    fn serde_uses_the_string_form() {
        let f: FaultSpec = serde_json::from_str("\"friction:j4:200\"").unwrap();
        assert_eq!(f, FaultSpec::new(FaultKind::friction(200.0), 4));
        assert_eq!(serde_json::to_string(&f).unwrap(), "\"friction:j4:200\"");
        assert!(serde_json::from_str::<FaultSpec>("\"lock:j9\"").is_err());
    }
}
