//! The local map against ground truth, and the guard alone on its own map.
//!
//! Truth: over the indoor scenes, along the trajectories their runs drive, the map is fed the
//! simulator's lidar (noise, sway) and judged against the world: the share of obstacle surface
//! in the lidar's view (and returned from at least once) that it holds (>= 99%), and the share
//! of free cells within 2 m ahead of the robot that it wrongly holds (<= 1%). Closed loop: with the planner cut off for the
//! whole run, the guard alone never touches a static obstacle in any humanoid, car or indoor
//! scene; a planner that restarts mid-run cannot drive the robot into the U's wall.

use localmap::{LocalMap, MapConfig};
use nalgebra::{Isometry2, Point2, Vector2};
use offboard::perception::lidar_to_base;
use onboard::link::LinkFault;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim_bridge::lidar::LidarModel;
use sim_bridge::world::World;
use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::time::Duration;
use tests::{scenario_path, within};

fn run_with(scenario: Scenario, options: RunOptions) -> Summary {
    within(Duration::from_secs(180), move || {
        run(&scenario, &options).expect("run completes")
    })
}

/// The robot's poses (x, y, yaw) every `every` ticks of the run of `name`.
fn trajectory(name: &str, every: usize) -> (Scenario, Vec<[f64; 4]>) {
    let scenario = Scenario::from_file(&scenario_path(name)).unwrap();
    let dir = std::env::temp_dir().join(format!("cbf-map-truth-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join(name.replace('/', "_") + ".csv");
    let options = RunOptions {
        trace: Some(trace.clone()),
        ..RunOptions::default()
    };
    run_with(scenario.clone(), options);
    let text = std::fs::read_to_string(&trace).unwrap();
    let poses = text
        .lines()
        .skip(1)
        .step_by(every)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
            Some([num(0)?, num(2)?, num(3)?, num(4)?])
        })
        .collect();
    (scenario, poses)
}

/// Points on each obstacle's outline, 2 cm apart, with the obstacle's height.
fn outline(world: &World) -> Vec<([f64; 2], f64, usize)> {
    let mut out = Vec::new();
    for (i, o) in world.obstacles.iter().enumerate() {
        let (c, yaw) = (o.centre, o.yaw_rad());
        let local: Vec<[f64; 2]> = match o.box_size_m() {
            Some([l, w]) => {
                let mut v = Vec::new();
                let (nl, nw) = ((l / 0.02) as usize, (w / 0.02) as usize);
                for k in 0..=nl {
                    let x = -l / 2.0 + l * k as f64 / nl as f64;
                    v.push([x, -w / 2.0]);
                    v.push([x, w / 2.0]);
                }
                for k in 0..=nw {
                    let y = -w / 2.0 + w * k as f64 / nw as f64;
                    v.push([-l / 2.0, y]);
                    v.push([l / 2.0, y]);
                }
                v
            }
            None => {
                let r = o.bounding_radius_m;
                let n = ((std::f64::consts::TAU * r / 0.02) as usize).max(8);
                (0..n)
                    .map(|k| {
                        let a = std::f64::consts::TAU * k as f64 / n as f64;
                        [r * a.cos(), r * a.sin()]
                    })
                    .collect()
            }
        };
        let (s, co) = yaw.sin_cos();
        out.extend(local.into_iter().map(|[x, y]| {
            (
                [c[0] + co * x - s * y, c[1] + s * x + co * y],
                o.height_m,
                i,
            )
        }));
    }
    out
}

/// Whether the lidar at `lidar` sees the outline point `p` (height `h`): some beam
/// elevation reaches it below its top before hitting anything else.
fn in_view(world: &World, lidar_model: &LidarModel, lidar: [f64; 3], p: [f64; 2], h: f64) -> bool {
    let (dx, dy) = (p[0] - lidar[0], p[1] - lidar[1]);
    let range = dx.hypot(dy);
    // Well inside the map's window (8 m square round the robot): what was returned from
    // near its edge may have fallen outside it when it came.
    let half = 0.5 * MapConfig::default().extent_m - 0.5;
    if range < 0.3 || dx.abs() > half || dy.abs() > half {
        return false;
    }
    let lo = lidar_model
        .elevations_rad
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let hi = lidar_model
        .elevations_rad
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    [0.1, 0.3, 0.5, 0.7, 0.9].iter().any(|f| {
        let z = 0.15 + f * (h.min(1.8) - 0.15);
        let el = ((z - lidar[2]) / range).atan();
        if el < lo || el > hi {
            return false;
        }
        let d = ((z - lidar[2]).powi(2) + range * range).sqrt();
        let dir = [dx / d, dy / d, (z - lidar[2]) / d];
        // Just short of the surface: the point's own obstacle is not in the way.
        world
            .cast(lidar, dir, d - 0.03)
            .is_none_or(|hit| hit >= d - 0.03)
    })
}

#[test]
fn the_map_holds_what_is_in_view_and_little_else() {
    let lidar_model = LidarModel::humanoid();
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let (mut surface_in_view, mut surface_held) = (0usize, 0usize);
    let (mut free_ahead, mut free_held) = (0usize, 0usize);
    let mut frames = 0usize;
    for name in [
        "indoor/corridor.toml",
        "indoor/doorway.toml",
        "indoor/l_corridor.toml",
        "indoor/low_box.toml",
        "indoor/pole_forest.toml",
        "indoor/hidden_obstacle.toml",
    ] {
        // The lidar runs at 20 Hz on a 50 Hz control loop: every 2.5 ticks; take every 3rd.
        let (scenario, poses) = trajectory(name, 3);
        let mut world = World::from_specs(&scenario.world.obstacles);
        world.set_time(0.0);
        let samples = outline(&world);
        // Which outline points a return has come from (within a cell), in any frame so far:
        // what the map has been told of. The sensor's density (3 deg: 16 cm at 3 m) is not
        // the map's to judge.
        let mut seen = vec![false; samples.len()];
        let mut map = LocalMap::new(MapConfig::default());
        let mut base = Vec::new();
        let mount = lidar_model.base_from_lidar.translation_m;
        for (k, &[t, x, y, yaw]) in poses.iter().enumerate() {
            let raw = lidar_model.scan(&world, [x, y, yaw], t, &mut rng);
            lidar_to_base(&raw, &lidar_model.base_from_lidar, &mut base);
            let pose = Isometry2::new(Vector2::new(x, y), yaw);
            map.update(&base, &pose, mount, t);
            frames += 1;
            let cell = |p: [f64; 2]| ((p[0] / 0.05).floor() as i64, (p[1] / 0.05).floor() as i64);
            let hits: std::collections::HashSet<(i64, i64)> = base
                .iter()
                .filter(|b| b[2] >= 0.15 && b[2] <= 1.8)
                .map(|b| {
                    let q = pose * Point2::new(b[0], b[1]);
                    cell([q.x, q.y])
                })
                .collect();
            for (flag, &(p, _, _)) in seen.iter_mut().zip(&samples) {
                let (cx, cy) = cell(p);
                *flag |= (-1..=1).any(|i| (-1..=1).any(|j| hits.contains(&(cx + i, cy + j))));
            }
            // Judge every 4th frame (the map needs a few frames to fill in).
            if k < 4 || k % 4 != 0 {
                continue;
            }
            let lidar = [x, y, mount[2]];
            for (&(p, h, _), _) in samples.iter().zip(&seen).filter(|(_, s)| **s) {
                if in_view(&world, &lidar_model, lidar, p, h) {
                    surface_in_view += 1;
                    // Within one cell of the true surface, inside or out.
                    let held = (-1..=1).any(|i| {
                        (-1..=1).any(|j| {
                            map.is_occupied(&Point2::new(
                                p[0] + 0.05 * f64::from(i),
                                p[1] + 0.05 * f64::from(j),
                            ))
                        })
                    });
                    surface_held += usize::from(held);
                }
            }
            let (s, c) = yaw.sin_cos();
            for i in 6..=40 {
                for j in -20..=20 {
                    let (bx, by) = (0.05 * f64::from(i), 0.05 * f64::from(j));
                    let p = [x + c * bx - s * by, y + s * bx + c * by];
                    // Truly free: a cell and a half from every surface.
                    let clear = world.obstacles.iter().all(|o| o.signed_distance(p) > 0.075);
                    if clear {
                        free_ahead += 1;
                        free_held += usize::from(map.is_occupied(&Point2::new(p[0], p[1])));
                    }
                }
            }
        }
    }
    let held = surface_held as f64 / surface_in_view.max(1) as f64;
    let wrong = free_held as f64 / free_ahead.max(1) as f64;
    println!(
        "map truth over {frames} frames: {:.2}% of {surface_in_view} surface points in view held, \
         {:.3}% of {free_ahead} free cells within 2 m ahead held",
        100.0 * held,
        100.0 * wrong
    );
    assert!(frames >= 300, "{frames} frames");
    assert!(surface_in_view > 10_000, "{surface_in_view}");
    assert!(held >= 0.99, "surface held {:.4}", held);
    assert!(wrong <= 0.01, "free held {:.4}", wrong);
}

/// Invariant, closed loop: h >= 0 on every obstacle with only the onboard guard driving (its
/// map, its way through it, and passive safety: what appears in free space is taken to come
/// at the robot at 1.5 m/s), in every humanoid, car and indoor scene, people walking in too.
#[test]
fn the_guard_alone_never_touches_an_obstacle() {
    let mut ran = 0;
    for dir in ["humanoid", "car", "indoor"] {
        for path in tests::scenario_files(dir) {
            let scenario = Scenario::from_file(&path).unwrap();
            let options = RunOptions {
                faults: vec![LinkFault::parse("outage@0+1000").unwrap()],
                ..RunOptions::default()
            };
            let s = run_with(scenario, options);
            let r = &s.robots[0];
            println!(
                "{}: guard alone: clearance {:.3} m, collision ticks {}, reached {}",
                path.display(),
                r.min_clearance_m,
                r.collision_ticks,
                r.reached_goal
            );
            assert_eq!(r.ticks_driven_by_planner, 0, "{}", s.human());
            assert!(
                r.collision_ticks == 0 && r.min_clearance_m >= 0.0,
                "{}: {}",
                path.display(),
                s.human()
            );
            ran += 1;
        }
    }
    assert!(ran >= 20, "{ran} scenes");
}

/// Invariant: a planner that restarts mid-run (a new session, an empty map) cannot drive the
/// robot into what it has not seen yet: the guard's map vetoes it.
#[test]
fn a_restarted_planner_does_not_drive_into_the_u() {
    let scenario = Scenario::from_file(&scenario_path("humanoid/u_trap.toml")).unwrap();
    let options = RunOptions {
        faults: vec![LinkFault::parse("crash@1+5").unwrap()],
        ..RunOptions::default()
    };
    let s = run_with(scenario, options);
    let r = &s.robots[0];
    assert!(r.planner_sessions >= 2, "{}", s.human());
    assert!(
        r.collision_ticks == 0 && r.min_clearance_m >= 0.0,
        "{}",
        s.human()
    );
}

/// Contract: the nominal's way through the map holds steady through a corridor about as wide
/// as the robot (`localmap::PathFinder::steady_carrot`). On the 0.1 m guidance grid the
/// lidar's noise opens and closes the 1.0 m corridor, and the humanoid turned back and forth
/// at its mouth until it was stuck: these campaign trials missed their goals before.
#[test]
fn a_corridor_the_grid_flickers_shut_is_not_turned_back_from() {
    reach_without_contact(&[
        ("indoor/corridor.toml", 2115),
        ("indoor/corridor.toml", 2243),
        ("link/corridor_outage.toml", 2234),
    ]);
}

/// Contract: the humanoid rounds the inner corner of an L-shaped corridor. The way through
/// the map hugs the corner, and the line to its carrot runs through the corner's cells; the
/// head-on tie-break then shifted the cell on that line to the right, which pushed the
/// robot round the wrong side, into the wall, where it stopped. These campaign trials of
/// `indoor/l_corridor` stopped there (3.3 to 3.4 m short) until the tie-break was kept to
/// whole obstacles.
#[test]
fn the_inner_corner_of_an_l_is_rounded() {
    reach_without_contact(&[
        ("indoor/l_corridor.toml", 2279),
        ("indoor/l_corridor.toml", 2631),
        ("indoor/l_corridor.toml", 2247),
        ("indoor/l_corridor.toml", 2791),
    ]);
}

/// Contract: the way through the map goes through a gap only where the barriers leave the
/// robot room with some to spare. A pole's tracked circle (the envelope of its views) is
/// about twice the pole, and breathes by centimetres from frame to frame; the grid blocked
/// it short of the barrier's safety margin, and the humanoid was led into gaps it could not
/// pass, turning between them until it was stuck. These campaign trials of
/// `indoor/pole_forest` stopped 3.6 to 5.6 m short until the grid blocked a tracked circle
/// as its barrier does, and half a guidance cell more.
#[test]
fn a_gap_the_barriers_barely_leave_open_is_not_led_into() {
    reach_without_contact(&[
        ("indoor/pole_forest.toml", 74),
        ("indoor/pole_forest.toml", 426),
    ]);
}

/// Contract: a detour is progress. Round the L's inner block on the outside, the humanoid
/// goes no nearer its goal in a straight line for more than `no_progress_s` (15 s); this
/// campaign trial was reported stuck (`no_progress`) 4.7 m short, on its way, until the
/// stall clock also counted the way left along the path the guidance found.
#[test]
fn a_detour_round_a_block_is_not_a_stall() {
    reach_without_contact(&[("indoor/l_corridor.toml", 264)]);
}

/// Contract: in a dead end the robot stops, stays stopped and says so (`stuck`, reason
/// `no_progress`). The walls round it, clustered as one, make a circle round the robot's own
/// centre whose estimate slides as the view changes; taken for a mover holding the robot up,
/// it restarted the stall clock, and this campaign trial ended `stuck: false` (the robot
/// creeping along the passage) until such circles were no longer counted.
#[test]
fn a_dead_end_is_reported_stuck_though_its_walls_seem_to_move() {
    let campaign = sim_bridge::campaign::Campaign::from_file(
        &tests::repo_root().join("campaigns/default.toml"),
    )
    .unwrap();
    let scenario = Scenario::from_file(&scenario_path("indoor/dead_end.toml")).unwrap();
    let (trial, faults) =
        sim_bridge::batch::randomize_with(&scenario, 2148, &campaign.randomize).unwrap();
    let options = RunOptions {
        faults,
        ..RunOptions::default()
    };
    let summary = run_with(trial, options);
    let robot = &summary.robots[0];
    println!("{robot:?}");
    assert!(summary.passed, "{:?}", summary.failures);
    assert!(!robot.reached_goal, "{robot:?}");
    assert_eq!(robot.stuck_reason, Some("no_progress".into()), "{robot:?}");
    assert_eq!(robot.collision_ticks, 0, "{robot:?}");
}

/// Each campaign trial (`campaigns/default.toml`) reaches its goal with no collision tick.
fn reach_without_contact(trials: &[(&str, u64)]) {
    let campaign = sim_bridge::campaign::Campaign::from_file(
        &tests::repo_root().join("campaigns/default.toml"),
    )
    .unwrap();
    for &(file, seed) in trials {
        let scenario = Scenario::from_file(&scenario_path(file)).unwrap();
        let (trial, faults) =
            sim_bridge::batch::randomize_with(&scenario, seed, &campaign.randomize).unwrap();
        let options = RunOptions {
            faults,
            ..RunOptions::default()
        };
        let robot = run_with(trial, options).robots[0].clone();
        println!("{file} seed {seed}: {robot:?}");
        assert!(robot.reached_goal, "{file} seed {seed}: {robot:?}");
        assert_eq!(robot.collision_ticks, 0, "{file} seed {seed}: {robot:?}");
    }
}
