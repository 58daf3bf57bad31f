//! The episode runner and the scripted expert on real LIBERO scenes, real episodes.
//!
//! Kept to a handful of episodes: each is a few hundred control steps of real MuJoCo. Only
//! tasks in the exporter's TEST_TASKS (what `make test` exports) are used.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::backbone::{
    Action, Backbone, BackboneEpisode, BackboneIdentity, EpisodeStart, Query,
};
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode};
use faultgrid_policy::registry;
use faultgrid_policy::{ChunkConfig, Result};
use faultgrid_schemas::EpisodeOutcome;
use faultgrid_schemas::FaultSpec;

fn env(task: &str) -> LiberoEnv {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    LiberoEnv::new(
        pack.load_task(task.parse().unwrap())
            .unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap()
}

fn spec(init: usize, fault: &str) -> EpisodeSpec {
    EpisodeSpec {
        init,
        fault: fault.parse().unwrap(),
        chunk: ChunkConfig::STUDY,
        record_trajectory: true,
        stop_stalled: None,
    }
}

fn scripted(env: &mut LiberoEnv, init: usize, fault: &str) -> EpisodeResult {
    let backbone = registry::backbone(
        &faultgrid_schemas::BackboneSpec::Scripted,
        &Default::default(),
    )
    .unwrap();
    run_episode(env, backbone.as_ref(), &spec(init, fault))
}

/// A policy that always returns the same action (and counts nothing: the runner does).
struct Constant(Action);

struct ConstantEpisode(Action);

impl Backbone for Constant {
    fn identity(&self) -> BackboneIdentity {
        BackboneIdentity {
            name: "constant".into(),
            version: "test".into(),
        }
    }
    fn start_episode(&self, start: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>> {
        assert!(start.env.is_none(), "no privileged state unless asked for");
        Ok(Box::new(ConstantEpisode(self.0)))
    }
}

impl BackboneEpisode for ConstantEpisode {
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>> {
        assert!(query.env.is_none());
        Ok(vec![self.0; query.chunk_len])
    }
}

/// Returns one action too few.
struct Short;

impl Backbone for Short {
    fn identity(&self) -> BackboneIdentity {
        BackboneIdentity {
            name: "short".into(),
            version: "test".into(),
        }
    }
    fn start_episode(&self, _: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>> {
        Ok(Box::new(ShortEpisode))
    }
}

struct ShortEpisode;

impl BackboneEpisode for ShortEpisode {
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>> {
        Ok(vec![[0.0; 7]; query.chunk_len - 1])
    }
}

#[test]
fn scripted_solves_fixed_episodes_fault_free() {
    // Only tasks `make test` exports (TEST_TASKS in the exporter).
    for (task, init) in [
        ("libero_spatial/0", 0),
        ("libero_spatial/3", 3),
        ("libero_object/0", 0),
        ("libero_object/4", 1),
        ("libero_goal/1", 2),
    ] {
        let mut env = env(task);
        let r = scripted(&mut env, init, "none");
        assert_eq!(
            r.outcome,
            EpisodeOutcome::Success,
            "{task} init {init}: {r:?}"
        );
        assert!(r.success && r.steps < r.max_steps);
        assert!(env.success(), "the env agrees at the end");
        assert_eq!(r.metrics.atoms, vec![true]);
        assert_eq!(r.backbone.name, "scripted");
        // It re-plans every chunk: one query per 8 executed actions (the last may be partial).
        assert_eq!(r.replans, r.steps.div_ceil(8));
    }
}

#[test]
fn locked_shoulder_breaks_a_task_that_needs_vertical_motion() {
    // j1 (the shoulder pitch) carries most of the reach down to the bowl and back up.
    let mut env = env("libero_spatial/0");
    let healthy = scripted(&mut env, 0, "none");
    assert!(healthy.success);
    let locked = fails_at_budget(&mut env, 0, "lock:j1");
    let m = &locked.metrics;
    assert!(
        m.joint_range_used[1] < 0.01,
        "the lock held: {:?}",
        m.joint_range_used
    );
    assert!(healthy.metrics.joint_range_used[1] > 0.1);
    // The bowl never reached the plate.
    assert!(m.goal_residual[0] > 0.03, "{:?}", m.goal_residual);
}

#[test]
fn a_stall_rule_ends_a_stuck_episode_where_the_full_run_measured_it_and_changes_nothing_before() {
    // The locked shoulder's full-length run measures where each stall probe first holds; the
    // same episode run with one of them as its stop rule ends there, bit for bit the same path
    // up to that step, as a task failure that names the rule.
    let mut env = env("libero_spatial/0");
    let full = fails_at_budget(&mut env, 0, "lock:j1");
    let first = full
        .metrics
        .stalled_at
        .clone()
        .expect("every episode measures the probes");
    let (&rule, &at) = first
        .iter()
        .filter(|(r, _)| r.window >= 20)
        .min_by_key(|&(_, at)| *at)
        .expect("a locked shoulder stalls the scripted expert");
    assert!(at < full.steps, "{rule} held at {at} of {}", full.steps);
    let backbone = registry::backbone(
        &faultgrid_schemas::BackboneSpec::Scripted,
        &Default::default(),
    )
    .unwrap();
    let stopped = run_episode(
        &mut env,
        backbone.as_ref(),
        &EpisodeSpec {
            stop_stalled: Some(rule),
            ..spec(0, "lock:j1")
        },
    );
    assert_eq!(stopped.outcome, EpisodeOutcome::TaskFailure);
    assert_eq!((stopped.steps, stopped.ended_stalled), (at, Some(rule)));
    let (a, b) = (full.trajectory.unwrap(), stopped.trajectory.unwrap());
    assert_eq!(
        b.eef_pos[..],
        a.eef_pos[..at as usize],
        "the same path up to the stop"
    );
    // A fault-free success is never cut short by a rule that did not hold in its full run.
    let healthy = scripted(&mut env, 0, "none");
    let quiet = "w100-r5mm".parse().unwrap();
    assert!(
        !healthy
            .metrics
            .stalled_at
            .as_ref()
            .unwrap()
            .contains_key(&quiet)
    );
    let again = run_episode(
        &mut env,
        backbone.as_ref(),
        &EpisodeSpec {
            stop_stalled: Some(quiet),
            ..spec(0, "none")
        },
    );
    assert!(again.success && again.steps == healthy.steps && again.ended_stalled.is_none());
}

/// A fault-free episode that must succeed with every goal atom holding (`atoms` of them).
fn solved(env: &mut LiberoEnv, init: usize, atoms: usize) -> EpisodeResult {
    let r = scripted(env, init, "none");
    assert_eq!(r.outcome, EpisodeOutcome::Success, "init {init}: {r:?}");
    assert_eq!(r.metrics.atoms, vec![true; atoms]);
    r
}

/// A faulted episode that must fail after trying to the end of the budget.
fn fails_at_budget(env: &mut LiberoEnv, init: usize, fault: &str) -> EpisodeResult {
    let r = scripted(env, init, fault);
    assert_eq!(r.outcome, EpisodeOutcome::TaskFailure, "{r:?}");
    assert_eq!(r.steps, r.max_steps, "it keeps trying to the end");
    r
}

/// Where a fixture joint stands (a drawer: 0 closed, −0.16 fully out).
fn joint_q(env: &LiberoEnv, name: &str) -> f64 {
    let sim = env.sim();
    let j = sim
        .id(mujoco_rs::mujoco_c::mjtObj::mjOBJ_JOINT, name)
        .unwrap();
    env.qpos()[faultgrid_env::sim::model_arrays::jnt_qposadr(sim.m())[j] as usize]
}

/// The middle drawer of libero_goal/0's cabinet.
fn middle_drawer(env: &LiberoEnv) -> f64 {
    joint_q(env, "wooden_cabinet_1_middle_level")
}

/// libero_goal/5: the plate pinched at its rim slips when lifted; the next grasp is taken
/// elsewhere on the rim (scripted-v5). `scripted-v4`, grasping the same place again, failed all
/// three of these init states at the budget.
#[test]
fn scripted_moves_the_plate_after_a_slip_by_grasping_it_elsewhere_and_a_locked_shoulder_stops_it() {
    let mut env = env("libero_goal/5");
    for init in [1, 2, 3] {
        let r = solved(&mut env, init, 1);
        assert!(r.steps < 200, "init {init}: {} steps", r.steps);
    }
    fails_at_budget(&mut env, 1, "lock:j1");
}

#[test]
fn scripted_pulls_a_drawer_open_by_its_handle_and_a_locked_elbow_stops_it() {
    let mut env = env("libero_goal/0");
    for init in [0, 1, 2] {
        solved(&mut env, init, 1);
        // LIBERO's Open is q < −0.14; the pull goes a centimetre past it.
        let q = middle_drawer(&env);
        assert!(q < -0.14, "init {init}: drawer at {q}");
    }
    // The elbow (j3) carries the reach out to the bar: locked, the hand never gets there and the
    // drawer is never touched.
    let locked = fails_at_budget(&mut env, 0, "lock:j3");
    assert!(
        locked.metrics.joint_range_used[3] < 0.01,
        "{:?}",
        locked.metrics.joint_range_used
    );
    assert!(
        middle_drawer(&env) > -0.01,
        "drawer at {}",
        middle_drawer(&env)
    );
}

/// libero_10/3 names "close the drawer" before "the bowl in the drawer", and the drawer starts
/// open: the bowl goes in first, then the drawer is pushed shut by its handle. With the shoulder
/// locked the arm never gets the bowl there and the drawer stays open.
#[test]
fn scripted_puts_the_bowl_in_the_open_drawer_then_pushes_it_shut_and_a_locked_shoulder_stops_it() {
    let mut env = env("libero_10/3");
    let drawer = "white_cabinet_1_bottom_level";
    for init in [3, 4, 5] {
        solved(&mut env, init, 2);
        // LIBERO's Close is q > 0 (the end stop is at 0.01).
        let q = joint_q(&env, drawer);
        assert!(q > 0.0, "init {init}: drawer at {q}");
    }
    fails_at_budget(&mut env, 3, "lock:j1");
    assert!(
        joint_q(&env, drawer) < -0.1,
        "drawer at {}",
        joint_q(&env, drawer)
    );
}

/// An object body's world position.
fn body_pos(env: &LiberoEnv, name: &str) -> [f64; 3] {
    let sim = env.sim();
    let b = sim
        .id(mujoco_rs::mujoco_c::mjtObj::mjOBJ_BODY, name)
        .unwrap();
    [
        sim.xpos()[3 * b],
        sim.xpos()[3 * b + 1],
        sim.xpos()[3 * b + 2],
    ]
}

/// libero_10/2: the stove's knob is turned first (held by its handle, turned on although one
/// finger slips off as it turns), then the moka pot is carried onto the stove by its handle bar.
/// With the elbow locked the hand never reaches down to the knob.
#[test]
fn scripted_turns_the_stove_on_then_puts_the_moka_pot_on_it_and_a_locked_elbow_stops_it() {
    let mut env = env("libero_10/2");
    let knob = "flat_stove_1_button";
    for init in [0, 1, 2] {
        solved(&mut env, init, 2);
        // LIBERO's TurnOn is q >= 0.5 (the knob starts at 0).
        let q = joint_q(&env, knob);
        assert!(q >= 0.5, "init {init}: knob at {q}");
    }
    fails_at_budget(&mut env, 0, "lock:j3");
    let q = joint_q(&env, knob);
    assert!(q < 0.5, "the knob stayed off: {q}");
}

/// libero_10/8: two moka pots (8.1 cm bodies) on one 15 cm region. Each gets a slot of its own,
/// side by side, so the first one placed leaves the second room: both end up on the stove, a
/// pot's width apart. With the shoulder locked neither leaves the table.
#[test]
fn scripted_puts_two_moka_pots_side_by_side_on_the_stove_and_a_locked_shoulder_stops_it() {
    let mut env = env("libero_10/8");
    let start = |env: &mut LiberoEnv, init: usize| {
        env.reset(init, FaultSpec::NONE).unwrap();
        (
            body_pos(env, "moka_pot_1_main"),
            body_pos(env, "moka_pot_2_main"),
        )
    };
    for init in [0, 1, 2] {
        solved(&mut env, init, 3);
        let (a, b) = (
            body_pos(&env, "moka_pot_1_main"),
            body_pos(&env, "moka_pot_2_main"),
        );
        let apart = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        assert!(apart > 0.08, "init {init}: pots {apart} m apart");
    }
    let (a0, b0) = start(&mut env, 0);
    let locked = fails_at_budget(&mut env, 0, "lock:j1");
    assert_eq!(&locked.metrics.atoms[..2], &[false, false]);
    let (a, b) = (
        body_pos(&env, "moka_pot_1_main"),
        body_pos(&env, "moka_pot_2_main"),
    );
    for (p, p0) in [(a, a0), (b, b0)] {
        let moved = ((p[0] - p0[0]).powi(2) + (p[1] - p0[1]).powi(2)).sqrt();
        assert!(moved < 0.05, "a pot moved {moved} m");
    }
}

#[test]
fn runner_accounts_wait_steps_budget_and_chunks() {
    let mut env = env("libero_spatial/0");
    let hold = Constant([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    let spec = EpisodeSpec {
        chunk: ChunkConfig::new(8, 5).unwrap(),
        ..spec(0, "none")
    };
    let r = run_episode(&mut env, &hold, &spec);
    assert_eq!(r.outcome, EpisodeOutcome::TaskFailure);
    assert!(!r.success);
    assert_eq!((r.steps, r.max_steps, r.wait_steps), (220, 220, 10));
    // Wait steps are env steps (the fault schedule counts them) but not budget steps.
    assert_eq!(env.steps(), 230);
    assert_eq!(r.replans, 220u32.div_ceil(5));
    let t = r.trajectory.as_ref().unwrap();
    assert_eq!(t.actions.len(), 220);
    assert!(r.metrics.joint_range_used.iter().all(|&d| d < 0.05));
}

#[test]
fn env_and_policy_errors_are_infra_outcomes() {
    let mut env = env("libero_spatial/0");
    let nan = Constant([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
    let r = run_episode(&mut env, &nan, &spec(0, "none"));
    assert!(r.outcome.is_infra_error(), "{:?}", r.outcome);
    assert!(!r.success);
    let e = r.error.as_ref().unwrap();
    assert_eq!((e.stage.as_str(), e.step), ("step", 0));
    assert!(e.reason.contains("bad action"), "{}", e.reason);

    let r = run_episode(&mut env, &Short, &spec(0, "none"));
    assert!(r.outcome.is_infra_error(), "{:?}", r.outcome);
    assert!(r.error.unwrap().reason.contains("returned 7 actions"));

    let r = run_episode(&mut env, &Short, &spec(99, "none"));
    let e = r.error.unwrap();
    assert_eq!(e.stage, "reset");
    assert!(e.reason.contains("out of range"), "{}", e.reason);
}

#[test]
fn episodes_are_deterministic_and_results_round_trip() {
    let mut env = env("libero_object/0");
    let a = scripted(&mut env, 3, "friction:j3:300");
    let b = scripted(&mut env, 3, "friction:j3:300");
    assert_eq!(a.trajectory, b.trajectory);
    assert_eq!(
        (&a.outcome, a.steps, a.replans),
        (&b.outcome, b.steps, b.replans)
    );
    assert_eq!(a.metrics, b.metrics);
    let json = serde_json::to_string(&a).unwrap();
    let back: EpisodeResult = serde_json::from_str(&json).unwrap();
    assert_eq!(back, a);
    assert_eq!(back.fault, "friction:j3:300".parse::<FaultSpec>().unwrap());
}
