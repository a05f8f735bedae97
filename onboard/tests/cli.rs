//! `onboard run` refuses bad arguments with a clear message instead of starting.

use std::process::Command;

#[test]
fn bad_robot_id_and_endpoint_are_refused() {
    let out = Command::new(env!("CARGO_BIN_EXE_onboard"))
        .args(["run", "--robot", "g1/*"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("[A-Za-z0-9_-]"));

    let out = Command::new(env!("CARGO_BIN_EXE_onboard"))
        .args(["run", "--robot", "g1", "--listen", "nonsense"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("listen/endpoints"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
