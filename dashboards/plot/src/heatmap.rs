//! Success rate per joint × fault level, one panel per policy.

use super::svg::{Attr, Svg, rate_colour};
use super::{Cell, Cells, stat_attrs, stat_text};
use crate::error::{Error, Result};

const LEFT: f64 = 64.0;
const COL: f64 = 84.0;
const ROW: f64 = 30.0;
const HEADER: f64 = 44.0;
const GAP: f64 = 26.0;

pub(super) fn heatmap(sweep_id: i64, cells: &Cells) -> Result<String> {
    let policies = cells.policies();
    if policies.is_empty() {
        return Err(Error::NoData(format!(
            "sweep {sweep_id} has no cells to draw"
        )));
    }
    let conditions = cells.conditions(|_| true);
    let joints = cells.joints();
    let rows = joints.len().max(1) as f64;
    let panel_h = HEADER + rows * ROW + GAP;
    let width = LEFT + COL * (1 + conditions.len()) as f64 + 40.0;
    let height = 44.0 + panel_h * policies.len() as f64 + 40.0;
    let mut svg = Svg::new(
        width.max(420.0),
        height,
        &[
            ("data-figure", "heatmap".into()),
            ("data-sweep", (sweep_id as f64).into()),
        ],
    );
    svg.text_with(
        LEFT,
        24.0,
        15.0,
        "start",
        &format!("Success rate by joint and fault · sweep {sweep_id}"),
        &[("font-weight", "bold".into())],
    );
    for (p, policy) in policies.iter().enumerate() {
        let top = 44.0 + panel_h * p as f64;
        svg.open(
            "g",
            &[
                ("class", "panel".into()),
                ("data-backbone", Attr::O(policy.backbone.clone())),
                ("data-calibrator", Attr::O(policy.calibrator.clone())),
            ],
        );
        svg.text_with(
            LEFT,
            top + 14.0,
            13.0,
            "start",
            &policy.label(),
            &[("font-weight", "bold".into())],
        );
        let grid_top = top + HEADER;
        svg.text(
            LEFT + COL / 2.0,
            grid_top - 8.0,
            11.0,
            "middle",
            "fault-free",
        );
        for (c, cond) in conditions.iter().enumerate() {
            let x = LEFT + COL * (c + 1) as f64 + COL / 2.0;
            svg.text(x, grid_top - 8.0, 11.0, "middle", &cond.label());
        }
        for (r, &j) in joints.iter().enumerate() {
            let y = grid_top + ROW * r as f64;
            svg.text(
                LEFT - 10.0,
                y + ROW / 2.0 + 4.0,
                12.0,
                "end",
                &format!("j{j}"),
            );
        }
        // The fault-free cell spans every joint's row: it has no joint.
        if let Some(ff) = cells.fault_free(policy) {
            cell(&mut svg, ff, LEFT, grid_top, COL, ROW * rows);
        }
        for (c, cond) in conditions.iter().enumerate() {
            for (r, &j) in joints.iter().enumerate() {
                let (x, y) = (LEFT + COL * (c + 1) as f64, grid_top + ROW * r as f64);
                match cells.get(policy, cond, Some(j)) {
                    Some(found) => cell(&mut svg, found, x, y, COL, ROW),
                    None => svg.elem(
                        "rect",
                        &[
                            ("class", "empty".into()),
                            ("x", x.into()),
                            ("y", y.into()),
                            ("width", COL.into()),
                            ("height", ROW.into()),
                            ("fill", "#f3f4f6".into()),
                            ("stroke", "#ffffff".into()),
                        ],
                    ),
                }
            }
        }
        svg.close();
    }
    colour_bar(&mut svg, LEFT, height - 30.0);
    Ok(svg.finish())
}

fn cell(svg: &mut Svg, c: &Cell, x: f64, y: f64, w: f64, h: f64) {
    let mut attrs: Vec<(&str, Attr)> = vec![
        ("class", "cell".into()),
        ("data-backbone", Attr::O(c.policy.backbone.clone())),
        ("data-calibrator", Attr::O(c.policy.calibrator.clone())),
        ("data-fault", Attr::O(c.condition.fault.clone())),
    ];
    if let Some(l) = c.condition.level {
        attrs.push(("data-level", l.into()));
    }
    if let Some(n) = c.condition.release_at {
        attrs.push(("data-release-at", (n as f64).into()));
    }
    if let Some(j) = c.joint {
        attrs.push(("data-joint", f64::from(j).into()));
    }
    attrs.extend(stat_attrs(&c.row));
    svg.open("g", &attrs);
    let who = match c.joint {
        Some(j) => format!("j{j} {}", c.condition.label()),
        None => "fault-free".into(),
    };
    svg.title(&format!(
        "{who} · {}: {}",
        c.policy.label(),
        stat_text(&c.row)
    ));
    svg.elem(
        "rect",
        &[
            ("x", x.into()),
            ("y", y.into()),
            ("width", w.into()),
            ("height", h.into()),
            ("fill", rate_colour(c.row.rate).into()),
            ("stroke", "#ffffff".into()),
        ],
    );
    let label = c
        .row
        .rate
        .map_or("–".to_owned(), |r| format!("{:.1}", r * 100.0));
    svg.text(x + w / 2.0, y + h / 2.0 + 4.0, 12.0, "middle", &label);
    svg.close();
}

/// A horizontal 0–100% colour bar.
fn colour_bar(svg: &mut Svg, x: f64, y: f64) {
    svg.open("g", &[("class", "colour-bar".into())]);
    let steps = 20;
    let w = 160.0 / steps as f64;
    for i in 0..steps {
        let r = (i as f64 + 0.5) / steps as f64;
        svg.elem(
            "rect",
            &[
                ("x", (x + w * i as f64).into()),
                ("y", y.into()),
                ("width", (w + 0.5).into()),
                ("height", 10.0.into()),
                ("fill", rate_colour(Some(r)).into()),
            ],
        );
    }
    svg.text(x, y + 23.0, 10.0, "middle", "0%");
    svg.text(x + 80.0, y + 23.0, 10.0, "middle", "50%");
    svg.text(x + 160.0, y + 23.0, 10.0, "middle", "100%");
    svg.text(
        x + 172.0,
        y + 9.0,
        10.0,
        "start",
        "success rate (%) · hover a cell for n and its Wilson 95% interval",
    );
    svg.close();
}
