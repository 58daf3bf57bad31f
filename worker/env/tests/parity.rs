//! Parity with LIBERO itself: the exporter recorded LIBERO's own `env.step` rollouts and its
//! predicate verdicts on probe states; the Rust env must reproduce them on every exported task.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::FaultSpec;

fn pack() -> ScenePack {
    ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"))
}

/// qpos after each action of `actions`, from init state `init` nudged by `nudge` in qpos[`at`].
fn trajectory(
    env: &mut LiberoEnv,
    init: usize,
    (at, nudge): (usize, f64),
    actions: &[[f64; 7]],
) -> Vec<Vec<f64>> {
    env.reset(init, FaultSpec::NONE).unwrap();
    let mut q = env.qpos().to_vec();
    q[at] += nudge;
    let v = env.qvel().to_vec();
    env.set_state(&q, &v).unwrap();
    actions
        .iter()
        .map(|a| {
            env.step(a).unwrap();
            env.qpos().to_vec()
        })
        .collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// qpos within 1e-6 of LIBERO's at every step. Where contact makes a rollout chaotic (1e-10 rad
/// nudges of one arm joint at the init state grow past 1e-6, so the dynamics themselves cannot be
/// reproduced to that precision), the bound is the largest deviation such a nudge produces: Rust
/// and LIBERO agree to ~1e-14 on smooth stretches, so they must never drift apart more than the
/// simulation drifts from copies of itself perturbed far below any physical scale.
#[test]
fn rollouts_match_libero_qpos_within_1e6() {
    let pack = pack();
    let tasks = pack.tasks();
    assert!(!tasks.is_empty(), "the pack has no tasks: run `make setup`");
    let (mut worst, mut steps, mut chaotic_steps) = ((0.0f64, String::new()), 0, 0);
    for task in tasks {
        let reference = pack.load_reference(task).unwrap();
        let mut env = LiberoEnv::new(pack.load_task(task).unwrap()).unwrap();
        for r in &reference.rollouts {
            let nominal = trajectory(&mut env, r.init, (0, 0.0), &r.actions);
            let nudged: Vec<_> = [0, 3, 6]
                .iter()
                .map(|&j| trajectory(&mut env, r.init, (j, 1e-10), &r.actions))
                .collect();
            env.reset(r.init, FaultSpec::NONE).unwrap();
            for (t, a) in r.actions.iter().enumerate() {
                let out = env.step(a).unwrap();
                assert_eq!(
                    env.qpos(),
                    nominal[t],
                    "{task}: set_state with a zero nudge changed the run"
                );
                let err = max_abs_diff(env.qpos(), &r.qpos[t]);
                let chaos = nudged
                    .iter()
                    .map(|n| max_abs_diff(&nominal[t], &n[t]))
                    .fold(0.0, f64::max);
                let bound = 1e-6f64.max(chaos);
                steps += 1;
                if err > 1e-6 {
                    chaotic_steps += 1;
                }
                if err > worst.0 {
                    worst = (
                        err,
                        format!(
                            "{task} init {} step {t} (1e-10 nudges grew to {chaos:e})",
                            r.init
                        ),
                    );
                }
                assert!(
                    err <= bound,
                    "{task} init {} step {t}: qpos differs from LIBERO by {err:e} (bound {bound:e})",
                    r.init
                );
                let eef_err = max_abs_diff(&env.eef_pos(), &r.eef_pos[t]);
                assert!(
                    eef_err <= bound,
                    "{task} step {t}: eef differs by {eef_err:e}"
                );
                assert_eq!(
                    out.success, r.success[t],
                    "{task} init {} step {t}: success",
                    r.init
                );
                assert_eq!(
                    env.atoms(),
                    r.atoms[t],
                    "{task} init {} step {t}: goal atoms",
                    r.init
                );
            }
        }
    }
    // The chaos clause is an exception, not the rule.
    assert!(
        chaotic_steps * 20 <= steps,
        "{chaotic_steps} of {steps} steps needed the chaos bound"
    );
    eprintln!(
        "worst qpos deviation from LIBERO: {:e} at {}; {chaotic_steps} of {steps} steps above 1e-6",
        worst.0, worst.1
    );
}

#[test]
fn predicates_match_libero_on_every_probe() {
    let pack = pack();
    let (mut probes, mut true_atoms) = (0, 0);
    for task in pack.tasks() {
        let reference = pack.load_reference(task).unwrap();
        let mut env = LiberoEnv::new(pack.load_task(task).unwrap()).unwrap();
        for (k, p) in reference.probes.iter().enumerate() {
            env.set_state(&p.qpos, &p.qvel).unwrap();
            assert_eq!(
                env.atoms(),
                p.atoms,
                "{task} probe {k}: goal atoms differ from LIBERO's"
            );
            assert_eq!(
                env.success(),
                p.success,
                "{task} probe {k}: success differs"
            );
            probes += 1;
            true_atoms += p.atoms.iter().filter(|&&b| b).count();
        }
    }
    // The probes must exercise both verdicts, or agreement would mean little.
    assert!(
        true_atoms > 0 && true_atoms < probes,
        "{true_atoms} true atoms over {probes} probes"
    );
    eprintln!("{probes} probes, {true_atoms} true atom values, all equal to LIBERO's");
}

/// LIBERO's own rollouts of `actions` from `init`, one per (joint, ratio) case, each with that
/// joint's range replaced by the study's band (`exporter/libero_range.py`, run once in the venv
/// `make setup` makes).
fn libero_with_range(
    task: &str,
    init: usize,
    cases: &[(usize, f64)],
    actions: &[[f64; 7]],
) -> Vec<Vec<Vec<f64>>> {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = dir.join("../../.venv/bin/python");
    let mut child = Command::new(&python)
        .current_dir(dir.join("exporter"))
        .args(["libero_range.py", task, &init.to_string()])
        .args(cases.iter().map(|(j, r)| format!("{j}:{r}")))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", python.display()));
    let input = serde_json::to_vec(actions).unwrap();
    child.stdin.take().unwrap().write_all(&input).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "libero_range.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    #[derive(serde::Deserialize)]
    struct Out {
        qpos: Vec<Vec<Vec<f64>>>,
    }
    let qpos = serde_json::from_slice::<Out>(&out.stdout).unwrap().qpos;
    assert_eq!(qpos.len(), cases.len());
    qpos
}

/// The study's range fault is LIBERO with only the joint's range replaced: `range` reproduces
/// such a LIBERO rollout (qpos within 1e-6 at every step) on LIBERO's reference actions, where
/// the band binds. `range-stiff` (the stiff limit of earlier versions) does not, which is how this
/// test would catch `range` quietly stiffening again.
#[test]
fn the_studys_range_fault_matches_libero_with_only_the_range_replaced() {
    let pack = pack();
    let task = "libero_spatial/0";
    let reference = pack.load_reference(task.parse().unwrap()).unwrap();
    let r = &reference.rollouts[0];
    let mut env = LiberoEnv::new(pack.load_task(task.parse().unwrap()).unwrap()).unwrap();
    let mut run = |fault: &str| -> Vec<Vec<f64>> {
        env.reset(r.init, fault.parse().unwrap()).unwrap();
        r.actions
            .iter()
            .map(|a| {
                env.step(a).unwrap();
                env.qpos().to_vec()
            })
            .collect()
    };
    let worst = |a: &[Vec<f64>], b: &[Vec<f64>]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| max_abs_diff(x, y))
            .fold(0.0, f64::max)
    };
    let healthy = run("none");
    let cases = [(0usize, 0.01), (3, 0.05)];
    let libero_runs = libero_with_range(task, r.init, &cases, &r.actions);
    for (&(j, ratio), libero) in cases.iter().zip(&libero_runs) {
        let study = run(&format!("range:j{j}:{ratio}"));
        let stiff = run(&format!("range-stiff:j{j}:{ratio}"));
        let (d_study, d_stiff, d_healthy) = (
            worst(&study, libero),
            worst(&stiff, libero),
            worst(&healthy, libero),
        );
        eprintln!("j{j} {ratio}: range {d_study:e}, range-stiff {d_stiff:e}, none {d_healthy:e}");
        assert!(d_healthy > 1e-3, "the band never binds on j{j} at {ratio}");
        assert!(
            d_study < 1e-6,
            "range:j{j}:{ratio} departs from LIBERO by {d_study}"
        );
        assert!(
            d_stiff > 1e-5,
            "range-stiff:j{j}:{ratio} is LIBERO's range ({d_stiff})"
        );
    }
}
