//! How many episodes a cell runs: a fixed count (`episodes = 50`) or adaptive stopping
//! (`episodes = { max = 50, min = 10, versus_fault_free = 0.10 }` or
//! `episodes = { max = 50, ci_halfwidth = 0.15 }`).
//!
//! An adaptive cell still runs a prefix `0..n` of its init states, looked at after every episode
//! through the always-valid confidence sequence of [`crate::stats::confidence_sequence`]. It
//! stops at the first look `n ≥ min` where
//! - `versus_fault_free = δ` (a faulted cell): the sequence of its difference to its fault-free
//!   twin (same task, backbone and calibrator, same init states), made from both cells' sequences
//!   at `alpha / 2` each, lies below 0 ("worse"), above 0 ("better"), or within `±δ` ("within");
//! - `ci_halfwidth = h`: the cell's own sequence (at `alpha`) is at most `2h` wide ("precision").
//!   A spec gives one of the two rules (`validate` refuses both): under `versus_fault_free` the
//!   fault-free cells are the reference and run to `max`, and a cell compared with a twin stops
//!   when its difference is settled, never merely because its rate is (the stopping bench shows
//!   that stopping for precision loses conclusions about differences);
//! - or `n = max`.
//!
//! The guarantee: with probability at least `1 − alpha`, every interval a cell's sequence shows,
//! at every look, holds the true rate (for the difference, the true difference), so a stop's
//! stated reason is wrong with probability at most `alpha`, however often it was looked at. Looks
//! are taken at every `n` in order and a look at `n` waits until the twin has `n` episodes too
//! (or stopped), so where a cell stops depends on the outcomes only, never on which worker
//! reported first.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::stats::confidence_sequence;

/// `episodes` in a sweep spec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
#[serde(untagged)]
pub enum Episodes {
    /// Exactly this many episodes per cell, 1..=50; episode `i` starts from init state `i`.
    Fixed(u32),
    /// Up to `max` episodes per cell, stopped once the cell's answer is settled.
    Adaptive(StoppingRule),
}

impl Episodes {
    /// The most episodes a cell may run: the count, or the rule's `max`.
    pub fn max(&self) -> u32 {
        match self {
            Episodes::Fixed(n) => *n,
            Episodes::Adaptive(rule) => rule.max,
        }
    }

    /// The stopping rule, for an adaptive count.
    pub fn rule(&self) -> Option<&StoppingRule> {
        match self {
            Episodes::Fixed(_) => None,
            Episodes::Adaptive(rule) => Some(rule),
        }
    }
}

impl From<u32> for Episodes {
    fn from(n: u32) -> Episodes {
        Episodes::Fixed(n)
    }
}

impl<'de> Deserialize<'de> for Episodes {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Episodes;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "an episode count (1..=50) or a stopping rule { max, min, ci_halfwidth, \
                     versus_fault_free, alpha }",
                )
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Episodes, E> {
                u32::try_from(v)
                    .map(Episodes::Fixed)
                    .map_err(|_| E::custom(format!("{v} is too large: at most 50 episodes")))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Episodes, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("{v} is negative: at least 1 episode")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Episodes, A::Error> {
                StoppingRule::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(Episodes::Adaptive)
            }
        }
        d.deserialize_any(Visit)
    }
}

/// The error rate a stopping rule keeps when the spec does not say.
pub const DEFAULT_ALPHA: f64 = 0.05;

/// The fewest episodes a cell runs before its first look, when the spec does not say (and `max`
/// allows).
pub const DEFAULT_MIN_EPISODES: u32 = 10;

/// Adaptive stopping for every cell of a sweep (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StoppingRule {
    /// The most episodes a cell runs, 1..=50.
    pub max: u32,
    /// Episodes before the first look, 1..=max (default 10, or `max` when smaller).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<u32>,
    /// Stop once the cell's confidence sequence is at most twice this wide (0 < h ≤ 0.5). Not
    /// with `versus_fault_free` (the spec's validation refuses both).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ci_halfwidth: Option<f64>,
    /// Stop a faulted cell once its difference to the fault-free twin is settled: below 0, above
    /// 0, or within ± this margin (0 < δ < 1). Needs `{ kind = "none" }` among the faults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus_fault_free: Option<f64>,
    /// The error rate every stated conclusion keeps, under any number of looks (0 < alpha ≤
    /// 0.2, default 0.05).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
}

/// Why a cell stopped before or at its `max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// Its own confidence sequence reached `ci_halfwidth`.
    Precision,
    /// Settled: worse than its fault-free twin.
    Worse,
    /// Settled: better than its fault-free twin.
    Better,
    /// Settled: within `± versus_fault_free` of its fault-free twin.
    Within,
    /// Ran all `max` episodes.
    Max,
}

impl StopReason {
    /// Every reason, in the order tables list them.
    pub const ALL: [StopReason; 5] = [
        StopReason::Precision,
        StopReason::Worse,
        StopReason::Better,
        StopReason::Within,
        StopReason::Max,
    ];

    /// The name stored and shown.
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::Precision => "precision",
            StopReason::Worse => "worse",
            StopReason::Better => "better",
            StopReason::Within => "within",
            StopReason::Max => "max",
        }
    }

    /// Parses [`StopReason::as_str`].
    pub fn parse(s: &str) -> Option<StopReason> {
        StopReason::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// A look's verdict: where the cell stopped and what its sequences said there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Stop {
    /// Episodes `0..n` are the cell's result.
    pub n: u32,
    /// Successes among them.
    pub successes: u32,
    /// Why it stopped.
    pub reason: StopReason,
    /// The cell's confidence sequence at `n` (at `alpha`).
    pub interval: (f64, f64),
    /// The difference to the fault-free twin at `n` (at `alpha / 2` per cell), when compared.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus_fault_free: Option<(f64, f64)>,
}

/// The fault-free twin's outcomes as a faulted cell's looks see them.
#[derive(Debug, Clone, Copy)]
pub struct Twin<'a> {
    /// The twin's recorded prefix, episode by episode.
    pub outcomes: &'a [bool],
    /// The twin stopped: `outcomes` is all it will ever have for this sweep.
    pub stopped: bool,
}

/// Where the looks got to: `looked` is the last `n` looked at; `stop` is set when one of them
/// stopped the cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Looks {
    /// The last look taken (0: none yet).
    pub looked: u32,
    /// The stop, if a look stopped the cell.
    pub stop: Option<Stop>,
}

impl StoppingRule {
    /// `min`, defaulted.
    pub fn min(&self) -> u32 {
        self.min.unwrap_or(DEFAULT_MIN_EPISODES.min(self.max))
    }

    /// `alpha`, defaulted.
    pub fn alpha(&self) -> f64 {
        self.alpha.unwrap_or(DEFAULT_ALPHA)
    }

    /// Looks `after + 1 ..` at a cell with recorded prefix `outcomes` (episode by episode from 0)
    /// and, for a faulted cell under `versus_fault_free`, its fault-free twin; stops at the first
    /// look that settles it. A look at `n` is taken only once `n` episodes are in and, when the
    /// twin is compared, the twin has `n` too or has stopped (then its whole prefix is used).
    pub fn look(&self, outcomes: &[bool], twin: Option<Twin<'_>>, after: u32) -> Looks {
        let last = (outcomes.len() as u32).min(self.max);
        let compare = self.versus_fault_free.zip(twin);
        let mut looked = after;
        for n in after + 1..=last {
            if let Some((_, t)) = compare
                && (t.outcomes.len() as u32) < n
                && !t.stopped
            {
                break;
            }
            looked = n;
            if n < self.min() && n < self.max {
                continue;
            }
            if let Some(stop) = self.verdict(&outcomes[..n as usize], compare) {
                return Looks {
                    looked,
                    stop: Some(stop),
                };
            }
        }
        Looks { looked, stop: None }
    }

    /// The verdict of one look at `outcomes` (all of them).
    fn verdict(&self, outcomes: &[bool], compare: Option<(f64, Twin<'_>)>) -> Option<Stop> {
        let n = outcomes.len() as u32;
        let successes = outcomes.iter().filter(|&&s| s).count() as u32;
        let alpha = self.alpha();
        let interval = confidence_sequence(u64::from(successes), u64::from(n), alpha);
        let versus = compare.map(|(margin, twin)| {
            let t = &twin.outcomes[..twin.outcomes.len().min(n as usize)];
            let ts = t.iter().filter(|&&s| s).count() as u64;
            let (lo, hi) = confidence_sequence(u64::from(successes), u64::from(n), alpha / 2.0);
            let (tlo, thi) = confidence_sequence(ts, t.len() as u64, alpha / 2.0);
            (margin, (lo - thi, hi - tlo))
        });
        let reason = if let Some((margin, (lo, hi))) = versus
            && (hi < 0.0 || lo > 0.0 || (-margin <= lo && hi <= margin))
        {
            Some(if hi < 0.0 {
                StopReason::Worse
            } else if lo > 0.0 {
                StopReason::Better
            } else {
                StopReason::Within
            })
        } else if versus.is_none()
            && self
                .ci_halfwidth
                .is_some_and(|h| interval.1 - interval.0 <= 2.0 * h)
        {
            Some(StopReason::Precision)
        } else if n >= self.max {
            Some(StopReason::Max)
        } else {
            None
        };
        reason.map(|reason| Stop {
            n,
            successes,
            reason,
            interval,
            versus_fault_free: versus.map(|(_, d)| d),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rule(text: &str) -> StoppingRule {
        match toml::from_str::<toml::Table>(&format!("e = {text}")).unwrap()["e"]
            .clone()
            .try_into::<Episodes>()
            .unwrap()
        {
            Episodes::Adaptive(r) => r,
            Episodes::Fixed(_) => panic!("not a rule"),
        }
    }

    #[test]
    fn a_locked_joint_that_never_succeeds_is_settled_worse_long_before_max() {
        let r = rule("{ max = 50, versus_fault_free = 0.1 }");
        let healthy: Vec<bool> = (0..50).map(|i| i % 5 != 0).collect(); // 80%
        let locked = vec![false; 50];
        let twin = Twin {
            outcomes: &healthy,
            stopped: false,
        };
        let looks = r.look(&locked, Some(twin), 0);
        let stop = looks.stop.expect("settled");
        assert_eq!(stop.reason, StopReason::Worse);
        assert!((10..=20).contains(&stop.n), "{stop:?}");
        assert_eq!(looks.looked, stop.n);
        let (_, hi) = stop.versus_fault_free.unwrap();
        assert!(hi < 0.0);
        // The same outcomes looked at in pieces stop at the same n.
        let mut after = 0;
        let mut got = None;
        for have in [3, 7, 12, 13, 30] {
            let l = r.look(
                &locked[..have],
                Some(Twin {
                    outcomes: &healthy[..have],
                    stopped: false,
                }),
                after,
            );
            after = l.looked;
            if l.stop.is_some() {
                got = l.stop;
                break;
            }
        }
        assert_eq!(
            got,
            Some(stop),
            "where a cell stops does not depend on how reports arrive"
        );
    }

    #[test]
    fn a_look_waits_for_the_twin_unless_the_twin_stopped() {
        let r = rule("{ max = 50, min = 5, versus_fault_free = 0.1 }");
        let healthy = vec![true; 8];
        let locked = vec![false; 30];
        let waiting = r.look(
            &locked,
            Some(Twin {
                outcomes: &healthy,
                stopped: false,
            }),
            0,
        );
        assert_eq!(waiting.looked, 8, "no look past the twin's episodes");
        let stopped = r.look(
            &locked,
            Some(Twin {
                outcomes: &healthy,
                stopped: true,
            }),
            0,
        );
        assert!(
            stopped.looked > 8,
            "a stopped twin is all there is: {stopped:?}"
        );
    }

    #[test]
    fn precision_and_max_stop_fault_free_cells_and_nothing_stops_before_min() {
        let r = rule("{ max = 40, min = 25, ci_halfwidth = 0.15 }");
        let all = vec![true; 40];
        let stop = r.look(&all, None, 0).stop.unwrap();
        assert_eq!(
            (stop.reason, stop.n),
            (StopReason::Precision, 25),
            "first look is at min"
        );
        let half: Vec<bool> = (0..40).map(|i| i % 2 == 0).collect();
        let stop = r.look(&half, None, 0).stop.unwrap();
        assert_eq!(
            (stop.reason, stop.n, stop.successes),
            (StopReason::Max, 40, 20)
        );
        assert_eq!(r.look(&half[..39], None, 0).stop, None, "open below max");
        // A faulted cell without a twin rule looks at its own precision only.
        let r = rule("{ max = 50, ci_halfwidth = 0.2 }");
        let stop = r
            .look(
                &all,
                Some(Twin {
                    outcomes: &[],
                    stopped: false,
                }),
                0,
            )
            .stop
            .unwrap();
        assert_eq!(stop.reason, StopReason::Precision);
    }

    #[test]
    fn with_a_twin_to_compare_a_faulted_cell_never_stops_for_precision_alone() {
        // 0 of 17 is a sequence under 0.3 wide, but against a twin at 50% its difference is not
        // settled yet: were both rules given (a spec may not), the faulted cell goes on until
        // it is.
        let both = rule("{ max = 50, ci_halfwidth = 0.15, versus_fault_free = 0.1 }");
        let half: Vec<bool> = (0..50).map(|i| i % 2 == 0).collect();
        let locked = vec![false; 50];
        let twin = Twin {
            outcomes: &half,
            stopped: false,
        };
        let stop = both.look(&locked, Some(twin), 0).stop.unwrap();
        assert_eq!(stop.reason, StopReason::Worse);
        let alone = rule("{ max = 50, ci_halfwidth = 0.15 }")
            .look(&locked, None, 0)
            .stop
            .unwrap();
        assert_eq!(alone.reason, StopReason::Precision);
        assert!(alone.n < stop.n, "{alone:?} {stop:?}");
        // The fault-free twin itself (looked at without a twin) stops by precision.
        let ff = both.look(&[true; 50], None, 0).stop.unwrap();
        assert_eq!(ff.reason, StopReason::Precision);
    }

    #[test]
    fn a_fault_that_changes_nothing_is_settled_within_the_margin_or_runs_to_max() {
        let outcomes: Vec<bool> = (0..50).map(|i| i % 10 != 3).collect(); // 90%
        let twin = Twin {
            outcomes: &outcomes,
            stopped: false,
        };
        let wide = rule("{ max = 50, versus_fault_free = 0.45 }");
        let stop = wide.look(&outcomes, Some(twin), 0).stop.unwrap();
        assert_eq!(stop.reason, StopReason::Within);
        let (lo, hi) = stop.versus_fault_free.unwrap();
        assert!(-0.45 <= lo && hi <= 0.45);
        let narrow = rule("{ max = 50, versus_fault_free = 0.05 }");
        let stop = narrow.look(&outcomes, Some(twin), 0).stop.unwrap();
        assert_eq!((stop.reason, stop.n), (StopReason::Max, 50));
    }

    #[test]
    fn counts_and_rules_parse_and_serialise_as_written() {
        let fixed: Episodes = serde_json::from_str("50").unwrap();
        assert_eq!(fixed, Episodes::Fixed(50));
        assert_eq!(serde_json::to_string(&fixed).unwrap(), "50");
        let text = r#"{"max":50,"min":10,"ci_halfwidth":0.1}"#;
        let adaptive: Episodes = serde_json::from_str(text).unwrap();
        assert_eq!(adaptive.max(), 50);
        assert_eq!(serde_json::to_string(&adaptive).unwrap(), text);
        let e = serde_json::from_str::<Episodes>(r#"{"max":50,"halfwidth":0.1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `halfwidth`"), "{e}");
        let e = serde_json::from_str::<Episodes>("\"ten\"").unwrap_err();
        assert!(e.to_string().contains("an episode count"), "{e}");
    }
}
