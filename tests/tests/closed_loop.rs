//! The first closed loop over real Zenoh sessions in one process: simulator -> agent ->
//! planner -> agent -> simulator, each with its own session on 127.0.0.1.

use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::time::Duration;
use tests::{scenario_path, within};

fn run_file(relative: &str) -> Summary {
    let scenario = Scenario::from_file(&scenario_path(relative)).expect("scenario parses");
    within(Duration::from_secs(120), move || {
        run(&scenario, &RunOptions::default()).expect("run completes")
    })
}

fn run_text(text: &str) -> Summary {
    let scenario = Scenario::from_toml("inline.toml", text).expect("scenario parses");
    within(Duration::from_secs(120), move || {
        run(&scenario, &RunOptions::default()).expect("run completes")
    })
}

/// Contract: the single-obstacle experiment reaches its goal without touching the pole, and
/// every tick is driven by a command computed from a lidar frame that went through Zenoh.
#[test]
fn single_obstacle_reaches_goal_safely_through_zenoh() {
    let s = run_file("humanoid/single_obstacle.toml");
    assert!(s.passed, "{}", s.human());
    let r = &s.robots[0];
    assert!(
        r.reached_goal && r.min_clearance_m > 0.0 && r.collision_ticks == 0,
        "{}",
        s.human()
    );
    assert!(r.lidar_frames_published > 50, "{}", s.human());
    assert!(
        r.commands_applied >= r.lidar_frames_published - 1,
        "{}",
        s.human()
    );
    assert_eq!(r.ticks_driven_by_planner, r.ticks, "{}", s.human());
    assert_eq!(r.lockstep_timeouts, 0);
    assert_eq!(r.missing_actuations, 0);
    assert!(r.latency_ms.p50 > 0.0 && r.latency_ms.max >= r.latency_ms.p99);
    assert!(s.perception_us.p50 > 0.0 && s.qp_us.p50 > 0.0);
    // The filter acted: the pole sits on the straight line, and the robot went round it.
    assert!(r.min_clearance_m < 0.5, "{}", s.human());
}

#[test]
fn no_obstacle_reaches_goal() {
    let s = run_file("humanoid/no_obstacle.toml");
    assert!(s.passed, "{}", s.human());
    assert!(s.robots[0].reached_goal);
    assert_eq!(s.qp_infeasible, 0);
}

/// Contract: on the simulated clock two runs of one scenario are identical.
#[test]
fn simulated_clock_is_deterministic() {
    let a = run_file("humanoid/single_obstacle.toml");
    let b = run_file("humanoid/single_obstacle.toml");
    let (ra, rb) = (&a.robots[0], &b.robots[0]);
    assert_eq!(ra.time_to_goal_s, rb.time_to_goal_s);
    assert_eq!(ra.min_clearance_m, rb.min_clearance_m);
    assert_eq!(ra.final_distance_to_goal_m, rb.final_distance_to_goal_m);
    assert_eq!(ra.commands_applied, rb.commands_applied);
}

/// Contract: a goal inside an obstacle cannot be reached; the run says so and the robot
/// still never touches the obstacle.
#[test]
fn unreachable_goal_fails_by_name_and_stays_safe() {
    let text = std::fs::read_to_string(scenario_path("humanoid/single_obstacle.toml"))
        .unwrap()
        .replace("goal = [2.5, 0.0]", "goal = [1.3, 0.05]")
        .replace("duration_s = 30.0", "duration_s = 12.0")
        .replace("reach_goal_within_s = 20.0", "reach_goal_within_s = 10.0");
    let s = run_text(&text);
    assert!(!s.passed);
    assert!(
        s.failures
            .iter()
            .any(|f| f.contains("did not reach its goal")),
        "{:?}",
        s.failures
    );
    assert!(s.robots[0].min_clearance_m > 0.0, "{}", s.human());
}

fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

/// Invariant h >= 0 in closed loop: across seeded random worlds of poles and boxes near the
/// straight path, the robot's footprint never overlaps a true obstacle at any tick.
#[test]
fn random_worlds_never_collide() {
    let mut state = 0x5eed_u64;
    let trials: u64 = std::env::var("CBF_RANDOM_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12);
    let mut reached = 0;
    for trial in 0..trials {
        let mut obstacles = String::new();
        let n = 1 + (lcg(&mut state) * 3.0) as usize;
        for _ in 0..n {
            let x = 1.0 + lcg(&mut state) * 2.0;
            let y = -0.6 + lcg(&mut state) * 1.2;
            if lcg(&mut state) < 0.5 {
                let r = 0.1 + lcg(&mut state) * 0.25;
                obstacles += &format!("[[world.obstacles]]\nshape = \"circle\"\ncentre = [{x}, {y}]\nradius = {r}\n\n");
            } else {
                let (l, w) = (0.2 + lcg(&mut state) * 0.3, 0.2 + lcg(&mut state) * 0.3);
                let yaw = lcg(&mut state) * 90.0;
                obstacles += &format!(
                    "[[world.obstacles]]\nshape = \"box\"\ncentre = [{x}, {y}]\nsize = [{l}, {w}]\nyaw_deg = {yaw}\n\n"
                );
            }
        }
        // Alternate the humanoid and the car (bicycle, no reverse, car lidar, alpha 0.5).
        let robot = if trial % 2 == 0 {
            "dynamics = \"single_integrator\"\n".to_owned()
        } else {
            "dynamics = \"bicycle\"\nradius_m = 0.3\nmax_speed_mps = [0.6, 0.6]\nmax_omega_radps = 1.5\n\
goal_tolerance_m = 0.25\nlidar = \"car\"\n\n[planner.controller]\nalpha = 0.5\n\n\
             [planner.perception]\nfloor_band = 0.05\n"
                .to_owned()
        };
        let text = format!(
            "name = \"random-{trial}\"\nduration_s = 20.0\nseed = {trial}\n\n{obstacles}\
             [expect]\nmin_clearance_m = 0.0\n\n\
             [[robots]]\nid = \"g1\"\nstart = [0.0, 0.0]\ngoal = [4.0, 0.0]\n{robot}"
        );
        let s = run_text(&text);
        let r = &s.robots[0];
        assert_eq!(
            r.collision_ticks,
            0,
            "trial {trial}:\n{text}\n{}",
            s.human()
        );
        assert!(
            r.min_clearance_m >= 0.0,
            "trial {trial}:\n{text}\n{}",
            s.human()
        );
        assert!(r.commands_applied > 0);
        eprintln!(
            "trial {trial}: min clearance {:.3} m, reached {}",
            r.min_clearance_m, r.reached_goal
        );
        reached += u64::from(r.reached_goal);
    }
    // Obstacles within 0.6 m of a 4 m path leave it passable: a filter that only brakes
    // would be safe here and reach nothing.
    println!("random worlds: {reached} of {trials} reached their goal");
    assert!(
        reached * 4 >= trials * 3,
        "only {reached} of {trials} random worlds reached their goal"
    );
}
