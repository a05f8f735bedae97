//! Contract: a collision tick counts as the robot's fault (`collisions_at_fault`) when the
//! robot's own motion closed on the obstacle in that tick or the one before
//! (`collision_ticks_approaching`: in that tick); an obstacle running into a
//! robot at rest is a collision but not the robot's fault. Both in closed loop.

use sim_bridge::{run, RunOptions, Scenario};

fn run_text(text: &str) -> sim_bridge::summary::RobotSummary {
    let scenario = Scenario::from_toml("inline.toml", text).unwrap();
    let summary = run(&scenario, &RunOptions::default()).unwrap();
    summary.robots[0].clone()
}

#[test]
fn an_obstacle_running_into_a_robot_at_rest_is_not_the_robots_fault() {
    // The robot's goal is where it stands; a cart rolls through it at 0.5 m/s.
    let robot = run_text(
        r#"
name = "run-over"
duration_s = 6.0
stop_when_all_reached = false
[[world.obstacles]]
shape = "circle"
centre = [2.0, 0.0]
radius = 0.2
height = 1.0
waypoints = [[0.0, 2.0, 0.0], [4.0, -0.0, 0.0]]
[[robots]]
id = "g1"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [0.0, 0.0]
max_speed_mps = [0.05, 0.05]
[expect]
min_clearance_m = -10.0
max_collision_ticks = 1000
"#,
    );
    assert!(robot.collision_ticks > 10, "{robot:?}");
    assert_eq!(robot.collision_ticks_approaching, 0, "{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
}

#[test]
fn driving_into_an_obstacle_the_lidar_cannot_see_is_the_robots_fault() {
    // A 1 cm slab on the floor is removed with the floor: the planner drives straight over it.
    let robot = run_text(
        r#"
name = "slab"
duration_s = 8.0
[[world.obstacles]]
shape = "box"
centre = [1.2, 0.0]
size = [0.3, 1.0]
height = 0.01
[[robots]]
id = "g1"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [2.5, 0.0]
[expect]
min_clearance_m = -10.0
max_collision_ticks = 1000
"#,
    );
    assert!(robot.collision_ticks > 10, "{robot:?}");
    assert!(
        robot.collision_ticks_approaching > 0
            && robot.collision_ticks_approaching < robot.collision_ticks,
        "{robot:?}"
    );
    // At fault: every tick it closed in, and the ones just after (it stopped inside).
    assert!(
        robot.collisions_at_fault >= robot.collision_ticks_approaching
            && robot.collisions_at_fault <= robot.collision_ticks,
        "{robot:?}"
    );
}
