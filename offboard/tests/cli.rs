//! `offboard run` refuses a bad planner configuration, naming the file, line and field.

use std::process::Command;

#[test]
fn bad_config_is_refused_with_its_location() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let path = dir.join("planner.toml");
    std::fs::write(&path, "[controller]\nalpha = 1.2\nalhpa = 3\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_offboard"))
        .args(["run", "--robot", "g1", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("planner.toml") && stderr.contains("line 3") && stderr.contains("alhpa"),
        "{stderr}"
    );

    std::fs::write(&path, "[robot]\nradius_m = -1.0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_offboard"))
        .args(["run", "--robot", "g1", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("robot.radius_m"), "{stderr}");
}
