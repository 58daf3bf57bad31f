//! The comparison table of `calibrator eval` and `calibrator compare`: success per (fault, arm)
//! with its Wilson 95% interval, each fault family's average over its joints, and every arm
//! paired against the first one (the base) on the same episodes with the exact McNemar test.
//!
//! An arm is what differs between columns: a calibrator (`none`, `cik`, `jparc:ckpt/a`), or, for
//! result files of `backbone eval`, a backbone. Two outcomes pair when they share task, init
//! state and fault: the env, the backbone's seed and the fault are then the same, so a
//! discordant pair is the arm's doing.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::BufRead as _;
use std::path::{Path, PathBuf};

use faultgrid_policy::episode::EpisodeResult;
use faultgrid_policy::error::{Result, WorkerError};
use faultgrid_schemas::FaultSpec;
use faultgrid_schemas::stats::{Paired, wilson95};

/// One episode's verdict under one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// `<suite>/<index>`.
    pub task: String,
    /// Init state.
    pub init: usize,
    /// The fault.
    pub fault: FaultSpec,
    /// Index into the arms.
    pub arm: usize,
    /// `None`: an infrastructure error (counted apart, never as a failure, and left out of pairs).
    pub success: Option<bool>,
}

impl Outcome {
    /// The outcome of `r` under arm `arm`.
    pub fn of(r: &EpisodeResult, arm: usize) -> Self {
        Outcome {
            task: r.task.clone(),
            init: r.init,
            fault: r.fault,
            arm,
            success: (!r.outcome.is_infra_error()).then_some(r.success),
        }
    }
}

/// A table row: one fault, or the average of a family's faults.
struct Row {
    label: String,
    faults: Vec<String>,
}

/// One row per fault in `faults`' order; after each run of two or more consecutive faults of one
/// family (kind and level: `lock`, `range 0.05`, `friction 150`), a row pooling them.
fn rows(faults: &[FaultSpec]) -> Vec<Row> {
    let family = |f: &FaultSpec| match f.level() {
        Some(l) => format!("{} {l}", f.kind.name()),
        None => f.kind.name().to_owned(),
    };
    let mut out = Vec::new();
    let mut run: Vec<&FaultSpec> = Vec::new();
    let flush = |run: &mut Vec<&FaultSpec>, out: &mut Vec<Row>| {
        if run.len() > 1 {
            out.push(Row {
                label: format!("{} — average", family(run[0])),
                faults: run.iter().map(ToString::to_string).collect(),
            });
        }
        run.clear();
    };
    for f in faults {
        if run.first().is_some_and(|r| family(r) != family(f)) {
            flush(&mut run, &mut out);
        }
        out.push(Row {
            label: f.to_string(),
            faults: vec![f.to_string()],
        });
        run.push(f);
    }
    flush(&mut run, &mut out);
    out
}

/// Per arm, one episode's verdict: `None` where the arm did not run it, `Some(None)` for an
/// infrastructure error. Kept per fault, then per (task, init).
type Verdicts = Vec<Option<Option<bool>>>;

/// The Markdown comparison of `outcomes` (arms index `arms`) over `faults`, as
/// `calibrator eval` prints it. Errors when an episode appears twice under one arm.
pub fn comparison_markdown(
    arms: &[String],
    faults: &[FaultSpec],
    outcomes: &[Outcome],
) -> Result<String> {
    let mut episodes: BTreeMap<String, BTreeMap<(String, usize), Verdicts>> = BTreeMap::new();
    for o in outcomes {
        let slot = &mut episodes
            .entry(o.fault.to_string())
            .or_default()
            .entry((o.task.clone(), o.init))
            .or_insert_with(|| vec![None; arms.len()])[o.arm];
        if slot.is_some() {
            return Err(WorkerError::DuplicateEpisode {
                task: o.task.clone(),
                init: o.init,
                fault: o.fault.to_string(),
                arm: arms[o.arm].clone(),
            });
        }
        *slot = Some(o.success);
    }
    let by_fault = |fault: &String| episodes.get(fault).into_iter().flat_map(|e| e.values());
    let mut s = String::new();
    let rows = rows(faults);
    let _ = writeln!(s, "| fault | {} |", arms.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(arms.len()));
    for row in &rows {
        // (episodes, successes, infra) per arm.
        let mut tally = vec![(0u64, 0u64, 0u64); arms.len()];
        for f in &row.faults {
            for verdicts in by_fault(f) {
                for (a, v) in verdicts.iter().enumerate() {
                    match v {
                        Some(Some(ok)) => {
                            tally[a].0 += 1;
                            tally[a].1 += u64::from(*ok);
                        }
                        Some(None) => tally[a].2 += 1,
                        None => {}
                    }
                }
            }
        }
        let rate = |(n, k, _): (u64, u64, u64)| (n > 0).then(|| 100.0 * k as f64 / n as f64);
        let best = tally
            .iter()
            .filter_map(|t| rate(*t))
            .fold(f64::NAN, f64::max);
        let cols: Vec<String> = tally
            .iter()
            .map(|&t @ (n, k, infra)| {
                if n == 0 && infra == 0 {
                    return "n/a".into();
                }
                let mut txt = match (rate(t), wilson95(k, n)) {
                    (Some(r), Some((lo, hi))) => {
                        format!("{r:.1}% ({k}/{n}) [{:.0}–{:.0}]", 100.0 * lo, 100.0 * hi)
                    }
                    _ => "–".into(),
                };
                if arms.len() > 1 && rate(t).is_some_and(|r| (r - best).abs() < 1e-9) {
                    txt = format!("**{txt}**");
                }
                if infra > 0 {
                    let _ = write!(txt, ", {infra} infra");
                }
                txt
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", row.label, cols.join(" | "));
    }
    if arms.len() < 2 {
        return Ok(s);
    }
    let _ = writeln!(
        s,
        "\nPaired against `{}` on the same episodes (task, init state, fault): the change in \
         success points, the discordant pairs (+ only the arm solved, − only `{}` solved) and \
         the exact McNemar test's two-sided p. Episodes with an infrastructure error under \
         either arm are left out.\n",
        arms[0], arms[0]
    );
    let _ = writeln!(s, "| fault | {} |", arms[1..].join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(arms.len() - 1));
    for row in &rows {
        let mut pairs = vec![Paired::default(); arms.len()];
        for f in &row.faults {
            for verdicts in by_fault(f) {
                let Some(Some(base)) = verdicts[0] else {
                    continue;
                };
                for (a, v) in verdicts.iter().enumerate().skip(1) {
                    if let Some(Some(ok)) = v {
                        pairs[a].add(base, *ok);
                    }
                }
            }
        }
        let cols: Vec<String> = pairs[1..]
            .iter()
            .map(|p| {
                if p.n() == 0 {
                    return "n/a".into();
                }
                let pv = p.p_value();
                let p_txt = if pv < 0.001 {
                    "p < 0.001".to_owned()
                } else {
                    format!("p = {pv:.3}")
                };
                format!(
                    "{:+.1} (+{} −{}, {p_txt})",
                    p.delta_points(),
                    p.only_b,
                    p.only_a
                )
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", row.label, cols.join(" | "));
    }
    Ok(s)
}

/// The arm of a result line: `calibrator_spec` where `calibrator eval` wrote it, else the
/// backbone and calibrator that ran (`bc@bc-v1-… + none`, from `backbone eval`).
fn arm_of(v: &serde_json::Value, r: &EpisodeResult) -> String {
    match v.get("calibrator_spec").and_then(|s| s.as_str()) {
        Some(spec) => spec.to_owned(),
        None => format!(
            "{}@{} + {}",
            r.backbone.name, r.backbone.version, r.calibrator
        ),
    }
}

/// `calibrator compare`: read the `--out` files of `calibrator eval` or `backbone eval` runs
/// (one JSON result a line) and print their comparison. Arms and faults keep the order in which
/// they first appear; the first arm is the base the others are paired against.
pub fn compare_files(paths: &[PathBuf]) -> Result<String> {
    let mut arms: Vec<String> = Vec::new();
    let mut faults: Vec<FaultSpec> = Vec::new();
    let mut outcomes = Vec::new();
    for path in paths {
        for (r, arm) in read_results(path)? {
            let a = match arms.iter().position(|x| *x == arm) {
                Some(a) => a,
                None => {
                    arms.push(arm);
                    arms.len() - 1
                }
            };
            if !faults.contains(&r.fault) {
                faults.push(r.fault);
            }
            outcomes.push(Outcome::of(&r, a));
        }
    }
    comparison_markdown(&arms, &faults, &outcomes)
}

/// Every result line of `path` with its arm.
fn read_results(path: &Path) -> Result<Vec<(EpisodeResult, String)>> {
    let f = std::fs::File::open(path).map_err(|source| WorkerError::Io {
        path: path.to_owned(),
        source,
    })?;
    let bad = |line: usize, why: String| WorkerError::Results {
        path: path.to_owned(),
        line,
        why,
    };
    let mut out = Vec::new();
    for (i, text) in std::io::BufReader::new(f).lines().enumerate() {
        let line = i + 1;
        let text = text.map_err(|source| WorkerError::Io {
            path: path.to_owned(),
            source,
        })?;
        if text.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(line, e.to_string()))?;
        let r: EpisodeResult =
            serde_json::from_value(v.clone()).map_err(|e| bad(line, e.to_string()))?;
        let arm = arm_of(&v, &r);
        out.push((r, arm));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultgrid_schemas::FaultKind;

    fn outcome(task: &str, init: usize, fault: FaultSpec, arm: usize, s: Option<bool>) -> Outcome {
        Outcome {
            task: task.into(),
            init,
            fault,
            arm,
            success: s,
        }
    }

    #[test]
    fn the_table_pools_families_and_pairs_each_arm_with_the_base() {
        let lock = |j| FaultSpec::new(FaultKind::Lock, j);
        let faults = [FaultSpec::NONE, lock(0), lock(2)];
        let arms = ["none".to_owned(), "jparc".to_owned()];
        let mut o = Vec::new();
        // Fault-free: base 3/4, jparc 1/4 (two pairs the base alone solved).
        for (i, (a, b)) in [(true, true), (true, false), (true, false), (false, false)]
            .into_iter()
            .enumerate()
        {
            o.push(outcome("libero_spatial/0", i, FaultSpec::NONE, 0, Some(a)));
            o.push(outcome("libero_spatial/0", i, FaultSpec::NONE, 1, Some(b)));
        }
        // lock:j0: jparc alone solves init 0; lock:j2: jparc solves init 0 too, and init 1 is an
        // infra error under jparc (counted apart, out of the pairs).
        for (f, i, a, b) in [
            (lock(0), 0, Some(false), Some(true)),
            (lock(0), 1, Some(false), Some(false)),
            (lock(2), 0, Some(false), Some(true)),
            (lock(2), 1, Some(true), None),
        ] {
            o.push(outcome("libero_spatial/0", i, f, 0, a));
            o.push(outcome("libero_spatial/0", i, f, 1, b));
        }
        let md = comparison_markdown(&arms, &faults, &o).unwrap();
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "| fault | none | jparc |");
        assert_eq!(
            lines[2],
            "| none | **75.0% (3/4) [30–95]** | 25.0% (1/4) [5–70] |"
        );
        assert_eq!(
            lines[5],
            "| lock — average | 25.0% (1/4) [5–70] | **66.7% (2/3) [21–94]**, 1 infra |"
        );
        assert_eq!(lines.len(), 6 + 3 + 2 + 4, "{md}");
        let paired = &lines[11..];
        assert_eq!(paired[0], "| none | -50.0 (+0 −2, p = 0.500) |");
        assert_eq!(paired[1], "| lock:j0 | +50.0 (+1 −0, p = 1.000) |");
        // init 1 under lock:j2 is left out: one pair, jparc alone.
        assert_eq!(paired[2], "| lock:j2 | +100.0 (+1 −0, p = 1.000) |");
        assert_eq!(paired[3], "| lock — average | +66.7 (+2 −0, p = 0.500) |");
    }

    #[test]
    fn an_episode_twice_under_one_arm_is_refused() {
        let o = outcome("libero_object/0", 3, FaultSpec::NONE, 0, Some(true));
        let e =
            comparison_markdown(&["none".into()], &[FaultSpec::NONE], &[o.clone(), o]).unwrap_err();
        assert!(
            e.to_string()
                .contains("libero_object/0 init 3 under none appears twice for `none`"),
            "{e}"
        );
    }
}
