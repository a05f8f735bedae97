//! A robot that restarts (its clock starts again from zero) under the same agent and planner
//! processes: the second simulator run of the README's three-process layout is the first
//! one again. Nothing from before the restart is applied, and counters start again.

use std::process::Command;
use std::time::Duration;
use tests::{binary, scenario_path, ChildGuard};

fn sim_run(agent_ep: &str, planner_ep: &str) -> serde_json::Value {
    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run")
        .arg(scenario_path("humanoid/single_obstacle.toml"))
        .args(["--json", "--sim-only", "--connect", agent_ep])
        .args(["--connect", planner_ep, "--peer-wait-s", "30"]);
    let output = ChildGuard::spawn(sim).wait_output(Duration::from_secs(180));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.code().is_some(), "{stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}"))
}

/// Contract: run twice against the same agent and planner, the simulated run repeats: the
/// same pass, the same goal time, the same commands applied, the planner drove every tick,
/// and nothing was refused.
#[test]
fn a_second_run_against_the_same_agent_and_planner_is_the_first_again() {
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

    let first = sim_run(&agent_ep, &planner_ep);
    let second = sim_run(&agent_ep, &planner_ep);
    let (a, b) = (&first["robots"][0], &second["robots"][0]);
    println!("first:  {a}\nsecond: {b}");
    assert_eq!(first["passed"], true, "{first}");
    assert_eq!(second["passed"], true, "{second}");
    for field in [
        "time_to_goal_s",
        "min_clearance_m",
        "commands_applied",
        "ticks_driven_by_planner",
        "ticks",
        "rejected_messages",
        "fallback_engagements",
        "lidar_frames_published",
        "guard_vetoes",
        "planner_sessions",
    ] {
        assert_eq!(a[field], b[field], "{field}: first {a}\nsecond {b}");
    }
    assert_eq!(b["ticks_driven_by_planner"], b["ticks"], "{b}");
}
