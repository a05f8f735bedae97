//! Contract: the deployment layout through a Zenoh router works with the shipped configs:
//! agent, planner and simulator are clients of one router (`config/zenoh/client.json5`,
//! its endpoint replaced by `--connect`), and the robot reaches its goal driven by the
//! planner. The router is a Zenoh session in router mode on 127.0.0.1.

use sim_bridge::{run, Roles, RunOptions, Scenario};
use std::process::Command;
use std::time::Duration;
use tests::{binary, repo_root, scenario_path, ChildGuard};
use zenoh::Wait;

#[test]
fn robot_planner_and_simulator_meet_through_a_router() {
    let router_ep = zconfig::free_local_endpoint().unwrap();
    let router_args = zconfig::ZenohArgs {
        zenoh_config: Some(repo_root().join("config/zenoh/router.json5")),
        listen: vec![router_ep.clone()],
        ..zconfig::ZenohArgs::default()
    };
    let router = zenoh::open(router_args.to_config().unwrap())
        .wait()
        .unwrap();
    let client = repo_root().join("config/zenoh/client.json5");

    let mut agent = Command::new(binary("onboard"));
    agent
        .args(["run", "--robot", "g1", "--zenoh-config"])
        .arg(&client)
        .args(["--connect", &router_ep]);
    let _agent = ChildGuard::spawn(agent);
    let mut planner = Command::new(binary("offboard"));
    planner
        .args(["run", "--discover", "--zenoh-config"])
        .arg(&client)
        .args(["--connect", &router_ep]);
    let _planner = ChildGuard::spawn(planner);

    let scenario = Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    let options = RunOptions {
        roles: Roles::SimOnly,
        zenoh: zconfig::ZenohArgs {
            zenoh_config: Some(client),
            connect: vec![router_ep],
            ..zconfig::ZenohArgs::default()
        },
        peer_wait: Duration::from_secs(30),
        ..RunOptions::default()
    };
    let summary = run(&scenario, &options).unwrap();
    assert!(summary.passed, "{}", summary.human());
    let r = &summary.robots[0];
    assert!(
        r.ticks_driven_by_planner * 10 >= r.ticks * 9,
        "{}",
        summary.human()
    );
    let _ = router.close().wait();
}

#[test]
fn the_shipped_zenoh_configs_parse_with_scouting_off() {
    for file in ["wifi-robot", "wifi-laptop", "router", "client"] {
        let path = repo_root().join(format!("config/zenoh/{file}.json5"));
        zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{file}: {e}"));
        let args = zconfig::ZenohArgs {
            zenoh_config: Some(path),
            ..zconfig::ZenohArgs::default()
        };
        let c = args.to_config().unwrap();
        assert_eq!(
            c.get_json("scouting/multicast/enabled").unwrap(),
            "false",
            "{file}"
        );
        assert_eq!(
            c.get_json("transport/link/tx/lease").unwrap(),
            "3000",
            "{file}"
        );
    }
}
