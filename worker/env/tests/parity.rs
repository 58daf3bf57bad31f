//! Parity with LIBERO itself: the exporter recorded LIBERO's own `env.step` rollouts and its
//! predicate verdicts on probe states; the Rust env must reproduce them on every exported task.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::FaultSpec;

fn pack() -> ScenePack {
    ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn rollouts_match_libero_qpos_within_1e6() {
    let pack = pack();
    let tasks = pack.tasks();
    assert!(!tasks.is_empty(), "the pack has no tasks: run `make setup`");
    let mut worst = (0.0f64, String::new());
    for task in tasks {
        let reference = pack.load_reference(task).unwrap();
        let mut env = LiberoEnv::new(pack.load_task(task).unwrap()).unwrap();
        for r in &reference.rollouts {
            env.reset(r.init, FaultSpec::NONE).unwrap();
            for (t, a) in r.actions.iter().enumerate() {
                let out = env.step(a).unwrap();
                let err = env
                    .qpos()
                    .iter()
                    .zip(&r.qpos[t])
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                if err > worst.0 {
                    worst = (err, format!("{task} init {} step {t}", r.init));
                }
                assert!(
                    err <= 1e-6,
                    "{task} init {} step {t}: qpos differs from LIBERO by {err:e}",
                    r.init
                );
                let eef = env.eef_pos();
                let eef_err = eef
                    .iter()
                    .zip(&r.eef_pos[t])
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                assert!(
                    eef_err <= 1e-6,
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
    eprintln!(
        "worst qpos deviation from LIBERO: {:e} at {}",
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
