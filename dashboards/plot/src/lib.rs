//! faultgrid's figures: the figures of a sweep (`faultgrid results plot ID --kind KIND --out
//! FILE.svg|png` and `GET /api/sweeps/{id}/figures/{kind}[?format=png]`; the dashboard shows the
//! same files) and the regime encoder's embedding, drawn from `faultgrid-schemas` API types.
//!
//! **Must not depend on** the orchestrator (no SQLite, HTTP, async runtime or scheduler) nor on
//! the worker side: its inputs are the API's JSON types, so anything holding a `ResultsTable`,
//! a `SensitivityReport` or an `EmbeddingReport` can draw them. Only `faultgrid-schemas` and
//! `resvg` (for PNG).
//!
//! # Layout
//! - [`FigureKind::Heatmap`] (`heatmap.rs`): success per joint × fault level, one panel per
//!   backbone and calibrator, the fault-free cell as its own column.
//! - [`FigureKind::FrictionCurve`] and [`FigureKind::Accumulation`] (`curves.rs`): success
//!   against friction scale (fault-free at 1) and against the step a fault was released at
//!   (fault-free at 0, the whole-episode fault as a dotted reference), one line per joint and
//!   policy, Wilson 95% intervals as whiskers.
//! - [`FigureKind::Sensitivity`] (`bars.rs`): normalised usage-weighted sensitivity per joint
//!   beside the success of locking that joint (the orchestrator's `analysis` module).
//! - [`embedding`] (`scatter.rs`): not of a sweep: the regime encoder's latents projected to
//!   2-D, coloured by faulted joint, one panel per fault kind (`faultgrid calibrator embed`).
//!
//! The SVG is written by hand ([`svg`]) rather than by a plotting crate so that every mark
//! carries the numbers it shows: each heatmap cell is a `g.cell`, each curve a `g.series` of
//! `circle.point`s, each bar a `rect.bar`, with `data-*` attributes holding the API's exact
//! values (shortest round-trip form) and a `<title>` a browser shows on hover. Tests and scripts
//! read figures back through those attributes. PNGs are the same SVG rasterised by resvg with the
//! system's fonts.

#![warn(missing_docs)]

mod bars;
mod curves;
pub mod error;
mod heatmap;
mod scatter;
pub mod svg;

pub use error::{Error, Result};

pub use scatter::embedding;

use std::path::Path;

use faultgrid_schemas::api::{
    Axis, FigureKind, RateSummary, ResultRow, ResultsTable, SensitivityReport,
};

/// The axes a figure's results are grouped by.
pub const FIGURE_AXES: [Axis; 6] = [
    Axis::Backbone,
    Axis::Calibrator,
    Axis::Fault,
    Axis::Level,
    Axis::ReleaseAt,
    Axis::Joint,
];

/// What a figure is written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// The SVG itself.
    Svg,
    /// The SVG rasterised at twice its size.
    Png,
}

impl Format {
    /// The format named by `path`'s extension.
    pub fn of_path(path: &Path) -> Result<Format> {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("svg") => Ok(Format::Svg),
            Some(e) if e.eq_ignore_ascii_case("png") => Ok(Format::Png),
            _ => Err(Error::BadRequest(format!(
                "{}: the figure's file name must end in .svg or .png",
                path.display()
            ))),
        }
    }

    /// `svg` or `png`, as in `?format=`.
    pub fn parse(s: &str) -> Result<Format> {
        match s {
            "svg" => Ok(Format::Svg),
            "png" => Ok(Format::Png),
            _ => Err(Error::BadRequest(format!(
                "bad format `{s}`: expected svg or png"
            ))),
        }
    }

    /// The name in `?format=`.
    pub fn as_str(self) -> &'static str {
        match self {
            Format::Svg => "svg",
            Format::Png => "png",
        }
    }

    /// The HTTP content type.
    pub fn content_type(self) -> &'static str {
        match self {
            Format::Svg => "image/svg+xml",
            Format::Png => "image/png",
        }
    }
}

/// A backbone with a calibrator: one policy, one line style or panel.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct Policy {
    /// Backbone.
    pub backbone: String,
    /// Calibrator (`none` is the base policy).
    pub calibrator: String,
}

impl Policy {
    /// `scripted · base`, `pi05 · jparc`.
    pub fn label(&self) -> String {
        let c = if self.calibrator == "none" {
            "base"
        } else {
            &self.calibrator
        };
        format!("{} · {c}", self.backbone)
    }

    /// Base first, then the study's calibrators, then any other, within each backbone.
    fn sort_key(&self) -> (&str, u8, &str) {
        let rank = match self.calibrator.as_str() {
            "none" => 0,
            "cik" => 1,
            "jparc" => 2,
            _ => 3,
        };
        (&self.backbone, rank, &self.calibrator)
    }
}

/// A fault condition: kind, level and release step (everything but the joint).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Condition {
    /// `none`, `range`, `lock`, `friction`.
    pub fault: String,
    /// Ratio or scale.
    pub level: Option<f64>,
    /// Release step.
    pub release_at: Option<u64>,
}

impl Condition {
    /// `lock`, `range 0.05`, `friction 300`, `lock @0..40` (as the dashboard labels columns).
    pub fn label(&self) -> String {
        let mut s = if self.fault == "none" {
            "fault-free".to_owned()
        } else {
            self.fault.clone()
        };
        if let Some(l) = self.level {
            s.push_str(&format!(" {l}"));
        }
        if let Some(n) = self.release_at {
            s.push_str(&format!(" @0..{n}"));
        }
        s
    }

    /// The study's order: fault-free, range (mild to severe; the stiff-limit variant after the
    /// study's), lock, friction (upwards); whole-episode faults before released ones, released by
    /// step.
    fn order(&self, other: &Condition) -> std::cmp::Ordering {
        let rank = |f: &str| match f {
            "none" => 0,
            "range" => 1,
            "range-stiff" => 2,
            "lock" => 3,
            "friction" => 4,
            _ => 5,
        };
        let level = |c: &Condition| c.level.unwrap_or(0.0);
        rank(&self.fault)
            .cmp(&rank(&other.fault))
            .then(self.release_at.is_some().cmp(&other.release_at.is_some()))
            .then(self.release_at.cmp(&other.release_at))
            .then_with(|| {
                if self.fault.starts_with("range") {
                    level(other).total_cmp(&level(self))
                } else {
                    level(self).total_cmp(&level(other))
                }
            })
    }
}

/// One cell group of the results (all tasks and suites of the sweep pooled).
#[derive(Debug, Clone)]
pub(crate) struct Cell {
    /// Policy.
    pub policy: Policy,
    /// Condition.
    pub condition: Condition,
    /// Joint; `None` for fault-free.
    pub joint: Option<u8>,
    /// Its statistics.
    pub row: RateSummary,
}

/// The figure's view of a results table grouped by [`FIGURE_AXES`].
pub(crate) struct Cells {
    /// The cells, in the results' order.
    pub cells: Vec<Cell>,
}

impl Cells {
    fn new(table: &ResultsTable) -> Cells {
        let s = |r: &ResultRow, a: &str| r.group[a].as_str().unwrap_or_default().to_owned();
        let cells = table
            .rows
            .iter()
            .map(|r| Cell {
                policy: Policy {
                    backbone: s(r, "backbone"),
                    calibrator: s(r, "calibrator"),
                },
                condition: Condition {
                    fault: s(r, "fault"),
                    level: r.group["level"].as_f64(),
                    release_at: r.group["release_at"].as_u64(),
                },
                joint: r.group["joint"].as_u64().map(|j| j as u8),
                row: r.into(),
            })
            .collect();
        Cells { cells }
    }

    /// Every policy, base first within each backbone.
    pub fn policies(&self) -> Vec<Policy> {
        let mut p: Vec<Policy> = Vec::new();
        for c in &self.cells {
            if !p.contains(&c.policy) {
                p.push(c.policy.clone());
            }
        }
        p.sort_by(|a, b| a.sort_key().cmp(&b.sort_key()));
        p
    }

    /// Every faulted condition matching `keep`, in the study's order.
    pub fn conditions(&self, keep: impl Fn(&Condition) -> bool) -> Vec<Condition> {
        let mut out: Vec<Condition> = Vec::new();
        for c in &self.cells {
            if c.condition.fault != "none" && keep(&c.condition) && !out.contains(&c.condition) {
                out.push(c.condition.clone());
            }
        }
        out.sort_by(|a, b| a.order(b));
        out
    }

    /// Every faulted joint.
    pub fn joints(&self) -> Vec<u8> {
        let mut j: Vec<u8> = self.cells.iter().filter_map(|c| c.joint).collect();
        j.sort_unstable();
        j.dedup();
        j
    }

    /// The cell of `policy` under `condition` on `joint`.
    pub fn get(&self, policy: &Policy, condition: &Condition, joint: Option<u8>) -> Option<&Cell> {
        self.cells
            .iter()
            .find(|c| &c.policy == policy && &c.condition == condition && c.joint == joint)
    }

    /// `policy`'s fault-free cell.
    pub fn fault_free(&self, policy: &Policy) -> Option<&Cell> {
        let none = Condition {
            fault: "none".into(),
            level: None,
            release_at: None,
        };
        self.get(policy, &none, None)
    }
}

/// `n`, successes, rate and interval as `data-*` attributes.
pub(crate) fn stat_attrs(row: &RateSummary) -> Vec<(&'static str, svg::Attr<'static>)> {
    let mut a: Vec<(&'static str, svg::Attr<'static>)> = vec![
        ("data-n", (row.n as f64).into()),
        ("data-successes", (row.successes as f64).into()),
    ];
    for (k, v) in [
        ("data-rate", row.rate),
        ("data-ci-low", row.ci95_low),
        ("data-ci-high", row.ci95_high),
    ] {
        if let Some(v) = v {
            a.push((k, v.into()));
        }
    }
    a
}

/// `1/2 = 50.0%, Wilson 95% [9.5, 90.5]%` (or `no episodes recorded`).
pub(crate) fn stat_text(row: &RateSummary) -> String {
    match (row.rate, row.ci95_low, row.ci95_high) {
        (Some(r), Some(lo), Some(hi)) => format!(
            "{}/{} = {:.1}%, Wilson 95% [{:.1}, {:.1}]%",
            row.successes,
            row.n,
            r * 100.0,
            lo * 100.0,
            hi * 100.0,
        ),
        _ => "no episodes recorded".into(),
    }
}

/// The SVG of figure `kind` of sweep `sweep_id` from its results grouped by [`FIGURE_AXES`]
/// (and, for [`FigureKind::Sensitivity`], its sensitivity report).
pub fn render(
    kind: FigureKind,
    sweep_id: i64,
    table: &ResultsTable,
    sensitivity: Option<&SensitivityReport>,
) -> Result<String> {
    let missing: Vec<&str> = FIGURE_AXES
        .iter()
        .filter(|a| !table.group_by.contains(a))
        .map(|a| a.as_str())
        .collect();
    if !missing.is_empty() {
        return Err(Error::BadRequest(format!(
            "a figure needs results grouped by {}; missing {}",
            FIGURE_AXES.map(|a| a.as_str()).join(","),
            missing.join(",")
        )));
    }
    let cells = Cells::new(table);
    match kind {
        FigureKind::Heatmap => heatmap::heatmap(sweep_id, &cells),
        FigureKind::FrictionCurve => curves::friction(sweep_id, &cells),
        FigureKind::Accumulation => curves::accumulation(sweep_id, &cells),
        FigureKind::Sensitivity => match sensitivity {
            Some(report) => bars::sensitivity(report),
            None => Err(Error::BadRequest(
                "the sensitivity figure needs the sweep's sensitivity report".into(),
            )),
        },
    }
}

/// `svg` rasterised at twice its size with the system's fonts.
pub fn to_png(svg: &str) -> Result<Vec<u8>> {
    use resvg::{tiny_skia, usvg};
    let mut options = usvg::Options::default();
    options.fontdb_mut().load_system_fonts();
    if options.fontdb.is_empty() {
        return Err(Error::Render(
            "no fonts on this host for the PNG's text: install fonts-dejavu-core (`make setup` does), or ask for an .svg".into(),
        ));
    }
    let tree = usvg::Tree::from_str(svg, &options)
        .map_err(|e| Error::Render(format!("BUG: the figure is not valid SVG: {e}")))?;
    let size = tree
        .size()
        .to_int_size()
        .scale_by(2.0)
        .ok_or_else(|| Error::Render("BUG: the figure has no size".into()))?;
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| Error::Render(format!("figure too large: {size:?}")))?;
    resvg::render(
        &tree,
        tiny_skia::Transform::from_scale(2.0, 2.0),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| Error::Render(format!("PNG encoding failed: {e}")))
}
