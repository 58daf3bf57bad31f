//! Control-step cost of the native env, in one run on the same tasks and the same actions:
//! - the Rust env's `step` (OSC_POSE + gripper + 25 MuJoCo substeps),
//! - 25 × bare `mj_step` from the same states with the same (last) controls (the physics floor),
//! - LIBERO's own Python `env.step` (the venv from `make setup`).
//!
//! Prints medians and both ratios. Run: `cargo bench -p faultgrid-env --bench step`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};

const TASKS: [&str; 3] = ["libero_spatial/0", "libero_object/0", "libero_10/8"];
const REPEATS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn python() -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p = root.join(".venv/bin/python");
    p.exists().then_some(p)
}

fn main() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "{:<18} {:>12} {:>14} {:>14} {:>12} {:>14}",
        "task", "rust step", "25×mj_step", "LIBERO step", "LIBERO/rust", "rust/mj_step"
    );
    for name in TASKS {
        let task: TaskId = name.parse().unwrap();
        let Ok(data) = pack.load_task(task) else {
            println!("{name:<18} (not in pack; skipped)");
            continue;
        };
        let reference = pack.load_reference(task).unwrap();
        let r = &reference.rollouts[0];
        let mut env = LiberoEnv::new(data.clone()).unwrap();

        // Rust env step.
        let mut rust = Vec::new();
        let mut states = Vec::new();
        for _ in 0..REPEATS {
            env.reset(r.init, FaultSpec::NONE).unwrap();
            let mut times = Vec::new();
            for a in &r.actions {
                let (q, v) = (env.qpos().to_vec(), env.qvel().to_vec());
                let t0 = Instant::now();
                env.step(a).unwrap();
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                // The controls the env applied during this step, for the bare-physics baseline.
                states.push((q, v, env.sim().ctrl().to_vec()));
            }
            rust.push(median(times));
        }

        // 25 × bare mj_step from the same states, controls as the env left them.
        let mut sim = faultgrid_env::sim::Sim::load(&data.scene).unwrap();
        let mut bare = Vec::new();
        for chunk in states.chunks(r.actions.len()) {
            let mut times = Vec::new();
            for (q, v, u) in chunk {
                sim.qpos_mut().copy_from_slice(q);
                sim.qvel_mut().copy_from_slice(v);
                sim.ctrl_mut().copy_from_slice(u);
                let t0 = Instant::now();
                for _ in 0..25 {
                    sim.step();
                }
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            bare.push(median(times));
        }

        // LIBERO's Python env.step on the same actions.
        let libero = python().and_then(|py| {
            let actions = std::env::temp_dir()
                .join(format!("faultgrid-bench-{}.json", name.replace('/', "-")));
            std::fs::write(
                &actions,
                serde_json::json!({ "actions": r.actions }).to_string(),
            )
            .ok()?;
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("bench/libero_step.py");
            let out = Command::new(py)
                .arg(script)
                .args([
                    "--task",
                    name,
                    "--init",
                    &r.init.to_string(),
                    "--repeats",
                    "3",
                    "--actions",
                ])
                .arg(&actions)
                .output()
                .ok()?;
            let line = String::from_utf8_lossy(&out.stdout)
                .lines()
                .last()?
                .to_string();
            let v: serde_json::Value = serde_json::from_str(&line).ok()?;
            let ms: Vec<f64> = v["step_ms"]
                .as_array()?
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            Some(median(ms))
        });

        let (rust, bare) = (median(rust), median(bare));
        let fmt = |x: Option<f64>| x.map_or("n/a".to_string(), |v| format!("{v:.3} ms"));
        println!(
            "{name:<18} {:>12} {:>14} {:>14} {:>12} {:>14}",
            format!("{rust:.3} ms"),
            format!("{bare:.3} ms"),
            fmt(libero),
            libero.map_or("n/a".into(), |l| format!("{:.1}×", l / rust)),
            format!("{:.2}×", rust / bare),
        );
    }
    println!("goals: LIBERO/rust ≥ 3×, rust/mj_step ≤ 1.3×");
}
