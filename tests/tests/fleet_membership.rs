//! Contract: robots join and leave a running fleet and the discovering planner follows
//! (a loop starts for each robot that appears and stops for each that goes), and when the
//! serving planner dies a standby takes every robot over; either way no robot touches an
//! obstacle or another robot (h >= 0 in closed loop), and without a standby the robots'
//! guards keep them safe on their own.

use sim_bridge::{run, RunOptions, Scenario};
use tests::scenario_path;

fn scenario(file: &str) -> Scenario {
    Scenario::from_file(&scenario_path(file)).unwrap()
}

#[test]
fn robots_join_and_leave_and_the_planner_follows() {
    let s = run(&scenario("fleet/join_leave.toml"), &RunOptions::default()).unwrap();
    assert!(s.passed, "{}", s.human());
    let robot = |id: &str| s.robots.iter().find(|r| r.id == id).unwrap();
    for r in &s.robots {
        assert!(
            r.min_clearance_m > 0.0 && r.collision_ticks == 0,
            "{}",
            s.human()
        );
        // Driven by the planner, not just by the guard.
        assert!(r.ticks_driven_by_planner > 20, "{}", s.human());
    }
    let (r1, r3) = (robot("r1"), robot("r3"));
    assert_eq!((r1.joined_s, r3.joined_s), (2.0, 6.0));
    assert!(r1.reached_goal && r3.reached_goal, "{}", s.human());
    // A joiner's goal time counts from its join: r3 cannot have needed less than its
    // straight-line distance at full speed.
    let r3_distance = (4.0f64).hypot(3.6);
    assert!(
        r3.time_to_goal_s.unwrap() > r3_distance / 0.5 * 0.9,
        "{}",
        s.human()
    );
    let r2 = robot("r2");
    assert_eq!(r2.left_s, Some(5.0));
    assert_eq!(r2.loop_stopped_on_leave, Some(true), "{}", s.human());
    assert!(!r2.reached_goal);
    // 5 s of frames at 20 Hz, none after it left.
    assert!(
        (95..=101).contains(&r2.lidar_frames_published),
        "{}",
        s.human()
    );
}

#[test]
fn a_standby_planner_takes_over_the_fleet_of_a_dead_one() {
    let s = run(
        &scenario("fleet/planner_failover.toml"),
        &RunOptions::default(),
    )
    .unwrap();
    assert!(s.passed, "{}", s.human());
    for r in &s.robots {
        assert_eq!(r.planner_sessions, 2, "{}", s.human());
        assert!(r.reached_goal && r.min_clearance_m > 0.0, "{}", s.human());
        assert_eq!(r.end_mode, protocol::DriveMode::Nominal);
        assert_eq!(r.rejected_messages, 0, "{}", s.human());
    }
}

#[test]
fn without_a_standby_the_guards_keep_the_orphaned_robots_safe() {
    let mut sc = scenario("fleet/planner_failover.toml");
    sc.planners.retain(|p| p.id == "a");
    sc.duration_s = 12.0;
    let s = run(&sc, &RunOptions::default()).unwrap();
    assert!(!s.passed, "{}", s.human());
    for r in &s.robots {
        assert_eq!(r.planner_sessions, 1, "{}", s.human());
        assert!(r.fallback_engagements >= 1, "{}", s.human());
        assert_eq!(r.end_mode, protocol::DriveMode::Fallback, "{}", s.human());
        assert!(
            r.min_clearance_m > 0.0 && r.collision_ticks == 0,
            "{}",
            s.human()
        );
    }
    assert!(
        s.failures.iter().any(|f| f.contains("planner session")),
        "{}",
        s.human()
    );
}
