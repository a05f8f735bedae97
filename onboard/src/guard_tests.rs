//! The guard's tests: its sectors, closed loops against walls, boxes and walkers, and its
//! nominals.

use super::*;
use protocol::Pose3;

fn wall_frame(x: f32) -> LidarFrame {
    // A wall across the way at x, 0.4-1.0 m up, plus floor returns (z = -1.2 in the lidar).
    let mut points = Vec::new();
    for i in -20..=20 {
        let y = i as f32 * 0.05;
        for z in [-0.8f32, -0.5, -0.2] {
            points.push([x, y, z]);
        }
        points.push([1.0, y, -1.2]);
    }
    LidarFrame {
        robot_id: "g1".into(),
        seq: 1,
        stamp_robot_ns: 0,
        boot_id: 0,
        base_from_lidar: Pose3 {
            translation_m: [0.0, 0.0, 1.2],
            rpy_rad: [0.0; 3],
        },
        points_lidar_m: points,
    }
}

#[test]
fn sectors_keep_the_nearest_return_and_skip_the_floor() {
    let mut g = Guard::new(GuardConfig::default());
    g.update_scan(&wall_frame(1.0), &Pose2::default());
    g.filter(&Pose2::default(), &Twist2::default());
    assert!(!g.obstacles().is_empty());
    // The floor returns at x = 1 sit at z = 0 and are ignored; the wall's cells hold x = 1.
    assert!(g
        .obstacles()
        .iter()
        .all(|o| (o.centre_odom.x - 1.0).abs() <= 0.05));
    assert!(g.obstacles().len() <= 72);
}

#[test]
fn guard_brakes_before_a_wall_in_closed_loop() {
    let mut g = Guard::new(GuardConfig {
        nominal: GuardNominal::Stop,
        ..GuardConfig::default()
    });
    g.update_scan(&wall_frame(1.0), &Pose2::default());
    let mut x = 0.0;
    for _ in 0..500 {
        let out = g.filter(
            &Pose2 {
                x_m: x,
                y_m: 0.0,
                yaw_rad: 0.0,
            },
            &Twist2 {
                vx_mps: 0.5,
                vy_mps: 0.0,
                omega_radps: 0.0,
            },
        );
        x += out.velocity_base.vx_mps * 0.02;
    }
    // Footprint 0.25 + margin 0.03 from the wall at 1.0.
    assert!(x <= 1.0 - 0.28 + 1e-6 && x > 0.6, "{x}");
}

/// A frame of the synthetic lidar over `boxes` from `pose`, stamped at control tick
/// `tick` (50 Hz).
fn scene_frame(
    lidar: &localmap::scene::SceneLidar,
    boxes: &[localmap::scene::BoxObstacle],
    pose: &Pose2,
    tick: u64,
) -> LidarFrame {
    let mut points = Vec::new();
    lidar.scan(boxes, &isometry(pose), &mut points);
    LidarFrame {
        robot_id: "g1".into(),
        seq: tick,
        stamp_robot_ns: tick * 20_000_000,
        boot_id: 0,
        base_from_lidar: Pose3 {
            translation_m: [0.0, 0.0, lidar.height_m],
            rpy_rad: [0.0; 3],
        },
        points_lidar_m: points
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, (p[2] - lidar.height_m) as f32])
            .collect(),
    }
}

/// Closed loop, the guard alone driving to a goal behind a box on its path: the box
/// enters the lidar's blind zone (a low one) or its top face becomes the nearest return
/// (a tall one); the robot must never enter it (h >= 0 on the true box).
fn guard_alone_against(box_height_m: f64) -> f64 {
    use localmap::scene::{BoxObstacle, SceneLidar};
    let lidar = SceneLidar::humanoid();
    let obstacle = BoxObstacle {
        x: [2.0, 2.4],
        y: [-0.3, 0.3],
        height_m: box_height_m,
    };
    let mut g = Guard::new(GuardConfig::default());
    let (mut x, mut y) = (0.0f64, 0.02f64);
    let mut worst = f64::INFINITY;
    for tick in 0..1500 {
        let pose = Pose2 {
            x_m: x,
            y_m: y,
            yaw_rad: 0.0,
        };
        if tick % 2 == 0 {
            g.update_scan(&scene_frame(&lidar, &[obstacle], &pose, tick), &pose);
        }
        let nominal = g.nominal(&pose, Some([4.0, 0.0]), None);
        let out = g.filter(&pose, &nominal);
        x += out.velocity_base.vx_mps * 0.02;
        y += out.velocity_base.vy_mps * 0.02;
        let dx = (obstacle.x[0] - x).max(x - obstacle.x[1]).max(0.0);
        let dy = (obstacle.y[0] - y).max(y - obstacle.y[1]).max(0.0);
        worst = worst.min(dx.hypot(dy) - 0.25);
    }
    worst
}

/// Closed loop, passive safety: a person (a 0.4 m box, 1.7 m tall) walks at 1.0 m/s
/// straight at a robot standing still under its guard. In charge, the guard takes what
/// appears in free space to come at it and backs away: never touched. Vetting only (all
/// static), it stands and is run into.
fn person_walks_at(in_charge: bool) -> f64 {
    use localmap::scene::{BoxObstacle, SceneLidar};
    let lidar = SceneLidar::humanoid();
    let mut g = Guard::new(GuardConfig::default());
    let (mut x, mut y) = (0.0f64, 0.0f64);
    let mut worst = f64::INFINITY;
    for tick in 0..250u64 {
        let t = tick as f64 * 0.02;
        let front = 4.0 - 1.0 * t;
        let person = BoxObstacle {
            x: [front, front + 0.4],
            y: [-0.2, 0.2],
            height_m: 1.7,
        };
        let pose = Pose2 {
            x_m: x,
            y_m: y,
            yaw_rad: 0.0,
        };
        if tick % 2 == 0 {
            g.update_scan(&scene_frame(&lidar, &[person], &pose, tick), &pose);
        }
        let out = if in_charge {
            g.filter_in_charge(&pose, &Twist2::default())
        } else {
            g.filter(&pose, &Twist2::default())
        };
        x += out.velocity_base.vx_mps * 0.02;
        y += out.velocity_base.vy_mps * 0.02;
        let dx = (person.x[0] - x).max(x - person.x[1]).max(0.0);
        let dy = (person.y[0] - y).max(y - person.y[1]).max(0.0);
        worst = worst.min(dx.hypot(dy) - 0.25);
    }
    worst
}

/// Contract (issue: never at fault): something that walked into free space and reached
/// the footprint, then went from view (against the body, nearer than the lidar's minimum
/// range, it returns nothing), may be passing through: the guard in charge stands for
/// `LOST_MOVER_STAND_S`, whatever the nominal asks, then drives again.
#[test]
fn in_charge_the_guard_stands_while_a_walker_lost_against_it_may_be_passing() {
    use localmap::scene::{BoxObstacle, SceneLidar};
    let lidar = SceneLidar::humanoid();
    let mut g = Guard::new(GuardConfig::default());
    let pose = Pose2::default();
    let ahead = Twist2 {
        vx_mps: 0.3,
        ..Twist2::default()
    };
    let walker = BoxObstacle {
        x: [0.27, 0.67],
        y: [-0.2, 0.2],
        height_m: 1.7,
    };
    let mut tick = 0u64;
    let mut step = |g: &mut Guard, scene: &[BoxObstacle]| {
        g.update_scan(&scene_frame(&lidar, scene, &pose, tick), &pose);
        tick += 1;
        g.filter_in_charge(&pose, &ahead).velocity_base.vx_mps
    };
    // Free space all round: the guard drives on.
    for _ in 0..25 {
        step(&mut g, &[]);
    }
    assert!(step(&mut g, &[]) > 0.1);
    // Someone walks into it from ahead, then is gone from view.
    step(&mut g, &[walker]);
    let mut moved_s = None;
    for k in 0..200 {
        if step(&mut g, &[]) > 1e-9 {
            moved_s = Some(f64::from(k) * 0.02);
            break;
        }
    }
    let moved_s = moved_s.expect("drives again");
    assert!(
        moved_s >= LOST_MOVER_STAND_S - 0.05,
        "drove toward the lost walker after {moved_s} s"
    );
    // A wall touched and out of view is no walker: no stand for it.
    let mut g = Guard::new(GuardConfig::default());
    let wall = BoxObstacle {
        x: [0.27, 0.47],
        y: [-2.0, 2.0],
        height_m: 1.7,
    };
    for _ in 0..25 {
        step(&mut g, &[wall]);
    }
    let sideways = Twist2 {
        vy_mps: 0.3,
        ..Twist2::default()
    };
    g.update_scan(&scene_frame(&lidar, &[wall], &pose, 100), &pose);
    let v = g.filter_in_charge(&pose, &sideways).velocity_base;
    assert!(v.vx_mps.hypot(v.vy_mps) > 0.05, "{v:?}");
}

#[test]
fn in_charge_the_guard_backs_away_from_someone_walking_at_it() {
    let worst = person_walks_at(true);
    assert!(worst >= 0.0, "in charge: clearance {worst}");
    let vetting = person_walks_at(false);
    assert!(
        vetting < 0.0,
        "standing still it should be run into: {vetting}"
    );
}

#[test]
fn vetting_the_guard_adds_no_motion_the_planner_did_not_ask_for() {
    // Standing with a wall inside the keep-out: in charge it backs off; vetting a
    // command to stand, it stands (the planner may know someone is behind).
    let mut g = Guard::new(GuardConfig::default());
    g.update_scan(&wall_frame(0.2), &Pose2::default());
    let out = g.filter_in_charge(&Pose2::default(), &Twist2::default());
    assert!(out.velocity_base.vx_mps < -1e-3, "{out:?}");
    let out = g.filter(&Pose2::default(), &Twist2::default());
    assert_eq!(out.velocity_base, Twist2::default(), "{out:?}");
    // Asked to drive on, it slows, never speeds up.
    let asked = Twist2 {
        vx_mps: -0.1,
        vy_mps: 0.0,
        omega_radps: 0.0,
    };
    let out = g.filter(&Pose2::default(), &asked);
    assert!(out.velocity_base.vx_mps.hypot(out.velocity_base.vy_mps) <= 0.1 + 1e-9);
}

#[test]
fn the_guard_alone_never_enters_a_low_box_in_its_blind_zone() {
    let worst = guard_alone_against(0.3);
    assert!(worst >= 0.0, "clearance {worst}");
}

#[test]
fn the_guard_alone_never_enters_a_box_whose_top_it_sees() {
    for h in [0.6, 1.0] {
        let worst = guard_alone_against(h);
        assert!(worst >= 0.0, "box {h} m: clearance {worst}");
    }
}

#[test]
fn nominals() {
    let mut g = Guard::new(GuardConfig::default());
    let pose = Pose2::default();
    assert!(g.nominal(&pose, Some([1.0, 0.0]), None).vx_mps > 0.0);
    assert_eq!(g.nominal(&pose, None, None), Twist2::default());
    let mut g = Guard::new(GuardConfig {
        nominal: GuardNominal::DecayLast,
        ..GuardConfig::default()
    });
    let v = g.nominal(
        &pose,
        None,
        Some((
            Twist2 {
                vx_mps: 0.4,
                vy_mps: 0.0,
                omega_radps: 0.0,
            },
            0.5,
        )),
    );
    assert!((v.vx_mps - 0.4 * (-1.0f64).exp()).abs() < 1e-12);
}
