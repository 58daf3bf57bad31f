//! Policy inference time per chunk for each built-in backbone, next to the env's step time
//! measured in the same episodes (the backbone should cost well under the 8 control steps it
//! drives). Run: `cargo bench -p faultgrid-worker --bench backbone`.
//!
//! `bc` uses the default checkpoint (`$FAULTGRID_BC`, else `~/.cache/faultgrid/bc/default`);
//! without one it is skipped with the command that makes one.

use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_policy::ChunkConfig;
use faultgrid_policy::episode::{EpisodeSpec, run_episode};
use faultgrid_policy::registry::{self, BUILTIN};

const TASKS: [&str; 3] = ["libero_spatial/0", "libero_object/0", "libero_goal/1"];
const INITS: usize = 5;

fn main() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "{:<10} {:<18} {:>8} {:>14} {:>14} {:>16} {:>10}",
        "backbone", "task", "chunks", "policy/chunk", "env/step", "env/8 steps", "ratio"
    );
    for name in BUILTIN {
        let backbone = match registry::backbone(&name.parse().unwrap(), &Default::default()) {
            Ok(b) => b,
            Err(e) => {
                println!("{name:<10} skipped: {e}");
                continue;
            }
        };
        for task in TASKS {
            let Ok(data) = pack.load_task(task.parse().unwrap()) else {
                println!("{name:<10} {task:<18} (not in pack; skipped)");
                continue;
            };
            let mut env = LiberoEnv::new(data).unwrap();
            let (mut policy, mut envt, mut chunks, mut steps) = (0.0, 0.0, 0u32, 0u32);
            let mut skipped = None;
            for init in 0..INITS {
                let r = run_episode(
                    &mut env,
                    backbone.as_ref(),
                    &EpisodeSpec {
                        init,
                        fault: "none".parse().unwrap(),
                        chunk: ChunkConfig::STUDY,
                        record_trajectory: false,
                        stop_stalled: None,
                    },
                );
                if r.outcome.is_infra_error() {
                    skipped = r.error.map(|e| e.reason);
                    break;
                }
                policy += r.policy_s;
                envt += r.env_s;
                chunks += r.replans;
                steps += r.steps + r.wait_steps;
            }
            if let Some(why) = skipped {
                println!("{name:<10} {task:<18} skipped: {why}");
                continue;
            }
            let per_chunk = 1e3 * policy / f64::from(chunks);
            let per_step = 1e3 * envt / f64::from(steps);
            println!(
                "{name:<10} {task:<18} {chunks:>8} {per_chunk:>11.3} ms {per_step:>11.3} ms {:>13.3} ms {:>9.2}%",
                8.0 * per_step,
                100.0 * per_chunk / (8.0 * per_step)
            );
        }
    }
}
