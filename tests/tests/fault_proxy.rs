//! Faults on real sockets: agent and planner as separate processes with a TCP fault proxy on
//! 127.0.0.1 between their Zenoh endpoints, which black-holes, resets and delays the real
//! connection during a real-time run. The agent must behave as under scripted faults: the
//! guard engages within the budget plus one tick, nothing is hit, NOMINAL returns.

use std::process::Command;
use std::time::{Duration, Instant};
use tests::proxy::{FaultProxy, ProxyMode};
use tests::{binary, ChildGuard};
use zenoh::Wait;

const SCENARIO: &str = r#"
name = "proxy/long_walk"
duration_s = 25.0
seed = 31

[[world.obstacles]]
shape = "circle"
centre = [3.0, 0.05]
radius = 0.25
height = 1.2

[[robots]]
id = "g1"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [6.0, 0.0]

[link]
budget_ms = 250
fallback = "stop"

[expect]
min_clearance_m = 0.0
"#;

#[test]
fn proxy_blackhole_reset_and_delay_engage_the_guard() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let scenario = dir.join("long_walk.toml");
    std::fs::write(&scenario, SCENARIO).unwrap();

    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let proxy = FaultProxy::start(agent_ep.trim_start_matches("tcp/")).unwrap();

    let mut onboard = Command::new(binary("onboard"));
    onboard.args([
        "run",
        "--robot",
        "g1",
        "--listen",
        &agent_ep,
        "--fallback",
        "stop",
    ]);
    let _onboard = ChildGuard::spawn(onboard);
    // The agent publishes its status on its first tick: that is when the run starts, and the
    // fault schedule is timed from then (processes connecting on a loaded machine take a
    // while, and a fault before the run would test nothing).
    let probe = tests::session_connecting_early(std::slice::from_ref(&agent_ep));
    let status = probe
        .declare_subscriber("cbf/g1/status")
        .wait()
        .expect("a status subscriber");
    // The planner reaches the robot only through the proxy.
    let mut offboard = Command::new(binary("offboard"));
    offboard.args([
        "run",
        "--robot",
        "g1",
        "--listen",
        &planner_ep,
        "--connect",
        &proxy.listen_endpoint,
    ]);
    let _offboard = ChildGuard::spawn(offboard);

    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run").arg(&scenario).args([
        "--json",
        "--realtime",
        "--sim-only",
        "--connect",
        &agent_ep,
        "--connect",
        &planner_ep,
        "--peer-wait-s",
        "30",
    ]);
    let sim = ChildGuard::spawn(sim);

    // The fault schedule, on the wall clock from the run's first tick (the run is in real
    // time).
    let first = status
        .recv_timeout(Duration::from_secs(90))
        .expect("the status subscriber");
    assert!(first.is_some(), "the run never started");
    let start = Instant::now();
    let at = |s: f64| start + Duration::from_secs_f64(s);
    let schedule = [
        (4.0, ProxyMode::Blackhole),
        (6.0, ProxyMode::Pass),
        (9.0, ProxyMode::Reset),
        (9.5, ProxyMode::Pass),
        (12.0, ProxyMode::Delay(Duration::from_millis(400))),
        (13.5, ProxyMode::Pass),
    ];
    for (t, mode) in schedule {
        // Fault timing on the wall clock is the point of this test.
        std::thread::sleep(at(t).saturating_duration_since(Instant::now()));
        proxy.set_mode(mode);
    }
    let output = sim.wait_output(Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let summary: serde_json::Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{e}: {stdout}\n{}", String::from_utf8_lossy(&output.stderr)));
    let r = &summary["robots"][0];
    assert_eq!(r["collision_ticks"], 0, "{stdout}");
    assert!(r["min_clearance_m"].as_f64().unwrap() >= 0.0, "{stdout}");
    assert!(r["fallback_engagements"].as_u64().unwrap() >= 2, "{stdout}");
    assert!(r["recoveries"].as_u64().unwrap() >= 1, "{stdout}");
    // Budget 250 ms + one 20 ms tick (+ 10 ms for the real-time tick scheduling).
    assert!(
        r["max_engage_delay_ms"].as_f64().unwrap() <= 280.0,
        "{stdout}"
    );
    assert_eq!(r["end_mode"], "nominal", "{stdout}");
    eprintln!("fault proxy run: {r}");
}
