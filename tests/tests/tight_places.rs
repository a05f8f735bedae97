//! Through tight places, closed loop: the shipped tight scenarios (`scenarios/tight/`) reach
//! their goals with no contact, and a generated field of small posts is crossed.
//!
//! Invariant: h >= 0 throughout (no collision tick, clearance >= 0); and where a way at least
//! the keep-out plus 0.1 m wide exists, the robot takes it and is not reported stuck.

use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::time::Duration;
use tests::{scenario_path, within};

fn run_file(name: &str) -> Summary {
    let scenario = Scenario::from_file(&scenario_path(name)).expect("scenario parses");
    within(Duration::from_secs(240), move || {
        run(&scenario, &RunOptions::default()).expect("run completes")
    })
}

/// Runs `name` and checks that it passes its own `[expect]` with no contact and no stall.
fn passes_without_contact(name: &str) -> Summary {
    let s = run_file(name);
    println!("{}", s.human());
    for r in &s.robots {
        assert_eq!(r.collision_ticks, 0, "{name}: {}", s.human());
        assert!(r.min_clearance_m >= 0.0, "{name}: {}", s.human());
        assert!(r.reached_goal && !r.stuck, "{name}: {}", s.human());
    }
    assert!(s.passed, "{name}: {}", s.human());
    s
}

/// A straight corridor 0.70 m wide (the humanoid's keep-out 0.6 m plus 0.1 m), blocks deep
/// enough that there is no way round: it stalled at the mouth while the way's grid grew the
/// walls by the footprint and the map's cells by half a diagonal.
#[test]
fn a_corridor_a_tenth_wider_than_the_keep_out_is_passed() {
    passes_without_contact("tight/corridor_070.toml");
}

/// Poles 0.06 m thin with 1.1 m gaps: the humanoid swung between gaps in front of the first
/// row until it reported itself stuck; with the way kept it goes straight through.
#[test]
fn a_forest_of_thin_poles_is_crossed_without_swinging() {
    let s = passes_without_contact("tight/thin_pole_forest.toml");
    assert!(s.robots[0].reversals <= 20, "{}", s.human());
}

/// A unicycle without reverse, parked facing away from its goal in a lane of posts: it must
/// turn where it stands. The look-ahead point's barriers held it at h = 0 between two posts.
#[test]
fn a_unicycle_turns_in_place_between_posts() {
    passes_without_contact("tight/unicycle_turn_in_place.toml");
}

/// The car through a chicane, with the planner's defaults and with the settings the shipped
/// car files carry: the same car either way.
#[test]
fn the_car_goes_through_a_chicane_with_and_without_the_shipped_settings() {
    let plain = passes_without_contact("tight/car_chicane.toml");
    let shipped = passes_without_contact("tight/car_chicane_shipped.toml");
    let (a, b) = (
        plain.robots[0].time_to_goal_s.unwrap_or(f64::INFINITY),
        shipped.robots[0].time_to_goal_s.unwrap_or(f64::INFINITY),
    );
    assert!((a - b).abs() <= 0.1 * a.max(b), "{a} s vs {b} s");
}

/// Fields of small posts drawn by `campaigns/tight.toml` (seeds 242 and 253), with a way
/// for the humanoid's keep-out plus 0.1 m: it stalled in both (`no_progress`) when the way
/// flipped between gaps and the grid closed gaps the barriers left open.
#[test]
fn the_humanoid_crosses_generated_post_fields_it_stalled_in() {
    let campaign =
        sim_bridge::campaign::Campaign::from_file(&tests::repo_root().join("campaigns/tight.toml"))
            .expect("campaign parses");
    let generate = campaign
        .generate
        .expect("the tight campaign draws its worlds");
    for seed in [242, 253] {
        let world = generate.world(seed).expect("world draws");
        assert!(world.toml.contains("single_integrator"), "seed {seed}");
        let scenario = world.scenario;
        let s = within(Duration::from_secs(240), move || {
            run(&scenario, &RunOptions::default()).expect("run completes")
        });
        let r = &s.robots[0];
        assert!(s.passed && r.reached_goal, "seed {seed}: {}", s.human());
        assert_eq!(r.collision_ticks, 0, "seed {seed}: {}", s.human());
    }
}
