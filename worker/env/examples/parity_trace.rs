//! Print the per-step qpos deviation from LIBERO's recorded rollouts (debugging aid).
//! Usage: cargo run -p faultgrid-env --example parity_trace -- libero_goal/0
use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};

fn main() {
    let task: TaskId = std::env::args().nth(1).expect("task").parse().unwrap();
    let pack = ScenePack::open_default(None).unwrap();
    let reference = pack.load_reference(task).unwrap();
    let mut env = LiberoEnv::new(pack.load_task(task).unwrap()).unwrap();
    for r in &reference.rollouts {
        env.reset(r.init, FaultSpec::NONE).unwrap();
        let mut line = String::new();
        for (t, a) in r.actions.iter().enumerate() {
            env.step(a).unwrap();
            let (i, err) = env
                .qpos()
                .iter()
                .zip(&r.qpos[t])
                .map(|(x, y)| (x - y).abs())
                .enumerate()
                .fold((0, 0.0), |b, (i, e)| if e > b.1 { (i, e) } else { b });
            line += &format!("{t}:{err:.0e}@{i} ");
        }
        println!("init {}: {line}", r.init);
        // Same rollout from a state perturbed by 1e-12: how chaotic is this rollout by itself?
        let mut nominal = Vec::new();
        env.reset(r.init, FaultSpec::NONE).unwrap();
        for a in &r.actions {
            env.step(a).unwrap();
            nominal.push(env.qpos().to_vec());
        }
        env.reset(r.init, FaultSpec::NONE).unwrap();
        let mut q = env.qpos().to_vec();
        q[0] += 1e-12;
        let v = env.qvel().to_vec();
        env.set_state(&q, &v).unwrap();
        let mut line = String::new();
        for (t, a) in r.actions.iter().enumerate() {
            env.step(a).unwrap();
            let err = env
                .qpos()
                .iter()
                .zip(&nominal[t])
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            line += &format!("{t}:{err:.0e} ");
        }
        println!("  self-perturbed 1e-12: {line}");
    }
}
