//! The `bc` backbone on real LIBERO scenes: demonstrations from real `scripted` episodes,
//! training that reduces the loss, checkpoints that round-trip to identical actions, and the
//! specific error for each broken checkpoint.
//!
//! One small checkpoint (4 episodes of two `make test` tasks, a few epochs) is trained once per
//! test binary and shared; each test that breaks it works on its own copy.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::backbone::Backbone;
use faultgrid_policy::bc::policy::{BcConfig, BcPolicy, CONFIG_FILE, WEIGHTS_FILE};
use faultgrid_policy::bc::{Bc, features::FeatureExtractor};
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::registry::{self, BackboneOptions};
use faultgrid_policy::{ChunkConfig, WorkerError};
use faultgrid_research::bc::{DemoOptions, Demos, TrainOptions, collect_demos, train};
use faultgrid_schemas::{BackboneSpec, ComponentError, TaskId};
use indicatif::ProgressBar;

const TASKS: [&str; 2] = ["libero_spatial/0", "libero_object/0"];

fn pack() -> ScenePack {
    ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"))
}

fn env(task: &str) -> LiberoEnv {
    LiberoEnv::new(
        pack()
            .load_task(task.parse().unwrap())
            .unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap()
}

struct Trained {
    demos: Demos,
    /// The policy as training left it in memory (saved, not reloaded).
    policy: Bc,
    initial_loss: f64,
    epoch_loss: Vec<f64>,
    dir: PathBuf,
    _keep: tempfile::TempDir,
}

/// Demonstrations (2 init states × 2 passes, the second with noise, per task) and a checkpoint
/// trained on them, once per test binary.
fn trained() -> &'static Trained {
    static T: OnceLock<Trained> = OnceLock::new();
    T.get_or_init(|| {
        let expert = registry::backbone(
            &faultgrid_schemas::BackboneSpec::Scripted,
            &BackboneOptions::default(),
        )
        .unwrap();
        let opts = DemoOptions {
            tasks: TASKS.iter().map(|t| t.parse().unwrap()).collect(),
            inits: vec![0, 1],
            episodes_per_task: 4,
            noise: 0.1,
            jobs: 2,
            seed: 7,
            only: None,
        };
        let demos = collect_demos(
            &pack(),
            expert.as_ref(),
            None,
            &opts,
            &ProgressBar::hidden(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let train_opts = TrainOptions {
            hidden: vec![64, 64],
            epochs: 30,
            batch_size: 32,
            lr: 3e-3,
            val_every: 0,
            ..TrainOptions::default()
        };
        let (mut policy, report) = train(
            &demos,
            &train_opts,
            vec!["test".into()],
            &ProgressBar::hidden(),
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let keep = tempfile::tempdir().unwrap();
        let dir = keep.path().join("ckpt");
        policy.save(&dir).unwrap();
        Trained {
            demos,
            policy: Bc::new(policy),
            initial_loss: report.initial_loss,
            epoch_loss: report.epoch_loss,
            dir,
            _keep: keep,
        }
    })
}

/// A private copy of the shared checkpoint.
fn copy_checkpoint() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ckpt");
    std::fs::create_dir(&dir).unwrap();
    for f in [CONFIG_FILE, WEIGHTS_FILE] {
        std::fs::copy(trained().dir.join(f), dir.join(f)).unwrap();
    }
    (tmp, dir)
}

fn load_err(dir: &Path) -> WorkerError {
    BcPolicy::load(dir).expect_err("the checkpoint must be refused")
}

#[test]
fn demonstrations_come_from_successful_real_episodes() {
    let t = trained();
    assert_eq!(t.demos.episodes(), 8);
    assert!(
        t.demos.kept() >= 6,
        "scripted solves these: {:?}",
        t.demos.per_task
    );
    // One sample per query: an episode of ~100 steps makes ~13 queries of 8 actions.
    assert!(t.demos.samples.len() >= 6 * 8, "{}", t.demos.samples.len());
    for s in &t.demos.samples {
        assert_eq!(s.chunk.len(), 8);
        assert!(s.features.iter().all(|v| v.is_finite()));
    }
    assert_eq!(t.demos.expert, "scripted@scripted-v5");
}

#[test]
fn training_reduces_the_loss() {
    let t = trained();
    let last = *t.epoch_loss.last().unwrap();
    eprintln!("loss {:.4} -> {last:.4}", t.initial_loss);
    assert_eq!(t.epoch_loss.len(), 30);
    assert!(
        last < 0.5 * t.initial_loss,
        "loss {} -> {last}",
        t.initial_loss
    );
}

#[test]
fn checkpoint_round_trips_to_identical_actions() {
    let t = trained();
    // The policy training produced, against what a reload from disk gives.
    let a = &t.policy;
    let b = registry::backbone(
        &format!("bc:{}", t.dir.display()).parse().unwrap(),
        &BackboneOptions::default(),
    )
    .unwrap();
    assert_eq!(a.identity(), b.identity());
    assert!(a.identity().version.starts_with("bc-v1-"));
    assert!(b.uses_privileged_state());
    // The same features give bit-identical chunks, on every recorded observation.
    let again = BcPolicy::load(&t.dir).unwrap();
    assert_eq!(a.policy().hash(), again.hash());
    let mut compared = 0;
    for s in t.demos.samples.iter().step_by(5) {
        let x = a.policy().act(&s.features).unwrap();
        let y = again.act(&s.features).unwrap();
        compared += 1;
        assert_eq!(x.len(), 8);
        for (p, q) in x.iter().zip(&y) {
            assert_eq!(p.map(f64::to_bits), q.map(f64::to_bits));
            assert!(p.iter().all(|v| (-1.0..=1.0).contains(v)));
            assert!([-1.0, 0.0, 1.0].contains(&p[6]), "gripper {}", p[6]);
        }
    }
    assert!(compared >= 10, "only {compared} observations compared");
    // Whole episodes through the runner are bit-identical too.
    let mut env = env(TASKS[0]);
    let spec = EpisodeSpec {
        init: 0,
        fault: "none".parse().unwrap(),
        chunk: ChunkConfig::STUDY,
        record_trajectory: true,
        stop_stalled: None,
    };
    let ra = run_episode(&mut env, a, &spec);
    let rb = run_episode(&mut env, b.as_ref(), &spec);
    assert!(!ra.outcome.is_infra_error(), "{:?}", ra.error);
    assert_eq!(ra.trajectory, rb.trajectory);
    assert_eq!(ra.backbone, rb.backbone);
}

#[test]
fn features_are_the_layout_the_config_names() {
    let t = trained();
    let bc = Bc::load(&t.dir).unwrap();
    let cfg = bc.policy().config();
    assert_eq!(cfg.observation.tasks, TASKS);
    assert_eq!(cfg.observation.features, bc.policy().layout().names());
    let mut env = env(TASKS[1]);
    env.reset(0, "none".parse().unwrap()).unwrap();
    let fx = FeatureExtractor::new(bc.policy().layout(), &env).unwrap();
    let f = fx.features(&env.observation(), &env);
    assert_eq!(f.len(), cfg.observation.features.len());
    // The task one-hot marks libero_object/0.
    assert_eq!(&f[f.len() - 2..], &[0.0, 1.0]);
    // Positions are in the robot base frame: the grip site starts in front of the base.
    assert!(f[0] > 0.2 && f[0] < 0.8, "eef x in base {}", f[0]);
}

#[test]
fn a_missing_checkpoint_says_how_to_train_one() {
    let tmp = tempfile::tempdir().unwrap();
    let err = registry::backbone(
        &format!("bc:{}", tmp.path().join("nope").display())
            .parse()
            .unwrap(),
        &BackboneOptions::default(),
    )
    .err()
    .unwrap();
    assert!(matches!(err, WorkerError::BcMissing { .. }), "{err:?}");
    assert!(
        err.to_string().contains("faultgrid backbone train-bc"),
        "{err}"
    );
    let err = "bc:".parse::<BackboneSpec>().unwrap_err();
    assert!(
        matches!(err, ComponentError::UnknownBackbone { .. }),
        "{err:?}"
    );
}

#[test]
fn a_truncated_or_garbage_checkpoint_is_corrupt() {
    let (_tmp, dir) = copy_checkpoint();
    let w = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_err(&dir);
    assert!(
        matches!(err, WorkerError::BcCorrupt { ref path, .. } if *path == w),
        "{err:?}"
    );
    assert!(err.to_string().contains("retrain"), "{err}");

    let (_tmp, dir) = copy_checkpoint();
    std::fs::write(dir.join(CONFIG_FILE), "{\"format\": 1,").unwrap();
    assert!(matches!(load_err(&dir), WorkerError::BcCorrupt { .. }));
}

fn edit_config(dir: &Path, edit: impl FnOnce(&mut BcConfig)) {
    let p = dir.join(CONFIG_FILE);
    let mut c: BcConfig = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    edit(&mut c);
    std::fs::write(&p, serde_json::to_vec(&c).unwrap()).unwrap();
}

#[test]
fn weights_that_do_not_fit_the_config_are_refused() {
    // The config claims wider hidden layers than the weights have.
    let (_tmp, dir) = copy_checkpoint();
    edit_config(&dir, |c| c.hidden[0] = 65);
    let err = load_err(&dir);
    assert!(
        matches!(err, WorkerError::BcShape { ref tensor, .. } if tensor == "layers.0.weight"),
        "{err:?}"
    );
    // A tensor replaced by one of another shape.
    let (_tmp, dir) = copy_checkpoint();
    let w = dir.join(WEIGHTS_FILE);
    let mut tensors = candle_core::safetensors::load(&w, &candle_core::Device::Cpu).unwrap();
    tensors.insert(
        "layers.1.bias".into(),
        candle_core::Tensor::zeros(3, candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &w).unwrap();
    let err = load_err(&dir);
    assert!(
        matches!(err, WorkerError::BcShape { ref tensor, .. } if tensor == "layers.1.bias"),
        "{err:?}"
    );
    assert!(err.to_string().contains("[64]"), "{err}");
}

#[test]
fn a_config_from_another_observation_layout_is_refused() {
    let (_tmp, dir) = copy_checkpoint();
    edit_config(&dir, |c| c.observation.layout = "bc-obs-v0".into());
    let err = load_err(&dir);
    assert!(matches!(err, WorkerError::BcLayout { .. }), "{err:?}");
    assert!(err.to_string().contains("bc-obs-v0"), "{err}");

    let (_tmp, dir) = copy_checkpoint();
    edit_config(&dir, |c| c.observation.features.swap(0, 1));
    let err = load_err(&dir);
    assert!(matches!(err, WorkerError::BcLayout { .. }), "{err:?}");
    assert!(err.to_string().contains("feature 0"), "{err}");

    let (_tmp, dir) = copy_checkpoint();
    edit_config(&dir, |c| c.norm.obs_std.pop().map(|_| ()).unwrap());
    assert!(matches!(load_err(&dir), WorkerError::BcLayout { .. }));

    let (_tmp, dir) = copy_checkpoint();
    edit_config(&dir, |c| c.format = 99);
    assert!(matches!(load_err(&dir), WorkerError::BcLayout { .. }));
}

#[test]
fn a_task_outside_the_training_set_is_refused_at_episode_start() {
    let bc = Bc::load(&trained().dir).unwrap();
    let task: TaskId = "libero_spatial/3".parse().unwrap();
    let mut env = env(&task.to_string());
    let r = run_episode(
        &mut env,
        &bc,
        &EpisodeSpec {
            init: 0,
            fault: "none".parse().unwrap(),
            chunk: ChunkConfig::STUDY,
            record_trajectory: false,
            stop_stalled: None,
        },
    );
    assert!(r.outcome.is_infra_error(), "{:?}", r.outcome);
    let reason = r.error.unwrap().reason;
    assert!(
        reason.contains("not trained on libero_spatial/3"),
        "{reason}"
    );
}

/// A body's position in the robot base frame, computed here from the simulation; `joint:NAME`
/// names the body a joint moves.
fn in_base(env: &LiberoEnv, body: &str) -> [f64; 3] {
    use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};
    let sim = env.sim();
    let pose = |b: usize| {
        let p = &sim.xpos()[3 * b..3 * b + 3];
        let q = &sim.xquat()[4 * b..4 * b + 4];
        nalgebra::Isometry3::from_parts(
            Vector3::new(p[0], p[1], p[2]).into(),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        )
    };
    use mujoco_rs::mujoco_c::mjtObj;
    let id = |n: &str| match n.strip_prefix("joint:") {
        Some(j) => faultgrid_env::sim::model_arrays::jnt_bodyid(sim.m())
            [sim.id(mjtObj::mjOBJ_JOINT, j).unwrap()] as usize,
        None => sim.id(mjtObj::mjOBJ_BODY, n).unwrap(),
    };
    let p = pose(id("robot0_base"))
        .inverse()
        .transform_point(&Point3::from(pose(id(body)).translation.vector));
    [p.x, p.y, p.z]
}

/// One task of every suite, each goal predicate the suites use: the features name the active goal
/// atom's object (the first atom that does not hold) and the task, on the real scenes. In
/// libero_10/2 the knob comes first; once it is turned, the moka pot is the target.
#[test]
fn features_follow_the_active_goal_atom_on_every_suite() {
    let tasks = [
        ("libero_spatial/0", "akita_black_bowl_1_main"),
        ("libero_object/0", "alphabet_soup_1_main"),
        ("libero_goal/0", "joint:wooden_cabinet_1_middle_level"),
        ("libero_goal/1", "akita_black_bowl_1_main"),
        ("libero_10/2", "joint:flat_stove_1_button"),
        // Its `TurnOn` is already true at init; the first pot is the first atom not holding.
        ("libero_10/8", "moka_pot_1_main"),
    ];
    let layout = faultgrid_policy::bc::features::ObsLayout {
        tasks: tasks.iter().map(|(t, _)| t.parse().unwrap()).collect(),
    };
    let names = layout.names();
    let at = |n: &str| names.iter().position(|x| x == n).unwrap();
    let (tx, done) = (at("target_pos.x"), at("goal.atoms_done"));
    let close = |f: &[f64], want: [f64; 3], what: &str| {
        for k in 0..3 {
            assert!(
                (f[tx + k] - want[k]).abs() < 1e-9,
                "{what}: {f:?} vs {want:?}"
            );
        }
    };
    for (slot, (task, body)) in tasks.iter().enumerate() {
        let mut env = env(task);
        env.reset(0, "none".parse().unwrap()).unwrap();
        let fx = FeatureExtractor::new(&layout, &env).unwrap_or_else(|e| panic!("{task}: {e}"));
        let f = fx.features(&env.observation(), &env);
        assert_eq!(f.len(), layout.dim());
        close(&f, in_base(&env, body), task);
        let hot: Vec<usize> = (0..tasks.len())
            .filter(|&i| f[f.len() - tasks.len() + i] == 1.0)
            .collect();
        assert_eq!(hot, vec![slot], "{task}: one-hot");
        let holds = env.atoms();
        let share = holds.iter().filter(|h| **h).count() as f64 / holds.len() as f64;
        assert_eq!(f[done], share, "{task}");
    }
    // Turn libero_10/2's knob on by hand: the first atom holds and the pot becomes the target.
    let mut env = env("libero_10/2");
    env.reset(0, "none".parse().unwrap()).unwrap();
    let sim = env.sim();
    let j = sim
        .id(
            mujoco_rs::mujoco_c::mjtObj::mjOBJ_JOINT,
            "flat_stove_1_button",
        )
        .unwrap();
    let adr = faultgrid_env::sim::model_arrays::jnt_qposadr(sim.m())[j] as usize;
    let mut qpos = env.qpos().to_vec();
    qpos[adr] = 0.8;
    let qvel = env.qvel().to_vec();
    env.set_state(&qpos, &qvel).unwrap();
    assert_eq!(env.atoms(), vec![true, false]);
    let fx = FeatureExtractor::new(&layout, &env).unwrap();
    let f = fx.features(&env.observation(), &env);
    close(&f, in_base(&env, "moka_pot_1_main"), "libero_10/2, knob on");
    assert_eq!(f[done], 0.5);
}

/// A DAgger round (`train-bc --dagger-rounds`): the driver runs every episode and the expert
/// only labels it. The driven states are the driver's own trajectory (the same features as a
/// collection where the driver labels itself), the labels are the expert's (at the first query,
/// where both start from the init state, the chunk the expert's own demonstration planned), every
/// episode is kept whatever its outcome, and training on the round records it in the checkpoint
/// while a checkpoint without one names no round.
#[test]
fn a_dagger_round_runs_the_driver_and_labels_its_states_with_the_expert() {
    let t = trained();
    let expert = registry::backbone(&BackboneSpec::Scripted, &BackboneOptions::default()).unwrap();
    let opts = DemoOptions {
        tasks: TASKS.iter().map(|t| t.parse().unwrap()).collect(),
        inits: vec![0, 1],
        episodes_per_task: 2,
        noise: 0.1,
        jobs: 2,
        seed: 7,
        only: None,
    };
    let bar = ProgressBar::hidden();
    let driver: &dyn Backbone = &t.policy;
    let driven = collect_demos(&pack(), expert.as_ref(), Some(driver), &opts, &bar).unwrap();
    let itself = collect_demos(&pack(), driver, Some(driver), &opts, &bar).unwrap();
    let round = &driven.rounds[0];
    assert_eq!(round.driver, format!("bc@{}", t.policy.identity().version));
    assert_eq!(driven.expert, "scripted@scripted-v5");
    assert_eq!(
        driven.kept(),
        4,
        "every driven episode is kept: {:?}",
        driven.per_task
    );
    assert_eq!(round.samples, driven.samples.len());
    let solved: usize = round.per_task.iter().map(|r| r.2).sum();
    assert!(solved <= 4);

    // The same states, step for step: the driver's trajectory.
    assert_eq!(driven.samples.len(), itself.samples.len());
    let mut differ = 0;
    for (d, s) in driven.samples.iter().zip(&itself.samples) {
        assert_eq!(d.episode, s.episode);
        assert_eq!(
            d.features, s.features,
            "the driven states are the driver's own"
        );
        assert_eq!(s.chunk, t.policy.policy().act(&s.features).unwrap());
        differ += usize::from(d.chunk != s.chunk);
    }
    assert!(
        differ > 0,
        "the expert's labels are not the driver's chunks"
    );
    // At the first query of (task 0, init 0) the expert's label is its own demonstration's.
    let first = |d: &Demos| d.samples.iter().find(|s| s.episode == 0).unwrap().clone();
    assert_eq!(first(&driven).features, first(&t.demos).features);
    assert_eq!(first(&driven).chunk, first(&t.demos).chunk);

    // As a round of the demonstrations: numbered after them, recorded in the checkpoint.
    let mut all = t.demos.clone();
    let before = all.samples.len();
    let last = all.samples.iter().map(|s| s.episode).max().unwrap();
    all.add_round(driven.clone()).unwrap();
    assert_eq!(all.samples.len(), before + driven.samples.len());
    assert!(all.samples[before..].iter().all(|s| s.episode > last));
    assert_eq!(
        all.episodes(),
        t.demos.episodes(),
        "the expert's episodes stay the expert's"
    );
    let fit = TrainOptions {
        hidden: vec![16],
        epochs: 2,
        batch_size: 32,
        val_every: 0,
        ..TrainOptions::default()
    };
    let (p, _) = train(&all, &fit, vec!["test".into()], &bar).unwrap();
    let rec = &p.config().training.dagger;
    assert_eq!(rec.len(), 1);
    assert_eq!(rec[0].driver, round.driver);
    assert_eq!((rec[0].episodes, rec[0].solved), (4, solved));
    assert_eq!(rec[0].samples, driven.samples.len());
    let plain = std::fs::read_to_string(t.dir.join(CONFIG_FILE)).unwrap();
    assert!(
        !plain.contains("dagger"),
        "a checkpoint without a round names none"
    );

    // A round restricted to one task runs only its episodes, numbered as in the full round, and
    // the same states: the other task's one-hot stays in the layout.
    let one = DemoOptions {
        only: Some(vec![opts.tasks[1]]),
        ..opts.clone()
    };
    let part = collect_demos(&pack(), expert.as_ref(), Some(driver), &one, &bar).unwrap();
    assert_eq!(part.tasks, opts.tasks);
    assert_eq!(part.rounds[0].per_task.len(), 1);
    assert_eq!(part.rounds[0].per_task[0].0, opts.tasks[1]);
    let second: Vec<_> = driven.samples.iter().filter(|s| s.episode >= 2).collect();
    assert_eq!(part.samples.iter().collect::<Vec<_>>(), second);

    // A round of other tasks is refused.
    let mut other = driven;
    other.tasks.reverse();
    assert!(all.add_round(other).is_err());
}
