//! What runs in a cell besides the env: the backbone (policy) and the calibrator, as typed specs
//! with one string form each (`scripted`, `bc:/ckpt`, `openpi:ws://gpu:8000`; `none`, `cik`,
//! `jparc:/ckpt`, `jparc-teacher`, `jparc-teacher:speed`).
//!
//! Like [`crate::FaultSpec`], each is a closed enum whose `FromStr` and `Display` round-trip, so a
//! spec is parsed once where it enters (a sweep spec, a grant, a command line) and travels typed
//! from there; nothing downstream re-parses a string. The string forms are the ones cell content
//! addresses were made from, so they must never change.

use std::fmt;
use std::str::FromStr;

use crate::fault::FaultKind;

/// A backbone: how a worker builds the policy of a cell.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BackboneSpec {
    /// The built-in privileged-state expert.
    Scripted,
    /// The behaviour-cloned MLP: `bc` (the default checkpoint) or `bc:PATH`.
    Bc {
        /// The checkpoint directory; `None` for the default one.
        checkpoint: Option<String>,
    },
    /// An openpi WebSocket policy server, `openpi:ws://HOST:PORT`.
    Openpi {
        /// `ws://HOST:PORT`.
        url: String,
    },
    /// An OpenVLA-OFT `deploy.py` server, `openvla-oft:http://HOST:PORT`.
    OpenvlaOft {
        /// `http://HOST:PORT`.
        url: String,
    },
}

/// A calibrator: what sits between the backbone and the robot.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CalibratorSpec {
    /// The base policy's actions, untouched.
    None,
    /// Constrained IK with oracle fault identification (lock and range faults).
    Cik,
    /// J-PARC: `jparc` (the default checkpoint) or `jparc:PATH`.
    Jparc {
        /// The checkpoint directory; `None` for the default one.
        checkpoint: Option<String>,
    },
    /// J-PARC's data collection run as a sweep (lock faults only): each episode runs the
    /// backbone's fault-free reference and the teacher's locked rollout and attaches both.
    /// `jparc-teacher` is the study's teacher; `jparc-teacher:RULE` one beyond it.
    JparcTeacher {
        /// How the teacher turns a deviation into a target.
        rule: TeacherRule,
    },
}

/// How the J-PARC teacher turns a deviation from the fault-free reference into a target: the
/// study's rule (Eq. 4, the default) or the options beyond it (issue 15), each a switch.
///
/// String form: `paper`, or the options joined by `,`: `speed`, `window=N` (`speed,window=8`).
/// The study's rule prints as `paper`, and `jparc-teacher` with it prints without a rule, so
/// cells and datasets of the study's teacher keep their spelling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct TeacherRule {
    /// Redirect at the base action's speed, `‖a_base,xyz‖ (x^ref − x) / ‖x^ref − x‖`, instead of
    /// Eq. 4's `α (x^ref − x)`, whose `α` scales the redirect to the reference's step and so
    /// saturates the ±1 clip from anywhere outside the tube.
    pub keep_speed: bool,
    /// A lag-tolerant tube: compare the grip site with the nearest of the reference waypoints
    /// `i+1−window ..= i+1+window` (and redirect toward that one) instead of waypoint `i+1`
    /// alone, so a rollout that runs behind or ahead of the reference on its path is not
    /// "outside". 0: the study's.
    pub window: u32,
}

impl TeacherRule {
    /// The study's teacher.
    pub const PAPER: TeacherRule = TeacherRule {
        keep_speed: false,
        window: 0,
    };

    /// The largest `window`: more waypoints than any suite's step budget (520) has.
    pub const MAX_WINDOW: u32 = 999;

    /// Whether this is the study's rule.
    pub fn is_paper(&self) -> bool {
        *self == Self::PAPER
    }
}

impl fmt::Display for TeacherRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if self.keep_speed {
            parts.push("speed".to_owned());
        }
        if self.window > 0 {
            parts.push(format!("window={}", self.window));
        }
        if parts.is_empty() {
            f.write_str("paper")
        } else {
            f.write_str(&parts.join(","))
        }
    }
}

impl FromStr for TeacherRule {
    type Err = ComponentError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: String| ComponentError::BadTeacherRule {
            rule: s.to_owned(),
            why,
        };
        if s == "paper" {
            return Ok(TeacherRule::PAPER);
        }
        let mut rule = TeacherRule::PAPER;
        for part in s.split(',') {
            match part.split_once('=') {
                None if part == "speed" && !rule.keep_speed => rule.keep_speed = true,
                Some(("window", n)) if rule.window == 0 => {
                    rule.window = n
                        .parse()
                        .ok()
                        .filter(|w| (1..=TeacherRule::MAX_WINDOW).contains(w))
                        .ok_or_else(|| {
                            bad(format!(
                                "window `{n}`: a number of waypoints from 1 to {}",
                                TeacherRule::MAX_WINDOW
                            ))
                        })?;
                }
                _ => {
                    return Err(bad(format!(
                        "`{part}` is not an option (or is given twice)"
                    )));
                }
            }
        }
        Ok(rule)
    }
}

/// A backbone or calibrator string that names nothing, or names it wrongly.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ComponentError {
    /// No backbone of that name.
    #[error("unknown backbone `{name}`: built-in backbones are {known}")]
    UnknownBackbone {
        /// The name asked for.
        name: String,
        /// The forms that exist, comma-separated.
        known: String,
    },
    /// A remote backbone whose url does not fit its protocol.
    #[error(
        "`{spec}`: {kind} needs a {scheme}HOST:PORT url, e.g. `{kind}:{scheme}gpu-host:{port}`"
    )]
    BadUrl {
        /// The whole spelling.
        spec: String,
        /// `openpi` or `openvla-oft`.
        kind: &'static str,
        /// The scheme it needs.
        scheme: &'static str,
        /// The protocol's usual port, for the example.
        port: u16,
    },
    /// A teacher rule that names nothing.
    #[error(
        "teacher rule `{rule}`: {why}; rules are `paper` (the study's) or `speed`, `window=N` \
         and both joined by `,` (e.g. `speed,window=8`)"
    )]
    BadTeacherRule {
        /// The spelling.
        rule: String,
        /// What is wrong with it.
        why: String,
    },
    /// No calibrator of that name.
    #[error("unknown calibrator `{name}`: calibrators are {known}")]
    UnknownCalibrator {
        /// The name asked for.
        name: String,
        /// The forms that exist, comma-separated.
        known: String,
    },
}

impl BackboneSpec {
    /// The built-in backbones' names.
    pub const BUILTIN: [&'static str; 2] = ["scripted", "bc"];
    /// Every form a backbone spec takes.
    pub const FORMS: [&'static str; 5] = [
        "scripted",
        "bc",
        "bc:PATH",
        "openpi:ws://HOST:PORT",
        "openvla-oft:http://HOST:PORT",
    ];

    /// Every [`BackboneSpec::kind`]: what a backbone's identity is named after.
    pub const KINDS: [&'static str; 4] = ["scripted", "bc", "openpi", "openvla-oft"];

    /// `scripted`, `bc`, `openpi` or `openvla-oft`.
    pub fn kind(&self) -> &'static str {
        match self {
            BackboneSpec::Scripted => "scripted",
            BackboneSpec::Bc { .. } => "bc",
            BackboneSpec::Openpi { .. } => "openpi",
            BackboneSpec::OpenvlaOft { .. } => "openvla-oft",
        }
    }

    /// Whether the policy runs on a server the worker reaches over the network.
    pub fn is_remote(&self) -> bool {
        matches!(
            self,
            BackboneSpec::Openpi { .. } | BackboneSpec::OpenvlaOft { .. }
        )
    }
}

impl BackboneSpec {
    /// A remote backbone of `kind` (`openpi` or `openvla-oft`) at `url`, checked: openpi speaks
    /// `ws://HOST:PORT`, OFT `http://HOST:PORT`. `None` for another kind.
    pub fn remote(kind: &str, url: &str) -> Option<Result<BackboneSpec, ComponentError>> {
        let (kind, scheme, port): (&'static str, &'static str, u16) = match kind {
            "openpi" => ("openpi", "ws://", 8000),
            "openvla-oft" => ("openvla-oft", "http://", 8777),
            _ => return None,
        };
        if !url.starts_with(scheme) || url.len() == scheme.len() {
            return Some(Err(ComponentError::BadUrl {
                spec: format!("{kind}:{url}"),
                kind,
                scheme,
                port,
            }));
        }
        let url = url.to_owned();
        Some(Ok(if kind == "openpi" {
            BackboneSpec::Openpi { url }
        } else {
            BackboneSpec::OpenvlaOft { url }
        }))
    }
}

impl FromStr for BackboneSpec {
    type Err = ComponentError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some((kind, url)) = s.split_once(':')
            && let Some(remote) = BackboneSpec::remote(kind, url)
        {
            return remote;
        }
        match s.split_once(':') {
            None if s == "scripted" => Ok(BackboneSpec::Scripted),
            None if s == "bc" => Ok(BackboneSpec::Bc { checkpoint: None }),
            Some(("bc", path)) if !path.is_empty() => Ok(BackboneSpec::Bc {
                checkpoint: Some(path.to_owned()),
            }),
            _ => Err(ComponentError::UnknownBackbone {
                name: s.to_owned(),
                known: Self::FORMS.join(", "),
            }),
        }
    }
}

impl fmt::Display for BackboneSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BackboneSpec::Scripted | BackboneSpec::Bc { checkpoint: None } => {
                f.write_str(self.kind())
            }
            BackboneSpec::Bc {
                checkpoint: Some(p),
            } => write!(f, "bc:{p}"),
            BackboneSpec::Openpi { url } | BackboneSpec::OpenvlaOft { url } => {
                write!(f, "{}:{url}", self.kind())
            }
        }
    }
}

impl CalibratorSpec {
    /// The calibrator kinds a sweep may name (`jparc` also as `jparc:PATH`).
    pub const KINDS: [&'static str; 4] = ["none", "cik", "jparc", "jparc-teacher"];
    /// Every form a calibrator spec takes.
    pub const FORMS: [&'static str; 6] = [
        "none",
        "cik",
        "jparc",
        "jparc:PATH",
        "jparc-teacher",
        "jparc-teacher:RULE",
    ];

    /// `none`, `cik`, `jparc` or `jparc-teacher`: the spelling without its checkpoint.
    pub fn kind(&self) -> &'static str {
        match self {
            CalibratorSpec::None => "none",
            CalibratorSpec::Cik => "cik",
            CalibratorSpec::Jparc { .. } => "jparc",
            CalibratorSpec::JparcTeacher { .. } => "jparc-teacher",
        }
    }

    /// Why this calibrator does not apply to a fault kind, or `None` when it does.
    ///
    /// CIK corrects toward the target pose under an *identified joint constraint* (a locked joint
    /// or a shrunk range); friction is not a constraint it can impose, so those cells are
    /// skipped, as the paper omits CIK from its friction panel. The teacher collects lock
    /// rollouts only.
    pub fn skip_reason(&self, kind: &FaultKind) -> Option<&'static str> {
        match (self, kind) {
            (CalibratorSpec::Cik, FaultKind::Friction { .. }) => Some(
                "cik needs an identified joint constraint (lock or range); friction is not one, so cik does not apply",
            ),
            (CalibratorSpec::JparcTeacher { .. }, FaultKind::Lock) => None,
            (CalibratorSpec::JparcTeacher { .. }, _) => Some(
                "jparc-teacher collects locked-joint rollouts (each episode runs its own fault-free reference)",
            ),
            _ => None,
        }
    }
}

impl FromStr for CalibratorSpec {
    type Err = ComponentError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.split_once(':') {
            None if s == "none" => Ok(CalibratorSpec::None),
            None if s == "cik" => Ok(CalibratorSpec::Cik),
            None if s == "jparc" => Ok(CalibratorSpec::Jparc { checkpoint: None }),
            None if s == "jparc-teacher" => Ok(CalibratorSpec::JparcTeacher {
                rule: TeacherRule::PAPER,
            }),
            Some(("jparc-teacher", rule)) => Ok(CalibratorSpec::JparcTeacher {
                rule: rule.parse()?,
            }),
            Some(("jparc", path)) if !path.trim().is_empty() => Ok(CalibratorSpec::Jparc {
                checkpoint: Some(path.to_owned()),
            }),
            _ => Err(ComponentError::UnknownCalibrator {
                name: s.to_owned(),
                known: Self::FORMS.join(", "),
            }),
        }
    }
}

impl fmt::Display for CalibratorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibratorSpec::Jparc {
                checkpoint: Some(p),
            } => write!(f, "jparc:{p}"),
            CalibratorSpec::JparcTeacher { rule } if !rule.is_paper() => {
                write!(f, "jparc-teacher:{rule}")
            }
            _ => f.write_str(self.kind()),
        }
    }
}

macro_rules! string_serde {
    ($t:ty) => {
        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_str(self)
            }
        }

        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}
string_serde!(BackboneSpec);
string_serde!(CalibratorSpec);
string_serde!(TeacherRule);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_strings_round_trip() {
        for s in [
            "scripted",
            "bc",
            "bc:/ckpt/bc-v1",
            "openpi:ws://gpu:8000",
            "openvla-oft:http://gpu:8777",
        ] {
            let b: BackboneSpec = s.parse().unwrap();
            assert_eq!(b.to_string(), s);
            let json = serde_json::to_string(&b).unwrap();
            assert_eq!(serde_json::from_str::<BackboneSpec>(&json).unwrap(), b);
        }
        for s in [
            "none",
            "cik",
            "jparc",
            "jparc:/ckpt/j",
            "jparc-teacher",
            "jparc-teacher:speed",
            "jparc-teacher:window=8",
            "jparc-teacher:speed,window=8",
        ] {
            let c: CalibratorSpec = s.parse().unwrap();
            assert_eq!(c.to_string(), s);
            assert_eq!(
                serde_json::to_string(&c).unwrap(),
                format!("\"{s}\""),
                "the wire form is the string"
            );
        }
    }

    #[test]
    fn bad_spellings_say_what_exists() {
        let e = "gpt".parse::<BackboneSpec>().unwrap_err().to_string();
        assert!(
            e.contains("scripted") && e.contains("openpi:ws://HOST:PORT"),
            "{e}"
        );
        let e = "openpi:http://x:1".parse::<BackboneSpec>().unwrap_err();
        assert!(e.to_string().contains("ws://HOST:PORT"), "{e}");
        assert!("bc:".parse::<BackboneSpec>().is_err());
        let e = "jparc:".parse::<CalibratorSpec>().unwrap_err().to_string();
        assert!(e.contains("jparc:PATH") && e.contains("cik"), "{e}");
        assert!("CIK".parse::<CalibratorSpec>().is_err());
        // The study's rule spelled out is the study's teacher, printed without it.
        let paper: CalibratorSpec = "jparc-teacher:paper".parse().unwrap();
        assert_eq!(paper.to_string(), "jparc-teacher");
        assert_eq!(
            "window=8,speed".parse::<TeacherRule>().unwrap().to_string(),
            "speed,window=8"
        );
        assert_eq!("window=999".parse::<TeacherRule>().unwrap().window, 999);
        for bad in [
            "fast",
            "window=0",
            "window=1000",
            "window=x",
            "speed,speed",
            "",
        ] {
            let e = bad.parse::<TeacherRule>().unwrap_err().to_string();
            assert!(e.contains("rules are `paper`"), "{bad}: {e}");
            let e = format!("jparc-teacher:{bad}")
                .parse::<CalibratorSpec>()
                .unwrap_err();
            assert!(e.to_string().contains("rules are `paper`"), "{bad}: {e}");
        }
    }

    #[test]
    fn skip_reasons_follow_the_fault_kind() {
        let friction: FaultKind = "friction:j1:300".parse::<crate::FaultSpec>().unwrap().kind;
        assert!(CalibratorSpec::Cik.skip_reason(&friction).is_some());
        assert!(CalibratorSpec::Cik.skip_reason(&FaultKind::Lock).is_none());
        assert!(
            CalibratorSpec::JparcTeacher {
                rule: TeacherRule::PAPER
            }
            .skip_reason(&FaultKind::Lock)
            .is_none()
        );
        assert!(
            CalibratorSpec::JparcTeacher {
                rule: TeacherRule::PAPER
            }
            .skip_reason(&friction)
            .is_some()
        );
        assert!(CalibratorSpec::None.skip_reason(&friction).is_none());
    }
}
