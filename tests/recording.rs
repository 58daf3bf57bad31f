//! Recorded episodes seen as a user sees them (issue 18): `faultgrid serve` on a real port with a
//! real SQLite file, one `faultgrid worker` process running the scripted backbone on the real
//! scene pack, a sweep that records, the media read back over HTTP (byte ranges, the gzip-encoded
//! trace), and headless Chromium playing the video on the dashboard's episode page (a decoded
//! frame, not just a loaded file) beside the trace's charts.
//!
//! The episode page's screenshot is kept under `$CARGO_TARGET_TMPDIR/recording/`.

#[path = "dashboard/cdp.rs"]
mod cdp;
mod support;

use std::time::Duration;

use cdp::Browser;
use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::EpisodeOutcome;
use faultgrid_schemas::api::EpisodeQuery;
use faultgrid_schemas::record::MediaKind;
use faultgrid_schemas::sweep::SweepSpec;
use serde_json::{Value, json};
use support::{free_port, serve, wait_for, worker};

/// The first episode of each cell recorded: a healthy and a locked shoulder, a frame every 10
/// control steps.
const SPEC: &str = r#"
name = "record-http"
suites = ["libero_spatial"]
tasks = [0]
episodes = 2
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
record = "sample:1"
record_stride = 10
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_episode_plays_in_chromium_beside_its_trace() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap();
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let _orch = serve(
        &dir.path().join("rec.db"),
        http,
        &zenoh,
        &pack.manifest().pack_hash,
    );
    let client = Client::new(&api, None);
    let launched = client
        .launch(&SweepSpec::from_toml_str(SPEC).unwrap())
        .await
        .unwrap();
    let _worker = worker(&zenoh, "w1");
    wait_for(
        &client,
        launched.id,
        launched.episodes,
        Duration::from_secs(300),
    )
    .await;

    // Episode 0 of each cell is recorded, episode 1 is not.
    let page = client
        .episodes(launched.id, &EpisodeQuery::default())
        .await
        .unwrap();
    assert_eq!(page.episodes.len(), 4);
    for e in &page.episodes {
        assert_eq!(
            e.media.is_empty(),
            e.episode != 0,
            "sample:1 records episode 0: {e:?}"
        );
    }
    let locked = page
        .episodes
        .iter()
        .find(|e| e.episode == 0 && e.fault == "lock:j1")
        .expect("the locked cell's episode 0");
    assert_eq!(locked.outcome, EpisodeOutcome::TaskFailure);
    let video = locked
        .media
        .iter()
        .find(|m| m.kind == MediaKind::Video)
        .unwrap();
    let trace = locked
        .media
        .iter()
        .find(|m| m.kind == MediaKind::Trace)
        .unwrap();

    // Over HTTP: the whole video, a byte range of it, the trace as gzip-encoded JSON.
    let http = reqwest::Client::new();
    let whole = http
        .get(format!("{api}/api/media/{}", video.sha256))
        .send()
        .await
        .unwrap();
    assert_eq!(whole.status(), 200);
    assert_eq!(whole.headers()["content-type"], "video/mp4");
    assert_eq!(whole.headers()["accept-ranges"], "bytes");
    let whole = whole.bytes().await.unwrap();
    assert_eq!(whole.len() as u64, video.bytes);
    let part = http
        .get(format!("{api}/api/media/{}", video.sha256))
        .header("range", "bytes=100-199")
        .send()
        .await
        .unwrap();
    assert_eq!(part.status(), 206);
    assert_eq!(
        part.headers()["content-range"],
        format!("bytes 100-199/{}", video.bytes).as_str()
    );
    assert_eq!(part.bytes().await.unwrap(), whole.slice(100..200));
    let gz = http
        .get(format!("{api}/api/media/{}", trace.sha256))
        .send()
        .await
        .unwrap();
    assert_eq!(gz.headers()["content-encoding"], "gzip");
    let steps = faultgrid_policy::record::trace_from_bytes(&gz.bytes().await.unwrap())
        .unwrap()
        .len();
    assert_eq!(steps, locked.steps as usize);
    // An episode that was not recorded says so, and how one is.
    let missing = http
        .get(format!(
            "{api}/api/cells/{}/episodes/1/media",
            locked.cell_id
        ))
        .send()
        .await
        .unwrap();
    assert_eq!(missing.status(), 404);
    let body: Value = missing.json().await.unwrap();
    assert_eq!(body["error"]["code"], json!("not_recorded"));
    // ... and names the command that renders it here by replay: run it.
    let message = body["error"]["message"].as_str().unwrap();
    let command = message
        .split('`')
        .find(|part| part.starts_with("faultgrid env run"))
        .unwrap_or_else(|| panic!("no command in {message}"));
    let out = dir.path().join("ep1");
    std::fs::create_dir_all(&out).unwrap();
    let args: Vec<&str> = command.split_whitespace().skip(1).collect();
    let ran = std::process::Command::new(support::FAULTGRID)
        .args(&args)
        .current_dir(&out)
        .output()
        .unwrap();
    assert!(
        ran.status.success(),
        "{command}: {}",
        String::from_utf8_lossy(&ran.stderr)
    );
    let trace1: faultgrid_schemas::record::StepTrace =
        serde_json::from_slice(&std::fs::read(out.join("ep.json")).unwrap()).unwrap();
    let stored1 = page
        .episodes
        .iter()
        .find(|e| e.episode == 1 && e.cell_id == locked.cell_id)
        .unwrap();
    assert_eq!(trace1.len(), stored1.steps as usize);
    assert_eq!(trace1.outcome, stored1.outcome);
    assert!(std::fs::metadata(out.join("ep.mp4")).unwrap().len() > 1000);
    // The same command for the recorded episode, at the sweep's stride: the sweep's video, byte
    // for byte (same cell, same episode index, same frames).
    let again = std::process::Command::new(support::FAULTGRID)
        .args([
            "env",
            "run",
            "--task",
            "libero_spatial/0",
            "--init",
            "0",
            "--fault",
            "lock:j1",
        ])
        .args([
            "--backbone",
            "scripted",
            "--record-stride",
            "10",
            "--video",
            "ep0.mp4",
        ])
        .current_dir(&out)
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let local = std::fs::read(out.join("ep0.mp4")).unwrap();
    assert_eq!(
        faultgrid_schemas::record::MediaAddress::of(&local),
        video.sha256
    );

    // The export a pandas user reads: one row per episode, the axes, the outcome, the recording.
    let parquet = dir.path().join("episodes.parquet");
    let exported = results_export(&api, launched.id, &["--format", "parquet"], &parquet);
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    let read = python_json(
        ".venv-export",
        "import sys, json, pandas as pd\n\
             df = pd.read_parquet(sys.argv[1]).sort_values(['fault', 'episode'])\n\
             cols = ['fault', 'fault_kind', 'joint', 'episode', 'outcome', 'success', 'steps',\n\
                     'video_sha256', 'metrics.max_steps']\n\
             print(json.dumps({'columns': list(df.columns), 'rows': json.loads(df[cols].to_json(orient='records'))}))",
        &[parquet.as_os_str()],
        &[],
    );
    let mut want: Vec<Value> = page
        .episodes
        .iter()
        .map(|e| {
            json!({
                "fault": e.fault,
                "fault_kind": if e.fault == "none" { "none" } else { "lock" },
                // pandas reads a nullable integer column as float64.
                "joint": if e.fault == "none" { Value::Null } else { json!(1.0) },
                "episode": e.episode,
                "outcome": e.outcome.name(),
                "success": e.outcome.is_success(),
                "steps": e.steps,
                "video_sha256": e.media.iter().find(|m| m.kind == MediaKind::Video).map(|m| m.sha256.clone()),
                "metrics.max_steps": e.metrics.max_steps.map(f64::from),
            })
        })
        .collect();
    want.sort_by_key(|r| {
        (
            r["fault"].as_str().unwrap().to_owned(),
            r["episode"].as_u64(),
        )
    });
    assert_eq!(read["rows"], json!(want), "{read}");
    for c in [
        "suite",
        "task",
        "level",
        "release_at",
        "cell_id",
        "scene_pack",
        "trace_sha256",
        "metrics",
    ] {
        assert!(
            read["columns"].as_array().unwrap().contains(&json!(c)),
            "{c} missing: {read}"
        );
    }

    // The LeRobot export: the recorded episodes, loaded by LeRobot's own dataset class.
    lerobot_export_loads_in_lerobot(
        &client,
        &api,
        launched.id,
        &page.episodes,
        &pack,
        dir.path(),
    )
    .await;

    // The dashboard: the episodes table links the recording; its page plays it.
    let mut browser = Browser::start(&dir.path().join("chromium"), 1400, 1100);
    let sweep_page = format!(
        "{api}/dashboard/sweeps/{}?poll=300#cell=cell={}",
        launched.id, locked.cell_id
    );
    browser.open(&sweep_page);
    let links = browser.json(
        "[...document.querySelectorAll('#episodes tbody tr')].map(tr => ({
            episode: tr.dataset.episode, watch: tr.querySelector('a.watch')?.getAttribute('href') ?? null }))",
    );
    let want = format!("/dashboard/episodes/{}/0", locked.cell_id);
    assert_eq!(
        links,
        json!([{ "episode": "0", "watch": want }, { "episode": "1", "watch": null }]),
        "only the recorded episode links a recording"
    );
    browser.open(&format!("{api}{want}?poll=300"));
    let meta = browser.json(
        "({ steps: Number(document.querySelector('#episode-meta').dataset.steps),
            outcome: document.querySelector('#episode-meta').dataset.outcome,
            frames: Number(document.querySelector('#episode-video').dataset.frames) })",
    );
    assert_eq!(
        meta,
        json!({ "steps": locked.steps, "outcome": "task_failure", "frames": video.frames })
    );
    // A decoded frame: the element knows the video's size and hands a frame to the compositor.
    let played = browser.eval(
        "(async () => {
            const v = document.querySelector('#episode-video');
            const within = (p, ms) => Promise.race([p, new Promise((ok) => setTimeout(() => ok('timeout'), ms))]);
            const loaded = v.readyState >= 2 ? 'ready' : await within(new Promise((ok) => {
                v.addEventListener('loadeddata', () => ok('loadeddata'), { once: true });
                v.addEventListener('error', () => ok('error'), { once: true });
            }), 10000);
            const frame = await within(new Promise((ok) => {
                v.requestVideoFrameCallback((_, m) => ok(m.presentedFrames));
                v.play().catch((e) => ok('play: ' + e.message));
            }), 10000);
            await new Promise((ok) => setTimeout(ok, 600));
            return JSON.stringify({ loaded, frame, width: v.videoWidth, height: v.videoHeight,
                     decoded: v.getVideoPlaybackQuality().totalVideoFrames, duration: v.duration,
                     ready: v.readyState, network: v.networkState, error: v.error && v.error.code,
                     time: v.currentTime });
        })()",
    );
    let played: Value = serde_json::from_str(played.as_str().unwrap()).unwrap();
    assert_eq!(played["width"], json!(512), "{played}");
    assert_eq!(played["height"], json!(288), "{played}");
    assert!(
        played["frame"].as_f64().is_some_and(|f| f >= 1.0),
        "{played}"
    );
    assert!(played["decoded"].as_f64().unwrap() >= 1.0, "{played}");
    // Frames every 10 steps at 20 Hz, the last held a second.
    let expected = (locked.steps as f64) / 20.0 + 1.0;
    let duration = played["duration"].as_f64().unwrap();
    assert!(
        (duration - expected).abs() < 0.06,
        "{duration} s, expected {expected}"
    );

    // The charts: one point per step, the locked joint flat, its commanded motion not.
    let charts = browser.json(
        "[...document.querySelectorAll('#trace polyline')].map(p => ({
            chart: p.closest('figure').id, series: p.dataset.series, points: Number(p.dataset.points) }))",
    );
    let n = locked.steps;
    for (chart, series) in [
        ("chart-q", "realised"),
        ("chart-q", "commanded"),
        ("chart-qd", "realised"),
        ("chart-torque", "constraint"),
        ("chart-path", "this episode"),
        ("chart-residual", "residual"),
    ] {
        assert!(
            charts
                .as_array()
                .unwrap()
                .contains(&json!({ "chart": chart, "series": series, "points": n })),
            "{chart}/{series} with {n} points missing from {charts}"
        );
    }
    assert!(
        charts
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["series"] == json!("fault-free twin")),
        "the twin's path is drawn: {charts}"
    );
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("recording");
    std::fs::create_dir_all(&out).unwrap();
    browser.screenshot(&out.join("episode.png"));
}

/// `results export --format lerobot` at stride 10 (2 fps), loaded with
/// `lerobot.datasets.lerobot_dataset.LeRobotDataset` from the cached `.venv-lerobot`: one dataset
/// episode per recorded one, its frames every 10th control step with the trace's actions bit for
/// bit, the task text, the fault and the outcome, and the first decoded camera frame equal (up
/// to H.264's loss) to the scene rendered here from the episode's init state.
async fn lerobot_export_loads_in_lerobot(
    client: &Client,
    api: &str,
    sweep: i64,
    episodes: &[faultgrid_schemas::api::EpisodeRecord],
    pack: &ScenePack,
    dir: &std::path::Path,
) {
    const STRIDE: usize = 10;
    let out = dir.join("lerobot");
    let export = |stride: &str| {
        results_export(
            api,
            sweep,
            &["--format", "lerobot", "--stride", stride],
            &out,
        )
    };
    // A stride that does not divide the control rate is refused before anything is written.
    let bad = export("3");
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("divides"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(!out.exists());
    let exported = export(&STRIDE.to_string());
    assert!(
        exported.status.success(),
        "{}",
        String::from_utf8_lossy(&exported.stderr)
    );
    // Exporting into it again is refused: an export never overwrites.
    let again = export(&STRIDE.to_string());
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));

    let frames_dir = dir.join("lerobot-frames");
    std::fs::create_dir_all(&frames_dir).unwrap();
    let hf_home = dir.join("hf-home");
    let read = python_json(
        ".venv-lerobot",
        "import sys, json\n\
             import numpy as np\n\
             from lerobot.datasets.lerobot_dataset import LeRobotDataset\n\
             ds = LeRobotDataset('local/record-http', root=sys.argv[1], video_backend='pyav')\n\
             eps = ds.meta.episodes\n\
             out = {'fps': ds.fps, 'len': len(ds), 'episodes': [], 'frames': []}\n\
             for e in range(ds.meta.total_episodes):\n\
             \x20   out['episodes'].append({k: eps[e][k] for k in ['length', 'tasks', 'faultgrid/fault', 'faultgrid/outcome', 'faultgrid/episode', 'faultgrid/cell_id']})\n\
             for i in range(len(ds)):\n\
             \x20   f = ds[i]\n\
             \x20   img = f['observation.images.image']\n\
             \x20   out['frames'].append({'episode': int(f['episode_index']), 'frame': int(f['frame_index']), 'action': f['action'].tolist(), 'task': f['task'], 'image': list(img.shape), 'fault_active': bool(f['observation.fault_active'])})\n\
             \x20   if int(f['frame_index']) == 0:\n\
             \x20       for key, name in [('observation.images.image', 'agentview'), ('observation.images.image2', 'wrist')]:\n\
             \x20           hwc = (f[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)\n\
             \x20           open(f'{sys.argv[2]}/{int(f[\"episode_index\"])}-{name}.rgb', 'wb').write(hwc.tobytes())\n\
             print(json.dumps(out))",
        &[out.as_os_str(), frames_dir.as_os_str()],
        &[
            ("HF_HUB_OFFLINE", "1".as_ref()),
            ("HF_DATASETS_OFFLINE", "1".as_ref()),
            ("HF_HOME", hf_home.as_os_str()),
        ],
    );
    assert_eq!(read["fps"], json!(2));

    // The dataset's episodes are the recorded ones, ordered by cell then episode.
    let mut recorded: Vec<&faultgrid_schemas::api::EpisodeRecord> =
        episodes.iter().filter(|e| !e.media.is_empty()).collect();
    recorded.sort_by(|a, b| (&a.cell_id.0, a.episode).cmp(&(&b.cell_id.0, b.episode)));
    let got = read["episodes"].as_array().unwrap();
    assert_eq!(got.len(), recorded.len(), "{read}");
    let frames = read["frames"].as_array().unwrap();
    let mut total = 0;
    for (ep, (meta, row)) in got.iter().zip(&recorded).enumerate() {
        let trace_ref = row
            .media
            .iter()
            .find(|m| m.kind == MediaKind::Trace)
            .unwrap();
        let trace = faultgrid_policy::record::trace_from_bytes(
            &client.media(&trace_ref.sha256).await.unwrap(),
        )
        .unwrap();
        let task = pack.load_task(trace.task).unwrap();
        let n = trace.len().div_ceil(STRIDE);
        assert_eq!(meta["length"], json!(n), "{meta}");
        assert_eq!(meta["tasks"], json!([task.meta.language]));
        assert_eq!(meta["faultgrid/fault"], json!(row.fault));
        assert_eq!(meta["faultgrid/outcome"], json!(row.outcome.name()));
        assert_eq!(meta["faultgrid/episode"], json!(row.episode));
        assert_eq!(meta["faultgrid/cell_id"], json!(row.cell_id.0));
        let mine: Vec<&Value> = frames
            .iter()
            .filter(|f| f["episode"] == json!(ep))
            .collect();
        assert_eq!(mine.len(), n);
        for (k, f) in mine.iter().enumerate() {
            assert_eq!(f["frame"], json!(k));
            assert_eq!(f["task"], json!(task.meta.language));
            assert_eq!(f["image"], json!([3, 256, 256]));
            assert_eq!(f["fault_active"], json!(trace.fault_active[k * STRIDE]));
            // The trace's action at that step, as the f32 it stored.
            let action: Vec<f32> = f["action"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(
                action,
                trace.action[k * STRIDE].to_vec(),
                "frame {k} of episode {ep}"
            );
        }
        total += n;

        // The first frame as LeRobot decodes it against the init state rendered here.
        let mut env = faultgrid_env::LiberoEnv::new(task).unwrap();
        env.reset(trace.init as usize, trace.fault).unwrap();
        for _ in 0..trace.wait_steps {
            env.step(&faultgrid_policy::episode::WAIT_ACTION).unwrap();
        }
        let images = env.camera_images().unwrap();
        let mean_abs = |a: &[u8], b: &[u8]| {
            assert_eq!(a.len(), b.len());
            a.iter()
                .zip(b)
                .map(|(x, y)| f64::from(x.abs_diff(*y)))
                .sum::<f64>()
                / a.len() as f64
        };
        let agentview = std::fs::read(frames_dir.join(format!("{ep}-agentview.rgb"))).unwrap();
        let wrist = std::fs::read(frames_dir.join(format!("{ep}-wrist.rgb"))).unwrap();
        let same = mean_abs(&agentview, &images.agentview.rgb);
        let crossed = mean_abs(&agentview, &images.wrist.rgb);
        assert!(same < 3.0, "agentview differs by {same:.2} per channel");
        assert!(mean_abs(&wrist, &images.wrist.rgb) < 3.0);
        assert!(
            crossed > 5.0 * same.max(1.0),
            "the comparison tells cameras apart ({crossed:.2} vs {same:.2})"
        );
    }
    assert_eq!(read["len"], json!(total));
}

/// Runs `script` (`python -c`) in the cached venv `venv` (what `make test` makes) with `args` and
/// `envs`, and parses what it prints as JSON.
fn python_json(
    venv: &str,
    script: &str,
    args: &[&std::ffi::OsStr],
    envs: &[(&str, &std::ffi::OsStr)],
) -> Value {
    let python =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("{venv}/bin/python"));
    assert!(
        python.exists(),
        "{}: run `make test` (tools/setup.sh test) to make it",
        python.display()
    );
    let read = std::process::Command::new(&python)
        .envs(envs.iter().copied())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    serde_json::from_slice(&read.stdout).unwrap()
}

/// `faultgrid results export SWEEP ARGS --out OUT` against the API at `api`.
fn results_export(
    api: &str,
    sweep: i64,
    args: &[&str],
    out: &std::path::Path,
) -> std::process::Output {
    std::process::Command::new(support::FAULTGRID)
        .args(["results", "export", &sweep.to_string()])
        .args(args)
        .args(["--api", api, "--out"])
        .arg(out)
        .output()
        .unwrap()
}
