//! Normalised usage-weighted sensitivity per joint beside lock success per joint.

use faultgrid_schemas::api::{RateSummary, SensitivityGroup, SensitivityReport};

use super::svg::{Attr, LegendEntry, Scale, Svg, legend, y_axis};
use super::{Policy, stat_attrs, stat_text};
use crate::error::{Error, Result};

const LEFT: f64 = 70.0;
const GROUP: f64 = 64.0;
const BAR: f64 = 22.0;
const PANEL_H: f64 = 290.0;
const PLOT_H: f64 = 200.0;
const SENSITIVITY: &str = "#4e79a7";
const LOCK: &str = "#f28e2b";

pub(super) fn sensitivity(report: &SensitivityReport) -> Result<String> {
    let groups: Vec<&SensitivityGroup> = report.groups.iter().filter(|g| g.episodes > 0).collect();
    if groups.is_empty() {
        let without: u64 = report
            .groups
            .iter()
            .map(|g| g.episodes_without_metrics)
            .sum();
        let why = if without > 0 {
            format!(
                "its {without} successful fault-free episodes were recorded by workers that predate the sensitivity metrics: rerun them with this version"
            )
        } else {
            "it needs successful fault-free episodes: include { kind = \"none\" } in its faults"
                .into()
        };
        return Err(Error::NoData(format!(
            "sweep {} has no sensitivity to draw: {why}",
            report.sweep_id
        )));
    }
    let width = LEFT + GROUP * 7.0 + 220.0;
    let height = 40.0 + PANEL_H * groups.len() as f64;
    let mut svg = Svg::new(
        width,
        height,
        &[
            ("data-figure", "sensitivity".into()),
            ("data-sweep", (report.sweep_id as f64).into()),
        ],
    );
    svg.text_with(
        LEFT,
        24.0,
        15.0,
        "start",
        &format!(
            "Usage-weighted end-effector sensitivity · sweep {}",
            report.sweep_id
        ),
        &[("font-weight", "bold".into())],
    );
    for (p, g) in groups.iter().enumerate() {
        let top = 40.0 + PANEL_H * p as f64;
        let policy = Policy {
            backbone: g.backbone.clone(),
            calibrator: g.calibrator.clone(),
        };
        svg.open(
            "g",
            &[
                ("class", "panel".into()),
                ("data-backbone", Attr::O(g.backbone.clone())),
                ("data-calibrator", Attr::O(g.calibrator.clone())),
                ("data-episodes", (g.episodes as f64).into()),
            ],
        );
        svg.text_with(
            LEFT,
            top + 16.0,
            13.0,
            "start",
            &format!(
                "{} ({} successful fault-free episodes)",
                policy.label(),
                g.episodes
            ),
            &[("font-weight", "bold".into())],
        );
        let y = Scale {
            lo: 0.0,
            hi: 1.0,
            p0: top + 36.0 + PLOT_H,
            p1: top + 36.0,
        };
        let right = LEFT + GROUP * 7.0;
        y_axis(
            &mut svg,
            y,
            LEFT,
            right,
            false,
            "normalised S · success rate",
        );
        for j in &g.joints {
            let x0 = LEFT + GROUP * f64::from(j.joint) + (GROUP - 2.0 * BAR) / 2.0;
            svg.open("g", &[]);
            svg.title(&format!(
                "j{}: usage ū = {:.3}, κ̄ = {:.3} m/rad, S = {:.4}, normalised {:.3}",
                j.joint, j.usage, j.kappa, j.sensitivity, j.normalised
            ));
            svg.elem(
                "rect",
                &[
                    ("class", "bar sensitivity".into()),
                    ("x", x0.into()),
                    ("y", y.at(j.normalised).into()),
                    ("width", BAR.into()),
                    ("height", (y.at(0.0) - y.at(j.normalised)).into()),
                    ("fill", SENSITIVITY.into()),
                    ("data-joint", f64::from(j.joint).into()),
                    ("data-value", j.normalised.into()),
                    ("data-usage", j.usage.into()),
                    ("data-kappa", j.kappa.into()),
                ],
            );
            svg.close();
            if let Some(lock) = &j.lock {
                lock_bar(&mut svg, y, x0 + BAR, j.joint, lock);
            }
            svg.text(
                x0 + BAR,
                y.at(0.0) + 16.0,
                12.0,
                "middle",
                &format!("j{}", j.joint),
            );
        }
        svg.line(
            (LEFT, y.at(0.0)),
            (right, y.at(0.0)),
            &[("stroke", "#1d2430".into())],
        );
        legend(
            &mut svg,
            right + 16.0,
            top + 40.0,
            &[
                LegendEntry {
                    label: "sensitivity S(j) / max S".into(),
                    colour: SENSITIVITY.into(),
                    dash: None,
                },
                LegendEntry {
                    label: "success, joint locked".into(),
                    colour: LOCK.into(),
                    dash: None,
                },
                LegendEntry {
                    label: "whiskers: Wilson 95%".into(),
                    colour: "#1d2430".into(),
                    dash: Some(String::new()),
                },
            ],
        );
        svg.close();
    }
    Ok(svg.finish())
}

fn lock_bar(svg: &mut Svg, y: Scale, x: f64, joint: u8, lock: &RateSummary) {
    svg.open("g", &[]);
    svg.title(&format!("j{joint} locked: {}", stat_text(lock)));
    let rate = lock.rate.unwrap_or(0.0);
    let mut attrs: Vec<(&str, Attr)> = vec![
        ("class", "bar lock".into()),
        ("x", x.into()),
        ("y", y.at(rate).into()),
        ("width", BAR.into()),
        ("height", (y.at(0.0) - y.at(rate)).into()),
        ("fill", LOCK.into()),
        ("data-joint", f64::from(joint).into()),
    ];
    attrs.extend(stat_attrs(lock));
    svg.elem("rect", &attrs);
    if let (Some(lo), Some(hi)) = (lock.ci95_low, lock.ci95_high) {
        let cx = x + BAR / 2.0;
        let w = [("stroke", Attr::S("#1d2430")), ("class", "interval".into())];
        svg.line((cx, y.at(lo)), (cx, y.at(hi)), &w);
        svg.line((cx - 4.0, y.at(lo)), (cx + 4.0, y.at(lo)), &w);
        svg.line((cx - 4.0, y.at(hi)), (cx + 4.0, y.at(hi)), &w);
    }
    svg.close();
}
