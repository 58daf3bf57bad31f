//! Success against a fault's severity: friction scale, or the step a fault is released at.

use super::svg::{
    Attr, JOINT_COLOURS, LegendEntry, POLICY_DASHES, Scale, Svg, legend, x_axis, y_axis,
};
use super::{Cell, Cells, Condition, stat_attrs, stat_text};
use crate::error::{Error, Result};

const W: f64 = 780.0;
const H: f64 = 420.0;
const LEFT: f64 = 70.0;
const TOP: f64 = 48.0;
const PLOT_W: f64 = 420.0;
const PLOT_H: f64 = 300.0;

/// One line: points (x, cell) of one joint and policy, and optionally the whole-episode fault.
struct Series<'a> {
    label: String,
    joint: u8,
    colour: &'static str,
    dash: &'static str,
    points: Vec<(f64, &'a Cell)>,
    reference: Option<&'a Cell>,
}

/// Success against friction scale, the fault-free cell at scale 1 (where it is: the healthy
/// joint's friction).
pub(super) fn friction(sweep_id: i64, cells: &Cells) -> Result<String> {
    let levels = cells.conditions(|c| c.fault == "friction" && c.release_at.is_none());
    if levels.is_empty() {
        return Err(Error::NoData(format!(
            "sweep {sweep_id} has no friction cells: launch one whose faults include {{ kind = \"friction\", scale = [150, 200, 300] }}"
        )));
    }
    let series = build(cells, |policy, joint| {
        let mut points: Vec<(f64, &Cell)> = cells
            .fault_free(policy)
            .map(|c| (1.0, c))
            .into_iter()
            .collect();
        points.extend(levels.iter().filter_map(|l| {
            let c = cells.get(policy, l, Some(joint))?;
            Some((l.level?, c))
        }));
        (String::new(), points, None)
    });
    Ok(chart(
        sweep_id,
        "friction-curve",
        "Success rate against friction scale",
        "friction-loss scale (1 = fault-free)",
        &series,
    ))
}

/// Fault-accumulation recovery: success against the step the fault is released at, the
/// fault-free cell at 0 (released at once) and the whole-episode fault as a dotted line.
pub(super) fn accumulation(sweep_id: i64, cells: &Cells) -> Result<String> {
    let released = cells.conditions(|c| c.release_at.is_some());
    if released.is_empty() {
        return Err(Error::NoData(format!(
            "sweep {sweep_id} has no cells with a released fault: launch one whose faults include {{ kind = \"lock\", release_at = [20, 40, 80] }}"
        )));
    }
    // One family per fault (kind + level) that has released cells.
    let mut families: Vec<Condition> = Vec::new();
    for c in &released {
        let whole = Condition {
            release_at: None,
            ..c.clone()
        };
        if !families.contains(&whole) {
            families.push(whole);
        }
    }
    let mut series = Vec::new();
    for family in &families {
        let name = family.label();
        series.extend(build(cells, |policy, joint| {
            let mut points: Vec<(f64, &Cell)> = cells
                .fault_free(policy)
                .map(|c| (0.0, c))
                .into_iter()
                .collect();
            points.extend(
                released
                    .iter()
                    .filter(|c| c.fault == family.fault && c.level == family.level)
                    .filter_map(|c| {
                        Some((c.release_at? as f64, cells.get(policy, c, Some(joint))?))
                    }),
            );
            (name.clone(), points, cells.get(policy, family, Some(joint)))
        }));
    }
    Ok(chart(
        sweep_id,
        "accumulation",
        "Fault accumulation: success after release",
        "step the fault is released at (0 = fault-free)",
        &series,
    ))
}

/// One series per (policy, joint) with at least one faulted point; `points` gives its name
/// suffix, points and reference.
fn build<'a>(
    cells: &'a Cells,
    points: impl Fn(&super::Policy, u8) -> (String, Vec<(f64, &'a Cell)>, Option<&'a Cell>),
) -> Vec<Series<'a>> {
    let policies = cells.policies();
    let mut out = Vec::new();
    for (p, policy) in policies.iter().enumerate() {
        for joint in cells.joints() {
            let (name, pts, reference) = points(policy, joint);
            if !pts.iter().any(|(_, c)| c.joint.is_some()) {
                continue;
            }
            let mut label = format!("j{joint}");
            if !name.is_empty() {
                label.push(' ');
                label.push_str(&name);
            }
            if policies.len() > 1 {
                label.push_str(&format!(" · {}", policy.label()));
            }
            out.push(Series {
                label,
                joint,
                colour: JOINT_COLOURS[usize::from(joint) % JOINT_COLOURS.len()],
                dash: POLICY_DASHES[p % POLICY_DASHES.len()],
                points: pts,
                reference,
            });
        }
    }
    out
}

fn chart(
    sweep_id: i64,
    figure: &'static str,
    title: &str,
    x_label: &str,
    series: &[Series],
) -> String {
    let max_x = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    let x = Scale {
        lo: 0.0,
        hi: max_x * 1.05,
        p0: LEFT,
        p1: LEFT + PLOT_W,
    };
    let y = Scale {
        lo: 0.0,
        hi: 1.0,
        p0: TOP + PLOT_H,
        p1: TOP,
    };
    let mut svg = Svg::new(
        W,
        H,
        &[
            ("data-figure", figure.into()),
            ("data-sweep", (sweep_id as f64).into()),
        ],
    );
    svg.text_with(
        LEFT,
        26.0,
        15.0,
        "start",
        &format!("{title} · sweep {sweep_id}"),
        &[("font-weight", "bold".into())],
    );
    y_axis(
        &mut svg,
        y,
        LEFT,
        LEFT + PLOT_W,
        true,
        "success rate (Wilson 95%)",
    );
    let mut ticks = x.ticks(6);
    if figure == "friction-curve" && !ticks.contains(&1.0) {
        ticks.insert(0, 1.0);
        ticks.retain(|&t| t == 1.0 || x.at(t) - x.at(1.0) > 24.0);
    }
    x_axis(&mut svg, x, TOP + PLOT_H, x_label, &ticks);
    let k = series.len() as f64;
    for (i, s) in series.iter().enumerate() {
        // Overlapping whiskers of series that share an x are spread by a few pixels.
        let dx = (i as f64 - (k - 1.0) / 2.0) * 3.0;
        svg.open(
            "g",
            &[
                ("class", "series".into()),
                ("data-series", Attr::O(s.label.clone())),
                ("data-joint", f64::from(s.joint).into()),
            ],
        );
        if let Some(r) = s.reference
            && let Some(rate) = r.row.rate
        {
            let mut attrs: Vec<(&str, Attr)> = vec![
                ("class", "reference".into()),
                ("x1", LEFT.into()),
                ("x2", (LEFT + PLOT_W).into()),
                ("y1", y.at(rate).into()),
                ("y2", y.at(rate).into()),
                ("stroke", s.colour.into()),
                ("stroke-width", 1.5.into()),
                ("stroke-dasharray", "1 4".into()),
            ];
            attrs.extend(stat_attrs(&r.row));
            svg.open("g", &[]);
            svg.title(&format!(
                "{} for the whole episode: {}",
                s.label,
                stat_text(&r.row)
            ));
            svg.elem("line", &attrs);
            svg.close();
        }
        let drawn: Vec<&(f64, &Cell)> =
            s.points.iter().filter(|p| p.1.row.rate.is_some()).collect();
        if drawn.len() > 1 {
            let path: Vec<String> = drawn
                .iter()
                .map(|(px, c)| {
                    format!(
                        "{:.2},{:.2}",
                        x.at(*px) + dx,
                        y.at(c.row.rate.unwrap_or(0.0))
                    )
                })
                .collect();
            svg.elem(
                "polyline",
                &[
                    ("points", path.join(" ").into()),
                    ("fill", "none".into()),
                    ("stroke", s.colour.into()),
                    ("stroke-width", 2.0.into()),
                    ("stroke-dasharray", s.dash.into()),
                ],
            );
        }
        for (px, c) in drawn {
            let cx = x.at(*px) + dx;
            let (Some(rate), Some(lo), Some(hi)) = (c.row.rate, c.row.ci95_low, c.row.ci95_high)
            else {
                continue;
            };
            let mut attrs: Vec<(&str, Attr)> = vec![
                ("class", "point".into()),
                ("cx", cx.into()),
                ("cy", y.at(rate).into()),
                ("r", 4.0.into()),
                ("fill", s.colour.into()),
                ("data-x", (*px).into()),
                ("data-fault", Attr::O(c.condition.fault.clone())),
            ];
            attrs.extend(stat_attrs(&c.row));
            svg.open("g", &[]);
            svg.title(&format!(
                "{} at {}: {}",
                s.label,
                super::svg::tick_label(*px),
                stat_text(&c.row)
            ));
            let whisker = [("stroke", Attr::S(s.colour)), ("class", "interval".into())];
            svg.line((cx, y.at(lo)), (cx, y.at(hi)), &whisker);
            svg.line((cx - 3.0, y.at(lo)), (cx + 3.0, y.at(lo)), &whisker);
            svg.line((cx - 3.0, y.at(hi)), (cx + 3.0, y.at(hi)), &whisker);
            svg.elem("circle", &attrs);
            svg.close();
        }
        svg.close();
    }
    let mut entries: Vec<LegendEntry> = series
        .iter()
        .map(|s| LegendEntry {
            label: s.label.clone(),
            colour: s.colour.into(),
            dash: Some(s.dash.into()),
        })
        .collect();
    if series.iter().any(|s| s.reference.is_some()) {
        entries.push(LegendEntry {
            label: "dotted: fault for the whole episode".into(),
            colour: "#6b7585".into(),
            dash: Some("1 4".into()),
        });
    }
    entries.push(LegendEntry {
        label: "whiskers: Wilson 95%".into(),
        colour: "#6b7585".into(),
        dash: Some(String::new()),
    });
    legend(&mut svg, LEFT + PLOT_W + 20.0, TOP, &entries);
    svg.finish()
}
