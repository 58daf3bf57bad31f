//! What recording adds to an episode (issue 18), measured on real episodes in the same run: each
//! episode is run plain (the baseline), then run again keeping its trajectory and recorded at
//! several frame strides. Prints, per stride, the frames, where the recording's time goes
//! (replays, rendering both cameras on this machine's GL, encoding, the fault-free twin), the
//! recording's cost as a multiple of the plain episode, and the bytes stored.
//! Run: `cargo bench -p faultgrid-policy --bench record` (about two minutes on two cores).

use std::time::Instant;

use faultgrid_env::render::Renderer;
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::ChunkConfig;
use faultgrid_policy::calibrator::NoCalibrator;
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::record::{RecordOptions, record_episode, trace_bytes};
use faultgrid_policy::registry;
use faultgrid_schemas::BackboneSpec;

/// (task, init, fault): a success and a full-length failure.
const EPISODES: [(&str, usize, &str); 2] = [
    ("libero_spatial/0", 0, "none"),
    ("libero_spatial/0", 0, "lock:j1"),
];
const STRIDES: [u32; 3] = [1, 4, 10];

fn main() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let backbone = registry::backbone(&BackboneSpec::Scripted, &Default::default()).unwrap();
    println!(
        "GL renderer: {}",
        Renderer::vendor().unwrap_or_else(|e| format!("unavailable ({e})"))
    );
    println!(
        "{:<26} {:>5} {:>6} {:>7} {:>8} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8} {:>9} {:>8}",
        "episode",
        "steps",
        "stride",
        "frames",
        "plain s",
        "replay s",
        "render s",
        "encode s",
        "twin s",
        "ms/frame",
        "× plain",
        "video KB",
        "trace KB"
    );
    for (task, init, fault) in EPISODES {
        let mut env = LiberoEnv::new(pack.load_task(task.parse().unwrap()).unwrap()).unwrap();
        let mut spec = EpisodeSpec {
            init,
            fault: fault.parse().unwrap(),
            chunk: ChunkConfig::STUDY,
            record_trajectory: false,
            stop_stalled: None,
        };
        // Warm: the GL context and the scene's textures are made once per env.
        env.camera_images().unwrap();
        let t0 = Instant::now();
        let plain = run_episode(&mut env, backbone.as_ref(), &spec);
        let plain_s = t0.elapsed().as_secs_f64();
        spec.record_trajectory = true;
        for stride in STRIDES {
            let run = run_episode(&mut env, backbone.as_ref(), &spec);
            assert_eq!(run.steps, plain.steps, "the same episode");
            let t0 = Instant::now();
            let opts = RecordOptions { stride, twin: true };
            let rec = record_episode(
                &mut env,
                backbone.as_ref(),
                &NoCalibrator,
                &spec,
                &run,
                opts,
            )
            .unwrap();
            let total = t0.elapsed().as_secs_f64();
            let t = rec.timing;
            println!(
                "{:<26} {:>5} {:>6} {:>7} {:>8.2} {:>9.2} {:>9.2} {:>9.2} {:>8.2} {:>8.1} {:>8.2} {:>9.0} {:>8.0}",
                format!("{task} #{init} {fault}"),
                run.steps,
                stride,
                rec.frames,
                plain_s,
                t.replay_s,
                t.render_s,
                t.encode_s,
                t.twin_s,
                1e3 * (t.render_s + t.encode_s) / f64::from(rec.frames),
                total / plain_s,
                rec.video.len() as f64 / 1024.0,
                trace_bytes(&rec.trace).len() as f64 / 1024.0,
            );
        }
    }
}
