//! The read side's bodies: results grouped by axes (`GET /api/sweeps/{id}/results`, with paired
//! differences to fault-free on request) and episode pages (`GET /api/sweeps/{id}/episodes`, and
//! the `EpisodeQuery` both the client writes and the server reads).

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::messages::{CellId, EpisodeOutcome, Provenance};

/// A results axis for `group_by`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// LIBERO suite.
    Suite,
    /// Task (`<suite>/<index>`).
    Task,
    /// Fault kind: none, lock, range, range-stiff, friction.
    Fault,
    /// Fault level (range ratio or friction scale; null for none and lock).
    Level,
    /// Faulted joint (null for the fault-free cell).
    Joint,
    /// Backbone.
    Backbone,
    /// Calibrator.
    Calibrator,
    /// Fault accumulation: the step at which the fault was released (its schedule `@0..N`, from
    /// a spec's `release_at`); null for a fault that lasts the whole episode.
    ReleaseAt,
}

impl Axis {
    /// Every axis, in table order.
    pub const ALL: [Axis; 8] = [
        Axis::Suite,
        Axis::Task,
        Axis::Fault,
        Axis::Level,
        Axis::Joint,
        Axis::Backbone,
        Axis::Calibrator,
        Axis::ReleaseAt,
    ];

    /// The axis's name in `group_by` and in result rows.
    pub fn as_str(self) -> &'static str {
        match self {
            Axis::Suite => "suite",
            Axis::Task => "task",
            Axis::Fault => "fault",
            Axis::Level => "level",
            Axis::Joint => "joint",
            Axis::Backbone => "backbone",
            Axis::Calibrator => "calibrator",
            Axis::ReleaseAt => "release_at",
        }
    }

    /// Parses a comma-separated `group_by` list (empty string: no grouping). Duplicates are an error.
    pub fn parse_list(s: &str) -> Result<Vec<Axis>, AxisError> {
        let mut axes = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let axis: Axis = part.parse()?;
            if axes.contains(&axis) {
                return Err(AxisError(format!("`{part}` is listed twice")));
            }
            axes.push(axis);
        }
        Ok(axes)
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A `group_by` value that is not a list of axes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad group_by: {0}; axes are suite, task, fault, level, joint, backbone, calibrator, release_at"
)]
pub struct AxisError(pub String);

impl FromStr for Axis {
    type Err = AxisError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Axis::ALL
            .into_iter()
            .find(|a| a.as_str() == s)
            .ok_or_else(|| AxisError(format!("unknown axis `{s}`")))
    }
}

/// `GET /api/sweeps/{id}/results`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ResultsTable {
    /// The sweep.
    pub sweep_id: i64,
    /// The axes rows are grouped by, in the order asked.
    pub group_by: Vec<Axis>,
    /// One row per group, ordered by the group's values.
    pub rows: Vec<ResultRow>,
}

/// Success statistics of one group of cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ResultRow {
    /// The group's value on each `group_by` axis (`null` for a fault-free cell's joint and level).
    pub group: BTreeMap<String, serde_json::Value>,
    /// Recorded episodes (successes + task failures; infrastructure errors excluded).
    pub n: u64,
    /// Successes.
    pub successes: u64,
    /// `successes / n`; null when `n = 0`.
    pub rate: Option<f64>,
    /// Lower end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_low: Option<f64>,
    /// Upper end of the Wilson 95% interval; null when `n = 0`.
    pub ci95_high: Option<f64>,
    /// Infrastructure errors logged in the group (retried, never counted in `n`).
    pub infra_errors: u64,
    /// The mean over the group's cells of each cell's own rate (cells without episodes left
    /// out): what the study's tables average. Equal to `rate` when every cell has the same `n`;
    /// under a stopping rule cells stop at different counts, and this, not the pooled `rate`, is
    /// the group's unbiased summary. Absent when no cell has episodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_mean_rate: Option<f64>,
    /// The group's faulted episodes against their fault-free twins' episodes of the same init
    /// states; absent for a group of fault-free cells or one with no pairs yet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus_fault_free: Option<PairedDifference>,
}

/// A group's faulted episodes paired with the fault-free episodes of the same task, backbone,
/// calibrator and init state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PairedDifference {
    /// Pairs: episodes recorded in both the faulted cell and its fault-free twin.
    pub pairs: u64,
    /// Pairs the fault-free episode solved and the faulted one did not.
    pub only_fault_free: u64,
    /// Pairs the faulted episode solved and the fault-free one did not.
    pub only_faulted: u64,
    /// Faulted success rate minus fault-free on the pairs.
    pub delta: f64,
    /// Newcombe's 95% interval for `delta` from paired data.
    pub ci95_low: f64,
    /// Its upper end.
    pub ci95_high: f64,
    /// The exact McNemar test's two-sided p-value (no difference between the two).
    pub p_value: f64,
}

/// One recorded episode (or, with `outcome=infra_error`, one logged infrastructure error).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeRecord {
    /// Pagination cursor of this record.
    pub id: i64,
    /// The cell.
    pub cell_id: CellId,
    /// Task.
    pub task: String,
    /// Fault string.
    pub fault: String,
    /// Backbone.
    pub backbone: String,
    /// Calibrator.
    pub calibrator: String,
    /// Episode index.
    pub episode: u32,
    /// Outcome.
    pub outcome: EpisodeOutcome,
    /// Control steps.
    pub steps: u32,
    /// Wall seconds on the worker.
    pub wall_time_s: f64,
    /// Worker.
    pub worker: String,
    /// Lease it was reported under.
    pub lease_id: i64,
    /// Provenance as reported.
    pub provenance: Provenance,
    /// Metrics as reported.
    pub metrics: crate::metrics::EpisodeMetrics,
    /// When it was stored, Unix ms.
    pub recorded_at_ms: i64,
    /// Its recording (video and trace, at `GET /api/media/{sha256}`), when the sweep recorded it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub media: Vec<crate::record::MediaRef>,
}

/// Filters and cursor of `GET /api/sweeps/{id}/episodes`, as its query string carries them: the
/// client writes one, the server reads the same type. `None` leaves a filter out; the server
/// checks the values and answers 400 for a bad one.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EpisodeQuery {
    /// `success`, `task_failure` or `infra_error` (the latter lists logged errors).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<String>,
    /// Suite name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub suite: Option<String>,
    /// Task id `<suite>/<index>`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// Fault kind (`none`, `lock`, `range`, `friction`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Joint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint: Option<u8>,
    /// Backbone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backbone: Option<String>,
    /// Calibrator.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibrator: Option<String>,
    /// Cell id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cell: Option<String>,
    /// Worker.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    /// Fault level (`level=0.5`); `Some(None)` (`level=none`) is the cells without one (none,
    /// lock).
    #[serde(skip_serializing_if = "Option::is_none", with = "none_or")]
    pub level: Option<Option<f64>>,
    /// Release step (`release_at=20`); `Some(None)` (`release_at=none`) is the faults that last
    /// the whole episode.
    #[serde(skip_serializing_if = "Option::is_none", with = "none_or")]
    pub release_at: Option<Option<u32>>,
    /// Records with id greater than this (a page's `next_after`) [default: 0, from the start].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub after: Option<i64>,
    /// Page size, 1..=[`EpisodeQuery::MAX_LIMIT`] [default: [`EpisodeQuery::DEFAULT_LIMIT`]].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limit: Option<u32>,
}

impl EpisodeQuery {
    /// The parameters whose values are integers (`release_at` also takes `none`).
    pub const INTEGERS: &[&str] = &["joint", "release_at", "after", "limit"];

    /// Page size when the query gives none.
    pub const DEFAULT_LIMIT: u32 = 100;
    /// Largest page.
    pub const MAX_LIMIT: u32 = 1000;

    /// Records after this id.
    pub fn after(&self) -> i64 {
        self.after.unwrap_or(0)
    }

    /// The page size.
    pub fn limit(&self) -> u32 {
        self.limit.unwrap_or(Self::DEFAULT_LIMIT)
    }
}

/// An optional filter whose "no value" is spelled `none` in the query string: absent is
/// `None`, `none` is `Some(None)`, a value is `Some(Some(v))`.
mod none_or {
    use std::fmt::Display;
    use std::str::FromStr;

    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<T: Display, S: Serializer>(
        v: &Option<Option<T>>,
        s: S,
    ) -> Result<S::Ok, S::Error> {
        // Display of f64 is the shortest form that parses back to the same value.
        match v {
            Some(Some(v)) => s.collect_str(v),
            Some(None) | None => s.serialize_str("none"),
        }
    }

    pub fn deserialize<'de, T: FromStr, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Option<Option<T>>, D::Error> {
        let text = String::deserialize(d)?;
        if text == "none" {
            return Ok(Some(None));
        }
        text.parse().map(|v| Some(Some(v))).map_err(|_| {
            serde::de::Error::custom(format!(
                "bad value `{text}`: expected a number, or `none` for the cells without one"
            ))
        })
    }
}

/// `GET /api/sweeps/{id}/episodes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodePage {
    /// Records in id order.
    pub episodes: Vec<EpisodeRecord>,
    /// Pass as `after` for the next page; null on the last page.
    pub next_after: Option<i64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the client writes (reqwest's `.query`) and the server reads (axum's `Query`): both
    /// are `serde_urlencoded`.
    #[test]
    fn the_episode_query_string_names_every_filter_and_reads_back_the_same() {
        assert_eq!(
            serde_urlencoded::to_string(EpisodeQuery::default()).unwrap(),
            ""
        );
        let q = EpisodeQuery {
            outcome: Some("success".into()),
            suite: Some("libero_goal".into()),
            task: Some("libero_goal/1".into()),
            fault: Some("friction".into()),
            joint: Some(3),
            backbone: Some("scripted".into()),
            calibrator: Some("jparc:/ckpt a".into()),
            cell: Some("abc".into()),
            worker: Some("w1".into()),
            level: Some(Some(0.1)),
            release_at: Some(None),
            after: Some(42),
            limit: Some(7),
        };
        let text = serde_urlencoded::to_string(&q).unwrap();
        assert_eq!(
            text,
            "outcome=success&suite=libero_goal&task=libero_goal%2F1&fault=friction&joint=3&\
             backbone=scripted&calibrator=jparc%3A%2Fckpt+a&cell=abc&worker=w1&level=0.1&\
             release_at=none&after=42&limit=7"
        );
        assert_eq!(
            serde_urlencoded::from_str::<EpisodeQuery>(&text).unwrap(),
            q
        );
        let q = EpisodeQuery {
            level: Some(None),
            release_at: Some(Some(40)),
            ..EpisodeQuery::default()
        };
        let text = serde_urlencoded::to_string(&q).unwrap();
        assert_eq!(text, "level=none&release_at=40");
        assert_eq!(
            serde_urlencoded::from_str::<EpisodeQuery>(&text).unwrap(),
            q
        );
        assert_eq!((q.after(), q.limit()), (0, EpisodeQuery::DEFAULT_LIMIT));
    }

    #[test]
    fn a_bad_episode_filter_value_says_what_it_expected() {
        let err = serde_urlencoded::from_str::<EpisodeQuery>("level=high").unwrap_err();
        assert!(err.to_string().contains("bad value `high`"), "{err}");
        assert!(serde_urlencoded::from_str::<EpisodeQuery>("joint=x").is_err());
    }
}
