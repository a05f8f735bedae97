//! The loop as three processes on one machine: `onboard run`, `offboard run` and
//! `sim-bridge run --sim-only`, connected by explicit TCP endpoints on 127.0.0.1.

use std::process::Command;
use std::time::Duration;
use tests::{binary, scenario_path, ChildGuard};

#[test]
fn three_processes_close_the_loop() {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();

    let recording = std::env::temp_dir().join(format!("onboard-{}.mcap", std::process::id()));
    let mut onboard = Command::new(binary("onboard"));
    onboard
        .args(["run", "--robot", "g1", "--listen", &agent_ep, "--record"])
        .arg(&recording);
    let onboard = ChildGuard::spawn(onboard);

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

    // The agent recorded on the robot: stopped by SIGTERM, its file is complete.
    let pid = onboard.0.as_ref().map(|c| c.id()).unwrap();
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let output = onboard.wait_output(Duration::from_secs(20));
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let bytes = std::fs::read(&recording).unwrap();
    let channels = record::read_channels(&bytes).unwrap();
    let lidar = &channels[&record::topics::lidar("g1")];
    assert_eq!(lidar.schema_name, "foxglove.PointCloud");
    assert_eq!(
        lidar.messages,
        robot["lidar_frames_published"].as_u64().unwrap()
    );
    let commands = channels[&record::topics::cmd("g1")].messages;
    assert!(
        commands >= robot["commands_applied"].as_u64().unwrap(),
        "{commands}"
    );
    let _ = std::fs::remove_file(&recording);
}
