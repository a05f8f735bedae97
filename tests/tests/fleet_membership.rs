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

/// Contract: a standby that takes the fleet over while the robots crowd round the pole
/// does not jam them there. Its first frames come before it has heard the others' odometry,
/// so the lidar puts their bodies into its map; once it hears them, where they stand is
/// their body and those cells go, else each would leave a ghost of itself behind for the
/// others to wait on. Taken over early, mid-crossing and late, every robot gets through.
#[test]
fn a_takeover_at_any_moment_of_the_crossing_gets_every_robot_through() {
    for crash_s in [3.0, 7.0, 9.0] {
        let mut sc = scenario("fleet/planner_failover.toml");
        for p in sc.planners.iter_mut().filter(|p| p.id == "a") {
            p.crash_s = Some(crash_s);
        }
        let s = run(&sc, &RunOptions::default()).unwrap();
        assert!(s.passed, "takeover at {crash_s} s: {}", s.human());
        for r in &s.robots {
            assert_eq!(r.planner_sessions, 2, "{}", s.human());
            assert!(
                r.min_clearance_m > 0.0 && r.collision_ticks == 0,
                "{}",
                s.human()
            );
        }
    }
}

/// Contract: in simulated time a fleet's run repeats, whatever the machine's load: each
/// frame is planned among the others as they were by their odometry up to their own frame
/// answered last, not by whichever message arrived first. Its recording therefore replays
/// command for command, every robot among the others, joins, leaves and takeovers included.
#[test]
fn a_fleet_run_repeats_and_its_recording_replays_command_for_command() {
    let mut sc = scenario("fleet/swap8.toml");
    sc.duration_s = 6.0;
    let dir = tempfile::Builder::new().prefix("fleet-").tempdir().unwrap();
    let runs: Vec<_> = (0..2)
        .map(|k| {
            let path = dir.path().join(format!("run{k}.mcap"));
            let options = RunOptions {
                record: (k == 0).then(|| path.clone()),
                ..RunOptions::default()
            };
            (run(&sc, &options).unwrap(), path)
        })
        .collect();
    let outcome = |s: &sim_bridge::Summary| -> Vec<(String, u64, u64, u64)> {
        s.robots
            .iter()
            .map(|r| {
                (
                    r.id.clone(),
                    r.min_clearance_m.to_bits(),
                    r.final_distance_to_goal_m.to_bits(),
                    r.ticks_driven_by_planner,
                )
            })
            .collect()
    };
    assert_eq!(outcome(&runs[0].0), outcome(&runs[1].0));
    assert_eq!(runs[0].0.robots.len(), 8);
    let report = sim_bridge::replay::replay_file(&runs[0].1, None).unwrap();
    assert!(report.identical(), "{}", report.human());
    // Robots met: the replay compared commands planned among peers.
    assert!(runs[0].0.robots.iter().any(|r| r.min_clearance_m < 1.0));
    // Robots join and leave, and a standby takes over, in the replay where they did in the
    // run.
    for (k, file) in ["fleet/join_leave.toml", "fleet/planner_failover.toml"]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(format!("membership{k}.mcap"));
        let options = RunOptions {
            record: Some(path.clone()),
            ..RunOptions::default()
        };
        let s = run(&scenario(file), &options).unwrap();
        assert!(s.passed, "{file}: {}", s.human());
        let report = sim_bridge::replay::replay_file(&path, None).unwrap();
        assert!(report.identical(), "{file}: {}", report.human());
    }
}
