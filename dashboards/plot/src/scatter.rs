//! The regime encoder's latents projected to 2-D: one panel per fault kind (lock, friction,
//! ...), points coloured by faulted joint, the fault-free latents in grey in every panel as the
//! reference. All panels share the projection and the axes.

use faultgrid_schemas::api::{EmbeddingPoint, EmbeddingReport};

use super::svg::{Attr, JOINT_COLOURS, LegendEntry, Scale, Svg, legend, x_axis, y_axis};
use crate::error::{Error, Result};

const LEFT: f64 = 70.0;
const PANEL_W: f64 = 330.0;
const GAP: f64 = 90.0;
const TOP: f64 = 64.0;
const PLOT_H: f64 = 300.0;
const FAULT_FREE: &str = "#9aa3ad";

/// The SVG of `report`: `g.panel` per fault kind, `circle.point` per latent with its `data-*`
/// (fault, joint, task, init, step, x, y).
pub fn embedding(report: &EmbeddingReport) -> Result<String> {
    let mut kinds: Vec<&str> = Vec::new();
    for p in &report.points {
        if p.kind != "none" && !kinds.contains(&p.kind.as_str()) {
            kinds.push(&p.kind);
        }
    }
    if kinds.is_empty() {
        return Err(Error::NoData(
            "no faulted rollouts to show: give faults other than `none`".into(),
        ));
    }
    let (x, y) = bounds(&report.points);
    let width = LEFT + (PANEL_W + GAP) * kinds.len() as f64 + 170.0;
    let height = TOP + PLOT_H + 60.0;
    let mut svg = Svg::new(
        width,
        height,
        &[
            ("data-figure", "embedding".into()),
            ("data-encoder", Attr::O(report.encoder.clone())),
        ],
    );
    svg.text_with(
        LEFT,
        24.0,
        15.0,
        "start",
        &format!(
            "Regime-encoder latents u (d = {}), first two principal components · checkpoint {}",
            report.latent_dim,
            &report.encoder[..12.min(report.encoder.len())]
        ),
        &[("font-weight", "bold".into())],
    );
    svg.text(
        LEFT,
        42.0,
        11.0,
        "start",
        &format!(
            "rollouts of {} with no calibrator, one point per chunk boundary",
            report.backbone
        ),
    );
    let mut joints: Vec<u8> = report.points.iter().filter_map(|p| p.joint).collect();
    joints.sort_unstable();
    joints.dedup();
    for (k, kind) in kinds.iter().enumerate() {
        let left = LEFT + (PANEL_W + GAP) * k as f64;
        let xs = Scale {
            lo: x.0,
            hi: x.1,
            p0: left,
            p1: left + PANEL_W,
        };
        let ys = Scale {
            lo: y.0,
            hi: y.1,
            p0: TOP + PLOT_H,
            p1: TOP,
        };
        svg.open(
            "g",
            &[("class", "panel".into()), ("data-kind", Attr::S(kind))],
        );
        svg.text_with(
            left,
            TOP - 6.0,
            13.0,
            "start",
            kind,
            &[("font-weight", "bold".into())],
        );
        y_axis(
            &mut svg,
            ys,
            left,
            left + PANEL_W,
            false,
            &format!("PC2 ({:.0}% of variance)", report.explained[1] * 100.0),
        );
        x_axis(
            &mut svg,
            xs,
            TOP + PLOT_H,
            &format!("PC1 ({:.0}% of variance)", report.explained[0] * 100.0),
            &xs.ticks(5),
        );
        // Fault-free first, underneath.
        for p in report.points.iter().filter(|p| p.kind == "none") {
            point(&mut svg, p, xs, ys, FAULT_FREE);
        }
        for p in report.points.iter().filter(|p| p.kind == *kind) {
            let colour = p
                .joint
                .map_or(FAULT_FREE, |j| JOINT_COLOURS[usize::from(j) % 7]);
            point(&mut svg, p, xs, ys, colour);
        }
        svg.close();
    }
    let mut entries = vec![LegendEntry {
        label: "fault-free".into(),
        colour: FAULT_FREE.into(),
        dash: None,
    }];
    entries.extend(joints.iter().map(|&j| LegendEntry {
        label: format!("j{j} faulted"),
        colour: JOINT_COLOURS[usize::from(j) % 7].into(),
        dash: None,
    }));
    legend(
        &mut svg,
        LEFT + (PANEL_W + GAP) * kinds.len() as f64,
        TOP,
        &entries,
    );
    Ok(svg.finish())
}

/// Data bounds with a 5% margin (x, then y).
fn bounds(points: &[EmbeddingPoint]) -> ((f64, f64), (f64, f64)) {
    let span = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let pad = ((hi - lo) * 0.05).max(1e-9);
        (lo - pad, hi + pad)
    };
    (
        span(&mut points.iter().map(|p| p.x)),
        span(&mut points.iter().map(|p| p.y)),
    )
}

fn point(svg: &mut Svg, p: &EmbeddingPoint, xs: Scale, ys: Scale, colour: &str) {
    let mut attrs: Vec<(&str, Attr)> = vec![
        ("class", "point".into()),
        ("cx", xs.at(p.x).into()),
        ("cy", ys.at(p.y).into()),
        ("r", 2.5.into()),
        ("fill", Attr::O(colour.to_owned())),
        ("fill-opacity", Attr::S("0.7")),
        ("data-fault", Attr::O(p.fault.clone())),
        ("data-task", Attr::O(p.task.clone())),
        ("data-init", (p.init as f64).into()),
        ("data-step", (p.step as f64).into()),
        ("data-x", p.x.into()),
        ("data-y", p.y.into()),
    ];
    if let Some(j) = p.joint {
        attrs.push(("data-joint", f64::from(j).into()));
    }
    svg.elem("circle", &attrs);
}
