//! The controller scenarios over Zenoh: every file under `scenarios/humanoid`,
//! `scenarios/car` and `scenarios/indoor` passes its `[expect]` with clearance >= 0 for the
//! whole run; the plain
//! unicycle barrier's sticking point is reproduced and the look-ahead barrier passes; a car
//! passes a gap as wide as its body and reaches a goal inside its turning circle.

use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::time::Duration;
use tests::{scenario_path, within};

fn run_scenario(scenario: Scenario) -> Summary {
    within(Duration::from_secs(120), move || {
        run(&scenario, &RunOptions::default()).expect("run completes")
    })
}

#[test]
fn every_controller_scenario_passes_and_never_collides() {
    let mut ran = Vec::new();
    for dir in ["humanoid", "car", "indoor"] {
        for path in tests::scenario_files(dir) {
            let scenario = Scenario::from_file(&path).unwrap();
            let s = run_scenario(scenario);
            assert!(s.passed, "{}: {}", path.display(), s.human());
            for r in &s.robots {
                assert!(
                    r.min_clearance_m >= 0.0 && r.collision_ticks == 0,
                    "{}: {}",
                    path.display(),
                    s.human()
                );
            }
            ran.push(s.scenario.clone());
        }
    }
    for needed in [
        "humanoid/no_obstacle",
        "humanoid/single_obstacle",
        "humanoid/wall",
        "humanoid/moving_on_goal",
        "humanoid/approaching",
        "humanoid/u_trap",
        "car/no_obstacle",
        "car/single_obstacle",
        "car/wall",
        "car/moving_on_goal",
        "car/approaching",
        "car/head_on_symmetric",
        "car/gap_between_boxes",
        "car/low_box",
        "car/pole_forest",
        "indoor/corridor",
        "indoor/doorway",
        "indoor/l_corridor",
        "indoor/low_box",
        "indoor/pole_forest",
        "indoor/hidden_obstacle",
        "indoor/dead_end",
    ] {
        assert!(
            ran.iter().any(|r| r == needed),
            "scenario {needed} missing: {ran:?}"
        );
    }
}

fn car_single_obstacle_with(extra: &str, dynamics: &str) -> Summary {
    let text = std::fs::read_to_string(scenario_path("car/single_obstacle.toml"))
        .unwrap()
        .replace("alpha = 0.5\n", &format!("alpha = 0.5\n{extra}\n"))
        .replace(
            "dynamics = \"bicycle\"",
            &format!("dynamics = \"{dynamics}\""),
        );
    run_scenario(Scenario::from_toml("variant.toml", &text).unwrap())
}

/// Contract: with the plain distance barrier on the unicycle's centre, omega never enters
/// the constraint; the filter can only brake and the robot stalls in front of the obstacle
/// (safe, but stuck). The look-ahead barrier on the same world reaches the goal.
#[test]
fn plain_unicycle_barrier_sticks_and_look_ahead_passes() {
    for dynamics in ["unicycle", "bicycle"] {
        // The barrier alone: no way through the map to lead the nominal round early.
        let plain = car_single_obstacle_with(
            "unicycle_barrier = \"plain\"\npath_guidance = false",
            dynamics,
        );
        let r = &plain.robots[0];
        assert!(
            !plain.passed && r.min_clearance_m >= 0.0 && r.collision_ticks == 0,
            "{dynamics} plain: {}",
            plain.human()
        );
        // The unicycle stands where it braked. (The car, its nominal turning it round to
        // what lies behind it, edges off the obstacle, but not to its goal in time.)
        if dynamics == "unicycle" {
            assert!(
                r.stuck && r.final_distance_to_goal_m > 2.0,
                "{}",
                plain.human()
            );
        }

        let ahead = car_single_obstacle_with("unicycle_barrier = \"lookahead\"", dynamics);
        assert!(
            ahead.passed && ahead.robots[0].reached_goal,
            "{dynamics} look-ahead: {}",
            ahead.human()
        );
    }
}

/// Contract: without the diag(l^2, 1) weighting the look-ahead filter prefers braking to
/// turning, and stalled facing the obstacle; a unicycle now turns in place toward a way round
/// it once the way lies more than 90 degrees off its heading, and reaches its goal with
/// h >= 0 (`docs/local-planner.md`).
#[test]
fn an_unweighted_look_ahead_unicycle_turns_to_its_way() {
    let s = car_single_obstacle_with("weighted = false", "unicycle");
    let r = &s.robots[0];
    assert!(
        r.reached_goal && r.collision_ticks == 0 && r.min_clearance_m >= 0.0,
        "{}",
        s.human()
    );
}

/// Invariant: a static obstacle that slides into the lidar's blind zone is still avoided
/// (h >= 0 throughout). The memory is what does it: without the map and with the tracker's
/// timer off, the same run collides (the guard vets nothing here: the planner is trusted).
#[test]
fn blind_zone_memory_keeps_the_humanoid_off_a_low_box() {
    let scenario = Scenario::from_file(&scenario_path("humanoid/low_box_blind_zone.toml")).unwrap();
    let with_memory = run_scenario(scenario.clone());
    assert!(with_memory.passed, "{}", with_memory.human());
    assert!(
        with_memory.robots[0].min_clearance_m > 0.1,
        "{}",
        with_memory.human()
    );
    // The map, not the tracker's timer, remembers: with the timer off it still passes.
    let mut no_timer = scenario.clone();
    no_timer.planner.perception.memory_s = 0.0;
    let mapped = run_scenario(no_timer);
    assert!(mapped.passed, "{}", mapped.human());
    let mut forgetful = scenario;
    forgetful.planner.perception.memory_s = 0.0;
    forgetful.planner.map.enabled = false;
    forgetful.link.vet_nominal = false;
    let without = run_scenario(forgetful);
    assert!(
        without.robots[0].collision_ticks > 0,
        "without memory the box should be hit: {}",
        without.human()
    );
}

/// Contract (issue: every claim checked): the planner alone is safe. With the guard's vetting
/// off (`[link] vet_nominal = false`: the guard takes the planner's commands as they come)
/// every controller scenario still passes and never collides, so a planner regression cannot
/// hide behind the guard.
#[test]
fn every_controller_scenario_passes_with_the_guard_not_vetting() {
    let mut found = Vec::new();
    for dir in ["humanoid", "car", "indoor"] {
        for path in tests::scenario_files(dir) {
            let mut scenario = Scenario::from_file(&path).unwrap();
            scenario.link.vet_nominal = false;
            let s = run_scenario(scenario);
            let worst = s
                .robots
                .iter()
                .map(|r| r.min_clearance_m)
                .fold(f64::INFINITY, f64::min);
            let vetoes: u64 = s.robots.iter().map(|r| r.guard_vetoes).sum();
            println!(
                "{} unvetted: passed {}, clearance {worst:.3} m, vetoes {vetoes}",
                s.scenario, s.passed
            );
            assert_eq!(vetoes, 0, "{}: vetting was not off", s.scenario);
            let collided = s.robots.iter().any(|r| r.collision_ticks > 0);
            if !s.passed || collided {
                found.push(format!("{}: {}", path.display(), s.human()));
            }
        }
    }
    assert!(found.is_empty(), "{}", found.join("\n"));
}

fn car_gap_of(half_width_m: f64, barrier: &str) -> Summary {
    // The boxes' inner faces at +-half_width_m (the file's are at +-0.6).
    let centre = half_width_m + 0.5;
    let text = std::fs::read_to_string(scenario_path("car/gap_between_boxes.toml"))
        .unwrap()
        .replace("centre = [2.5, 1.1]", &format!("centre = [2.5, {centre}]"))
        .replace(
            "centre = [2.5, -1.1]",
            &format!("centre = [2.5, -{centre}]"),
        )
        .replace(
            "alpha = 0.5\n",
            &format!("alpha = 0.5\nunicycle_barrier = \"{barrier}\"\n"),
        );
    run_scenario(Scenario::from_toml("gap.toml", &text).unwrap())
}

/// Invariant and contract: the car's barriers (its centre, exact for the body, and its
/// look-ahead point, widened only for what lies ahead) take it through a gap 0.96 m wide (its
/// body 0.6 m, the margin 0.05 m a side, 0.13 m to spare each side) with h >= 0 throughout;
/// the look-ahead barrier widened by l (0.15 m) all round closes the same gap (its keep-out
/// is 0.5 m each side), and the car stops in front of it or goes round. (At 1.1 m the widened barrier
/// closed it only while map cells stood half a cell's diagonal outside the surface.)
#[test]
fn a_car_passes_a_gap_the_widened_look_ahead_barrier_closes() {
    let body = car_gap_of(0.48, "lookahead");
    let r = &body.robots[0];
    assert!(
        r.reached_goal && r.min_clearance_m >= 0.0 && r.collision_ticks == 0,
        "{}",
        body.human()
    );
    let widened = car_gap_of(0.48, "widened_lookahead");
    let r = &widened.robots[0];
    // Not through the gap (there its clearance is at most 0.48 - 0.3 m): it stops in front,
    // or its way goes round the boxes.
    assert!(
        (!r.reached_goal || r.min_clearance_m > 0.48 - 0.3)
            && r.min_clearance_m >= 0.0
            && r.collision_ticks == 0,
        "{}",
        widened.human()
    );
}

/// Contract: a car without reverse whose goal lies inside its turning circle (0.78 m radius
/// here) drives on until the arc through the goal is one its steering can follow, then takes
/// it; before, the look-ahead nominal asked a turn the steering could not give and the car
/// crept to a stop beside the goal.
#[test]
fn a_car_reaches_a_goal_inside_its_turning_circle() {
    for goal in ["[0.3, 0.5]", "[0.0, -0.6]", "[-0.8, 0.3]"] {
        let text = std::fs::read_to_string(scenario_path("car/no_obstacle.toml"))
            .unwrap()
            .replace("goal = [4.0, 0.8]", &format!("goal = {goal}"));
        let s = run_scenario(Scenario::from_toml("beside.toml", &text).unwrap());
        assert!(
            s.passed && s.robots[0].reached_goal,
            "goal {goal}: {}",
            s.human()
        );
    }
}
