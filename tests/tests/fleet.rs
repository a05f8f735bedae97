//! Contract: robots served by one planner avoid each other as moving obstacles (their
//! odometry in the shared world frame; their bodies are masked out of the lidar):
//! `fleet/swap8` brings eight robots through one centre with no contact. With neither the
//! shared odometry nor the bodies in the scans the same run collides; with the scans alone
//! it stays apart but jams. Of the barrier filters (no way through the map to route round),
//! the keep-right rule is what resolves the jam.

use sim_bridge::{run, RunOptions, Scenario};
use tests::scenario_path;

fn swap8(edit: impl FnOnce(&mut Scenario)) -> sim_bridge::Summary {
    let mut scenario = Scenario::from_file(&scenario_path("fleet/swap8.toml")).unwrap();
    edit(&mut scenario);
    run(&scenario, &RunOptions::default()).unwrap()
}

#[test]
fn eight_robots_swap_sides_without_contact() {
    let s = swap8(|_| {});
    assert!(s.passed, "{}", s.human());
    assert_eq!(s.robots.len(), 8);
    for r in &s.robots {
        assert!(r.reached_goal && r.collision_ticks == 0, "{}", s.human());
        assert!(r.min_clearance_m > 0.0, "{}", s.human());
    }
}

#[test]
fn without_shared_odometry_or_lidar_the_swap_collides() {
    let s = swap8(|sc| {
        sc.planner.fleet.avoid_robots = false;
        sc.world.robots_visible = false;
    });
    let contact: u64 = s.robots.iter().map(|r| r.collision_ticks).sum();
    assert!(contact > 0, "{}", s.human());
}

#[test]
fn seeing_each_other_by_lidar_alone_keeps_robots_apart_but_jams() {
    let s = swap8(|sc| {
        sc.planner.fleet.avoid_robots = false;
        // The barrier filters alone: the way through the map would route round the jam.
        sc.planner.controller.path_guidance = false;
        sc.duration_s = 25.0;
    });
    assert!(
        s.robots
            .iter()
            .all(|r| r.collision_ticks == 0 && r.min_clearance_m > 0.0),
        "{}",
        s.human()
    );
    assert!(s.robots.iter().any(|r| !r.reached_goal), "{}", s.human());
}

#[test]
fn without_the_keep_right_rule_the_swap_jams_safely() {
    let s = swap8(|sc| {
        sc.planner.fleet.right_hand_deg = 0.0;
        // The barrier filters alone: the way through the map would route round the jam.
        sc.planner.controller.path_guidance = false;
        sc.duration_s = 25.0;
    });
    assert!(s.robots.iter().any(|r| !r.reached_goal), "{}", s.human());
    assert!(
        s.robots.iter().all(|r| r.collision_ticks == 0),
        "{}",
        s.human()
    );
}
