//! Who drove, checked from outside the agent: a scenario without faults of its own passes
//! only if the planner drove it, and the simulator catches, by its own clock, an agent that
//! applies commands older than the budget while it says it is NOMINAL.

use onboard::link::LinkFault;
use std::process::Command;
use std::time::Duration;
use tests::{binary, scenario_path, within, ChildGuard};

/// Contract: with the planner cut off for the whole run the guard may still bring the robot
/// to its goal safely, but the scenario does not pass: nobody asked the guard to.
#[test]
fn a_scenario_passes_only_if_the_planner_drove_it() {
    for name in [
        "humanoid/single_obstacle.toml",
        "humanoid/moving_on_goal.toml",
        "car/single_obstacle.toml",
    ] {
        let scenario = sim_bridge::Scenario::from_file(&scenario_path(name)).unwrap();
        let normal = {
            let scenario = scenario.clone();
            within(Duration::from_secs(120), move || {
                sim_bridge::run(&scenario, &sim_bridge::RunOptions::default()).unwrap()
            })
        };
        assert!(normal.passed, "{name}: {}", normal.human());
        assert!(normal.robots[0].planner_share >= 0.8, "{}", normal.human());
        let cut_off = within(Duration::from_secs(120), move || {
            let options = sim_bridge::RunOptions {
                faults: vec![LinkFault::parse("outage@0+1000").unwrap()],
                ..sim_bridge::RunOptions::default()
            };
            sim_bridge::run(&scenario, &options).unwrap()
        });
        let r = &cut_off.robots[0];
        println!(
            "{name} with the planner cut off: passed {}, planner share {:.3}, clearance {:.3} m",
            cut_off.passed, r.planner_share, r.min_clearance_m
        );
        assert!(!cut_off.passed, "{name}: {}", cut_off.human());
        assert_eq!(r.ticks_driven_by_planner, 0, "{}", cut_off.human());
        assert!(
            cut_off
                .failures
                .iter()
                .any(|f| f.contains("the planner drove 0.0% of its ticks")),
            "{:?}",
            cut_off.failures
        );
        // The guard alone kept it clear here.
        assert!(r.min_clearance_m >= 0.0, "{}", cut_off.human());
        // The summary says the guard drove: all but the start-up wait of one budget (0.25 s)
        // is fallback time, and the clearance it kept is the clearance in fallback.
        let driven_s = cut_off.sim_time_s - 0.25;
        assert!(
            (r.fallback_time_s - driven_s).abs() <= 0.05,
            "{name}: fallback {} s of {} s",
            r.fallback_time_s,
            cut_off.sim_time_s
        );
        assert_eq!(r.min_clearance_in_fallback_m, r.min_clearance_m, "{name}");
        // The normal run waited for its first command well within the budget.
        assert_eq!(normal.robots[0].fallback_time_s, 0.0, "{name}");
    }
}

/// Contract: an agent whose budget is not the one the run is judged by (here 2000 ms, the
/// scenario's 250 ms) stays NOMINAL on commands 800 ms old behind a 400 ms delay each way;
/// the simulator sees that from the stamps of the frames it published and fails the run.
#[test]
fn the_simulator_catches_an_agent_that_drives_on_stale_commands() {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let mut onboard = Command::new(binary("onboard"));
    onboard
        .args(["run", "--robot", "g1", "--listen", &agent_ep])
        .args(["--budget-ms", "2000", "--fault", "delay@0+1000:400"]);
    let _onboard = ChildGuard::spawn(onboard);
    let mut offboard = Command::new(binary("offboard"));
    offboard.args(["run", "--robot", "g1", "--listen", &planner_ep]);
    offboard.args(["--connect", &agent_ep]);
    let _offboard = ChildGuard::spawn(offboard);

    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run")
        .arg(scenario_path("humanoid/single_obstacle.toml"))
        .args(["--json", "--sim-only", "--connect", &agent_ep])
        .args(["--connect", &planner_ep, "--peer-wait-s", "30"]);
    let output = ChildGuard::spawn(sim).wait_output(Duration::from_secs(180));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(1),
        "a failed expectation: {stdout}\n{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    let robot = &summary["robots"][0];
    let stale = robot["stale_nominal_ticks"].as_u64().unwrap();
    println!(
        "stale NOMINAL ticks {stale} of {}; the agent's own counter says it engaged after at most {} ms",
        robot["ticks"], robot["max_engage_delay_ms"]
    );
    assert!(stale > 50, "{stdout}");
    assert!(
        summary["failures"].as_array().unwrap().iter().any(|f| f
            .as_str()
            .unwrap()
            .contains("applied a command older than the budget")),
        "{stdout}"
    );
}
