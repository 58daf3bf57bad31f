//! Grid expansion: a [`SweepSpec`] becomes content-addressed cells, and a cell's episodes become
//! jobs (shards). Pure functions; the store persists what they return.

use std::collections::BTreeMap;

use faultgrid_schemas::CalibratorSpec;
use faultgrid_schemas::api::SkippedCells;
use faultgrid_schemas::messages::{CellDescription, CellId, SEED_RULE};
use faultgrid_schemas::sweep::{FaultAxis, SweepSpec};
use faultgrid_schemas::{FaultSpec, Suite, TaskId};

/// One cell of a sweep's grid, with the columns results are grouped by.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedCell {
    /// Content address.
    pub id: CellId,
    /// What workers run.
    pub description: CellDescription,
    /// Suite (grouping column).
    pub suite: Suite,
    /// Fault kind name (grouping column).
    pub fault_kind: &'static str,
    /// Faulted joint; `None` for the fault-free cell.
    pub joint: Option<u8>,
    /// Fault level; `None` for none and lock.
    pub level: Option<f64>,
    /// The step the fault is released at (schedule `@0..N`); `None` for the whole episode.
    pub release_at: Option<u32>,
}

/// The expanded grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Cells to run, in (suite, task, backbone, calibrator, fault, level, release_at, joint)
    /// order.
    pub cells: Vec<PlannedCell>,
    /// Cells left out, grouped by (calibrator, fault kind).
    pub skipped: Vec<SkippedCells>,
}

impl Grid {
    /// Number of cells skipped.
    pub fn skipped_cells(&self) -> u64 {
        self.skipped.iter().map(|s| s.cells).sum()
    }
}

/// Expands `spec` into cells all addressed under `scene_pack` ([`expand_with`]).
pub fn expand(spec: &SweepSpec, scene_pack: &str) -> Grid {
    expand_with(spec, |_| scene_pack)
}

/// Expands `spec` into cells, each addressed under the scene pack `scene_pack` gives its task
/// (the orchestrator's: the task's own hash from the pack's manifest).
///
/// The fault-free cell exists once per (suite, task, backbone, calibrator), not once per joint;
/// a (calibrator, fault kind) pair that [`CalibratorSpec::skip_reason`] rules out is skipped and counted.
/// `spec` is assumed valid ([`SweepSpec::validate`]).
pub fn expand_with<'a>(spec: &SweepSpec, scene_pack: impl Fn(TaskId) -> &'a str) -> Grid {
    let mut cells = Vec::new();
    let skipped = walk(spec, |task, backbone, calibrator, fault| {
        cells.push(plan(
            spec,
            scene_pack(task),
            task,
            backbone,
            calibrator,
            fault,
        ));
    });
    Grid { cells, skipped }
}

/// The number of cells [`expand`] makes of `spec`, and the skipped ones, without making them:
/// what a launch checks against its size limit before it builds anything.
pub fn count(spec: &SweepSpec) -> (u64, Vec<SkippedCells>) {
    let mut n = 0u64;
    let skipped = walk(spec, |_, _, _, _| n += 1);
    (n, skipped)
}

/// Calls `cell` for every cell of `spec`'s grid, in [`Grid::cells`] order; returns the skipped
/// ones.
fn walk(
    spec: &SweepSpec,
    mut cell: impl FnMut(TaskId, &str, &CalibratorSpec, FaultSpec),
) -> Vec<SkippedCells> {
    let mut skipped: BTreeMap<(String, &'static str), (u64, &'static str)> = BTreeMap::new();
    for &suite in &spec.suites {
        for index in spec.tasks.indices(suite) {
            let task = TaskId { suite, index };
            for backbone in &spec.backbones {
                for calibrator in &spec.calibrators {
                    for axis in &spec.faults {
                        let joints: Vec<Option<u8>> = match axis {
                            FaultAxis::None {} => vec![None],
                            _ => spec.joints.iter().map(|&j| Some(j)).collect(),
                        };
                        for (kind, schedule) in axis
                            .kinds()
                            .into_iter()
                            .flat_map(|k| axis.schedules().into_iter().map(move |s| (k, s)))
                        {
                            for &joint in &joints {
                                if let Some(reason) = calibrator.skip_reason(&kind) {
                                    let entry = skipped
                                        .entry((calibrator.to_string(), kind.name()))
                                        .or_insert((0, reason));
                                    entry.0 += 1;
                                    continue;
                                }
                                let fault = match joint {
                                    Some(j) => FaultSpec {
                                        schedule,
                                        ..FaultSpec::new(kind, j)
                                    },
                                    None => FaultSpec::NONE,
                                };
                                cell(task, backbone, calibrator, fault);
                            }
                        }
                    }
                }
            }
        }
    }
    skipped
        .into_iter()
        .map(|((calibrator, fault), (cells, reason))| SkippedCells {
            calibrator,
            fault: fault.to_owned(),
            cells,
            reason: reason.to_owned(),
        })
        .collect()
}

fn plan(
    spec: &SweepSpec,
    scene_pack: &str,
    task: TaskId,
    backbone: &str,
    calibrator: &CalibratorSpec,
    fault: FaultSpec,
) -> PlannedCell {
    let description = CellDescription {
        task,
        fault,
        backbone: backbone.to_owned(),
        backbone_config: spec.backbone_config_of(backbone),
        calibrator: calibrator.clone(),
        calibrator_checkpoint: spec.calibrator_checkpoint_of(calibrator).to_owned(),
        seed: spec.seed,
        seed_rule: SEED_RULE.to_owned(),
        scene_pack: scene_pack.to_owned(),
        stop_stalled: spec.stop_stalled,
    };
    PlannedCell {
        id: description.id(),
        suite: task.suite,
        fault_kind: fault.kind.name(),
        joint: fault.joint,
        level: fault.level(),
        release_at: fault.schedule.and_then(|s| s.end),
        description,
    }
}

/// The shards `[first, first + count)` covering episodes `[from, to)`, `size` at a time.
pub fn shards(from: u32, to: u32, size: u32) -> impl Iterator<Item = (u32, u32)> {
    let size = size.max(1);
    (from..to)
        .step_by(size as usize)
        .map(move |first| (first, size.min(to - first)))
}

/// The mask of a job's first `count` episodes.
pub fn full_mask(count: u32) -> u64 {
    if count >= 64 {
        u64::MAX
    } else {
        (1u64 << count) - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_exactly() {
        assert_eq!(
            shards(0, 25, 10).collect::<Vec<_>>(),
            vec![(0, 10), (10, 10), (20, 5)]
        );
        assert_eq!(shards(20, 50, 30).collect::<Vec<_>>(), vec![(20, 30)]);
        assert_eq!(shards(50, 50, 10).count(), 0);
        assert_eq!(full_mask(3), 0b111);
        assert_eq!(full_mask(64), u64::MAX);
    }

    #[test]
    fn release_at_makes_one_scheduled_cell_per_step_and_joint() {
        let spec = SweepSpec::from_toml_str(
            r#"
            name = "acc"
            suites = ["libero_spatial"]
            tasks = [0]
            episodes = 1
            joints = [1, 4]
            faults = [{ kind = "none" }, { kind = "lock" }, { kind = "lock", release_at = [20, 80] }]
            backbones = ["scripted"]
            "#,
        )
        .unwrap();
        let grid = expand(&spec, "pack");
        let cells: Vec<(String, Option<u32>)> = grid
            .cells
            .iter()
            .map(|c| (c.description.fault.to_string(), c.release_at))
            .collect();
        let want = [
            ("none", None),
            ("lock:j1", None),
            ("lock:j4", None),
            ("lock:j1@0..20", Some(20)),
            ("lock:j4@0..20", Some(20)),
            ("lock:j1@0..80", Some(80)),
            ("lock:j4@0..80", Some(80)),
        ];
        assert_eq!(
            cells,
            want.map(|(f, r)| (f.to_owned(), r)).to_vec(),
            "{cells:?}"
        );
        // A scheduled lock is its own cell, not the whole-episode one.
        let ids: std::collections::BTreeSet<_> = grid.cells.iter().map(|c| &c.id).collect();
        assert_eq!(ids.len(), grid.cells.len());
    }
}
