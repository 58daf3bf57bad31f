//! Adaptive stopping and early termination, replayed on a recorded grid in which every episode
//! ran to its end (issue 17).
//!
//! The grid (`docs/data/study-bc-spatial4.tsv.gz`, written by `tools/export-grid.sh` from a real
//! sweep's SQLite file): the study's 43 fault conditions (fault-free, and for each of the 7 joints
//! range 0.05 and 0.03, lock, friction ×150, ×200 and ×300) on four libero_spatial tasks, 50
//! episodes each, the 40-task `bc` backbone, no calibrator. Every episode's row carries its
//! outcome, its steps and the first step each stall probe held at, so any stall rule and any
//! stopping rule can be replayed without running an episode again (the env is deterministic:
//! an episode stopped at step k is the recorded one up to k).
//!
//! Printed, all from this one run:
//! 1. per stall rule: successes it would have cut short (false stops), failures it ends early,
//!    control steps saved, by fault kind;
//! 2. per (stopping rule × stall rule): episodes and control steps against running everything,
//!    and whether any cell's or any fault family's conclusion changes against the full grid.
//!
//! The baseline, measured in the same run, is the full grid: every cell all 50 episodes, every
//! failure to its step budget.
//!
//! Run: `cargo bench -p faultgrid-orchestrator --bench stopping [-- GRID.tsv.gz]`.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};

use faultgrid_orchestrator::diff::family_of;
use faultgrid_schemas::stall::STALL_PROBES;
use faultgrid_schemas::stats::Paired;
use faultgrid_schemas::sweep::{StopReason, StoppingRule, Twin};

const GRID: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../docs/data/study-bc-spatial4.tsv.gz"
);

/// More recorded episodes for the stall rules: the other suites (`backbone eval` runs).
const EXTRA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../docs/data/stall-suites.tsv.gz"
);

/// Episodes per job in the replay's claim model: the shard a stop falls in runs to its end.
const SHARD: u32 = 5;

/// The paired test's level for the full grid's conclusions.
const LEVEL: f64 = 0.05;

#[derive(Debug, Clone)]
struct Episode {
    success: bool,
    steps: u32,
    /// Per probe in `STALL_PROBES` order, the first step it held at.
    stalled: Vec<Option<u32>>,
}

/// Every cell's episodes, in episode order, by (task, fault).
type Grid = BTreeMap<(String, String), Vec<Episode>>;

fn read_grid(path: &str) -> Grid {
    let file = std::fs::File::open(path).unwrap_or_else(|e| {
        panic!("{path}: {e} (write it with tools/export-grid.sh from a recorded sweep)")
    });
    let lines = BufReader::new(flate2::read::GzDecoder::new(file)).lines();
    let mut grid = Grid::new();
    let mut header = None;
    for line in lines {
        let line = line.expect("a readable grid");
        let f: Vec<&str> = line.split('\t').collect();
        if header.is_none() {
            let probes: Vec<String> = STALL_PROBES.iter().map(|r| r.to_string()).collect();
            assert_eq!(
                f[6..],
                probes[..],
                "the grid's probe columns are STALL_PROBES"
            );
            header = Some(());
            continue;
        }
        let num = |s: &str| s.parse::<u32>().expect("a count");
        let episodes = grid.entry((f[0].into(), f[1].into())).or_default();
        assert_eq!(
            num(f[2]) as usize,
            episodes.len(),
            "episodes in order, none missing"
        );
        episodes.push(Episode {
            success: f[3] == "1",
            steps: num(f[4]),
            stalled: f[6..].iter().map(|s| (*s != "-").then(|| num(s))).collect(),
        });
    }
    grid
}

/// The cells of `grid` a stopping replay can use: complete ones (as many episodes as the
/// longest cell) of tasks whose fault-free cell is complete. A grid exported while its sweep ran
/// has cells short of 50 episodes.
fn complete(mut grid: Grid) -> Grid {
    let full = grid.values().map(Vec::len).max().unwrap_or(0);
    let before = grid.len();
    grid.retain(|_, e| e.len() == full);
    let twins: Vec<String> = grid
        .keys()
        .filter(|(_, f)| f == "none")
        .map(|(t, _)| t.clone())
        .collect();
    grid.retain(|(t, _), _| twins.contains(t));
    if grid.len() < before {
        println!(
            "(left out {} incomplete cells of {before}: the grid is still being recorded)",
            before - grid.len()
        );
    }
    grid
}

fn kind(fault: &str) -> &str {
    fault.split(':').next().unwrap_or(fault)
}

/// What happens to an episode when stall rule `probe` (an index into STALL_PROBES) ends it:
/// (success, steps).
fn terminated(e: &Episode, probe: Option<usize>) -> (bool, u32) {
    match probe.and_then(|p| e.stalled[p]) {
        // A stall recorded in a success happened before its success step.
        Some(k) => (false, k),
        None => (e.success, e.steps),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    Worse,
    Better,
    Within,
    Undecided,
}

/// The paired exact test on `pairs` as a verdict: fault-free is arm A, the faulted cell arm B.
fn tested(pairs: &Paired) -> Verdict {
    if pairs.p_value() >= LEVEL {
        Verdict::Undecided
    } else if pairs.only_b > pairs.only_a {
        Verdict::Better
    } else {
        Verdict::Worse
    }
}

fn paired(ff: &[bool], cell: &[bool]) -> Paired {
    let mut p = Paired::default();
    for (&a, &b) in ff.iter().zip(cell) {
        p.add(a, b);
    }
    p
}

fn rate(o: &[bool]) -> f64 {
    o.iter().filter(|&&s| s).count() as f64 / o.len().max(1) as f64
}

/// Where a replayed cell stopped and why, with its sequence (`None`: no rule, or still open).
type Settled = Option<(StopReason, (f64, f64))>;

/// One replay's totals.
#[derive(Debug, Default)]
struct Replay {
    episodes: u64,
    steps: u64,
    episodes_sharded: u64,
    steps_sharded: u64,
    cells_changed: Vec<String>,
    families_changed: Vec<String>,
    /// Largest change of a family's mean difference to fault-free, points.
    family_shift: f64,
    /// Cells whose full-grid rate lies in their stop's confidence sequence.
    covered: u64,
    cells: u64,
}

fn replay(grid: &Grid, rule: Option<&StoppingRule>, probe: Option<usize>) -> Replay {
    let mut out = Replay::default();
    let tasks: Vec<&String> = {
        let mut t: Vec<&String> = grid.keys().map(|(t, _)| t).collect();
        t.dedup();
        t
    };
    // family -> (full pairs, replayed pairs, full differences, replayed differences)
    let mut families: BTreeMap<String, (Paired, Paired, Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for task in tasks {
        let ff_key = (task.clone(), "none".to_owned());
        let ff_full: Vec<bool> = grid[&ff_key].iter().map(|e| e.success).collect();
        let ff_run: Vec<(bool, u32)> = grid[&ff_key].iter().map(|e| terminated(e, probe)).collect();
        let ff_out: Vec<bool> = ff_run.iter().map(|r| r.0).collect();
        let stop_of = |out: &[bool], twin: Option<Twin<'_>>| -> (u32, Settled) {
            match rule {
                None => (out.len() as u32, None),
                // A grid with fewer episodes than the rule's max leaves some cells open.
                Some(r) => match r.look(out, twin, 0).stop {
                    Some(s) => (s.n, Some((s.reason, s.interval))),
                    None => (out.len() as u32, None),
                },
            }
        };
        let (n_ff, ff_stop) = stop_of(&ff_out, None);
        for ((t, fault), episodes) in grid.range((task.clone(), String::new())..) {
            if t != task {
                break;
            }
            let full: Vec<bool> = episodes.iter().map(|e| e.success).collect();
            let run: Vec<(bool, u32)> = episodes.iter().map(|e| terminated(e, probe)).collect();
            let outcomes: Vec<bool> = run.iter().map(|r| r.0).collect();
            let (n, stop) = if fault == "none" {
                (n_ff, ff_stop)
            } else {
                let twin = Twin {
                    outcomes: &ff_out[..n_ff as usize],
                    stopped: true,
                };
                stop_of(&outcomes, Some(twin))
            };
            let sharded = (n.div_ceil(SHARD) * SHARD).min(episodes.len() as u32);
            out.episodes += u64::from(n);
            out.steps += run[..n as usize]
                .iter()
                .map(|r| u64::from(r.1))
                .sum::<u64>();
            out.episodes_sharded += u64::from(sharded);
            out.steps_sharded += run[..sharded as usize]
                .iter()
                .map(|r| u64::from(r.1))
                .sum::<u64>();
            out.cells += 1;
            let full_rate = rate(&full);
            match stop {
                Some((_, (lo, hi))) if !(lo..=hi).contains(&full_rate) => {}
                _ => out.covered += 1,
            }
            if fault == "none" {
                continue;
            }
            // The cell's conclusion against its fault-free twin: on the full grid, the paired
            // exact test on all 50 pairs; replayed, the stop's settled reason or, for a stop
            // by precision or max, the same test on the pairs it has.
            let full_pairs = paired(&ff_full, &full);
            let common = (n.min(n_ff)) as usize;
            let run_pairs = paired(&ff_out[..common], &outcomes[..common]);
            let full_verdict = tested(&full_pairs);
            let full_delta = rate(&full) - rate(&ff_full);
            let verdict = match stop.map(|s| s.0) {
                Some(StopReason::Worse) => Verdict::Worse,
                Some(StopReason::Better) => Verdict::Better,
                Some(StopReason::Within) => Verdict::Within,
                _ => tested(&run_pairs),
            };
            let margin = rule.and_then(|r| r.versus_fault_free).unwrap_or(0.0);
            let changed = match verdict {
                Verdict::Within => full_delta.abs() > margin,
                v => v != full_verdict,
            };
            if changed {
                out.cells_changed.push(format!(
                    "{task} {fault}: full {full_verdict:?} ({:+.0} points, p = {:.3}), replayed {verdict:?} at n = {n}",
                    100.0 * full_delta,
                    full_pairs.p_value()
                ));
            }
            let fam = families.entry(family_of(fault)).or_default();
            fam.0 += full_pairs;
            fam.1 += run_pairs;
            fam.2.push(full_delta);
            fam.3
                .push(rate(&outcomes[..n as usize]) - rate(&ff_out[..n_ff as usize]));
        }
    }
    for (name, (full, run, dfull, drun)) in &families {
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        out.family_shift = out
            .family_shift
            .max(100.0 * (mean(drun) - mean(dfull)).abs());
        if tested(full) != tested(run) {
            out.families_changed.push(format!(
                "{name}: full {:?}, replayed {:?}",
                tested(full),
                tested(run)
            ));
        }
    }
    out
}

fn main() {
    // The grid to replay, then any further recorded episodes whose stall probes are counted too
    // (other suites: `docs/data/stall-suites.tsv.gz` by default).
    let mut files: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    if files.is_empty() {
        files = vec![GRID.to_owned(), EXTRA.to_owned()];
    }
    let mut samples: Vec<(String, String, Episode)> = Vec::new();
    for f in &files {
        for ((task, fault), eps) in read_grid(f) {
            samples.extend(eps.into_iter().map(|e| (task.clone(), fault.clone(), e)));
        }
    }
    let grid = complete(read_grid(&files[0]));
    let episodes: usize = grid.values().map(Vec::len).sum();
    let steps: u64 = grid.values().flatten().map(|e| u64::from(e.steps)).sum();
    let tasks = grid
        .keys()
        .map(|(t, _)| t)
        .collect::<std::collections::BTreeSet<_>>();
    println!(
        "grid: {} cells ({} tasks × {} fault conditions), {episodes} episodes, {steps} control steps",
        grid.len(),
        tasks.len(),
        grid.len() / tasks.len().max(1)
    );

    let suites: std::collections::BTreeSet<&str> = samples
        .iter()
        .map(|(t, _, _)| t.split('/').next().unwrap_or(t))
        .collect();
    println!(
        "\n## Stall rules on every recorded episode ({} episodes; suites: {})\n",
        samples.len(),
        suites.iter().copied().collect::<Vec<_>>().join(", ")
    );
    println!(
        "| rule | false stops (successes cut) | failures ended early | control steps saved | lock | range | friction | none | worst suite |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let kinds = ["lock", "range", "friction", "none"];
    let all_steps: u64 = samples.iter().map(|(_, _, e)| u64::from(e.steps)).sum();
    let mut safe: Vec<(usize, f64)> = Vec::new();
    for (p, rule) in STALL_PROBES.iter().enumerate() {
        let (mut cut, mut successes, mut ended, mut failures, mut saved) = (0, 0, 0, 0, 0u64);
        let mut by_kind: BTreeMap<&str, (u64, u64, u64)> = BTreeMap::new();
        let mut by_suite: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
        for (task, fault, e) in &samples {
            let (s, k) = terminated(e, Some(p));
            let entry = by_kind.entry(kind(fault)).or_default();
            let suite = by_suite
                .entry(task.split('/').next().unwrap_or(task))
                .or_default();
            entry.2 += u64::from(e.steps);
            if e.success {
                successes += 1;
                suite.1 += 1;
                if !s {
                    cut += 1;
                    entry.0 += 1;
                    suite.0 += 1;
                }
            } else {
                failures += 1;
                if k < e.steps {
                    ended += 1;
                }
            }
            saved += u64::from(e.steps - k);
            entry.1 += u64::from(e.steps - k);
        }
        let rate_cut = cut as f64 / successes.max(1) as f64;
        let (worst_suite, worst) = by_suite
            .iter()
            .map(|(s, (c, n))| (*s, *c as f64 / (*n).max(1) as f64))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or(("-", 0.0));
        if rate_cut < 0.01 && worst < 0.01 {
            safe.push((p, saved as f64 / all_steps as f64));
        }
        let cell = |k: &str| {
            let (c, s, all) = by_kind.get(k).copied().unwrap_or_default();
            format!(
                "{c} cut, {:.0}% saved",
                100.0 * s as f64 / all.max(1) as f64
            )
        };
        println!(
            "| {rule} | {cut} of {successes} ({:.2}%) | {ended} of {failures} | {:.1}% | {} | {} | {} | {} | {worst_suite} {:.2}% |",
            100.0 * rate_cut,
            100.0 * saved as f64 / all_steps as f64,
            cell(kinds[0]),
            cell(kinds[1]),
            cell(kinds[2]),
            cell(kinds[3]),
            100.0 * worst,
        );
    }
    let best = most_saving(safe.iter());
    match best {
        Some(p) => println!(
            "\nthe rule saving the most steps with false stops under 1% overall and in every suite: {}",
            STALL_PROBES[p]
        ),
        None => println!("\nno rule keeps false stops under 1% in every suite"),
    }

    let rules: Vec<(&str, Option<StoppingRule>)> = [
        "50",
        "{ max = 50, ci_halfwidth = 0.15 }",
        "{ max = 50, versus_fault_free = 0.1 }",
    ]
    .into_iter()
    .map(|text| (text, text.starts_with('{').then(|| parse_rule(text))))
    .collect();
    // The stall rule to recommend: of those under 1% false stops everywhere, the one saving the
    // most steps whose replay on the full grid (every cell 50 episodes) changes no cell's and no
    // family's conclusion.
    let base = replay(&grid, None, None);
    let recommended = most_saving(safe.iter().filter(|&&(p, _)| {
        let r = replay(&grid, None, Some(p));
        r.cells_changed.is_empty() && r.families_changed.is_empty()
    }));
    match recommended {
        Some(p) => println!(
            "of those, the one saving the most steps that changes no conclusion on the full grid: {}",
            STALL_PROBES[p]
        ),
        None => println!("every rule under 1% false stops changes a conclusion on the full grid"),
    }
    println!(
        "\n## Stopping rules × stall rules, against the full grid (baseline: all episodes, failures to budget)\n"
    );
    println!(
        "| episodes | stall rule | episodes run | control steps | with shards of {SHARD} | cells changed | families changed | largest family shift | full rate inside the stop's sequence |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut stall_choices: Vec<Option<usize>> = vec![None];
    for p in [recommended, best].into_iter().flatten() {
        if !stall_choices.contains(&Some(p)) {
            stall_choices.push(Some(p));
        }
    }
    let mut changes = Vec::new();
    for (name, rule) in &rules {
        for &probe in &stall_choices {
            let r = replay(&grid, rule.as_ref(), probe);
            let label = probe.map_or("none".to_owned(), |p| STALL_PROBES[p].to_string());
            println!(
                "| `{name}` | {label} | {} ({:.1}%) | {} ({:.1}%) | {:.1}% episodes, {:.1}% steps | {} | {} | {:.1} points | {} of {} |",
                r.episodes,
                100.0 * r.episodes as f64 / base.episodes as f64,
                r.steps,
                100.0 * r.steps as f64 / base.steps as f64,
                100.0 * r.episodes_sharded as f64 / base.episodes as f64,
                100.0 * r.steps_sharded as f64 / base.steps as f64,
                r.cells_changed.len(),
                r.families_changed.len(),
                r.family_shift,
                r.covered,
                r.cells,
            );
            for c in r.cells_changed.iter().chain(&r.families_changed) {
                changes.push(format!("`{name}` × {label}: {c}"));
            }
        }
    }
    if !changes.is_empty() {
        println!("\nchanged conclusions ({}; the first 12):", changes.len());
        for c in changes.iter().take(12) {
            println!("- {c}");
        }
    }
}

/// Of (probe, share of steps saved) pairs, the probe saving the most.
fn most_saving<'a>(rules: impl Iterator<Item = &'a (usize, f64)>) -> Option<usize> {
    rules.max_by(|a, b| a.1.total_cmp(&b.1)).map(|&(p, _)| p)
}

fn parse_rule(text: &str) -> StoppingRule {
    let table: toml::Table = toml::from_str(&format!("e = {text}")).expect("a rule");
    let e: faultgrid_schemas::sweep::Episodes = table["e"].clone().try_into().expect("a rule");
    *e.rule().expect("adaptive")
}
