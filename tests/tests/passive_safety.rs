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

/// A run of `scenario` with the guard's passive safety at `mover_speed_mps` (0: off).
fn with_mover_speed(
    scenario: &Scenario,
    mover_speed_mps: f64,
) -> sim_bridge::summary::RobotSummary {
    let mut s = scenario.clone();
    s.link.guard_mover_speed_mps = mover_speed_mps;
    run(&s, &RunOptions::default()).unwrap().robots[0].clone()
}

/// Contract (issue: never at fault): in FALLBACK the guard takes what appears in free space
/// to come at the robot, so a person running at it is backed away from; with that estimate
/// off (every return static) the same trial ends in contact.
#[test]
fn a_runner_during_an_outage_is_backed_away_from() {
    let head_on =
        Scenario::from_file(&tests::scenario_path("link/runner_during_outage.toml")).unwrap();
    let off = with_mover_speed(&head_on, 0.0);
    let on = with_mover_speed(&head_on, 1.5);
    println!("head-on runner: off {off:?}\n on {on:?}");
    assert!(off.collision_ticks > 0, "{off:?}");
    assert_eq!(on.collision_ticks, 0, "{on:?}");
    assert!(on.reached_goal, "{on:?}");
    // Crossing at a slant: with the estimate off the guard walks into the runner.
    let slant = Scenario::from_toml(
        "slant.toml",
        &std::fs::read_to_string(tests::scenario_path("link/runner_during_outage.toml"))
            .unwrap()
            .replace("centre = [5.0, 0.15]", "centre = [5.0, 1.5]")
            .replace(
                "waypoints = [[1.0, 5.0, 0.15], [7.667, -3.0, 0.15]]",
                "waypoints = [[1.0, 5.0, 1.5], [6.590, -1.0, -1.5]]",
            )
            .replace(
                "max_collision_ticks = 0",
                "max_collision_ticks = 1000\nmin_clearance_m = -1.0",
            )
            .replace("min_clearance_m = 0.0\n", ""),
    )
    .unwrap();
    let off = with_mover_speed(&slant, 0.0);
    let on = with_mover_speed(&slant, 1.5);
    println!("slanting runner: off {off:?}\n on {on:?}");
    assert!(off.collisions_at_fault > 0, "{off:?}");
    assert_eq!(on.collisions_at_fault, 0, "{on:?}");
}

/// Contract (issue: never at fault): a car without reverse that something runs into where
/// it stands does not drive deeper into it (the guard, vetting, lets nothing close on what
/// the footprint touches), and once the thing has gone on the car drives to its goal (what
/// ran over it is not left in its maps under its own body). Giving way is off here, so the
/// cart meets the car head-on.
#[test]
fn a_car_run_over_where_it_stands_is_not_at_fault_and_drives_on() {
    let robot = run_text(
        r#"
name = "car-run-over"
duration_s = 30.0
[[world.obstacles]]
name = "cart"
shape = "circle"
centre = [4.0, 0.05]
radius = 0.25
height = 0.5
waypoints = [[0.0, 4.0, 0.05], [12.0, -2.0, 0.05]]
[[robots]]
id = "car1"
dynamics = "bicycle"
start = [0.0, 0.0]
goal = [3.0, 0.0]
goal_tolerance_m = 0.25
radius_m = 0.3
max_speed_mps = [0.6, 0.6]
wheelbase_m = 0.33
max_steer_deg = 23.0
lookahead_m = 0.15
lidar = "car"
[expect]
min_clearance_m = -10.0
max_collision_ticks = 10000
reach_goal_within_s = 30.0
[planner.controller]
alpha = 0.5
give_way_s = 0.0
[planner.perception]
lidar_azimuth_step_deg = 1.0
blind_range_m = 0.3
floor_band = 0.05
"#,
    );
    println!("{robot:?}");
    assert!(robot.collision_ticks > 10, "{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
}

/// Contract (issue: never at fault): a car gives way to what comes at it. In
/// `car/approaching` the rover's path crosses the car's goal; giving way, the car steps
/// aside early and passes with room, where without it the car brakes in the rover's path
/// and squeezes by (or is run into).
#[test]
fn a_car_gives_way_to_an_oncoming_rover() {
    let text = std::fs::read_to_string(tests::scenario_path("car/approaching.toml")).unwrap();
    let on = run_text(&text);
    let off = run_text(&text.replace("alpha = 0.5", "alpha = 0.5\ngive_way_s = 0.0"));
    println!("giving way: {on:?}\nnot giving way: {off:?}");
    assert!(on.reached_goal && on.collision_ticks == 0, "{on:?}");
    assert!(on.min_clearance_m >= 0.3, "{on:?}");
    assert!(off.min_clearance_m < 0.1, "{off:?}");
}

/// One trial of the shipped campaign (`sim-bridge run FILE --randomize --seed S --campaign
/// campaigns/default.toml`), with the planner's mover lead set to `lead_s`.
fn campaign_trial(file: &str, seed: u64, lead_s: f64) -> sim_bridge::summary::RobotSummary {
    let campaign = sim_bridge::campaign::Campaign::from_file(
        &tests::repo_root().join("campaigns/default.toml"),
    )
    .unwrap();
    let scenario = Scenario::from_file(&tests::scenario_path(file)).unwrap();
    let (mut trial, faults) =
        sim_bridge::batch::randomize_with(&scenario, seed, &campaign.randomize).unwrap();
    trial.planner.controller.mover_lead_s = lead_s;
    let options = RunOptions {
        faults,
        ..RunOptions::default()
    };
    run(&trial, &options).unwrap().robots[0].clone()
}

/// Contract (issue: never at fault): the planner avoids a pedestrian where it will be when
/// the command acts (`mover_lead_s = 0.1`; off by default), not where the frame saw it. Fleeing a fast
/// walker's lagging image, the robot stepped into the walker's true path: these campaign
/// trials (pedestrians crossing at up to 1.2 m/s) were at fault with the lead at 0 until the
/// planner also stepped out of walkers' swept paths (`safety::sweep`) and kept walkers
/// beside walls as walkers; with the lead they stay clear.
#[test]
fn a_pedestrian_is_avoided_where_it_will_be() {
    let trials = [
        ("humanoid/no_obstacle.toml", 2509),
        ("humanoid/low_box_blind_zone.toml", 2635),
        ("humanoid/moving_on_goal.toml", 2380),
    ];
    for (file, seed) in trials {
        let with = campaign_trial(file, seed, 0.1);
        println!("{file} seed {seed}: lead 0.1 {with:?}");
        assert_eq!(with.collisions_at_fault, 0, "{file} seed {seed}: {with:?}");
    }
}

/// Contract (issue: never at fault): something faster than the robot coming at it is
/// stepped aside from, not run ahead of (`safety::sweep`): the planner leaves a walker's
/// path sideways, keeping a walker that passes beside a person standing still as a walker,
/// and the guard in FALLBACK steps aside from a runner on its line. Each of these campaign
/// trials (default settings) was at fault before: the robot fled along the walker's way
/// and was overtaken (moving_on_goal 9: 6 ticks, runner 127: 11 ticks, -0.36 m).
#[test]
fn what_comes_at_the_robot_faster_than_it_is_stepped_aside_from() {
    for (file, seed) in [
        ("humanoid/moving_on_goal.toml", 9),
        ("link/runner_during_outage.toml", 127),
        ("link/runner_during_outage.toml", 255),
    ] {
        let robot = campaign_trial(file, seed, 0.0);
        println!("{file} seed {seed}: {robot:?}");
        assert_eq!(
            robot.collisions_at_fault, 0,
            "{file} seed {seed}: {robot:?}"
        );
        // Runner 255: since the guard's way is searched on the 0.05 m lattice (issue 37) the
        // runner catches the guard as it steps aside, with the robot never closing on it.
        if seed != 255 {
            assert_eq!(robot.collision_ticks, 0, "{file} seed {seed}: {robot:?}");
        } else {
            assert_eq!(
                robot.collision_ticks_approaching, 0,
                "{file} seed {seed}: {robot:?}"
            );
        }
    }
}

/// Contract: the pieces a corridor's walls break into at grazing view slide along the
/// walls as the robot moves; they are not runners to flee (their way is the wall). With
/// them taken for runners the robot shuttled back and forth in the corridor and never
/// arrived.
#[test]
fn pieces_of_a_corridor_wall_are_not_fled_from() {
    let robot = campaign_trial("link/corridor_outage.toml", 183, 0.0);
    println!("{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
    assert_eq!(robot.collision_ticks, 0, "{robot:?}");
}

/// Contract (issue: never at fault): a mover lost from view coasts on only while nothing
/// shows it is not there. Rounding the end of the screen in `indoor/hidden_obstacle` 803,
/// the pieces the screen's face broke into slid along it, were lost at its end and coasted
/// on at the robot at up to 1.7 m/s; fleeing them, the humanoid stepped into a walker
/// coming up behind it (26 ticks at fault, -0.35 m). Dropped once this frame's rays pass
/// through their place, they leave the walker the only mover, and it is kept clear of.
#[test]
fn a_coasting_mover_whose_place_is_seen_empty_is_not_fled_from() {
    let robot = campaign_trial("indoor/hidden_obstacle.toml", 803, 0.0);
    println!("{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
    assert_eq!(robot.collision_ticks, 0, "{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
}

/// Contract (issue: never at fault): zero ticks at fault in these campaign trials, each at
/// fault before (ticks in brackets):
/// - a walker passing 0.35 m from a wall's end is a walker, though its ring holds the wall:
///   it walked into space the map had seen free (`indoor/doorway` 2757 [64]; before, it
///   stood for static map cells and walked into the robot; `humanoid/no_obstacle` 2509 [15]);
/// - a robot already inside a walker's path is not sent across its front when its own side
///   is walled (`indoor/pole_forest` 2601 [3], `humanoid/low_box_blind_zone` 2731 [14] and
///   2987 [3]);
/// - the guard in FALLBACK, an obstacle close behind it and a walker coming faster than it
///   can back away, steps out of the walker's path rather than backing along it
///   (`link/lossy_wifi` 2909 [9]);
/// - a walker that runs into a car at rest and is lost against its body coasts on, and
///   neither the planner nor the guard (swinging its look-ahead point off the walker's
///   returns) drives the car toward a walker reaching it (`car/approaching` 2033 [4]).
#[test]
fn walkers_beside_walls_and_against_the_body_are_not_driven_into() {
    for (file, seed) in [
        ("indoor/doorway.toml", 2757),
        ("humanoid/no_obstacle.toml", 2509),
        ("indoor/pole_forest.toml", 2601),
        ("humanoid/low_box_blind_zone.toml", 2731),
        ("humanoid/low_box_blind_zone.toml", 2987),
        ("car/approaching.toml", 2033),
        ("link/lossy_wifi.toml", 2909),
    ] {
        let robot = campaign_trial(file, seed, 0.0);
        println!("{file} seed {seed}: {robot:?}");
        assert_eq!(
            robot.collisions_at_fault, 0,
            "{file} seed {seed}: {robot:?}"
        );
        // In `car/approaching` 2033 the rover runs over the car where it stands (not its
        // fault) and leaves it turned away and hemmed in: the goal is not asked of it.
        if file != "car/approaching.toml" {
            assert!(robot.reached_goal, "{file} seed {seed}: {robot:?}");
        }
    }
}

/// Contract (issue: never at fault): the guard in charge, caught in the path of a walker
/// coming faster than it can back away, steps aside as well as it can when stepping aside
/// cannot keep every barrier either, as long as that keeps off everything as it stands. In
/// `link/runner_during_outage` 2434 (the link out for the whole run) a pedestrian at 1.1 m/s
/// came at the humanoid along its own line; neither set of barriers was feasible, the guard
/// took the one that backs away, ran along the pedestrian's path at 0.5 m/s and was caught
/// there, moving (17 ticks at fault once the map's cells stopped growing where their
/// surface is seen in place; taking the sidestep whatever it hit put 6 other trials at
/// fault).
#[test]
fn a_guard_that_cannot_outrun_a_walker_steps_out_of_its_path() {
    let robot = campaign_trial("link/runner_during_outage.toml", 2434, 0.0);
    println!("{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
}

/// Contract (issue: never at fault): a walker lost against the robot's body (nearer than the
/// lidar's minimum range, it returns nothing) is not driven into, by the planner or by the
/// guard in charge. The planner does not judge a coasting track against the body seen
/// through (`coasting::CoastCheck::drop_seen_empty`) and stands while a trusted mover lost
/// against its body can still be passing (`movers::lost_against_body`); the guard in charge
/// stands for 2 s after something that walked in touched the footprint and went from view
/// (`onboard::guard`). In `link/planner_crash` 2336 a walker at 1.2 m/s crosses the
/// humanoid's way during a lossy spell after the planner's restart and catches the robot in
/// FALLBACK, where the guard drove sideways into it (9 ticks at fault) until it stood for
/// what it had lost. (Before the clock held for the restart, where the restarted planner's
/// first frame landed depended on the machine's load, and only some runs met the walker.)
#[test]
fn a_walker_lost_inside_the_body_is_not_driven_into() {
    // Since the way through the map is searched on the barriers' own keep-out (issue 37),
    // this trial's walker no longer reaches the robot; the contract is checked all the same.
    let robot = campaign_trial("link/planner_crash.toml", 2336, 0.0);
    println!("{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
}

/// Contract: in simulated time a run with a planner crash repeats, whatever the machine's
/// load: the clock holds while the crashed planner's token leaves the agent and until the
/// agent reaches the restarted planner and it holds the goal. Under load, 2336 met its
/// walker in one of two ways (22 or 47 contact ticks) from one run to the next.
#[test]
fn a_run_with_a_planner_crash_repeats() {
    let outcome = |r: &sim_bridge::summary::RobotSummary| {
        (
            r.time_to_goal_s.map(f64::to_bits),
            r.min_clearance_m.to_bits(),
            r.ticks_driven_by_planner,
            r.collision_ticks,
            r.fallback_engagements,
            r.lockstep_timeouts,
        )
    };
    let first = campaign_trial("link/planner_crash.toml", 2336, 0.0);
    assert_eq!(first.planner_sessions, 2, "{first:?}");
    for _ in 0..2 {
        let again = campaign_trial("link/planner_crash.toml", 2336, 0.0);
        assert_eq!(outcome(&again), outcome(&first), "{again:?}\n{first:?}");
    }
}

/// Contract (issue: never at fault): the onboard guard vetting the planner's command only
/// takes motion away (`safety::contact::no_more_than_asked`). In `car/single_obstacle` 441 a
/// walker at 1.1 m/s overtook the car and passed through its body; the planner asked the car
/// to stand (or to turn where it stood, which a car cannot), and the guard, still seeing the
/// walker's returns behind, drove it forward out of them into the walker (11 ticks at fault).
#[test]
fn a_car_overtaken_by_a_walker_is_not_driven_on_into_it_by_its_guard() {
    let robot = campaign_trial("car/single_obstacle.toml", 441, 0.0);
    println!("{robot:?}");
    assert_eq!(robot.collisions_at_fault, 0, "{robot:?}");
    assert!(robot.reached_goal, "{robot:?}");
}
