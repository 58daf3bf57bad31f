//! Recording real episodes (issue 18): the scripted expert on a real LIBERO scene under a real
//! lock, rendered by replay with EGL and encoded to H.264 in MP4.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::backbone::Backbone;
use faultgrid_policy::calibrator::NoCalibrator;
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::record::{RecordOptions, record_episode, trace_bytes, trace_from_bytes};
use faultgrid_policy::{ChunkConfig, registry};
use faultgrid_schemas::{BackboneSpec, EpisodeOutcome};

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

fn scripted() -> Box<dyn Backbone> {
    registry::backbone(&BackboneSpec::Scripted, &Default::default()).unwrap()
}

const OPTS: RecordOptions = RecordOptions {
    stride: 20,
    twin: true,
};

#[test]
fn a_locked_episode_replays_to_the_same_video_and_its_trace_shows_the_lock() {
    let backbone = scripted();
    let s = spec(0, "lock:j1");
    let mut a = env("libero_spatial/0");
    let run = run_episode(&mut a, backbone.as_ref(), &s);
    assert!(
        !matches!(run.outcome, EpisodeOutcome::InfraError { .. }),
        "{run:?}"
    );
    let rec = record_episode(&mut a, backbone.as_ref(), &NoCalibrator, &s, &run, OPTS).unwrap();

    // A second env, a second run of the same episode: the same frames, so the same bytes.
    let mut b = env("libero_spatial/0");
    let again = run_episode(&mut b, backbone.as_ref(), &s);
    let rec2 = record_episode(&mut b, backbone.as_ref(), &NoCalibrator, &s, &again, OPTS).unwrap();
    assert_eq!(rec.video, rec2.video, "same episode, same video");

    let n = run.steps as usize;
    let frames = n.div_ceil(20) + 1;
    assert_eq!(
        rec.frames as usize, frames,
        "the first frame, every 20th step and the last"
    );
    let mp4 = mp4::Mp4Reader::read_header(std::io::Cursor::new(&rec.video), rec.video.len() as u64)
        .unwrap();
    assert_eq!(mp4.tracks()[&1].sample_count() as usize, frames);
    assert_eq!(mp4.tracks()[&1].media_type().unwrap(), mp4::MediaType::H264);

    // The trace is the run, step by step; the lock holds j1 while the same commands move it on a
    // healthy robot.
    let tr = &rec.trace;
    assert_eq!(tr.len(), n);
    let t = run.trajectory.as_ref().unwrap();
    assert_eq!(tr.q[n - 1], t.joint_pos[n - 1].map(|x| x as f32));
    assert_eq!(tr.eef[n - 1], run.metrics.final_eef_pos.map(|x| x as f32));
    assert!(
        tr.fault_active.iter().all(|&a| a),
        "a whole-episode lock acts at every step"
    );
    let span = |rows: &[[f32; 7]], j: usize| {
        let (lo, hi) = rows.iter().fold((f32::MAX, f32::MIN), |(lo, hi), r| {
            (lo.min(r[j]), hi.max(r[j]))
        });
        hi - lo
    };
    assert!(
        span(&tr.q, 1) < 1e-3,
        "locked j1 moved {} rad",
        span(&tr.q, 1)
    );
    assert!(
        span(&tr.q_commanded, 1) > 0.02,
        "the commands should move a healthy j1: {} rad",
        span(&tr.q_commanded, 1)
    );
    assert!(
        tr.constraint_torque.iter().any(|r| r[1].abs() > 1.0),
        "the lock pushes back on j1"
    );
    assert!(
        tr.residual().iter().flatten().all(|&r| r == 0.0),
        "no calibrator, no residual"
    );

    // The twin is the fault-free episode on the same init state.
    let healthy = run_episode(
        &mut env("libero_spatial/0"),
        backbone.as_ref(),
        &spec(0, "none"),
    );
    assert_eq!(tr.twin_outcome.as_ref(), Some(&healthy.outcome));
    let twin = tr.twin_eef.as_ref().unwrap();
    assert_eq!(twin.len(), healthy.steps as usize);
    assert_eq!(
        twin.last().unwrap(),
        &healthy.metrics.final_eef_pos.map(|x| x as f32)
    );

    // Stored compactly and read back whole.
    let bytes = trace_bytes(tr);
    let json = serde_json::to_vec(tr).unwrap().len();
    assert!(
        bytes.len() * 2 < json,
        "gzip: {} of {json} bytes",
        bytes.len()
    );
    assert_eq!(&trace_from_bytes(&bytes).unwrap(), tr);
}

#[test]
fn a_replay_that_departs_from_the_run_is_refused_not_shown() {
    let backbone = scripted();
    let s = spec(1, "none");
    let mut e = env("libero_spatial/0");
    let mut run = run_episode(&mut e, backbone.as_ref(), &s);
    let t = run.trajectory.as_mut().unwrap();
    t.actions[5][0] = -t.actions[5][0] + 0.5;
    let err = record_episode(&mut e, backbone.as_ref(), &NoCalibrator, &s, &run, OPTS)
        .unwrap_err()
        .to_string();
    assert!(err.contains("departed from the run at step 6"), "{err}");
}
