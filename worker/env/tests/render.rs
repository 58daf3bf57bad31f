//! Camera rendering on the real LIBERO scene through EGL (Mesa's llvmpipe here): sizes, the
//! evaluators' 180° rotation, and pixel agreement with the Python `mujoco` renderer in the venv
//! rendering the same camera of the same state.

use std::path::PathBuf;
use std::process::Command;

use faultgrid_env::env::{CAMERA_SIZE, CAMERAS};
use faultgrid_env::{Image, LiberoEnv, ScenePack};

const TASK: &str = "libero_spatial/0";

fn env() -> LiberoEnv {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let mut env = LiberoEnv::new(pack.load_task(TASK.parse().unwrap()).unwrap()).unwrap();
    env.reset(0, "none".parse().unwrap()).unwrap();
    env
}

/// Writes `img` as a PPM under `$FAULTGRID_DUMP_DIR` when set (to look at the frames by eye).
fn dump(name: &str, img: &Image) {
    if let Ok(dir) = std::env::var("FAULTGRID_DUMP_DIR") {
        let mut bytes = format!("P6\n{} {}\n255\n", img.width, img.height).into_bytes();
        bytes.extend_from_slice(&img.rgb);
        std::fs::write(PathBuf::from(dir).join(format!("{name}.ppm")), bytes).unwrap();
    }
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

fn brightness_rows(img: &Image, rows: std::ops::Range<usize>) -> f64 {
    let n = rows.len() * img.width * 3;
    rows.flat_map(|r| img.rgb[3 * r * img.width..3 * (r + 1) * img.width].iter())
        .map(|&v| v as f64)
        .sum::<f64>()
        / n as f64
}

#[test]
fn both_cameras_render_at_256_as_uint8_hwc() {
    let mut env = env();
    let images = env.camera_images().unwrap_or_else(|e| panic!("{e}"));
    for (name, img) in [("agentview", &images.agentview), ("wrist", &images.wrist)] {
        dump(name, img);
        assert_eq!(
            (img.width, img.height),
            (CAMERA_SIZE, CAMERA_SIZE),
            "{name}"
        );
        assert_eq!(img.rgb.len(), 256 * 256 * 3, "{name}");
        let distinct: std::collections::BTreeSet<_> = img.rgb.chunks(3).collect();
        assert!(
            distinct.len() > 500,
            "{name}: {} colours, a blank frame?",
            distinct.len()
        );
    }
    assert_ne!(images.agentview.rgb, images.wrist.rgb);
    // Rendering is a pure function of the state: a second frame is identical.
    let again = env.camera_images().unwrap();
    assert_eq!(again.agentview.rgb, images.agentview.rgb);
}

#[test]
fn the_rotated_frame_is_the_raw_frame_turned_180_degrees() {
    let mut env = env();
    let (r, sim) = env.renderer().unwrap();
    let (mut raw, mut rot) = (Image::new(0, 0), Image::new(0, 0));
    r.render_raw(sim, 0, &mut raw).unwrap();
    r.render_rotated(sim, 0, &mut rot).unwrap();
    let n = CAMERA_SIZE;
    for (y, x) in [(0, 0), (10, 200), (128, 3), (255, 255)] {
        assert_eq!(rot.pixel(y, x), raw.pixel(n - 1 - y, n - 1 - x));
    }
}

/// LIBERO's own camera observations as the evaluators read them: an `OffScreenRenderEnv` at
/// 256×256 (MUJOCO_GL=egl) put into the same state (the pack's fixture poses, init state 0),
/// `obs["agentview_image"][::-1, ::-1]`. This is the oracle for camera set-up, hidden collision
/// geoms, hidden robot sites and orientation at once.
#[test]
fn matches_liberos_own_camera_observations() {
    let pack = ScenePack::open_default(None).unwrap();
    let task = pack.load_task(TASK.parse().unwrap()).unwrap();
    let out = tempfile::tempdir().unwrap();
    let script = r#"
import sys, os, json, numpy as np
import libero
from libero.libero import benchmark, get_libero_path
from libero.libero.envs import OffScreenRenderEnv
import mujoco
scene, init, out = sys.argv[1:4]
meta = json.load(open(os.path.join(os.path.dirname(scene), "task.json")))
task = benchmark.get_benchmark_dict()[meta["suite"]]().get_task(meta["index"])
bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
env = OffScreenRenderEnv(bddl_file_name=bddl, camera_heights=256, camera_widths=256)
env.seed(0)
env.reset()
m = env.env.sim.model._model
pack = mujoco.MjModel.from_xml_path(scene)
m.body_pos[:] = pack.body_pos
m.body_quat[:] = pack.body_quat
obs = env.set_init_state(np.load(init)[0])
for key, cam in (("agentview_image", "agentview"), ("robot0_eye_in_hand_image", "robot0_eye_in_hand")):
    img = obs[key]
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    open(f"{out}/{cam}.rgb", "wb").write(np.ascontiguousarray(img[::-1, ::-1]).tobytes())
os._exit(0)  # skip robosuite's noisy EGL teardown
"#;
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    let output = Command::new(&venv)
        .env("MUJOCO_GL", "egl")
        .env("PYOPENGL_PLATFORM", "egl")
        .arg("-c")
        .arg(script)
        .arg(&task.scene)
        .arg(task.scene.parent().unwrap().join("init_states.npy"))
        .arg(out.path())
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", venv.display()));
    assert!(
        output.status.success(),
        "LIBERO reference render failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );

    let mut env = env();
    let images = env.camera_images().unwrap();
    for (cam, ours) in CAMERAS.iter().zip([&images.agentview, &images.wrist]) {
        let libero = std::fs::read(out.path().join(format!("{cam}.rgb"))).unwrap();
        let libero = Image {
            width: CAMERA_SIZE,
            height: CAMERA_SIZE,
            rgb: libero,
        };
        dump(&format!("libero_{cam}"), &libero);
        let diff = mean_abs_diff(&ours.rgb, &libero.rgb);
        assert!(
            diff < 1.0,
            "{cam}: mean |ours - LIBERO| = {diff} per channel"
        );
        // The comparison can tell orientations apart: LIBERO's frame upside down is far off.
        let mut flipped = Image::new(0, 0);
        faultgrid_env::render::rotate_180(&libero, &mut flipped);
        let wrong = mean_abs_diff(&ours.rgb, &flipped.rgb);
        assert!(wrong > 10.0 * diff.max(0.5), "{cam}: {wrong} vs {diff}");
    }
    // A known feature of the upright agentview: the table top (bright, near the camera) fills
    // the lower part of the frame, the dimmer far wall the upper part.
    let a = &images.agentview;
    let (top, bottom) = (brightness_rows(a, 0..40), brightness_rows(a, 200..256));
    assert!(
        bottom > top,
        "agentview looks upside down: top {top:.1}, bottom {bottom:.1}"
    );
}
