//! A robot that restarts (its clock starts again from zero) under the same agent and planner
//! processes: the second simulator run of the README's three-process layout is the first
//! one again. Nothing from before the restart is applied, and counters start again.

use std::collections::HashMap;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tests::{binary, scenario_path, ChildGuard};
use zenoh::Wait;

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
    let (agent_ep, planner_ep, _processes) = agent_and_planner();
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

/// The README's three-process layout without the simulator: an agent and a planner for
/// `g1`, each listening on a free local endpoint.
fn agent_and_planner() -> (String, String, [ChildGuard; 2]) {
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let mut onboard = Command::new(binary("onboard"));
    onboard.args(["run", "--robot", "g1", "--listen", &agent_ep]);
    let onboard_agent = ChildGuard::spawn(onboard);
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
    let offboard = ChildGuard::spawn(offboard);
    (agent_ep, planner_ep, [onboard_agent, offboard])
}

/// Contract (issue: who may drive): the commands of one run, captured by a listener on the
/// agent's and the planner's endpoints and replayed in the next run as each frame they answered comes round
/// again (the simulated clock repeats every stamp and sequence number), are refused: they
/// answer the old boot's frames. Only the run's own planner session drives it, and the run
/// is the first again. (Before boot ids every captured command was applied.)
#[test]
fn commands_captured_in_one_run_never_drive_the_next() {
    let (agent_ep, planner_ep, _processes) = agent_and_planner();
    // Connected to both: it hears the planner and reaches the robot.
    let attacker = tests::session_connecting_early(&[agent_ep.clone(), planner_ep.clone()]);
    // Run 1: every command, by the lidar frame it answers.
    let captured: Arc<Mutex<HashMap<u64, Vec<u8>>>> = Arc::default();
    let replaying = Arc::new(AtomicBool::new(false));
    let replayed = Arc::new(AtomicU64::new(0));
    let (store, phase) = (captured.clone(), replaying.clone());
    let _recorder = attacker
        .declare_subscriber("cbf/g1/cmd")
        .callback(move |sample| {
            if phase.load(Ordering::Relaxed) {
                return;
            }
            let bytes = sample.payload().to_bytes().into_owned();
            if let Ok(c) = protocol::decode::<protocol::VelocityCommand>(
                &bytes,
                &protocol::DecodeLimits::default(),
            ) {
                store
                    .lock()
                    .unwrap()
                    .entry(c.answers_lidar_seq)
                    .or_insert(bytes);
            }
        })
        .wait()
        .unwrap();
    let replay = attacker.declare_publisher("cbf/g1/cmd").wait().unwrap();
    let (store, phase, count) = (captured.clone(), replaying.clone(), replayed.clone());
    let _trigger = attacker
        .declare_subscriber("cbf/g1/lidar")
        .callback(move |sample| {
            if !phase.load(Ordering::Relaxed) {
                return;
            }
            let Ok(frame) = protocol::decode::<protocol::LidarFrame>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) else {
                return;
            };
            let old = store.lock().unwrap().get(&frame.seq).cloned();
            if let Some(bytes) = old {
                if replay.put(bytes).wait().is_ok() {
                    count.fetch_add(1, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .unwrap();
    let first = sim_run(&agent_ep, &planner_ep);
    let frames = captured.lock().unwrap().len();
    replaying.store(true, Ordering::Relaxed);
    let second = sim_run(&agent_ep, &planner_ep);
    let sent = replayed.load(Ordering::Relaxed);
    let (a, b) = (&first["robots"][0], &second["robots"][0]);
    println!("captured {frames} commands, replayed {sent}\nfirst:  {a}\nsecond: {b}");
    assert!(frames > 50, "too few commands captured: {frames}");
    assert!(
        sent * 10 >= frames as u64 * 9,
        "replayed {sent} of {frames}"
    );
    assert_eq!(second["passed"], true, "{second}");
    assert_eq!(b["planner_sessions"], 1, "a replayed session drove: {b}");
    let refused = b["rejected"]["out_of_order"].as_u64().unwrap();
    assert!(
        refused * 10 >= sent * 9,
        "refused {refused} of {sent} replays: {b}"
    );
    for field in [
        "time_to_goal_s",
        "commands_applied",
        "ticks_driven_by_planner",
    ] {
        assert_eq!(a[field], b[field], "{field}: first {a}\nsecond {b}");
    }
}
