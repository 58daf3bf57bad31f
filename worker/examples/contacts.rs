//! Debugging aid: run the scripted expert on one episode and print, at chosen control steps,
//! the contacts of the gripper with the scene.
//!
//! `cargo run --release -p faultgrid-worker --example contacts -- libero_spatial/4 0 40 48`

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_worker::ChunkConfig;
use faultgrid_worker::backbone::by_name;
use faultgrid_worker::episode::{EpisodeSpec, WAIT_ACTION, run_episode};
use mujoco_rs::mujoco_c::mjtObj;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = args[0].parse().expect("task");
    let init: usize = args[1].parse().expect("init");
    let at: Vec<u32> = args[2..].iter().map(|s| s.parse().expect("step")).collect();
    let pack = ScenePack::open_default(None).expect("pack");
    let mut env = LiberoEnv::new(pack.load_task(task).expect("task")).expect("env");
    let backbone = by_name("scripted", &Default::default()).expect("backbone");
    let spec = EpisodeSpec {
        init,
        fault: "none".parse().expect("fault"),
        chunk: ChunkConfig::STUDY,
        record_trajectory: true,
    };
    let r = run_episode(&mut env, backbone.as_ref(), &spec);
    let actions = r.trajectory.expect("recorded").actions;
    env.reset(init, spec.fault).expect("reset");
    for _ in 0..env.task().meta.wait_steps {
        env.step(&WAIT_ACTION).expect("step");
    }
    let name = |env: &LiberoEnv, kind: mjtObj, id: i32| {
        let m = env.sim().m();
        // SAFETY: ids come from the contact list of this model.
        let p = unsafe { mujoco_rs::mujoco_c::mj_id2name(m, kind as i32, id) };
        if p.is_null() {
            format!("#{id}")
        } else {
            // SAFETY: MuJoCo returns a NUL-terminated name.
            unsafe { std::ffi::CStr::from_ptr(p) }
                .to_string_lossy()
                .into_owned()
        }
    };
    for (t, a) in actions.iter().enumerate() {
        env.step(a).expect("step");
        if at.contains(&(t as u32 + 1)) {
            println!("step {} eef {:?} action {:?}", t + 1, env.eef_pos(), a);
            for c in env.sim().contacts() {
                let (g1, g2) = (
                    name(&env, mjtObj::mjOBJ_GEOM, c.geom1),
                    name(&env, mjtObj::mjOBJ_GEOM, c.geom2),
                );
                if g1.contains("gripper")
                    || g2.contains("gripper")
                    || g1.contains("robot")
                    || g2.contains("robot")
                {
                    println!("  {g1} <-> {g2} dist {:.4} pos {:?}", c.dist, c.pos);
                }
            }
        }
    }
}
