//! `faultgrid sweep diff`: two arms on the same grid positions and init states, paired episode by
//! episode, per cell and per fault family, with Holm's step-down control of the family-wise error
//! rate, and a verdict a CI job can gate on.
//!
//! An arm is a sweep's episodes, or the episodes of one backbone or calibrator within a sweep.
//! Two cells match when they sit at the same grid position: task, fault and whichever of
//! backbone and calibrator the comparison does not vary. Matched cells with the same content
//! address are the same cell (cells are shared between sweeps), so they are counted apart and
//! not tested. Pure: the command fetches episode pages and calls [`diff`].

use std::collections::BTreeMap;

use faultgrid_schemas::EpisodeOutcome;
use faultgrid_schemas::api::EpisodeRecord;

use crate::stats::Paired;

/// The family-wise error rate the verdicts keep.
pub const ALPHA: f64 = 0.05;

/// What the two arms differ in, so what a grid position is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Varying {
    /// Two sweeps: a position is (task, fault, backbone, calibrator).
    Sweep,
    /// Two backbones of one sweep: (task, fault, calibrator).
    Backbone,
    /// Two calibrators of one sweep: (task, fault, backbone).
    Calibrator,
}

/// One tested comparison (a cell or a fault family).
#[derive(Debug, Clone, PartialEq)]
pub struct Compared {
    /// `task fault [backbone] [calibrator]` for a cell, `lock`, `range 0.05`, … for a family.
    pub name: String,
    /// A's and B's outcomes on the same episodes (A is arm `a` of [`diff`]).
    pub pairs: Paired,
    /// The exact McNemar p-value.
    pub p: f64,
    /// Holm's adjusted p-value among the comparisons of its kind (cells, or families).
    pub p_holm: f64,
}

impl Compared {
    /// B worse than A at the family-wise level [`ALPHA`].
    pub fn regressed(&self) -> bool {
        self.p_holm < ALPHA && self.pairs.only_a > self.pairs.only_b
    }

    /// B better than A at the family-wise level.
    pub fn improved(&self) -> bool {
        self.p_holm < ALPHA && self.pairs.only_b > self.pairs.only_a
    }
}

/// The comparison of two arms.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Diff {
    /// Per matched grid position with different cells and at least one shared episode.
    pub cells: Vec<Compared>,
    /// Per fault family (`none`, `lock`, `range 0.05`, `friction 300`, …): every pair of its cells.
    pub families: Vec<Compared>,
    /// Matched positions where both arms hold the very same cell (nothing to compare).
    pub same_cells: usize,
    /// Positions only A has, and only B has.
    pub unmatched: (usize, usize),
}

impl Diff {
    /// Cells and families where B is worse than A after Holm's correction.
    pub fn regressions(&self) -> usize {
        self.cells
            .iter()
            .chain(&self.families)
            .filter(|c| c.regressed())
            .count()
    }
}

/// `lock`, `range 0.05`, `friction 300`, `none`: the study's rows (a fault string's kind and level).
pub fn family_of(fault: &str) -> String {
    let (body, _schedule) = fault.split_once('@').unwrap_or((fault, ""));
    let parts: Vec<&str> = body.split(':').collect();
    match parts[..] {
        [kind, _joint, level, ..] => format!("{kind} {level}"),
        [kind, ..] => kind.to_owned(),
        [] => fault.to_owned(),
    }
}

type Position = (String, String, String, String);

fn position(e: &EpisodeRecord, varying: Varying) -> Position {
    let keep = |v: Varying, s: &str| {
        if varying == v {
            String::new()
        } else {
            s.to_owned()
        }
    };
    (
        e.task.clone(),
        e.fault.clone(),
        keep(Varying::Backbone, &e.backbone),
        keep(Varying::Calibrator, &e.calibrator),
    )
}

/// Each position's cell id and outcomes by episode.
fn by_position(
    arm: &[EpisodeRecord],
    varying: Varying,
) -> BTreeMap<Position, (String, BTreeMap<u32, bool>)> {
    let mut out: BTreeMap<Position, (String, BTreeMap<u32, bool>)> = BTreeMap::new();
    for e in arm {
        let success = match e.outcome {
            EpisodeOutcome::Success => true,
            EpisodeOutcome::TaskFailure => false,
            EpisodeOutcome::InfraError { .. } => continue,
        };
        out.entry(position(e, varying))
            .or_insert_with(|| (e.cell_id.0.clone(), BTreeMap::new()))
            .1
            .insert(e.episode, success);
    }
    out
}

/// Holm's step-down adjusted p-values, in the input's order.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]));
    let mut adjusted = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        adjusted[i] = running;
    }
    adjusted
}

fn tested(mut items: Vec<(String, Paired)>) -> Vec<Compared> {
    items.retain(|(_, p)| p.n() > 0);
    let p: Vec<f64> = items.iter().map(|(_, pairs)| pairs.p_value()).collect();
    let adjusted = holm(&p);
    items
        .into_iter()
        .zip(p.into_iter().zip(adjusted))
        .map(|((name, pairs), (p, p_holm))| Compared {
            name,
            pairs,
            p,
            p_holm,
        })
        .collect()
}

/// Compares arm `b` with arm `a` (the baseline).
pub fn diff(a: &[EpisodeRecord], b: &[EpisodeRecord], varying: Varying) -> Diff {
    let (pa, pb) = (by_position(a, varying), by_position(b, varying));
    let mut out = Diff {
        unmatched: (
            pa.keys().filter(|k| !pb.contains_key(*k)).count(),
            pb.keys().filter(|k| !pa.contains_key(*k)).count(),
        ),
        ..Diff::default()
    };
    let mut cells = Vec::new();
    let mut families: BTreeMap<String, Paired> = BTreeMap::new();
    for (pos, (id_a, eps_a)) in &pa {
        let Some((id_b, eps_b)) = pb.get(pos) else {
            continue;
        };
        if id_a == id_b {
            out.same_cells += 1;
            continue;
        }
        let mut pairs = Paired::default();
        for (episode, &sa) in eps_a {
            if let Some(&sb) = eps_b.get(episode) {
                pairs.add(sa, sb);
            }
        }
        *families.entry(family_of(&pos.1)).or_default() += pairs;
        let name = [pos.0.as_str(), &pos.1, &pos.2, &pos.3]
            .iter()
            .filter(|s| !s.is_empty())
            .copied()
            .collect::<Vec<_>>()
            .join(" ");
        cells.push((name, pairs));
    }
    out.cells = tested(cells);
    out.families = tested(families.into_iter().collect());
    out
}

/// The diff as text: families, then the cells Holm's correction leaves significant (or every
/// cell with `all`), and the verdict.
pub fn render_diff(d: &Diff, a: &str, b: &str, all: bool) -> String {
    let mut out = format!(
        "B = {b} against A = {a}: {} matched cells compared, {} identical in both (not tested), {} only in A, {} only in B\n\n",
        d.cells.len(),
        d.same_cells,
        d.unmatched.0,
        d.unmatched.1
    );
    let table = |title: &str, rows: &[&Compared]| {
        let mut t = format!(
            "{title}\n{:<44} {:>6} {:>7} {:>7} {:>8} {:>7} {:>8} {:>8}\n",
            "", "pairs", "A", "B", "B − A", "only A", "only B", "p (Holm)"
        );
        for c in rows {
            let n = c.pairs.n().max(1) as f64;
            let ra = (c.pairs.both + c.pairs.only_a) as f64 / n;
            let rb = (c.pairs.both + c.pairs.only_b) as f64 / n;
            let mark = if c.regressed() {
                "  worse"
            } else if c.improved() {
                "  better"
            } else {
                ""
            };
            t.push_str(&format!(
                "{:<44} {:>6} {:>6.1}% {:>6.1}% {:>+8.1} {:>7} {:>8} {:>8.3}{mark}\n",
                c.name,
                c.pairs.n(),
                100.0 * ra,
                100.0 * rb,
                100.0 * (rb - ra),
                c.pairs.only_a,
                c.pairs.only_b,
                c.p_holm
            ));
        }
        t
    };
    let families: Vec<&Compared> = d.families.iter().collect();
    out.push_str(&table("per fault family", &families));
    let cells: Vec<&Compared> = d.cells.iter().filter(|c| all || c.p_holm < ALPHA).collect();
    out.push('\n');
    if cells.is_empty() {
        out.push_str("no cell differs at a family-wise 5% (Holm); --all lists every cell\n");
    } else {
        out.push_str(&table(
            if all {
                "per cell"
            } else {
                "cells that differ at a family-wise 5% (Holm)"
            },
            &cells,
        ));
    }
    let r = d.regressions();
    out.push_str(&format!(
        "\n{}\n",
        if r == 0 {
            "verdict: no regression".to_owned()
        } else {
            format!("verdict: {r} regressions (B worse than A)")
        }
    ));
    out
}

#[cfg(test)]
mod tests {
    use faultgrid_schemas::messages::{CellId, Provenance};

    use super::*;

    fn ep(cell: &str, task: &str, fault: &str, cal: &str, episode: u32, ok: bool) -> EpisodeRecord {
        EpisodeRecord {
            id: 0,
            cell_id: CellId(cell.into()),
            task: task.into(),
            fault: fault.into(),
            backbone: "bc".into(),
            calibrator: cal.into(),
            episode,
            outcome: if ok {
                EpisodeOutcome::Success
            } else {
                EpisodeOutcome::TaskFailure
            },
            steps: 100,
            wall_time_s: 1.0,
            worker: "w".into(),
            lease_id: 1,
            provenance: Provenance {
                scene_pack: String::new(),
                mujoco_version: String::new(),
                backbone: String::new(),
                calibrator: String::new(),
                calibrator_checkpoint: String::new(),
            },
            metrics: Default::default(),
            recorded_at_ms: 0,
            media: Vec::new(),
        }
    }

    #[test]
    fn holm_matches_its_definition() {
        let adj = holm(&[0.01, 0.04, 0.03, 0.5]);
        // Sorted 0.01, 0.03, 0.04, 0.5 → 4·0.01, max(0.04, 3·0.03), max(0.09, 2·0.04), 0.5.
        let want = [0.04, 0.09, 0.09, 0.5];
        for (g, w) in adj.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{adj:?}");
        }
    }

    #[test]
    fn a_calibrator_that_breaks_one_cell_is_a_regression_and_identical_cells_are_not_tested() {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for e in 0..20 {
            // lock:j1: A solves all, B none: a regression. none: both solve the same.
            a.push(ep("a-lock", "libero_goal/0", "lock:j1", "none", e, true));
            b.push(ep("b-lock", "libero_goal/0", "lock:j1", "jparc", e, false));
            a.push(ep("a-ff", "libero_goal/0", "none", "none", e, e % 2 == 0));
            b.push(ep("b-ff", "libero_goal/0", "none", "jparc", e, e % 2 == 0));
            // range: one discordant pair each way: no difference.
            a.push(ep(
                "a-r",
                "libero_goal/0",
                "range:j0:0.05",
                "none",
                e,
                e == 3,
            ));
            b.push(ep(
                "b-r",
                "libero_goal/0",
                "range:j0:0.05",
                "jparc",
                e,
                e == 4,
            ));
        }
        let d = diff(&a, &b, Varying::Calibrator);
        assert_eq!((d.cells.len(), d.same_cells, d.unmatched), (3, 0, (0, 0)));
        let lock = d.cells.iter().find(|c| c.name.contains("lock")).unwrap();
        assert_eq!((lock.pairs.only_a, lock.pairs.only_b), (20, 0));
        assert!(lock.regressed());
        assert_eq!(d.regressions(), 2, "the lock cell and the lock family");
        let text = render_diff(&d, "none", "jparc", false);
        assert!(text.contains("verdict: 2 regressions"), "{text}");
        assert!(
            !text.contains("range:j0:0.05"),
            "an undecided cell is not listed: {text}"
        );
        // The same cells in both arms: nothing to test.
        let same = diff(&a, &a, Varying::Sweep);
        assert_eq!(
            (same.cells.len(), same.same_cells, same.regressions()),
            (0, 3, 0)
        );
    }
}
