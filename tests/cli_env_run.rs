//! `faultgrid env run`, as a user runs it.

use std::process::Command;

#[test]
fn env_run_prints_the_outcome_and_writes_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("episode.json");
    let o = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .args(["env", "run", "--task", "libero_spatial/0", "--init", "0"])
        .args(["--backbone", "scripted", "--fault", "none", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(line["success"], true);
    assert_eq!(line["outcome"], "success");
    assert!(line["steps"].as_u64().unwrap() < 220);
    let full: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(full["steps"], line["steps"]);
    assert_eq!(full["backbone"]["name"], "scripted");
    assert_eq!(full["calibrator"], "none");

    let bad = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .args([
            "env",
            "run",
            "--task",
            "libero_spatial/0",
            "--calibrator",
            "magic",
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("unknown calibrator `magic`") && err.contains("none, cik, jparc, jparc:PATH"),
        "{err}"
    );
}

/// A command naming tasks the pack lacks stops before its first episode, names every missing
/// task and prints the exact command that exports them; `env run` on one such task says the same.
#[test]
fn tasks_missing_from_the_pack_stop_the_command_with_the_export_command() {
    // The default pack without libero_goal/2..9, whatever this machine has exported.
    let dir = tempfile::tempdir().unwrap();
    let pack = dir.path().join("partial-pack");
    let manifest = faultgrid_schemas::pack::link_subset(
        &faultgrid_schemas::pack::default_dir(None),
        &pack,
        |t| t.suite != faultgrid_schemas::Suite::LiberoGoal || t.index < 2,
    )
    .unwrap();
    let goal: Vec<faultgrid_schemas::TaskId> = (0..10)
        .map(|i| format!("libero_goal/{i}").parse().unwrap())
        .collect();
    let missing = manifest.missing(goal.iter().copied());
    assert!(
        !missing.is_empty() && missing.len() < 10,
        "the default pack needs libero_goal/0 or /1 (the test pack has both): {missing:?}"
    );
    let out = dir.path().join("eval.jsonl");
    let o = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .env("FAULTGRID_PACK", &pack)
        .args([
            "backbone",
            "eval",
            "--suites",
            "libero_goal",
            "--episodes",
            "1",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    // The pack was named by FAULTGRID_PACK, which `make pack` reads from the same shell: the
    // command needs no prefix.
    let command = faultgrid_schemas::export_command(&missing, None);
    assert!(
        command.starts_with("make pack TASKS=libero_goal/2,") && err.contains(&command),
        "expected `{command}` in: {err}"
    );
    assert!(!out.exists(), "an episode ran before the check");

    let o = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .env("FAULTGRID_PACK", &pack)
        .args(["env", "run", "--init", "0", "--task"])
        .arg(missing[0].to_string())
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let one = faultgrid_schemas::export_command(&missing[..1], None);
    assert!(
        err.contains(&format!("`{one}`")),
        "expected `{one}` in: {err}"
    );

    // `serve --pack` at a directory without a pack stops at start, saying what to run.
    let o = Command::new(env!("CARGO_BIN_EXE_faultgrid"))
        .args(["serve", "--http", "127.0.0.1:0", "--db"])
        .arg(dir.path().join("s.db"))
        .arg("--pack")
        .arg(dir.path().join("no-pack"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no scene pack there") && err.contains("make setup"),
        "{err}"
    );
    assert!(
        !dir.path().join("s.db").exists(),
        "serve opened its store before the check"
    );
}
