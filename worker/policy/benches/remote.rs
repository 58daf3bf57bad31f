//! Camera rendering rate and the per-query overhead of the remote clients on loopback.
//!
//! 1. Frames/s for `agentview` + `robot0_eye_in_hand` at 256×256 (the scene's own quality
//!    settings, as LIBERO renders them), on whatever EGL serves here (llvmpipe without a GPU).
//! 2. openpi and OFT clients against the Python test servers (tests/servers/) with a trivial
//!    policy: overhead = client round trip − the server's reported inference time, per query;
//!    and preprocessing (resize) time per query, next to the render time (the baseline).
//!
//! Run: `cargo bench -p faultgrid-worker --bench remote` (needs `make setup`).

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::remote::oft::{OftClient, OftObservation};
use faultgrid_policy::remote::openpi::{OpenpiClient, OpenpiObservation};
use faultgrid_policy::remote::{RemoteConfig, RemoteKind, preprocess};

const FRAMES: usize = 40;
const QUERIES: usize = 100;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn start(script: &str) -> (std::process::Child, u16, tempfile::TempDir) {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dump = tempfile::tempdir().unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let child = Command::new(root.join("../../.venv/bin/python"))
        .arg(root.join("tests/servers").join(script))
        .arg(port.to_string())
        .arg(dump.path())
        .arg("ok")
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{script} did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    (child, port, dump)
}

fn main() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let mut env =
        LiberoEnv::new(pack.load_task("libero_spatial/0".parse().unwrap()).unwrap()).unwrap();
    env.reset(0, "none".parse().unwrap()).unwrap();
    let t0 = Instant::now();
    let images = env.camera_images().unwrap();
    let init_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut per_pair = Vec::new();
    for _ in 0..FRAMES {
        env.step(&[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
        let t = Instant::now();
        std::hint::black_box(env.camera_images().unwrap());
        per_pair.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let pair = median(per_pair);
    println!(
        "render (EGL vendor: {}): first call {init_ms:.0} ms (context + upload); both cameras 256x256: {pair:.1} ms/pair = {:.1} frames/s",
        faultgrid_env::render::Renderer::vendor().unwrap_or_default(),
        2000.0 / pair
    );
    let t = Instant::now();
    for _ in 0..10 {
        std::hint::black_box(preprocess::openpi_resize_with_pad(&images.agentview, 224));
        std::hint::black_box(preprocess::openpi_resize_with_pad(&images.wrist, 224));
    }
    let pi_pre = t.elapsed().as_secs_f64() * 1e3 / 10.0;
    let t = Instant::now();
    for _ in 0..10 {
        std::hint::black_box(preprocess::oft_resize(&images.agentview, 224));
        std::hint::black_box(preprocess::oft_resize(&images.wrist, 224));
    }
    let oft_pre = t.elapsed().as_secs_f64() * 1e3 / 10.0;
    let state = env.observation().policy_state();
    let prompt = env.task().meta.language.clone();

    let (mut child, port, _dump) = start("openpi_test_server.py");
    let cfg = RemoteConfig::new(RemoteKind::Openpi, format!("ws://127.0.0.1:{port}"));
    let mut client = OpenpiClient::connect(&cfg).unwrap();
    let obs = OpenpiObservation {
        image: preprocess::openpi_resize_with_pad(&images.agentview, 224),
        wrist_image: preprocess::openpi_resize_with_pad(&images.wrist, 224),
        state,
        prompt: prompt.clone(),
    };
    let (mut rt, mut over) = (Vec::new(), Vec::new());
    for _ in 0..QUERIES {
        let r = client.infer(&obs).unwrap();
        rt.push(r.round_trip_ms);
        over.push(r.round_trip_ms - r.infer_ms.unwrap_or(0.0));
    }
    let _ = child.kill();
    println!(
        "openpi  loopback: round trip {:.2} ms, overhead beyond server inference {:.2} ms/query; resize 2 images {pi_pre:.2} ms; render pair {pair:.1} ms (baseline): overhead/render = {:.2}",
        median(rt.clone()),
        median(over.clone()),
        median(over) / pair
    );

    let (mut child, port, _dump) = start("oft_test_server.py");
    let cfg = RemoteConfig::new(RemoteKind::OpenvlaOft, format!("http://127.0.0.1:{port}"));
    let client = OftClient::new(cfg);
    let obs = OftObservation {
        full_image: preprocess::oft_resize(&images.agentview, 224),
        wrist_image: preprocess::oft_resize(&images.wrist, 224),
        state,
        instruction: prompt,
    };
    let (mut rt, mut over) = (Vec::new(), Vec::new());
    for _ in 0..QUERIES {
        let r = client.act(&obs).unwrap();
        rt.push(r.round_trip_ms);
        over.push(r.round_trip_ms - r.infer_ms.unwrap_or(0.0));
    }
    let _ = child.kill();
    println!(
        "oft     loopback: round trip {:.2} ms, overhead beyond server inference {:.2} ms/query; JPEG+lanczos 2 images {oft_pre:.2} ms; render pair {pair:.1} ms (baseline): overhead/render = {:.2}",
        median(rt),
        median(over.clone()),
        median(over) / pair
    );
}
