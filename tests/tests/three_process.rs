//! The loop as three processes on one machine: `onboard run`, `offboard run` and
//! `sim-bridge run --sim-only`, connected by explicit TCP endpoints on 127.0.0.1.

use std::process::Command;
use std::time::Duration;
use tests::{binary, scenario_path, ChildGuard};

#[test]
fn three_processes_close_the_loop() {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();

    let mut onboard = Command::new(binary("onboard"));
    onboard.args(["run", "--robot", "g1", "--listen", &agent_ep]);
    let _onboard = ChildGuard::spawn(onboard);

    let mut offboard = Command::new(binary("offboard"));
    offboard.args([
        "run",
        "--robot",
        "g1",
        "--listen",
        &planner_ep,
        "--connect",
        &agent_ep,
    ]);
    let _offboard = ChildGuard::spawn(offboard);

    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run")
        .arg(scenario_path("humanoid/single_obstacle.toml"))
        .args([
            "--json",
            "--sim-only",
            "--connect",
            &agent_ep,
            "--connect",
            &planner_ep,
            "--peer-wait-s",
            "30",
        ]);
    let output = ChildGuard::spawn(sim).wait_output(Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "sim-bridge failed: {stdout}\n{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    assert_eq!(summary["passed"], true, "{stdout}");
    let robot = &summary["robots"][0];
    assert_eq!(robot["reached_goal"], true);
    assert!(robot["min_clearance_m"].as_f64().unwrap() > 0.0);
    assert!(robot["commands_applied"].as_u64().unwrap() > 50, "{stdout}");
    assert_eq!(robot["ticks_driven_by_planner"], robot["ticks"], "{stdout}");
}
