//! Joint faults on the real LIBERO scene: each does what its definition says, and nothing else.

use faultgrid_env::{EnvError, LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};
use mujoco_rs::prelude::MjModel;

const TASK: &str = "libero_spatial/0";

fn env() -> LiberoEnv {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    LiberoEnv::new(pack.load_task(TASK.parse().unwrap()).unwrap()).unwrap()
}

/// Large sweeping actions that drive every joint: x/y/z and rotation flip every few steps.
fn actions(n: usize) -> Vec<[f64; 7]> {
    (0..n)
        .map(|t| {
            let s = if (t / 6) % 2 == 0 { 1.0 } else { -1.0 };
            let r = if (t / 4) % 2 == 0 { 0.8 } else { -0.8 };
            [
                s,
                -s,
                if t % 10 < 5 { 1.0 } else { -1.0 },
                r,
                -r,
                r,
                if t % 14 < 7 { -1.0 } else { 1.0 },
            ]
        })
        .collect()
}

fn run(env: &mut LiberoEnv, fault: &str, steps: usize) -> Vec<[f64; 7]> {
    env.reset(0, fault.parse().unwrap()).unwrap();
    actions(steps)
        .iter()
        .map(|a| {
            env.step(a).unwrap();
            env.arm_q()
        })
        .collect()
}

fn excursion(traj: &[[f64; 7]], start: [f64; 7], j: usize) -> f64 {
    traj.iter()
        .map(|q| (q[j] - start[j]).abs())
        .fold(0.0, f64::max)
}

#[test]
fn lock_holds_every_joint_against_full_actions() {
    let mut env = env();
    let start = {
        env.reset(0, FaultSpec::NONE).unwrap();
        env.arm_q()
    };
    let healthy = run(&mut env, "none", 40);
    for j in 0..7 {
        let locked = run(&mut env, &format!("lock:j{j}"), 40);
        let drift = excursion(&locked, start, j);
        assert!(drift < 0.005, "lock:j{j} drifted {drift} rad");
        // The same actions move the healthy joint far more, so the lock is doing the holding.
        assert!(
            excursion(&healthy, start, j) > 10.0 * drift.max(1e-4),
            "j{j} barely moves when healthy"
        );
    }
}

/// `range` (the study's definition) only narrows the limits, which keep the model's soft limit
/// impedance: under full actions a joint overshoots its band by up to 0.016 rad (measured on every
/// joint at 0.05 and 0.03: `worker/JPARC.md`). `range-stiff` adds the lock's stiff limit and stays
/// within 0.004 rad of it.
#[test]
fn range_binds_to_the_narrowed_band_softly_and_range_stiff_tightly() {
    let mut env = env();
    env.reset(0, FaultSpec::NONE).unwrap();
    let start = env.arm_q();
    let healthy = run(&mut env, "none", 40);
    for (j, ratio) in [(0usize, 0.05), (1, 0.03), (3, 0.05), (3, 0.03)] {
        let (lo, hi) = [
            (-2.8973, 2.8973),
            (-1.7628, 1.7628),
            (-2.8973, 2.8973),
            (-3.0718, -0.0698),
        ][j.min(3)];
        let half = (hi - lo) * ratio / 2.0;
        let soft = excursion(&run(&mut env, &format!("range:j{j}:{ratio}"), 40), start, j);
        let stiff = excursion(
            &run(&mut env, &format!("range-stiff:j{j}:{ratio}"), 40),
            start,
            j,
        );
        assert!(
            soft < half + 0.02,
            "range:j{j}:{ratio}: excursion {soft}, band ±{half}"
        );
        assert!(
            stiff < half + 0.005,
            "range-stiff:j{j}:{ratio}: excursion {stiff}, band ±{half}"
        );
        // The soft limit gives way where the stiff one holds: the two faults differ.
        assert!(
            soft > stiff + 0.005,
            "j{j} at {ratio}: soft {soft} vs stiff {stiff}"
        );
        assert!(
            excursion(&healthy, start, j) > half + 0.05,
            "healthy j{j} stays in the band anyway"
        );
    }
}

#[test]
fn friction_slows_the_joint() {
    let mut env = env();
    env.reset(0, FaultSpec::NONE).unwrap();
    let start = env.arm_q();
    let healthy = run(&mut env, "none", 30);
    for j in [0usize, 2, 4, 6] {
        let h = excursion(&healthy, start, j);
        let f300 = excursion(&run(&mut env, &format!("friction:j{j}:300"), 30), start, j);
        let f1000 = excursion(&run(&mut env, &format!("friction:j{j}:1000"), 30), start, j);
        eprintln!("j{j}: healthy {h:.4}, friction 300 {f300:.4}, 1000 {f1000:.4} rad");
        // Dry friction of 30 N·m (×300) slows the joint; 100 N·m (×1000) no less (j6 is already
        // stuck at ×300: its motor gives 12 N·m).
        assert!(
            f300 < 0.9 * h,
            "friction:j{j}:300 moved {f300} vs healthy {h}"
        );
        assert!(
            f1000 <= f300,
            "friction:j{j}:1000 moved {f1000}, ×300 moved {f300}"
        );
    }
}

#[test]
fn none_and_inactive_faults_change_nothing_and_faults_are_undone() {
    let mut env = env();
    let baseline = run(&mut env, "none", 25);
    // A fault whose schedule never starts within the episode is bit-identical to none.
    assert_eq!(run(&mut env, "lock:j1@1000..", 25), baseline);
    // After a faulted episode, the next healthy episode is bit-identical to a fresh env's.
    let faulted = run(
        &mut env,
        "friction:j1:300:damping_scale=3:forcerange_scale=0.5",
        25,
    );
    assert_ne!(faulted, baseline);
    run(&mut env, "range:j2:0.03", 10);
    assert_eq!(run(&mut env, "none", 25), baseline);
    // And after a lock.
    assert_ne!(run(&mut env, "lock:j4", 25), baseline);
    assert_eq!(run(&mut env, "none", 25), baseline);
}

/// Every model parameter a fault writes or reads (`faults.rs`: joint range, limited flag, solref,
/// solimp; dof friction loss and damping; actuator force range, force-limited flag, control
/// range and gear), plus the neighbours a fault must leave alone (armature, stiffness, margin,
/// dof solref/solimp), for every joint, dof and actuator of the scene, as exact bits.
fn params(env: &LiberoEnv) -> Vec<(&'static str, Vec<u64>)> {
    let m: MjModel = env.sim().clone_model();
    let num = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let flat = |v: &[[f64; 2]]| num(&v.concat());
    let flat5 = |v: &[[f64; 5]]| num(&v.concat());
    let flags = |v: &[bool]| v.iter().map(|&b| u64::from(b)).collect::<Vec<_>>();
    vec![
        ("jnt_range", flat(m.jnt_range())),
        ("jnt_limited", flags(m.jnt_limited())),
        ("jnt_solref", flat(m.jnt_solref())),
        ("jnt_solimp", flat5(m.jnt_solimp())),
        ("jnt_stiffness", num(m.jnt_stiffness())),
        ("jnt_margin", num(m.jnt_margin())),
        ("dof_frictionloss", num(m.dof_frictionloss())),
        ("dof_damping", num(m.dof_damping())),
        ("dof_armature", num(m.dof_armature())),
        ("dof_solref", flat(m.dof_solref())),
        ("dof_solimp", flat5(m.dof_solimp())),
        ("actuator_forcerange", flat(m.actuator_forcerange())),
        ("actuator_forcelimited", flags(m.actuator_forcelimited())),
        ("actuator_ctrlrange", flat(m.actuator_ctrlrange())),
        ("actuator_gear", num(&m.actuator_gear().concat())),
    ]
}

/// Names of the parameter arrays that differ between `a` and `b`.
fn changed(a: &[(&'static str, Vec<u64>)], b: &[(&'static str, Vec<u64>)]) -> Vec<&'static str> {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .filter(|(x, y)| x != y)
        .map(|(x, _)| x.0)
        .collect()
}

/// Every fault kind changes the model while active and puts every parameter back, bit for bit,
/// when the next episode starts, and the next healthy episode is bit-identical to a fresh
/// env's (joint angles and the whole qpos).
#[test]
fn every_fault_is_undone_bit_for_bit_in_the_model() {
    let fresh = env();
    let untouched = params(&fresh);
    let mut env = env();
    let baseline = run(&mut env, "none", 25);
    let baseline_qpos = env.qpos().to_vec();
    assert_eq!(
        params(&env),
        untouched,
        "a `none` episode changed the model"
    );
    for (fault, expect) in [
        (
            "lock:j3",
            &["jnt_range", "jnt_solref", "jnt_solimp", "dof_damping"][..],
        ),
        // The study's range replaces the range and nothing else.
        ("range:j1:0.05", &["jnt_range"][..]),
        (
            "range-stiff:j1:0.05",
            &["jnt_range", "jnt_solref", "jnt_solimp"][..],
        ),
        ("friction:j5:300", &["dof_frictionloss"][..]),
        (
            "friction:j1:300:damping_scale=3:forcerange_scale=0.5",
            &[
                "dof_frictionloss",
                "dof_damping",
                "actuator_forcerange",
                "actuator_forcelimited",
            ][..],
        ),
    ] {
        let faulted = run(&mut env, fault, 10);
        let during = params(&env);
        let diff = changed(&untouched, &during);
        assert_eq!(diff, expect, "{fault}: what changed while active");
        assert_ne!(faulted, baseline[..10], "{fault} did not change the motion");
        assert_eq!(
            run(&mut env, "none", 25),
            baseline,
            "{fault}: next healthy episode differs"
        );
        assert_eq!(
            env.qpos(),
            &baseline_qpos[..],
            "{fault}: qpos differs after undo"
        );
        let after = params(&env);
        assert!(
            after == untouched,
            "{fault}: not undone: {:?}",
            changed(&untouched, &after)
        );
    }
}

/// A schedule `@A..B` puts the model back at step B, bit for bit, within the same episode; a
/// fault that ends then differs from `none` only in what happened before B.
#[test]
fn a_schedule_end_restores_the_model() {
    let untouched = params(&env());
    let mut env = env();
    for (fault, a, b) in [
        ("lock:j0@0..15", 0, 15),
        ("range:j2:0.03@3..12", 3, 12),
        ("friction:j4:300:forcerange_scale=0.5@5..9", 5, 9),
    ] {
        env.reset(0, fault.parse().unwrap()).unwrap();
        let acts = actions(b + 5);
        for (t, act) in acts.iter().enumerate() {
            env.step(act).unwrap();
            // `step(t)` brings the model in line with step t's schedule before it acts.
            let now = params(&env);
            if (a..b).contains(&t) {
                assert_ne!(now, untouched, "{fault}: not active at step {t}");
            } else {
                assert!(
                    now == untouched,
                    "{fault}: model differs at step {t}: {:?}",
                    changed(&untouched, &now)
                );
            }
        }
    }
}

#[test]
fn schedules_lock_then_release() {
    let mut env = env();
    env.reset(0, FaultSpec::NONE).unwrap();
    let start = env.arm_q();
    let traj = run(&mut env, "lock:j0@0..15", 40);
    assert!(excursion(&traj[..15], start, 0) < 0.005);
    assert!(
        excursion(&traj[15..], start, 0) > 0.02,
        "j0 did not move after release"
    );
}

#[test]
fn same_inputs_give_bit_identical_trajectories() {
    let mut a = env();
    let mut b = env();
    for fault in ["none", "lock:j3", "friction:j5:200"] {
        let ta = run(&mut a, fault, 30);
        let qa = a.qpos().to_vec();
        let tb = run(&mut b, fault, 30);
        assert_eq!(ta, tb, "{fault}");
        assert_eq!(qa, b.qpos(), "{fault}");
    }
}

#[test]
fn bad_inputs_give_clear_errors() {
    let mut env = env();
    let e = env.reset(50, FaultSpec::NONE).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::InitOutOfRange {
                index: 50,
                count: 50,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("0..49"), "{e}");
    env.reset(0, FaultSpec::NONE).unwrap();
    assert!(matches!(env.step(&[0.0; 6]), Err(EnvError::BadAction(_))));
    assert!(matches!(
        env.step(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
        Err(EnvError::BadAction(_))
    ));
    let pack = ScenePack::open_default(None).unwrap();
    let missing: TaskId = "libero_90/89".parse().unwrap();
    let e = pack.load_task(missing).unwrap_err();
    assert!(e.to_string().contains("not in the scene pack"), "{e}");
    let e = ScenePack::open(std::path::Path::new("/nonexistent/pack")).unwrap_err();
    assert!(e.to_string().contains("make setup"), "{e}");
}

#[test]
fn sparse_arm_inertia_equals_mj_full_m() {
    let mut env = env();
    env.reset(3, FaultSpec::NONE).unwrap();
    for a in actions(12) {
        env.step(&a).unwrap();
        assert_eq!(env.arm_mass_sparse(), env.arm_mass_dense());
    }
}
