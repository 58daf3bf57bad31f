//! The sensitivity probe on a real LIBERO scene: its Jacobian column norms against finite
//! differences of the probe sites' positions, and what a real episode records.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::ChunkConfig;
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::probe::{JacobianProbe, probe_sites};
use faultgrid_policy::registry;
use faultgrid_schemas::EpisodeOutcome;
use mujoco_rs::mujoco_c::mjtObj;

fn env(task: &str) -> LiberoEnv {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    LiberoEnv::new(
        pack.load_task(task.parse().unwrap())
            .unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap()
}

fn arm_qpos(env: &LiberoEnv) -> Vec<usize> {
    let sim = env.sim();
    env.task()
        .meta
        .robot
        .arm_joints
        .iter()
        .map(|n| {
            let j = sim.id(mjtObj::mjOBJ_JOINT, n).unwrap();
            faultgrid_env::sim::model_arrays::jnt_qposadr(sim.m())[j] as usize
        })
        .collect()
}

fn site_positions(env: &LiberoEnv, sites: &[usize]) -> Vec<[f64; 3]> {
    let p = env.sim().site_xpos();
    sites
        .iter()
        .map(|&s| [p[3 * s], p[3 * s + 1], p[3 * s + 2]])
        .collect()
}

#[test]
fn probe_sites_are_the_grippers_and_norms_match_finite_differences() {
    let mut env = env("libero_spatial/0");
    env.reset(0, "none".parse().unwrap()).unwrap();
    let sites = probe_sites(&env);
    let names: Vec<String> = sites
        .iter()
        .map(|&s| env.sim().name(mjtObj::mjOBJ_SITE, s).unwrap())
        .collect();
    for want in [
        "gripper0_grip_site",
        "gripper0_ee_x",
        "gripper0_ee_y",
        "gripper0_ee_z",
    ] {
        assert!(names.iter().any(|n| n == want), "{names:?}");
    }
    assert!(
        names.iter().all(|n| n.starts_with("gripper0_")),
        "{names:?}"
    );

    // A bent arm, away from the reset pose, with kinematics recomputed (set_state forwards).
    let mut qpos = env.qpos().to_vec();
    let qvel = vec![0.0; env.qvel().len()];
    let idx = arm_qpos(&env);
    for (k, &i) in idx.iter().enumerate() {
        qpos[i] += 0.1 * (k as f64 + 1.0) * if k % 2 == 0 { 1.0 } else { -1.0 };
    }
    env.set_state(&qpos, &qvel).unwrap();
    let mut probe = JacobianProbe::new(&env);
    let norms = probe.column_norms(&env);
    let h = 1e-6;
    for (j, &i) in idx.iter().enumerate() {
        let mut plus = qpos.clone();
        plus[i] += h;
        env.set_state(&plus, &qvel).unwrap();
        let a = site_positions(&env, &sites);
        let mut minus = qpos.clone();
        minus[i] -= h;
        env.set_state(&minus, &qvel).unwrap();
        let b = site_positions(&env, &sites);
        let fd = a
            .iter()
            .zip(&b)
            .map(|(p, q)| ((0..3).map(|r| (p[r] - q[r]).powi(2)).sum::<f64>()).sqrt() / (2.0 * h))
            .fold(0.0, f64::max);
        assert!(
            (norms[j] - fd).abs() < 1e-6 * fd.max(1.0),
            "joint {j}: Jacobian {} vs finite difference {fd}",
            norms[j]
        );
    }
    // The wrist roll moves the probes off the hand's axis (ee_x is 10 cm out): not zero.
    assert!(norms[6] > 0.05, "{norms:?}");
}

#[test]
fn an_episode_records_the_healthy_joint_spans_and_its_mean_column_norms() {
    let mut env = env("libero_spatial/0");
    let backbone = registry::backbone(
        &faultgrid_schemas::BackboneSpec::Scripted,
        &Default::default(),
    )
    .unwrap();
    let spec = |fault: &str| EpisodeSpec {
        init: 0,
        fault: fault.parse().unwrap(),
        chunk: ChunkConfig::STUDY,
        record_trajectory: true,
        stop_stalled: None,
    };
    let r = run_episode(&mut env, backbone.as_ref(), &spec("none"));
    assert_eq!(r.outcome, EpisodeOutcome::Success, "{:?}", r.error);
    // robosuite's Panda limits (rad).
    let panda = [
        (-2.8973, 2.8973),
        (-1.7628, 1.7628),
        (-2.8973, 2.8973),
        (-3.0718, -0.0698),
        (-2.8973, 2.8973),
        (-0.0175, 3.7525),
        (-2.8973, 2.8973),
    ];
    let span = r
        .metrics
        .joint_span
        .expect("every episode records the spans");
    for (j, (lo, hi)) in panda.into_iter().enumerate() {
        assert!((span[j] - (hi - lo)).abs() < 1e-3, "j{j}: {span:?}");
    }
    // The recorded mean is the mean over the executed steps' states. The probe reads the
    // kinematics MuJoCo holds after each control step (those of the last substep, as the
    // eef position does), the trajectory the integrated joints: agreement to about a substep.
    let traj = r.trajectory.as_ref().unwrap();
    assert_eq!(traj.joint_pos.len(), r.steps as usize);
    let idx = arm_qpos(&env);
    let mut qpos = env.qpos().to_vec();
    let qvel = vec![0.0; env.qvel().len()];
    let mut probe = JacobianProbe::new(&env);
    for q in &traj.joint_pos {
        for (k, &i) in idx.iter().enumerate() {
            qpos[i] = q[k];
        }
        env.set_state(&qpos, &qvel).unwrap();
        probe.sample(&env);
    }
    let recomputed = probe.mean();
    for (j, (got, want)) in r
        .metrics
        .probe_jacobian_norm
        .expect("every episode records the column norms")
        .iter()
        .zip(recomputed)
        .enumerate()
    {
        assert!(
            *got > 0.0 && (got - want).abs() < 2e-3 * want,
            "j{j}: recorded {got}, recomputed {want}"
        );
    }
    // A range fault edits the model's limits; the recorded span is still the healthy one.
    let faulted = run_episode(&mut env, backbone.as_ref(), &spec("range:j0:0.05"));
    assert_eq!(faulted.metrics.joint_span, r.metrics.joint_span);
}
