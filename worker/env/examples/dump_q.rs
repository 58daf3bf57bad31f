use faultgrid_env::{LiberoEnv, ScenePack};
use faultgrid_schemas::{FaultSpec, TaskId};
fn main() {
    let task: TaskId = "libero_10/3".parse().unwrap();
    let pack = ScenePack::open_default(None).unwrap();
    let r = &pack.load_reference(task).unwrap().rollouts[0];
    let mut env = LiberoEnv::new(pack.load_task(task).unwrap()).unwrap();
    env.reset(r.init, FaultSpec::NONE).unwrap();
    for a in &r.actions[..27] {
        env.step(a).unwrap();
    }
    println!("{:?}", &env.qpos()[..9]);
}
