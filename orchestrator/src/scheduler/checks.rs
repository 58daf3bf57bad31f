//! What a worker's report must be to be recorded: the lease's (worker, cell, granted episode),
//! the cell's provenance, and an outcome that can have happened. A report that is not is
//! rejected with the reason and counted by kind ([`Rejections`], `/metrics`).

use faultgrid_schemas::messages::{CellDescription, EpisodeOutcome, EpisodeReport};

use super::report::LeaseCtx;

/// Why a report was rejected: the `reason` label of `faultgrid_reports_rejected_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// An unknown lease, or one another worker holds.
    Lease,
    /// A cell other than the lease's.
    Cell,
    /// An episode the lease did not grant.
    Episode,
    /// A scene pack, backbone or calibrator other than the cell's.
    Provenance,
    /// An outcome that cannot have happened as reported.
    Implausible,
}

impl Rejection {
    /// Every kind, in `/metrics` order.
    pub const ALL: [Rejection; 5] = [
        Rejection::Lease,
        Rejection::Cell,
        Rejection::Episode,
        Rejection::Provenance,
        Rejection::Implausible,
    ];

    /// The metric label.
    pub fn label(self) -> &'static str {
        match self {
            Rejection::Lease => "lease",
            Rejection::Cell => "cell",
            Rejection::Episode => "episode",
            Rejection::Provenance => "provenance",
            Rejection::Implausible => "implausible",
        }
    }
}

/// Reports rejected since the orchestrator started, by kind (a Prometheus counter: it restarts
/// at zero with the process).
#[derive(Debug, Default)]
pub struct Rejections([std::sync::atomic::AtomicU64; 5]);

impl Rejections {
    pub(super) fn count(&self, kind: Rejection) {
        // `ALL` lists the kinds in declaration order.
        self.0[kind as usize].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// (kind, count) for every kind.
    pub fn snapshot(&self) -> [(Rejection, u64); 5] {
        std::array::from_fn(|i| {
            (
                Rejection::ALL[i],
                self.0[i].load(std::sync::atomic::Ordering::Relaxed),
            )
        })
    }
}

/// The fastest a control step can be (physics substeps, a policy query every few steps): a
/// report whose wall time is below `steps × MIN_STEP_S` did not run those steps. Generous by
/// design: the scripted backbone on a fast core takes about 1 ms a step.
pub const MIN_STEP_S: f64 = 1e-4;

/// Why a report does not match what its lease granted, or cannot be true, if so.
pub(super) fn check_report(ctx: &LeaseCtx, r: &EpisodeReport) -> Option<(Rejection, String)> {
    let fail = |kind, why: String| Some((kind, why));
    if r.cell_id != ctx.cell_id {
        return fail(
            Rejection::Cell,
            format!(
                "cell {} is not lease {}'s cell {}",
                r.cell_id, r.lease_id, ctx.cell_id
            ),
        );
    }
    if r.worker != ctx.worker {
        return fail(
            Rejection::Lease,
            format!(
                "lease {} belongs to worker `{}`, not `{}`",
                r.lease_id, ctx.worker, r.worker
            ),
        );
    }
    let granted = r
        .episode
        .checked_sub(ctx.first_episode)
        .filter(|&k| k < 64 && ctx.granted & (1 << k) != 0)
        .is_some();
    if !granted {
        return fail(
            Rejection::Episode,
            format!(
                "episode {} was not granted by lease {}",
                r.episode, r.lease_id
            ),
        );
    }
    if let Some(why) = provenance_mismatch(&ctx.cell, r) {
        return fail(Rejection::Provenance, why);
    }
    implausible(&ctx.cell, r).map(|why| (Rejection::Implausible, why))
}

/// Whether the report says it ran on something other than the cell: another scene pack (the
/// pack's hash or the task's own), another backbone, another calibrator or checkpoint. A cell
/// addressed with `unknown-pack` (an orchestrator started without `--pack`) cannot be checked
/// for its pack.
fn provenance_mismatch(cell: &CellDescription, r: &EpisodeReport) -> Option<String> {
    let p = &r.provenance;
    let task_hash = r.metrics.task_hash.as_deref();
    if cell.scene_pack != super::UNKNOWN_PACK
        && p.scene_pack != cell.scene_pack
        && task_hash != Some(cell.scene_pack.as_str())
    {
        let task = task_hash.map_or(String::new(), |h| format!(" (task hash {h})"));
        return Some(format!(
            "scene pack {}{task} is not the cell's {}: the worker runs another copy of the task \
             (export the cell's tasks with the same exporter on every host)",
            p.scene_pack, cell.scene_pack
        ));
    }
    // An identity is named after the backbone's kind (`openpi@…` for a spec's `pi05`): a cell
    // named after a kind must be run by that kind; one named in a spec by any kind.
    let backbone = p
        .backbone
        .split_once('@')
        .map_or(p.backbone.as_str(), |(n, _)| n);
    let kinds = faultgrid_schemas::BackboneSpec::KINDS;
    let fits = backbone == cell.backbone
        || (!kinds.contains(&cell.backbone.as_str()) && kinds.contains(&backbone));
    if !fits {
        return Some(format!(
            "backbone {} is not the cell's {}",
            p.backbone, cell.backbone
        ));
    }
    let calibrator = cell.calibrator.to_string();
    let name = calibrator
        .split_once(':')
        .map_or(calibrator.as_str(), |(n, _)| n);
    if p.calibrator != calibrator && p.calibrator != name {
        return Some(format!(
            "calibrator {} is not the cell's {calibrator}",
            p.calibrator
        ));
    }
    let outcome = !matches!(r.outcome, EpisodeOutcome::InfraError { .. });
    if outcome
        && cell.calibrator_checkpoint != "default"
        && p.calibrator_checkpoint != cell.calibrator_checkpoint
    {
        return Some(format!(
            "calibrator checkpoint {} is not the cell's {} (a spec's calibrator_checkpoint names \
             the checkpoint's hash, as workers report it; leave it out for `default`)",
            p.calibrator_checkpoint, cell.calibrator_checkpoint
        ));
    }
    None
}

/// Whether an outcome cannot have happened as reported: a task failure that stopped before the
/// suite's step budget (unless the cell's `stop_stalled` rule ended it, after at least the rule's
/// window, and the report names that rule), a success without a step,
/// more steps than the budget, or a wall time that cannot hold the steps. Infrastructure errors
/// are not outcomes and are not checked.
fn implausible(cell: &CellDescription, r: &EpisodeReport) -> Option<String> {
    if !r.wall_time_s.is_finite() || r.wall_time_s < 0.0 {
        return Some(format!(
            "wall_time_s {} must be a finite number >= 0",
            r.wall_time_s
        ));
    }
    let budget = cell.task.suite.max_steps();
    match r.outcome {
        EpisodeOutcome::InfraError { .. } => return None,
        EpisodeOutcome::TaskFailure
            if cell.stop_stalled.is_some() && r.metrics.ended_stalled.is_some() =>
        {
            let rule = cell.stop_stalled.expect("BUG: checked just above");
            if r.metrics.ended_stalled != Some(rule) || r.steps < rule.window || r.steps > budget {
                return Some(format!(
                    "a task failure ended by stall rule {} after {} steps: the cell stops \
                     episodes by {rule}, after at least {} and at most {budget} steps",
                    r.metrics.ended_stalled.expect("BUG: checked just above"),
                    r.steps,
                    rule.window
                ));
            }
        }
        EpisodeOutcome::TaskFailure if r.steps != budget => {
            return Some(format!(
                "a task failure after {} steps: {} runs every failing episode to its budget of \
                 {budget} steps",
                r.steps, cell.task.suite
            ));
        }
        EpisodeOutcome::Success if r.steps == 0 || r.steps > budget => {
            return Some(format!(
                "a success after {} steps: {} allows 1 to {budget}",
                r.steps, cell.task.suite
            ));
        }
        _ => {}
    }
    let least = f64::from(r.steps) * MIN_STEP_S;
    if r.wall_time_s < least {
        return Some(format!(
            "{} steps in {} s: at least {least} s ({MIN_STEP_S} s a step)",
            r.steps, r.wall_time_s
        ));
    }
    None
}
