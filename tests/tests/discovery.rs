//! Contract: `offboard run --discover` starts a control loop for every robot whose agent
//! appears (its liveliness token), built from the description the agent answers, and stops
//! it when the robot goes; robots join at any time. Processes over TCP on 127.0.0.1.

use sim_bridge::{run, Roles, RunOptions, Scenario};
use std::process::Command;
use std::time::{Duration, Instant};
use tests::{binary, session_connecting_early, ChildGuard};
use zenoh::sample::SampleKind;
use zenoh::Wait;

const TWO_ROBOTS: &str = r#"
name = "two robots"
duration_s = 20.0
[[world.obstacles]]
shape = "circle"
centre = [1.25, 0.0]
radius = 0.15
[[robots]]
id = "a"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [2.5, 0.0]
[[robots]]
id = "b"
dynamics = "single_integrator"
start = [0.0, 3.0]
goal = [2.5, 3.0]
[expect]
reach_goal_within_s = 20.0
min_clearance_m = 0.0
"#;

fn agent(robot: &str, listen: &str, connect: Option<&str>) -> ChildGuard {
    let mut c = Command::new(binary("onboard"));
    c.args(["run", "--robot", robot, "--listen", listen]);
    if let Some(ep) = connect {
        c.args(["--connect", ep]);
    }
    ChildGuard::spawn(c)
}

/// Waits for a Put (`alive`) or Delete of `key`'s liveliness token.
fn wait_token(sub: &TokenSubscriber, key: &str, alive: bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let sample = sub.recv_deadline(deadline).unwrap().unwrap_or_else(|| {
            panic!(
                "{key} never became {}",
                if alive { "alive" } else { "gone" }
            )
        });
        let put = sample.kind() == SampleKind::Put;
        if sample.key_expr().as_str() == key && put == alive {
            return;
        }
    }
}

type TokenSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Follows every robot's planner token, those alive already first.
fn planner_tokens(session: &zenoh::Session) -> TokenSubscriber {
    session
        .liveliness()
        .declare_subscriber("cbf/*/alive/planner")
        .history(true)
        .wait()
        .unwrap()
}

/// The planner tokens alive now.
fn alive_planners(session: &zenoh::Session) -> Vec<String> {
    session
        .liveliness()
        .get("cbf/*/alive/planner")
        .timeout(Duration::from_secs(3))
        .wait()
        .unwrap()
        .iter()
        .filter_map(|r| r.result().ok().map(|s| s.key_expr().as_str().to_owned()))
        .collect()
}

#[test]
fn a_discovering_planner_serves_robots_that_come_and_go() {
    let [ep_a, ep_b, ep_c, ep_p] = std::array::from_fn(|_| zconfig::free_local_endpoint().unwrap());
    let _a = agent("a", &ep_a, None);
    let b = agent("b", &ep_b, None);
    let mut planner = Command::new(binary("offboard"));
    planner.args([
        "run",
        "--discover",
        "--listen",
        &ep_p,
        "--connect",
        &ep_a,
        "--connect",
        &ep_b,
    ]);
    let _planner = ChildGuard::spawn(planner);
    let watcher = session_connecting_early(std::slice::from_ref(&ep_p));
    let tokens = planner_tokens(&watcher);

    // Both robots drive, each by its own loop in the one planner process.
    let scenario = Scenario::from_toml("two.toml", TWO_ROBOTS).unwrap();
    let options = RunOptions {
        roles: Roles::SimOnly,
        zenoh: zconfig::ZenohArgs::endpoints(&[], &[ep_a.clone(), ep_b.clone(), ep_p.clone()]),
        peer_wait: Duration::from_secs(30),
        ..RunOptions::default()
    };
    let summary = run(&scenario, &options).unwrap();
    assert!(summary.passed, "{:?}", summary.failures);
    for r in &summary.robots {
        assert!(r.ticks_driven_by_planner * 10 >= r.ticks * 9, "{r:?}");
    }

    // Robot b leaves: its loop stops (its planner token goes), a's stays.
    drop(b);
    wait_token(&tokens, "cbf/b/alive/planner", false);
    let alive = alive_planners(&watcher);
    assert_eq!(alive, vec!["cbf/a/alive/planner".to_owned()]);

    // Robot c joins later, dialling the planner itself: a loop starts for it.
    let _c = agent("c", &ep_c, Some(&ep_p));
    wait_token(&tokens, "cbf/c/alive/planner", true);
}

#[test]
fn a_robot_outside_the_pattern_is_not_served() {
    let [ep_a, ep_p] = std::array::from_fn(|_| zconfig::free_local_endpoint().unwrap());
    let _a = agent("g1", &ep_a, None);
    let mut planner = Command::new(binary("offboard"));
    planner.args([
        "run",
        "--discover",
        "car$*",
        "--listen",
        &ep_p,
        "--connect",
        &ep_a,
    ]);
    let _planner = ChildGuard::spawn(planner);
    let _c = agent(
        "car7",
        &zconfig::free_local_endpoint().unwrap(),
        Some(&ep_p),
    );
    let watcher = session_connecting_early(std::slice::from_ref(&ep_p));
    let tokens = planner_tokens(&watcher);
    wait_token(&tokens, "cbf/car7/alive/planner", true);
    let served = alive_planners(&watcher);
    assert_eq!(served, vec!["cbf/car7/alive/planner".to_owned()]);
}
