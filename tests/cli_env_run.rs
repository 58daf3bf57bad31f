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
