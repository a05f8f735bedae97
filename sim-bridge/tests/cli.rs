//! `sim-bridge run` as users call it: exit codes and messages for bad and failing scenarios.

use std::process::Command;

fn sim_bridge() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sim-bridge"))
}

fn repo_file(path: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(path)
}

#[test]
fn malformed_scenario_names_file_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let text =
        std::fs::read_to_string(repo_file("scenarios/humanoid/single_obstacle.toml")).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text.replace("radius = 0.2", "radius = \"wide\"")).unwrap();
    let out = sim_bridge().arg("run").arg(&bad).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("bad.toml:14:") && stderr.contains("field `radius`"),
        "{stderr}"
    );

    let missing = sim_bridge()
        .arg("run")
        .arg(dir.join("nope.toml"))
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.toml"));
}

#[test]
fn unreachable_goal_exits_non_zero_with_the_failure_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let text =
        std::fs::read_to_string(repo_file("scenarios/humanoid/single_obstacle.toml")).unwrap();
    let path = dir.join("goal_in_obstacle.toml");
    std::fs::write(
        &path,
        text.replace("goal = [2.5, 0.0]", "goal = [1.3, 0.05]")
            .replace("duration_s = 30.0", "duration_s = 8.0")
            .replace("reach_goal_within_s = 20.0", "reach_goal_within_s = 6.0"),
    )
    .unwrap();
    let out = sim_bridge()
        .arg("run")
        .arg(&path)
        .arg("--json")
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["passed"], false);
    let failures = summary["failures"].as_array().unwrap();
    assert!(
        failures
            .iter()
            .any(|f| f.as_str().unwrap().contains("did not reach its goal")),
        "{failures:?}"
    );
}
