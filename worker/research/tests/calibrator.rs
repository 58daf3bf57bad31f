//! Calibrators on real LIBERO scenes: the runner hook (a zero residual changes nothing, bit for
//! bit), CIK's behaviour under a lock, J-PARC's checkpoint round trip, masking and training, the
//! teacher's data collection and the fault-free twin it replans with.

use std::collections::HashMap;
use std::sync::OnceLock;

use candle_core::Tensor;
use candle_nn::VarMap;
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::backbone::Backbone;
use faultgrid_policy::calibrator::cik::Cik;
use faultgrid_policy::calibrator::jparc::infer::FastJparc;
use faultgrid_policy::calibrator::jparc::model::{
    CONFIG_FILE, Deployment, EncoderShape, JparcConfig, JparcModel, ResidualShape, WEIGHTS_FILE,
};
use faultgrid_policy::calibrator::jparc::tokens::{
    Batch, Context, HIST_DIM, HistoryStep, STATE_DIM,
};
use faultgrid_policy::calibrator::jparc::{JParc, inputs_of, predict};
use faultgrid_policy::calibrator::{Calibrator, CalibratorStart, NoCalibrator};
use faultgrid_policy::episode::{EpisodeResult, EpisodeSpec, run_episode_with};
use faultgrid_policy::registry::{self, BackboneOptions};
use faultgrid_policy::{ChunkConfig, WorkerError};
use faultgrid_research::jparc::data::{CollectOptions, Dataset, collect};
use faultgrid_research::jparc::train::{FitOptions, ResidualData, train_encoder, train_residual};
use faultgrid_schemas::{FaultKind, FaultSpec, TeacherRule};
use indicatif::ProgressBar;

const TASK: &str = "libero_spatial/0";
/// The task of the training dataset: `scripted` (v5) with the teacher solves lock:j4 from both
/// init states 0 and 1 and lock:j2 from init 1 here; on libero_spatial/0 it solves neither.
const DATA_TASK: &str = "libero_object/0";

fn pack() -> ScenePack {
    ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"))
}

fn env() -> LiberoEnv {
    LiberoEnv::new(pack().load_task(TASK.parse().unwrap()).unwrap()).unwrap()
}

fn scripted() -> Box<dyn Backbone> {
    registry::backbone(
        &faultgrid_schemas::BackboneSpec::Scripted,
        &BackboneOptions::default(),
    )
    .unwrap()
}

fn run(env: &mut LiberoEnv, cal: &dyn Calibrator, fault: FaultSpec, init: usize) -> EpisodeResult {
    run_episode_with(
        env,
        scripted().as_ref(),
        cal,
        &EpisodeSpec {
            init,
            fault,
            chunk: ChunkConfig::STUDY,
            record_trajectory: true,
            stop_stalled: None,
        },
    )
}

fn small_config() -> JparcConfig {
    JparcConfig::untrained(ResidualShape::CPU)
}

/// A fresh (untrained, seeded) J-PARC model and its tensors; `edit` may change tensors first.
fn model_with(
    edit: impl FnOnce(&mut HashMap<String, Tensor>),
) -> (JparcModel, HashMap<String, Tensor>) {
    let varmap = VarMap::new();
    JparcModel::fresh(small_config(), &varmap, 3).unwrap();
    let mut tensors = JparcModel::tensors_of(&varmap);
    edit(&mut tensors);
    let model = JparcModel::from_tensors(
        small_config(),
        tensors.clone(),
        "test".into(),
        "mem".as_ref(),
    )
    .unwrap();
    (model, tensors)
}

fn zero_head(t: &mut HashMap<String, Tensor>) {
    for name in ["residual.head.weight", "residual.head.bias"] {
        let z = t[name].zeros_like().unwrap();
        t.insert(name.into(), z);
    }
}

#[test]
fn a_zero_residual_leaves_the_rollout_bit_identical_to_none() {
    let mut e = env();
    let lock = FaultSpec::new(FaultKind::Lock, 2);
    let base = run(&mut e, &NoCalibrator, lock, 0);
    let (zero, _) = model_with(zero_head);
    let zeroed = run(&mut e, &JParc::new(zero).unwrap(), lock, 0);
    assert_eq!(zeroed.calibrator, "jparc");
    assert_eq!(
        base.trajectory, zeroed.trajectory,
        "a zero residual changed the rollout"
    );
    assert_eq!(base.outcome, zeroed.outcome);
    // The hook is live: an untrained (non-zero) residual does change what runs.
    let (fresh, _) = model_with(|_| {});
    let moved = run(&mut e, &JParc::new(fresh).unwrap(), lock, 0);
    assert_ne!(
        base.trajectory.unwrap().actions,
        moved.trajectory.unwrap().actions
    );
}

#[test]
fn checkpoints_round_trip_to_identical_outputs_and_broken_ones_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let (mut model, tensors) = model_with(|_| {});
    model.save(&tensors, dir.path()).unwrap();
    let loaded = JparcModel::load(dir.path()).unwrap();
    assert_eq!(loaded.hash, model.hash);
    assert_eq!(loaded.hash.len(), 64);
    let ctx = context(3);
    assert_eq!(
        predict(&model, std::slice::from_ref(&ctx)).unwrap(),
        predict(&loaded, std::slice::from_ref(&ctx)).unwrap()
    );
    let jparc = JParc::load(dir.path()).unwrap();
    assert_eq!(jparc.identity().checkpoint, model.hash);

    // Missing files name the pipeline that makes them.
    let empty = tempfile::tempdir().unwrap();
    let err = JParc::load(empty.path()).unwrap_err();
    assert!(
        matches!(err, WorkerError::CalibratorMissing { .. }),
        "{err}"
    );
    assert!(
        err.to_string().contains("faultgrid calibrator collect"),
        "{err}"
    );
    // Truncated weights.
    let broken = tempfile::tempdir().unwrap();
    std::fs::copy(
        dir.path().join(CONFIG_FILE),
        broken.path().join(CONFIG_FILE),
    )
    .unwrap();
    let w = std::fs::read(dir.path().join(WEIGHTS_FILE)).unwrap();
    std::fs::write(broken.path().join(WEIGHTS_FILE), &w[..w.len() / 2]).unwrap();
    assert!(matches!(
        JParc::load(broken.path()).unwrap_err(),
        WorkerError::CalibratorCorrupt { .. }
    ));
    // Weights that do not fit the config (a wider model claimed).
    let mut cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join(CONFIG_FILE)).unwrap()).unwrap();
    cfg["residual"]["d_model"] = 128.into();
    std::fs::write(broken.path().join(CONFIG_FILE), cfg.to_string()).unwrap();
    std::fs::write(broken.path().join(WEIGHTS_FILE), &w).unwrap();
    let err = JParc::load(broken.path()).unwrap_err();
    assert!(err.to_string().contains("do not fit"), "{err}");
    // An encoder-only checkpoint is not deployable.
    let mut cfg = small_config();
    cfg.residual = None;
    cfg.stage = "encoder".into();
    let varmap = VarMap::new();
    let mut enc = JparcModel::fresh(cfg, &varmap, 1).unwrap();
    let enc_dir = tempfile::tempdir().unwrap();
    enc.save(&JparcModel::tensors_of(&varmap), enc_dir.path())
        .unwrap();
    let err = JParc::load(enc_dir.path()).unwrap_err();
    assert!(err.to_string().contains("encoder-only"), "{err}");
}

fn context(past_steps: usize) -> Context {
    let state =
        |k: f64| -> [f64; STATE_DIM] { std::array::from_fn(|i| (i as f64 * 0.1 + k).sin()) };
    let past: Vec<HistoryStep> = (0..past_steps)
        .map(|i| HistoryStep::new([0.1 * i as f64; 7], &[0.2; 7], state(i as f64)))
        .collect();
    Context::build(
        &past,
        state(9.0),
        &[[0.3, -0.2, 0.1, 0.0, 0.0, 0.0, -1.0]; 8],
        6,
        6,
        8,
    )
}

#[test]
fn masked_history_is_ignored_and_shapes_are_k_by_3() {
    let (model, _) = model_with(|_| {});
    let net = model.residual.as_ref().unwrap();
    let ctx = context(2); // 4 of 6 history slots before the episode's start: masked
    assert_eq!(ctx.history.iter().filter(|h| h.is_none()).count(), 4);
    let mut batch = Batch::default();
    batch.push(&ctx, &model.config.norm);
    let out = |b: &Batch| -> Vec<Vec<Vec<f32>>> {
        let x = inputs_of(&model, b, 6, 6, 8).unwrap();
        net.forward(&x).unwrap().to_vec3().unwrap()
    };
    let clean = out(&batch);
    assert_eq!((clean.len(), clean[0].len(), clean[0][0].len()), (1, 8, 3));
    // Garbage behind the mask does not reach the output...
    let mut poked = batch.clone();
    for v in &mut poked.history[..4 * HIST_DIM] {
        *v = 1e3;
    }
    assert_eq!(out(&poked), clean);
    // ...but the same garbage in a slot that is not masked does.
    poked.history_mask[0] = 1.0;
    assert_ne!(out(&poked), clean);
    // Batched and one-by-one give the same residuals.
    let other = context(6);
    let one = predict(&model, std::slice::from_ref(&other)).unwrap();
    let both = predict(&model, &[ctx.clone(), other]).unwrap();
    assert_eq!(both[1].len(), 8);
    for k in 0..8 {
        for i in 0..3 {
            assert!((both[1][k][i] - one[0][k][i]).abs() < 1e-5);
        }
    }
}

#[test]
fn cik_changes_nothing_on_a_healthy_robot_and_refuses_friction() {
    let mut e = env();
    let base = run(&mut e, &NoCalibrator, FaultSpec::NONE, 1);
    let cik = run(&mut e, &Cik::default(), FaultSpec::NONE, 1);
    assert_eq!(base.trajectory, cik.trajectory);
    assert_eq!(cik.calibrator, "cik");
    let friction = FaultSpec::new(
        FaultKind::Friction {
            scale: 300.0,
            damping_scale: 1.0,
            damping_offset: 0.0,
            frictionloss_offset: 0.0,
            forcerange_scale: 1.0,
        },
        1,
    );
    let r = run(&mut e, &Cik::default(), friction, 1);
    assert!(r.outcome.is_infra_error(), "{:?}", r.outcome);
    let err = r.error.unwrap();
    assert_eq!(err.stage, "calibrator");
    assert!(err.reason.contains("friction"), "{}", err.reason);
}

/// With j0 locked, a sideways command moves the grip site off its commanded direction; CIK's
/// corrected command moves it closer to that direction.
#[test]
fn cik_brings_the_locked_arm_closer_to_the_commanded_motion() {
    let lock = FaultSpec::new(FaultKind::Lock, 0);
    let command = [0.0, 0.6, 0.0, 0.0, 0.0, 0.0, -1.0];
    let cos = |use_cik: bool| -> f64 {
        let mut e = env();
        e.reset(0, lock).unwrap();
        let mut cal = Cik::default()
            .start_episode(&CalibratorStart {
                task: &e.task().clone(),
                init: 0,
                fault: lock,
                chunk: ChunkConfig::STUDY,
                env: &e,
                backbone: &faultgrid_policy::scripted::Scripted,
            })
            .unwrap();
        let x0 = e.eef_pos();
        for _ in 0..5 {
            let a = if use_cik {
                cal.before_step(&e, &command, command).unwrap()
            } else {
                command
            };
            e.step(&a).unwrap();
        }
        let x1 = e.eef_pos();
        let d = [x1[0] - x0[0], x1[1] - x0[1], x1[2] - x0[2]];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        d[1] / n
    };
    let (plain, corrected) = (cos(false), cos(true));
    assert!(
        corrected > plain,
        "CIK did not improve the direction: cos {corrected:.4} vs {plain:.4} without it"
    );
}

#[test]
fn a_synchronised_twin_continues_exactly_as_the_original() {
    let mut a = env();
    let mut b = env();
    a.reset(3, FaultSpec::NONE).unwrap();
    b.reset(5, FaultSpec::NONE).unwrap();
    let act = |i: usize| {
        [
            0.3 * (i as f64).sin(),
            0.2,
            -0.1,
            0.0,
            0.05,
            0.0,
            if i > 6 { 1.0 } else { -1.0 },
        ]
    };
    for i in 0..10 {
        a.step(&act(i)).unwrap();
    }
    b.sync_from(&a).unwrap();
    for i in 10..20 {
        a.step(&act(i)).unwrap();
        b.step(&act(i)).unwrap();
        assert_eq!(a.qpos(), b.qpos(), "diverged at step {i}");
        assert_eq!(a.qvel(), b.qvel());
    }
}

/// A small dataset (scripted, [`DATA_TASK`], two inits, two locked joints), collected once.
fn dataset() -> &'static Dataset {
    static D: OnceLock<Dataset> = OnceLock::new();
    D.get_or_init(|| {
        let mut opts = CollectOptions::study(vec![DATA_TASK.parse().unwrap()], vec![0, 1], 2);
        opts.joints = vec![2, 4];
        collect(&pack(), scripted().as_ref(), &opts, &ProgressBar::hidden())
            .unwrap_or_else(|e| panic!("{e}"))
    })
}

#[test]
fn collection_pairs_reference_and_teacher_rollouts_and_round_trips() {
    let ds = dataset();
    // Per init: a reference, then one teacher rollout per joint (if the reference succeeded).
    let refs: Vec<_> = ds
        .meta
        .rollouts
        .iter()
        .filter(|r| r.joint.is_none())
        .collect();
    assert_eq!(refs.len(), 2);
    for r in &refs {
        assert!(
            r.success,
            "scripted solves {DATA_TASK} fault-free from init {}",
            r.init
        );
    }
    let teach: Vec<_> = ds
        .meta
        .rollouts
        .iter()
        .filter(|r| r.joint.is_some())
        .collect();
    assert_eq!(teach.len(), 4);
    // Reference rows execute the base action; teacher rows deviate where the tube was left.
    for r in &refs {
        for row in &ds.rows[r.rows[0]..r.rows[1]] {
            assert_eq!(row.base, row.exec);
        }
    }
    let redirected = teach
        .iter()
        .flat_map(|r| &ds.rows[r.rows[0]..r.rows[1]])
        .filter(|row| row.base[..3] != row.exec[..3])
        .count();
    assert!(
        redirected > 0,
        "the teacher never left the base action under a lock"
    );
    for r in &teach {
        for row in &ds.rows[r.rows[0]..r.rows[1]] {
            assert_eq!(
                row.base[3..],
                row.exec[3..],
                "rotation and gripper are the base's"
            );
        }
    }
    // Chunk starts carry the whole chunk.
    assert!(
        ds.chunk_row
            .iter()
            .all(|&r| ds.rows[r].chunk.as_ref().is_some_and(|c| c.len() == 8))
    );
    let dir = tempfile::tempdir().unwrap();
    ds.save(dir.path()).unwrap();
    let back = Dataset::load(dir.path()).unwrap();
    assert_eq!(back.meta, ds.meta);
    assert_eq!(back.chunk_row, ds.chunk_row);
    assert_eq!(back.rows, ds.rows);

    // A part of it (`train --only-suites`): init 0's rollouts renamed to another task and
    // left out, init 1's kept bit for bit, renumbered from row 0.
    let mut two = ds.clone();
    for r in two.meta.rollouts.iter_mut().filter(|r| r.init == 0) {
        r.task = "libero_goal/0".into();
    }
    let part = two.restrict(|t| t == DATA_TASK);
    let init1: Vec<_> = ds.meta.rollouts.iter().filter(|r| r.init == 1).collect();
    assert_eq!(part.meta.rollouts.len(), init1.len());
    assert_eq!(part.meta.rollouts[0].rows[0], 0);
    for (a, b) in part.meta.rollouts.iter().zip(&init1) {
        assert_eq!((&a.fault, a.success, a.init), (&b.fault, b.success, 1));
        assert_eq!(
            part.rows[a.rows[0]..a.rows[1]],
            ds.rows[b.rows[0]..b.rows[1]]
        );
        assert_eq!(a.chunks[1] - a.chunks[0], b.chunks[1] - b.chunks[0]);
    }
    assert!(part.chunk_row.iter().all(|&r| part.rows[r].chunk.is_some()));
    let all = ds.restrict(|_| true);
    assert_eq!(
        (all.meta, all.rows, all.chunk_row),
        (ds.meta.clone(), ds.rows.clone(), ds.chunk_row.clone())
    );
}

/// A DAgger round on the small dataset's tasks (`collect --drive`, CIK driving): the reference
/// and teacher rollouts are the plain collection's bit for bit, each successful teacher rollout
/// is followed by one driven rollout from the same init under the same lock (none after a failed
/// one), the labels survive a save and load (the plain dataset writes no `label` array), and
/// the residual trains on the driven chunks too, the round recorded in its checkpoint.
#[test]
fn a_dagger_round_adds_driven_rollouts_labelled_by_the_teacher() {
    use std::sync::Arc;
    let plain = dataset();
    let mut opts = CollectOptions::study(vec![DATA_TASK.parse().unwrap()], vec![0, 1], 2);
    opts.joints = vec![2, 4];
    opts.drive = Some(("cik@none".into(), Arc::new(Cik::default())));
    let ds = collect(&pack(), scripted().as_ref(), &opts, &ProgressBar::hidden())
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(ds.meta.drive.as_deref(), Some("cik@none"));
    let own: Vec<_> = ds.meta.rollouts.iter().filter(|r| !r.driven).collect();
    assert_eq!(own.len(), plain.meta.rollouts.len());
    for (a, b) in own.iter().zip(&plain.meta.rollouts) {
        assert_eq!((&a.fault, a.init, a.success), (&b.fault, b.init, b.success));
        assert!(
            ds.rows[a.rows[0]..a.rows[1]] == plain.rows[b.rows[0]..b.rows[1]],
            "{} init {}: the teacher's rows are the plain collection's",
            a.fault,
            a.init
        );
    }
    let driven: Vec<_> = ds.driven().collect();
    assert_eq!(driven.len(), plain.kept_teacher().count());
    assert!(
        !driven.is_empty(),
        "the teacher solved something to follow up"
    );
    for (i, r) in ds
        .meta
        .rollouts
        .iter()
        .enumerate()
        .filter(|(_, r)| r.driven)
    {
        let before = &ds.meta.rollouts[i - 1];
        assert!(
            !before.driven && before.success && (before.init, before.joint) == (r.init, r.joint),
            "a driven rollout follows its successful teacher rollout"
        );
    }
    let relabelled = driven
        .iter()
        .flat_map(|r| &ds.rows[r.rows[0]..r.rows[1]])
        .filter(|row| row.label != row.exec)
        .count();
    assert!(relabelled > 0, "the teacher disagreed with CIK somewhere");

    let (with, without) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    ds.save(with.path()).unwrap();
    plain.save(without.path()).unwrap();
    let names = |d: &std::path::Path| -> Vec<String> {
        let t =
            candle_core::safetensors::load(d.join("rows.safetensors"), &candle_core::Device::Cpu)
                .unwrap();
        t.keys().cloned().collect()
    };
    assert!(names(with.path()).contains(&"label".to_owned()));
    assert!(!names(without.path()).contains(&"label".to_owned()));
    let back = Dataset::load(with.path()).unwrap();
    assert_eq!(back.meta, ds.meta);
    assert!(back.rows == ds.rows, "labels and rows round trip");

    // `train --data plain --data round`: the round's repeated teacher rollouts are taken once.
    let mut merged = plain.clone();
    merged.merge(back).unwrap();
    assert_eq!(merged.meta.drive, ds.meta.drive);
    assert_eq!(
        merged.meta.rollouts.len(),
        plain.meta.rollouts.len() + driven.len()
    );
    assert_eq!(merged.rows.len(), ds.rows.len());
    let mut again = plain.clone();
    again.merge(plain.clone()).unwrap();
    assert_eq!(again.meta, plain.meta);
    let mut other = plain.clone();
    other.meta.backbone = "bc@other".into();
    let e = again.merge(other).unwrap_err().to_string();
    assert!(e.contains("backbones") && e.contains("bc@other"), "{e}");

    let opts = FitOptions {
        epochs: 1,
        batch_size: 64,
        lr: 1e-3,
        weight_decay: 0.0,
        seed: 0,
        stride: 6,
    };
    let (enc, enc_tensors, _) =
        train_encoder(plain, EncoderShape::PAPER, &opts, &ProgressBar::hidden()).unwrap();
    let train = |d: &Dataset, driven_within: Option<f64>| {
        train_residual(
            d,
            &enc,
            &enc_tensors,
            ResidualShape::CPU,
            &ResidualData {
                with_fault_free: false,
                driven_within,
            },
            &opts,
            &ProgressBar::hidden(),
        )
        .unwrap()
    };
    let (m0, _, r0) = train(plain, None);
    let (m1, _, r1) = train(&ds, None);
    let chunks: usize = driven.iter().map(|r| r.chunks[1] - r.chunks[0]).sum();
    assert_eq!(r1.samples, r0.samples + chunks);
    assert!(m0.config.training["residual"].get("dagger").is_none());
    assert_eq!(
        m1.config.training["residual"]["dagger"]["driven_rollouts"],
        driven.len()
    );
    assert!(
        m1.config.training["residual"]["dagger"]
            .get("driven_within")
            .is_none()
    );
    // `--driven-within`: a driven chunk counts while one of its steps is that close to the
    // teacher's waypoint (counted here from the rows), and the teacher's own chunks always.
    let near = |d: f64| -> usize {
        let mut n = 0;
        for r in &driven {
            for c in r.chunks[0]..r.chunks[1] {
                let t = ds.chunk_row[c];
                let next = if c + 1 < r.chunks[1] {
                    ds.chunk_row[c + 1]
                } else {
                    r.rows[1]
                };
                let close = ds.rows[t..next.min(t + 8)].iter().any(|row| {
                    let off: f64 = (0..3)
                        .map(|x| (row.eef[x] - row.reference[x]).powi(2))
                        .sum();
                    off.sqrt() <= d
                });
                n += usize::from(close);
            }
        }
        n
    };
    let (mw, _, rw) = train(&ds, Some(0.03));
    assert_eq!(rw.samples, r0.samples + near(0.03));
    assert!(
        near(0.03) < chunks,
        "some driven chunks are far off the reference"
    );
    assert_eq!(
        mw.config.training["residual"]["dagger"]["driven_within"],
        0.03
    );
    let (_, _, rz) = train(&ds, Some(0.0));
    assert_eq!(rz.samples, r0.samples + near(0.0));
}

#[test]
fn both_training_stages_lower_their_loss() {
    let ds = dataset();
    let opts = FitOptions {
        epochs: 4,
        batch_size: 64,
        lr: 1e-3,
        weight_decay: 0.0,
        seed: 0,
        stride: 3,
    };
    let (enc, enc_tensors, r) =
        train_encoder(ds, EncoderShape::PAPER, &opts, &ProgressBar::hidden()).unwrap();
    assert!(
        r.epoch_loss.last().unwrap() < &r.initial_loss,
        "encoder loss {} -> {:?}",
        r.initial_loss,
        r.epoch_loss
    );
    let (model, tensors, r) = train_residual(
        ds,
        &enc,
        &enc_tensors,
        ResidualShape::CPU,
        &ResidualData::default(),
        &FitOptions {
            epochs: 6,
            batch_size: 16,
            ..opts
        },
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert!(
        r.epoch_loss.last().unwrap() < &r.initial_loss,
        "residual loss {} -> {:?}",
        r.initial_loss,
        r.epoch_loss
    );
    assert_eq!(model.config.stage, "calibrator");
    assert!(tensors.keys().any(|k| k.starts_with("encoder.")));
    assert!(tensors.keys().any(|k| k.starts_with("residual.")));
    // The encoder stayed frozen: its tensors are the pre-trained ones.
    for (name, t) in &enc_tensors {
        let a: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = tensors[name].flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(a, b, "{name} changed during residual training");
    }
}

/// The deployment path (flat buffers + gemm) computes what the candle networks compute, with
/// and without masked history and under both ablations.
#[test]
fn fast_path_matches_candle() {
    for (use_regime, use_history) in [(true, true), (false, true), (true, false)] {
        let mut cfg = small_config();
        let shape = cfg.residual.as_mut().unwrap();
        shape.use_regime = use_regime;
        shape.use_history = use_history;
        let varmap = VarMap::new();
        let model = JparcModel::fresh(cfg, &varmap, 5).unwrap();
        let fast = FastJparc::new(&model).unwrap();
        for past in [0, 3, 9] {
            let ctx = context(past);
            let want = predict(&model, std::slice::from_ref(&ctx))
                .unwrap()
                .remove(0);
            let mut b = Batch::default();
            b.push(&ctx, &model.config.norm);
            let got = fast.forward(&b);
            let k = model.config.residual.as_ref().unwrap().chunk;
            assert_eq!(want.len(), k, "candle gives one residual per chunk action");
            assert_eq!(
                got.len(),
                k,
                "the fast path gives one residual per chunk action"
            );
            for (w, g) in want.iter().zip(&got) {
                for i in 0..3 {
                    assert!(
                        (w[i] - f64::from(g[i])).abs() < 1e-5,
                        "regime {use_regime} history {use_history} past {past}: {w:?} vs {g:?}"
                    );
                }
            }
        }
    }
}

/// `calibrator configure --gate`: a switch recorded in the checkpoint, and nothing else. Without
/// a gate the checkpoint keeps its bytes and hash; with one the weights are byte-identical and
/// only the config's `gate` differs. The gate reads the encoder's own fault probability (the
/// candle BCE head's value, through the fast path): with the gate below that probability the
/// residual is the ungated model's, above it zero; a rollout under a gate no window reaches is
/// bit-identical to `none`, and the same weights ungated move the arm.
#[test]
fn a_gate_zeroes_the_residual_below_the_encoders_fault_probability_and_changes_nothing_else() {
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (mut model, tensors) = model_with(|_| {});
    model.save(&tensors, dir.path()).unwrap();
    let config = String::from_utf8(read(dir.path(), CONFIG_FILE)).unwrap();
    assert!(!config.contains("gate"), "an ungated config names no gate");

    let same = tempfile::tempdir().unwrap();
    let hash = JparcModel::configure(dir.path(), same.path(), Deployment::default()).unwrap();
    assert_eq!(
        hash, model.hash,
        "configuring no gate changed the checkpoint"
    );
    assert_eq!(
        read(same.path(), CONFIG_FILE),
        read(dir.path(), CONFIG_FILE)
    );

    // The encoder's fault probability on one context, by candle.
    let ctx = context(3);
    let mut b = Batch::default();
    b.push(&ctx, &model.config.norm);
    let shape = model.config.residual.unwrap();
    let (.., dq) = b
        .tensors(shape.history, model.config.encoder.window, shape.chunk)
        .unwrap();
    let u = model.encoder.encode(&dq).unwrap();
    let (logit, _) = model.encoder.heads(&u).unwrap();
    let logit = f64::from(logit.to_vec1::<f32>().unwrap()[0]);
    let p = 1.0 / (1.0 + (-logit).exp());
    assert!((0.05..0.95).contains(&p), "an untrained head gives p = {p}");
    let ungated = FastJparc::new(&model).unwrap().forward(&b);
    assert!(ungated.iter().flatten().any(|v| *v != 0.0));

    let (below, above) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let h_below = JparcModel::configure(dir.path(), below.path(), gate(Some(p - 0.02))).unwrap();
    let h_above = JparcModel::configure(dir.path(), above.path(), gate(Some(p + 0.02))).unwrap();
    assert!(h_below != model.hash && h_above != model.hash && h_below != h_above);
    for d in [below.path(), above.path()] {
        assert_eq!(read(d, WEIGHTS_FILE), read(dir.path(), WEIGHTS_FILE));
        let mut cfg: serde_json::Value = serde_json::from_slice(&read(d, CONFIG_FILE)).unwrap();
        let mut orig: serde_json::Value =
            serde_json::from_slice(&read(dir.path(), CONFIG_FILE)).unwrap();
        assert!(cfg["gate"].is_f64());
        cfg.as_object_mut().unwrap().remove("gate");
        orig.as_object_mut().unwrap().remove("gate");
        assert_eq!(cfg, orig, "configure changed more than the gate");
    }
    let g = FastJparc::new(&JparcModel::load(below.path()).unwrap())
        .unwrap()
        .forward_gated(&b);
    let (r, prob) = (g.residuals, g.fault_probability);
    assert!(
        (f64::from(prob.unwrap()) - p).abs() < 1e-5,
        "{prob:?} vs {p}"
    );
    assert_eq!(r, ungated, "above its gate the residual is the ungated one");
    let g = FastJparc::new(&JparcModel::load(above.path()).unwrap())
        .unwrap()
        .forward_gated(&b);
    let (r, prob) = (g.residuals, g.fault_probability);
    assert!((f64::from(prob.unwrap()) - p).abs() < 1e-5);
    assert!(
        r.iter().flatten().all(|v| *v == 0.0),
        "below its gate: {r:?}"
    );
    let g = FastJparc::new(&model).unwrap().forward_gated(&b);
    let (r, prob) = (g.residuals, g.fault_probability);
    assert_eq!(r, ungated, "no gate: the paper's J-PARC");
    assert!((f64::from(prob.unwrap()) - p).abs() < 1e-5);

    // A real rollout: a gate of 1 is never reached, so J-PARC runs the base policy bit for bit.
    let never = tempfile::tempdir().unwrap();
    JparcModel::configure(dir.path(), never.path(), gate(Some(1.0))).unwrap();
    let mut e = env();
    let lock = FaultSpec::new(FaultKind::Lock, 2);
    let base = run(&mut e, &NoCalibrator, lock, 0);
    let gated = run(&mut e, &JParc::load(never.path()).unwrap(), lock, 0);
    assert_eq!(base.trajectory, gated.trajectory);
    let open = run(&mut e, &JParc::load(dir.path()).unwrap(), lock, 0);
    let (base_t, open_t) = (
        base.trajectory.clone().unwrap(),
        open.trajectory.clone().unwrap(),
    );
    assert_ne!(base_t.actions, open_t.actions);

    // Each episode attaches what J-PARC did: every chunk gated under the never-reached gate
    // (residual exactly 0), none without a gate (a residual moved the arm).
    let usage = |r: &faultgrid_policy::episode::EpisodeResult| r.attachments["jparc"].clone();
    let (g, o) = (usage(&gated), usage(&open));
    assert_eq!(g["chunks"], u64::from(gated.replans), "{g}");
    assert_eq!(g["gated_chunks"], g["chunks"]);
    assert_eq!(g["mean_residual_norm"], 0.0);
    assert_eq!(o["chunks"], u64::from(open.replans), "{o}");
    assert_eq!(o["gated_chunks"], 0);
    assert!(o["mean_residual_norm"].as_f64().unwrap() > 0.0, "{o}");
    assert!(o["actions"].as_u64().unwrap() >= open_t.actions.len() as u64);
    let p = o["mean_fault_probability"].as_f64().unwrap();
    assert!(p > 0.0 && p < 1.0, "{o}");

    let err = JparcModel::configure(dir.path(), never.path(), gate(Some(1.5))).unwrap_err();
    assert!(err.to_string().contains("[0, 1]"), "{err}");
}

fn gate(g: Option<f64>) -> Deployment {
    Deployment {
        gate: g,
        scale: None,
    }
}

/// `calibrator configure --scale`: the residual times the scale after the gate and nothing else.
/// A scale of 1 writes the source's bytes; another one changes only the config's
/// `residual_scale`; the fast path's residual is the unscaled one times it (gated chunks stay
/// zero), and on a real rollout it moves the arm otherwise, with a larger residual.
#[test]
fn a_residual_scale_multiplies_the_residual_after_the_gate_and_changes_nothing_else() {
    let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (mut model, tensors) = model_with(|_| {});
    model.save(&tensors, dir.path()).unwrap();
    let one = tempfile::tempdir().unwrap();
    let set = |scale| Deployment { gate: None, scale };
    let h = JparcModel::configure(dir.path(), one.path(), set(Some(1.0))).unwrap();
    assert_eq!(h, model.hash, "a scale of 1 is the paper's: same bytes");
    assert!(
        !String::from_utf8(read(one.path(), CONFIG_FILE))
            .unwrap()
            .contains("scale")
    );

    let two = tempfile::tempdir().unwrap();
    let h2 = JparcModel::configure(dir.path(), two.path(), set(Some(2.0))).unwrap();
    assert_ne!(h2, model.hash);
    assert_eq!(
        read(two.path(), WEIGHTS_FILE),
        read(dir.path(), WEIGHTS_FILE)
    );
    let mut cfg: serde_json::Value =
        serde_json::from_slice(&read(two.path(), CONFIG_FILE)).unwrap();
    let mut orig: serde_json::Value =
        serde_json::from_slice(&read(dir.path(), CONFIG_FILE)).unwrap();
    assert_eq!(cfg["residual_scale"], 2.0);
    cfg.as_object_mut().unwrap().remove("residual_scale");
    orig.as_object_mut().unwrap().remove("residual_scale");
    assert_eq!(cfg, orig, "configure changed more than the scale");
    let scaled = JparcModel::load(two.path()).unwrap();
    assert_eq!(scaled.config.deployment(), set(Some(2.0)));

    let ctx = context(3);
    let mut b = Batch::default();
    b.push(&ctx, &model.config.norm);
    let plain = FastJparc::new(&model).unwrap().forward_gated(&b);
    let twice = FastJparc::new(&scaled).unwrap().forward_gated(&b);
    assert!(plain.residuals.iter().flatten().any(|v| *v != 0.0));
    for (p, t) in plain
        .residuals
        .iter()
        .flatten()
        .zip(twice.residuals.iter().flatten())
    {
        assert_eq!(*t, 2.0 * p, "the scaled residual is twice the paper's");
    }
    assert_eq!(plain.fault_probability, twice.fault_probability);
    // Behind a gate no window reaches, the scaled residual is still zero.
    let shut = tempfile::tempdir().unwrap();
    let both = Deployment {
        gate: Some(1.0),
        scale: Some(2.0),
    };
    JparcModel::configure(dir.path(), shut.path(), both).unwrap();
    let g = FastJparc::new(&JparcModel::load(shut.path()).unwrap())
        .unwrap()
        .forward_gated(&b);
    assert!(g.gated && g.residuals.iter().flatten().all(|v| *v == 0.0));

    // A real rollout: the scaled calibrator departs from the unscaled one and adds a larger
    // residual (the attachment's mean norm; the clip keeps it from being exactly twice).
    let mut e = env();
    let lock = FaultSpec::new(FaultKind::Lock, 2);
    let once = run(&mut e, &JParc::load(dir.path()).unwrap(), lock, 0);
    let doubled = run(&mut e, &JParc::load(two.path()).unwrap(), lock, 0);
    assert_ne!(
        once.trajectory.unwrap().actions,
        doubled.trajectory.unwrap().actions
    );
    let (u1, u2) = (&once.attachments["jparc"], &doubled.attachments["jparc"]);
    assert!(
        u2["mean_residual_norm"].as_f64().unwrap()
            > u1["mean_residual_norm"].as_f64().unwrap() * 1.2,
        "{u1} {u2}"
    );

    for bad in [0.0, -1.0, f64::NAN] {
        let err = JparcModel::configure(dir.path(), shut.path(), set(Some(bad))).unwrap_err();
        assert!(err.to_string().contains("positive"), "{err}");
    }
}

/// The teacher step by step, against an independent replay of its own rollout: before step `i`
/// it logged the grip site the env really had, compared it with waypoint `i + 1` of the fault-free
/// reference while there is one and with where a fault-free twin synchronised to the faulted
/// state went under the base action after that, and executed `clip` of the redirect rule (Eq. 4)
/// with rotation and gripper left as the base's. Every branch is taken: inside the tube, outside
/// it, at the ±1 clip, and past the reference's end.
#[test]
fn the_teacher_logs_what_it_compared_and_executes_the_clipped_redirect_step_by_step() {
    let c = replay_teacher(TeacherRule::PAPER, None);
    for (what, n) in [
        ("inside the tube", c.inside),
        ("outside it", c.outside),
        ("at the clip", c.clipped),
        ("past the reference", c.past),
    ] {
        assert!(n > 0, "no step {what}");
    }
    assert_eq!(c.off_next, 0, "the study compares with waypoint i+1 only");
}

/// The same replay under the rule beyond the study, `speed,window=4`: the waypoint compared
/// with is the nearest of `i−3 ..= i+5` (recomputed here by brute force), and outside the tube
/// the redirect has the base action's length, so it reaches the clip less often than Eq. 4.
#[test]
fn a_teacher_rule_beyond_the_study_changes_the_waypoint_and_the_redirect_and_nothing_else() {
    let rule: TeacherRule = "speed,window=4".parse().unwrap();
    let c = replay_teacher(rule, None);
    let paper = replay_teacher(TeacherRule::PAPER, None);
    assert!(
        c.off_next > 0,
        "the window chose another waypoint somewhere"
    );
    assert!(c.outside > 0 && c.past > 0, "{c:?}");
    assert!(
        c.clipped * paper.outside < paper.clipped * c.outside.max(1),
        "clipped share: speed {c:?} vs paper {paper:?}"
    );
}

/// A DAgger rollout (`calibrator collect --drive`): the driving calibrator (CIK here, which
/// needs no checkpoint) runs exactly what it runs alone from the same init state under the same
/// lock, step for step and to the same outcome, while every row's label is the study's teacher
/// action at the state the driver reached (the replay recomputes it); the labels differ from
/// what ran, and a teacher-driven rollout's labels are what ran, bit for bit.
#[test]
fn a_dagger_rollout_runs_the_driver_and_labels_every_step_with_the_teacher() {
    use std::sync::Arc;
    let drive: Arc<dyn Calibrator> = Arc::new(Cik::default());
    let c = replay_teacher(TeacherRule::PAPER, Some(Arc::clone(&drive)));
    assert!(c.outside > 0 && c.inside > 0, "{c:?}");
    assert!(
        c.label_differs > 0,
        "the teacher disagrees with CIK somewhere: {c:?}"
    );

    // The same driver alone, same init and lock: the same actions ran.
    let (init, joint) = (0, 2);
    let alone = run(
        &mut env(),
        drive.as_ref(),
        FaultSpec::new(FaultKind::Lock, joint),
        init,
    );
    let traj = alone.trajectory.expect("recorded");
    assert_eq!(
        c.executed.0.len(),
        traj.actions.len(),
        "{:?}",
        alone.outcome
    );
    assert!(
        c.executed.0 == traj.actions,
        "the driver's actions, bit for bit"
    );
    assert_eq!(c.success, alone.outcome.is_success());
}

/// Actions, printed as their count.
#[derive(Default, PartialEq)]
struct Executed(Vec<faultgrid_policy::backbone::Action>);

impl std::fmt::Debug for Executed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} actions", self.0.len())
    }
}

/// What [`replay_teacher`] saw.
#[derive(Debug, Default)]
struct TeacherSteps {
    inside: usize,
    outside: usize,
    clipped: usize,
    past: usize,
    /// Steps compared with a waypoint other than `i + 1`.
    off_next: usize,
    /// Steps whose label is not what ran (a DAgger rollout's).
    label_differs: usize,
    /// What ran, step by step.
    executed: Executed,
    /// The rollout's verdict.
    success: bool,
}

/// A real teacher rollout (scripted, libero_spatial/0, init 0, `lock:j2`) under `rule`, replayed
/// step by step in a second env with a fault-free twin of its own: the logged grip site is the
/// env's bit for bit; the waypoint compared with is the reference's (waypoint `i + 1`, or the
/// nearest within the rule's window) while there is one, and where a twin synchronised to the
/// faulted state went under the base action after that; what ran is `clip` of the rule's
/// redirect (Eq. 4, or at the base's speed), rotation and gripper the base's. With `drive`, that
/// calibrator drives (a DAgger rollout) and the teacher's action is each row's label instead.
fn replay_teacher(
    rule: TeacherRule,
    drive: Option<std::sync::Arc<dyn Calibrator>>,
) -> TeacherSteps {
    use faultgrid_policy::calibrator::clip;
    use faultgrid_policy::calibrator::jparc::teacher::{EPS, TAU_DEMO, norm, teacher_xyz};
    use faultgrid_policy::collect::{reference_rollout, teacher_rollout, waypoints};
    use faultgrid_policy::episode::WAIT_ACTION;
    use std::sync::{Arc, Mutex};

    let (init, joint) = (0, 2);
    let mut e = env();
    let backbone = scripted();
    let (r, rows) = reference_rollout(&mut e, backbone.as_ref(), init, ChunkConfig::STUDY);
    assert!(r.outcome.is_success(), "the reference succeeds");
    let reference = waypoints(&rows, r.metrics.final_eef_pos);
    assert_eq!(reference.len(), rows.len() + 1);
    let twin = Arc::new(Mutex::new(env()));
    let (t, rows) = teacher_rollout(
        &mut e,
        &twin,
        backbone.as_ref(),
        init,
        ChunkConfig::STUDY,
        joint,
        &reference,
        TAU_DEMO,
        rule,
        drive.clone(),
    )
    .unwrap();
    assert!(
        drive.is_some() || rows.len() >= reference.len(),
        "the teacher rollout outlasts its reference ({} rows, {} waypoints, {:?})",
        rows.len(),
        reference.len(),
        t.outcome
    );

    // Replay what ran, with a twin of our own.
    let mut replay = env();
    let mut mine = env();
    replay
        .reset(init, FaultSpec::new(FaultKind::Lock, joint))
        .unwrap();
    mine.reset(init, FaultSpec::NONE).unwrap();
    for _ in 0..replay.task().meta.wait_steps {
        replay.step(&WAIT_ACTION).unwrap();
    }
    let dist = |a: [f64; 3], b: [f64; 3]| norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
    let mut c = TeacherSteps::default();
    let w = rule.window as usize;
    for (i, row) in rows.iter().enumerate() {
        let x = replay.eef_pos();
        assert_eq!(row.eef, x, "step {i}: the logged grip site is the env's");
        let (cur, next) = if i + 1 < reference.len() {
            let mut j = i + 1;
            for k in (i + 1).saturating_sub(w).max(1)..=(i + 1 + w).min(reference.len() - 1) {
                if dist(reference[k], x) < dist(reference[j], x) {
                    j = k;
                }
            }
            c.off_next += usize::from(j != i + 1);
            (reference[j - 1], reference[j])
        } else {
            c.past += 1;
            mine.sync_from(&replay).unwrap();
            mine.step(&row.base).unwrap();
            (x, mine.eef_pos())
        };
        assert_eq!(row.reference, next, "step {i}: the waypoint compared with");
        let base = [row.base[0], row.base[1], row.base[2]];
        let d = dist(x, next);
        let xyz = if rule.keep_speed && d > TAU_DEMO {
            let s = norm(base);
            std::array::from_fn(|k| s * (next[k] - x[k]) / d)
        } else {
            teacher_xyz(base, x, cur, next, TAU_DEMO, EPS)
        };
        let mut want = row.base;
        want[..3].copy_from_slice(&xyz);
        let want = clip(want);
        assert_eq!(row.label, want, "step {i}: the teacher's action");
        if drive.is_none() {
            assert_eq!(row.exec, row.label, "step {i}: what ran is the teacher's");
        }
        c.label_differs += usize::from(row.exec != row.label);
        assert_eq!(
            row.label[3..],
            row.base[3..],
            "step {i}: rotation and gripper"
        );
        if d <= TAU_DEMO {
            c.inside += 1;
            assert_eq!(row.label[..3], row.base[..3], "step {i}: inside the tube");
        } else {
            c.outside += 1;
            if xyz.iter().any(|v| v.abs() > 1.0) {
                c.clipped += 1;
            }
        }
        replay.step(&row.exec).unwrap();
        c.executed.0.push(row.exec);
    }
    c.success = t.outcome.is_success();
    eprintln!("{rule}: {} steps, {c:?}", rows.len());
    c
}
