//! Contract: two discovering planners serve one robot; one serves (its claim token is the
//! oldest), the other stands by. When the serving planner dies the standby takes the robot
//! over (the onboard guard drives meanwhile if that outlasts the latency budget): commands
//! come from one planner session at a time, and the robot ends NOMINAL at its goal. Real
//! time, processes over TCP.

use sim_bridge::{run, ClockMode, Roles, RunOptions, Scenario};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tests::{binary, scenario_path, session_connecting_early, ChildGuard};
use zenoh::Wait;

fn planner(listen: &str, connect: &[&str]) -> ChildGuard {
    let mut c = Command::new(binary("offboard"));
    c.args(["run", "--discover", "--listen", listen]);
    for ep in connect {
        c.args(["--connect", ep]);
    }
    ChildGuard::spawn(c)
}

#[test]
fn a_standby_planner_takes_over_when_the_serving_one_dies() {
    let [agent_ep, p1_ep, p2_ep] = std::array::from_fn(|_| zconfig::free_local_endpoint().unwrap());
    let mut agent = Command::new(binary("onboard"));
    agent.args(["run", "--robot", "g1", "--listen", &agent_ep]);
    let _agent = ChildGuard::spawn(agent);

    // The first planner serves: wait for its planner token before the second starts.
    let first = planner(&p1_ep, &[&agent_ep]);
    // Peers do not forward for each other: the watcher hears the planners directly.
    let watcher = session_connecting_early(&[p1_ep.clone(), p2_ep.clone()]);
    let tokens = watcher
        .liveliness()
        .declare_subscriber("cbf/g1/alive/planner")
        .history(true)
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    tokens
        .recv_deadline(deadline)
        .unwrap()
        .expect("the first planner serves g1");
    // Planners sharing robots must hear each other's claims: the second dials the first
    // (through a router they would meet anyway).
    let _second = planner(&p2_ep, &[&agent_ep, &p1_ep]);

    // Every command's planner session, as the robot's command key carries them.
    let sessions: Arc<Mutex<Vec<u128>>> = Arc::default();
    let seen = sessions.clone();
    let _commands = watcher
        .declare_subscriber("cbf/g1/cmd")
        .callback(move |sample| {
            if let Ok(c) = protocol::decode::<protocol::VelocityCommand>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) {
                seen.lock().unwrap().push(c.planner_session);
            }
        })
        .wait()
        .unwrap();

    let scenario = Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    let options = RunOptions {
        clock: ClockMode::Realtime,
        roles: Roles::SimOnly,
        zenoh: zconfig::ZenohArgs::endpoints(&[], &[agent_ep.clone(), p1_ep, p2_ep]),
        peer_wait: Duration::from_secs(30),
        ..RunOptions::default()
    };
    let runner = std::thread::spawn(move || run(&scenario, &options));
    // Kill the serving planner once it has driven for a while (40 commands, 2 s).
    while sessions.lock().unwrap().len() < 40 {
        assert!(
            Instant::now() < deadline + Duration::from_secs(20),
            "no commands"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(first);
    let killed_at = sessions.lock().unwrap().len();
    let summary = runner.join().unwrap().unwrap();
    let r = &summary.robots[0];
    assert!(summary.passed, "{}", summary.human());
    // The robot was never unguarded: if the handover outlasted the latency budget the guard
    // drove meanwhile (FALLBACK) and the new planner took over again.
    assert!(
        r.fallback_engagements <= r.recoveries,
        "{}",
        summary.human()
    );
    assert_eq!(
        r.end_mode,
        protocol::DriveMode::Nominal,
        "{}",
        summary.human()
    );
    assert_eq!(r.rejected_messages, 0, "{}", summary.human());
    // Exactly one planner at a time: one run of commands per session, the second after the
    // first planner died.
    let all = sessions.lock().unwrap();
    let mut runs: Vec<u128> = all.clone();
    runs.dedup();
    assert_eq!(runs.len(), 2, "planner sessions in turn: {runs:?}");
    assert!(
        all.len() > killed_at + 40,
        "the standby drove on: {} commands",
        all.len()
    );
}
