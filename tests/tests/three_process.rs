//! The loop as three processes on one machine: `onboard run`, `offboard run` and
//! `sim-bridge run --sim-only`, connected by explicit TCP endpoints on 127.0.0.1.

use std::process::Command;
use std::time::Duration;
use tests::{binary, scenario_path, ChildGuard};
use zenoh::Wait;

#[test]
fn three_processes_close_the_loop() {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();

    let tmp = tempfile::tempdir().unwrap();
    let recording = tmp.path().join("onboard.mcap");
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
}

/// Contract: in lock-step a planner that reaches the robot after the simulator started
/// changes nothing: the agent holds its first odometry until the planner hears it, so the
/// first frame is answered (no timeout) and the run is the in-process run, bit for bit.
/// Here the planner comes up first, finds no robot and retries only after 1.5 s; the
/// simulator meanwhile sees both tokens on its own links and starts.
#[test]
fn a_planner_that_reaches_the_robot_late_changes_nothing() {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let planner_config = dir.join("planner.json5");
    std::fs::write(
        &planner_config,
        format!(
            r#"{{ mode: "peer",
               connect: {{ endpoints: ["{agent_ep}"], retry: {{ period_init_ms: 1500, period_max_ms: 1500, period_increase_factor: 1.0 }} }},
               listen: {{ endpoints: ["{planner_ep}"] }},
               scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
        ),
    )
    .unwrap();
    let mut offboard = Command::new(binary("offboard"));
    offboard
        .args(["run", "--robot", "g1", "--zenoh-config"])
        .arg(&planner_config);
    let _offboard = ChildGuard::spawn(offboard);
    // The planner's token shows its session is open, so its first try at the robot (not
    // listening yet) has failed.
    {
        let probe = tests::session_connecting_early(std::slice::from_ref(&planner_ep));
        let tokens = probe
            .liveliness()
            .declare_subscriber("cbf/g1/alive/planner")
            .history(true)
            .wait()
            .unwrap();
        let token = tokens.recv_timeout(Duration::from_secs(30)).unwrap();
        assert!(token.is_some(), "the planner never came up on {planner_ep}");
        probe.close().wait().unwrap();
    }
    let mut onboard = Command::new(binary("onboard"));
    onboard.args(["run", "--robot", "g1", "--listen", &agent_ep]);
    let _onboard = ChildGuard::spawn(onboard);

    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run")
        .arg(scenario_path("humanoid/single_obstacle.toml"))
        .args(["--json", "--sim-only", "--connect", &agent_ep])
        .args(["--connect", &planner_ep, "--peer-wait-s", "30"]);
    let output = ChildGuard::spawn(sim).wait_output(Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "sim-bridge failed: {stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    let robot = &summary["robots"][0];
    assert_eq!(robot["lockstep_timeouts"], 0, "{stdout}");

    let scenario =
        sim_bridge::Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    let alone = sim_bridge::run(&scenario, &sim_bridge::RunOptions::default()).unwrap();
    let r = &alone.robots[0];
    assert_eq!(
        robot["min_clearance_m"].as_f64(),
        Some(r.min_clearance_m),
        "{stdout}"
    );
    assert_eq!(
        robot["time_to_goal_s"].as_f64(),
        r.time_to_goal_s,
        "{stdout}"
    );
    assert_eq!(
        robot["commands_applied"].as_u64(),
        Some(r.commands_applied),
        "{stdout}"
    );
}
