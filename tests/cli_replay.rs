//! The `faultgrid env replay` command, run as a user runs it, against LIBERO's own rollout.

use std::process::Command;

use faultgrid_env::ScenePack;

fn faultgrid() -> Command {
    Command::new(env!("CARGO_BIN_EXE_faultgrid"))
}

#[test]
fn replay_reproduces_libero_and_lock_changes_the_trajectory() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let task = "libero_spatial/0".parse().unwrap();
    let r = pack.load_reference(task).unwrap().rollouts.remove(0);
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("actions.json");
    std::fs::write(
        &actions,
        serde_json::json!({ "actions": r.actions }).to_string(),
    )
    .unwrap();

    let run = |fault: &str, out: &str| {
        let out = dir.path().join(out);
        let status = faultgrid()
            .args([
                "env",
                "replay",
                "--task",
                "libero_spatial/0",
                "--init",
                &r.init.to_string(),
            ])
            .args(["--fault", fault, "--actions"])
            .arg(&actions)
            .arg("--out")
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(out).unwrap()).unwrap()
    };
    let healthy = run("none", "none.json");
    let qpos = healthy["qpos"].as_array().unwrap();
    assert_eq!(qpos.len(), r.actions.len());
    for (t, q) in qpos.iter().enumerate() {
        let q: Vec<f64> = serde_json::from_value(q.clone()).unwrap();
        let err = q
            .iter()
            .zip(&r.qpos[t])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "step {t}: {err}");
    }
    assert_eq!(
        healthy["eef_pos"].as_array().unwrap().len(),
        r.actions.len()
    );
    assert_eq!(
        healthy["success"].as_array().unwrap().len(),
        r.actions.len()
    );
    assert_eq!(
        healthy["task_hash"].as_str().unwrap(),
        pack.task_hash(task).unwrap()
    );

    let locked = run("lock:j0", "lock.json");
    let q0 = |v: &serde_json::Value, t: usize| v["qpos"][t][0].as_f64().unwrap();
    let onset = q0(&locked, 0);
    let last = r.actions.len() - 1;
    assert!((q0(&locked, last) - onset).abs() < 0.005, "locked j0 moved");
    assert!(
        (q0(&healthy, last) - q0(&healthy, 0)).abs() > 0.01,
        "healthy j0 did not move"
    );
}

#[test]
fn replay_rejects_bad_input_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.json");
    std::fs::write(&good, r#"{"actions": [[0,0,0,0,0,0,-1]]}"#).unwrap();
    let short = dir.path().join("short.json");
    std::fs::write(&short, r#"{"actions": [[0,0,0,0,0,0]]}"#).unwrap();
    let cases: [(&[&str], &std::path::Path, &str); 5] = [
        (
            &["--task", "libero_spatial/0", "--fault", "lock:j9"],
            &good,
            "j0..j6",
        ),
        (&["--task", "libero_spatial/12"], &good, "0..9"),
        (
            &["--task", "libero_spatial/0", "--init", "99"],
            &good,
            "out of range",
        ),
        (&["--task", "libero_spatial/0"], &short, "expected 7"),
        (
            &["--task", "libero_spatial/0"],
            &dir.path().join("missing.json"),
            "reading actions file",
        ),
    ];
    for (args, actions, needle) in cases {
        let out = faultgrid()
            .args(["env", "replay"])
            .args(args)
            .arg("--actions")
            .arg(actions)
            .arg("--out")
            .arg(dir.path().join("o.json"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(needle),
            "{args:?}: stderr lacks `{needle}`:\n{err}"
        );
    }
}
