//! The map's rules in closed loop over the synthetic lidar: what is marked, what a ray
//! frees, what the blind zone keeps, what the window forgets.

use super::*;
use crate::scene::{BoxObstacle, SceneLidar};
use nalgebra::{Isometry2, Point2, Vector2};

fn pose(x: f64, y: f64, yaw: f64) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(x, y), yaw)
}

/// Feeds `frames` scans of `boxes` from the poses `path(i)` gives, at 20 Hz.
fn drive(
    map: &mut LocalMap,
    lidar: &SceneLidar,
    boxes: &[BoxObstacle],
    frames: usize,
    t0: f64,
    path: impl Fn(usize) -> Isometry2<f64>,
) -> f64 {
    let mut points = Vec::new();
    let mut t = t0;
    for i in 0..frames {
        points.clear();
        let p = path(i);
        lidar.scan(boxes, &p, &mut points);
        t = t0 + i as f64 * 0.05;
        map.update(&points, &p, [0.0, 0.0, lidar.height_m], t);
    }
    t
}

fn occupied_inside(map: &LocalMap, b: &BoxObstacle) -> usize {
    map.discs(0.0)
        .filter(|d| b.contains(d.centre_odom.x, d.centre_odom.y, 0.05))
        .count()
}

const LOW_BOX: BoxObstacle = BoxObstacle {
    x: [2.0, 2.3],
    y: [-0.15, 0.15],
    height_m: 0.3,
};

#[test]
fn a_low_box_in_the_blind_zone_is_kept_however_long() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let boxes = [LOW_BOX];
    drive(&mut map, &lidar, &boxes, 5, 0.0, |_| pose(0.0, 0.0, 0.0));
    let seen = occupied_inside(&map, &LOW_BOX);
    assert!(seen >= 3, "seen from 2 m: {seen} cells");
    // Walk up to 0.9 m from it (well inside the 1.5 m blind range of a 0.3 m box) and stand
    // there for 30 s: it must stay.
    let t = drive(&mut map, &lidar, &boxes, 22, 0.25, |i| {
        pose(0.05 * i as f64, 0.0, 0.0)
    });
    drive(&mut map, &lidar, &boxes, 600, t, |_| pose(1.1, 0.0, 0.0));
    let kept = occupied_inside(&map, &LOW_BOX);
    assert!(kept >= seen, "kept {kept} of {seen}");
    // The front face stays in the robot's way.
    assert!(map.clearance(&Point2::new(1.1, 0.0), 30.0) < 0.95);
}

#[test]
fn a_box_that_leaves_the_view_is_freed_once_rays_pass_its_place() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let post = BoxObstacle {
        x: [2.5, 2.8],
        y: [-0.15, 0.15],
        height_m: 1.0,
    };
    drive(&mut map, &lidar, &[post], 5, 0.0, |_| pose(0.0, 0.0, 0.0));
    assert!(occupied_inside(&map, &post) >= 3);
    // It is taken away while in view: the next frames' rays pass through its place.
    drive(&mut map, &lidar, &[], 3, 0.25, |_| pose(0.0, 0.0, 0.0));
    assert_eq!(occupied_inside(&map, &post), 0);
    assert!(map.stats().cleared >= 3);
}

#[test]
fn what_leaves_unseen_is_kept_until_its_place_is_seen() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    drive(&mut map, &lidar, &[LOW_BOX], 5, 0.0, |_| {
        pose(0.0, 0.0, 0.0)
    });
    drive(&mut map, &lidar, &[LOW_BOX], 10, 0.25, |i| {
        pose(0.1 * i as f64, 0.0, 0.0)
    });
    let kept = occupied_inside(&map, &LOW_BOX);
    assert!(kept > 0);
    // Taken away while the robot stands 1 m from it: nothing can know, so it stays...
    let t = drive(&mut map, &lidar, &[], 40, 1.0, |_| pose(1.0, 0.0, 0.0));
    assert_eq!(occupied_inside(&map, &LOW_BOX), kept);
    // ...until the robot backs off to where its place is in view again.
    drive(&mut map, &lidar, &[], 10, t, |_| pose(-0.5, 0.0, 0.0));
    assert_eq!(occupied_inside(&map, &LOW_BOX), 0);
}

#[test]
fn a_tall_box_stays_whole_when_its_top_is_the_nearest_return() {
    // A 1.0 m box close up: the returns move onto its top face; its front must stay.
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let crate_box = BoxObstacle {
        x: [1.5, 2.1],
        y: [-0.3, 0.3],
        height_m: 1.0,
    };
    drive(&mut map, &lidar, &[crate_box], 40, 0.0, |i| {
        pose(0.03 * i as f64, 0.0, 0.0)
    });
    let front = Point2::new(1.525, 0.025);
    assert!(map.is_occupied(&front));
    // The face is 0.3 m from there: its barrier sits on it, within the range noise.
    let clearance = map.clearance(&Point2::new(1.2, 0.0), 2.0);
    assert!((clearance - 0.3).abs() < 0.02, "{clearance}");
}

#[test]
fn an_obstacle_behind_another_keeps_what_it_held() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let far = BoxObstacle {
        x: [3.0, 3.2],
        y: [-0.1, 0.1],
        height_m: 0.8,
    };
    let near = BoxObstacle {
        x: [1.8, 2.0],
        y: [-0.5, 0.5],
        height_m: 1.5,
    };
    drive(&mut map, &lidar, &[far], 5, 0.0, |_| pose(0.0, 0.0, 0.0));
    let seen = occupied_inside(&map, &far);
    assert!(seen > 0);
    // A screen appears in front and the far post is taken away: in the shadow, it stays.
    drive(&mut map, &lidar, &[near], 40, 0.25, |_| pose(0.0, 0.0, 0.0));
    assert_eq!(occupied_inside(&map, &far), seen);
    assert!(occupied_inside(&map, &near) > 0);
}

#[test]
fn the_window_rolls_and_forgets_what_falls_out() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    drive(&mut map, &lidar, &[LOW_BOX], 5, 0.0, |_| {
        pose(0.0, 0.0, 0.0)
    });
    assert!(occupied_inside(&map, &LOW_BOX) > 0);
    // 10 m away the box is outside the 8 m window.
    drive(&mut map, &lidar, &[LOW_BOX], 1, 1.0, |_| {
        pose(-10.0, 0.0, 0.0)
    });
    assert_eq!(occupied_inside(&map, &LOW_BOX), 0);
    assert!(map.stats().forgotten > 0);
    assert!(map.len() <= 160 * 160);
}

#[test]
fn a_corridor_leaves_its_middle_open() {
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let walls = [
        BoxObstacle {
            x: [0.5, 5.5],
            y: [0.5, 0.6],
            height_m: 2.0,
        },
        BoxObstacle {
            x: [0.5, 5.5],
            y: [-0.6, -0.5],
            height_m: 2.0,
        },
    ];
    let t = drive(&mut map, &lidar, &walls, 30, 0.0, |i| {
        pose(0.05 * i as f64, 0.0, 0.0)
    });
    let here = Point2::new(1.5, 0.0);
    // Nothing within 0.45 m of the corridor's centre line.
    assert!(map.clearance(&here, t) > 0.4, "{}", map.clearance(&here, t));
    let mut discs = Vec::new();
    map.nearest_per_sector(&here, t, |_| false, &mut discs);
    assert!(!discs.is_empty() && discs.len() <= 72);
    // Every barrier sits on a wall, and there are barriers on both.
    assert!(discs.iter().all(|d| d.centre_odom.y.abs() > 0.45));
    assert!(discs.iter().any(|d| d.centre_odom.y > 0.0));
    assert!(discs.iter().any(|d| d.centre_odom.y < 0.0));
    // The nearest barrier on each side is the wall beside the robot.
    let nearest = discs
        .iter()
        .map(|d| (d.centre_odom - here).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(nearest < 0.6, "{nearest}");
}

#[test]
fn kept_cells_grow_with_drift_up_to_the_cap() {
    let lidar = SceneLidar::humanoid();
    let config = MapConfig::default();
    let mut map = LocalMap::new(config);
    drive(&mut map, &lidar, &[LOW_BOX], 1, 0.0, |_| {
        pose(0.0, 0.0, 0.0)
    });
    // A disc in view sits where its returns lie, no larger.
    let r0 = 0.0;
    let d = map.discs(0.0).next().unwrap();
    assert!((d.radius_m - r0).abs() < 1e-12);
    let d = map.discs(5.0).next().unwrap();
    assert!((d.radius_m - (r0 + 5.0 * config.drift_mps)).abs() < 1e-9);
    let d = map.discs(1e6).next().unwrap();
    assert!((d.radius_m - (r0 + config.max_growth_m)).abs() < 1e-9);
}

#[test]
fn a_cell_whose_surface_is_seen_where_it_stands_does_not_grow() {
    // A stray return within the range noise in front of a box's face marks a cell the
    // face's returns keep (they end within the range tolerance behind it) and never fall in
    // again; one farther in front is seen through.
    let lidar = SceneLidar::car();
    let face = BoxObstacle {
        x: [2.02, 2.6],
        y: [-0.5, 0.5],
        height_m: 0.5,
    };
    let mut map = LocalMap::new(MapConfig::default());
    let at = pose(0.0, 0.0, 0.0);
    let mut points = Vec::new();
    lidar.scan(&[face], &at, &mut points);
    // One stray return 6 cm in front of the face (beyond the range noise), one 2.5 cm in
    // front of it (within it).
    let (ghost, near) = (Point2::new(1.96, 0.02), Point2::new(1.995, 0.27));
    points.push([ghost.x, ghost.y, 0.2]);
    points.push([near.x, near.y, 0.2]);
    map.update(&points, &at, [0.0, 0.0, lidar.height_m], 0.0);
    let t = drive(&mut map, &lidar, &[face], 200, 0.05, |_| at);
    let at_point = |map: &LocalMap, t: f64, p: Point2<f64>| {
        map.discs(t).find(|d| (d.centre_odom - p).norm() < 0.01)
    };
    // The face's rays pass below the stray return 6 cm in front of it: freed.
    assert_eq!(at_point(&map, t, ghost), None);
    let d = at_point(&map, t, near).expect("the face's returns keep the cell");
    assert!(d.age_s > 9.0, "no return fell in it again: {d:?}");
    assert!(d.radius_m.abs() < 1e-9, "it did not grow: {d:?}");
    // Grown for drift since a return last fell in it, all the same (what track checks use).
    assert!(d.unhit_radius_m > 0.08, "{d:?}");
    // Hidden (its rays end in front of it, on something nearer), it grows for drift.
    let screen = BoxObstacle {
        x: [1.0, 1.1],
        y: [-0.8, 0.8],
        height_m: 1.0,
    };
    let t = drive(&mut map, &lidar, &[face, screen], 100, t + 0.05, |_| at);
    let d = at_point(&map, t, near).expect("what the screen hides is kept");
    assert!(d.radius_m > 0.04, "hidden, it grows: {d:?}");
}

#[test]
fn non_finite_returns_are_counted_and_skipped() {
    let mut map = LocalMap::new(MapConfig::default());
    let points = [
        [f64::NAN, 0.0, 0.5],
        [1.0, f64::INFINITY, 0.5],
        [1.0, 0.0, f64::NAN],
        [1.0, 0.0, 0.5],
    ];
    map.update(&points, &pose(0.0, 0.0, 0.0), [0.0, 0.0, 1.2], 0.0);
    assert_eq!(map.stats().non_finite, 3);
    assert_eq!(map.len(), 1);
    map.update(&points, &pose(f64::NAN, 0.0, 0.0), [0.0, 0.0, 1.2], 0.1);
    assert_eq!(map.len(), 1);
}

#[test]
fn the_car_keeps_a_curb_below_its_lidar() {
    // A 0.15 m box: the car's lowest layer (-2 deg, 0.2 m up) meets it only beyond 1.4 m.
    let lidar = SceneLidar::car();
    let mut map = LocalMap::new(MapConfig::default());
    let curb = BoxObstacle {
        x: [2.5, 2.8],
        y: [-0.2, 0.2],
        height_m: 0.15,
    };
    drive(&mut map, &lidar, &[curb], 5, 0.0, |_| pose(0.0, 0.0, 0.0));
    let seen = occupied_inside(&map, &curb);
    assert!(seen > 0);
    drive(&mut map, &lidar, &[curb], 40, 0.25, |i| {
        pose(0.04 * i as f64, 0.0, 0.0)
    });
    assert!(occupied_inside(&map, &curb) >= seen);
    assert!(map.clearance(&Point2::new(1.6, 0.0), 2.25) < 1.0);
}

#[test]
fn a_person_who_stood_close_and_left_is_freed() {
    // The humanoid waits 0.3 m short of a person standing on its goal; the person leaves.
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let person = BoxObstacle {
        x: [2.3, 2.7],
        y: [-0.2, 0.2],
        height_m: 1.7,
    };
    let t = drive(&mut map, &lidar, &[person], 40, 0.0, |i| {
        pose(0.05 * i as f64, 0.0, 0.0)
    });
    assert!(occupied_inside(&map, &person) > 0);
    drive(&mut map, &lidar, &[], 5, t, |_| pose(1.95, 0.0, 0.0));
    let left: Vec<_> = map
        .discs(0.0)
        .filter(|d| person.contains(d.centre_odom.x, d.centre_odom.y, 0.05))
        .map(|d| d.centre_odom)
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Per sector the nearest return in the band, per (sector, bin) the lowest slope, the marks.
type Summary = (Vec<f32>, Vec<f32>, Vec<(i64, i64, f32)>);

/// The per-frame summary as a plain loop over the returns in f64, as the map first computed
/// it: the chunked f32 kernel must give the same marks, and the same summary to f32's
/// precision (the odd return exactly on a bin or sector edge aside).
fn reference_summary(
    map: &LocalMap,
    points: &[[f64; 3]],
    odom_from_base: &Isometry2<f64>,
    lidar: [f64; 3],
) -> Summary {
    let c = map.config();
    let sectors = map.block.len();
    let mut block = vec![f32::INFINITY; sectors];
    let mut slope = vec![f32::INFINITY; sectors * RANGE_BINS];
    let mut marks: Vec<(i64, i64, f32)> = Vec::new();
    let z_min = c.z_min_for(lidar[2]);
    for p in points {
        let (dx, dy) = (p[0] - lidar[0], p[1] - lidar[1]);
        let r = dx.hypot(dy);
        if !(r <= c.max_range_m && r >= 1e-3 && p[2].is_finite()) {
            continue;
        }
        let s = sector_of(dy as f32, dx as f32, sectors);
        let bin = ((r * RANGE_BINS as f64 / c.max_range_m) as usize).min(RANGE_BINS - 1);
        let k = s * RANGE_BINS + bin;
        slope[k] = slope[k].min(((p[2] - lidar[2]) / r) as f32);
        if p[2] >= z_min && p[2] <= c.z_max_m {
            block[s] = block[s].min(r as f32);
            // The odometry point as the old loop formed it (a wall face on a cell edge then
            // falls in the same cell whichever way the point is rounded on the way).
            let (cos, sin) = (
                odom_from_base.rotation.cos_angle(),
                odom_from_base.rotation.sin_angle(),
            );
            let t = odom_from_base.translation.vector;
            let inv = 1.0 / c.resolution_m;
            let (gx, gy) = (
                ((t.x + cos * p[0] - sin * p[1]) * inv).floor() as i64,
                ((t.y + sin * p[0] + cos * p[1]) * inv).floor() as i64,
            );
            match marks.last_mut() {
                Some(last) if last.0 == gx && last.1 == gy => last.2 = last.2.max(p[2] as f32),
                _ => marks.push((gx, gy, p[2] as f32)),
            }
        }
    }
    for row in slope.chunks_exact_mut(RANGE_BINS) {
        for b in (0..RANGE_BINS - 1).rev() {
            row[b] = row[b].min(row[b + 1]);
        }
    }
    (block, slope, marks)
}

#[test]
fn the_chunked_kernel_agrees_with_the_plain_loop() {
    let lidar = SceneLidar::humanoid();
    let boxes = [
        BoxObstacle {
            x: [1.0, 6.0],
            y: [0.5, 0.7],
            height_m: 2.0,
        },
        BoxObstacle {
            x: [1.0, 6.0],
            y: [-0.7, -0.5],
            height_m: 2.0,
        },
        BoxObstacle {
            x: [2.0, 2.3],
            y: [-0.1, 0.2],
            height_m: 0.3,
        },
    ];
    let mut points = Vec::new();
    let (mut cells, mut marks, mut differ) = (0, 0, 0);
    for i in 0..40 {
        let pose = pose(
            0.1 * f64::from(i),
            0.02 * f64::from(i % 5),
            0.03 * f64::from(i),
        );
        points.clear();
        lidar.scan(&boxes, &pose, &mut points);
        let mut map = LocalMap::new(MapConfig::default());
        let mount = [0.05, 0.0, lidar.height_m];
        map.summarise(&points, &pose, mount);
        let (block, slope, reference_marks) = reference_summary(&map, &points, &pose, mount);
        for (a, b) in map
            .block
            .iter()
            .zip(&block)
            .chain(map.slope.iter().zip(&slope))
        {
            cells += 1;
            let same = a == b || (a - b).abs() <= 1e-4 * (1.0 + b.abs());
            differ += usize::from(!same);
        }
        marks += reference_marks.len();
        let cells_and_tops: Vec<(i64, i64, f32)> =
            map.marks.iter().map(|m| (m.gx, m.gy, m.z)).collect();
        assert_eq!(cells_and_tops, reference_marks, "frame {i}");
    }
    assert!(marks > 1000, "{marks}");
    // Bins or sectors that differ: a return on an edge went to the neighbour.
    assert!(
        differ * 1000 <= cells,
        "{differ} of {cells} summary entries differ"
    );
}

#[test]
fn what_ran_over_the_robot_is_forgotten_under_its_body_only() {
    // A box seen from 2 m, then the robot stands where the box was (it ran over the robot)
    // with the box gone: the blind zone keeps its cells, so only forgetting frees them.
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let cart = BoxObstacle {
        x: [1.9, 2.1],
        y: [-0.1, 0.1],
        height_m: 0.3,
    };
    let beside = BoxObstacle {
        x: [2.6, 2.8],
        y: [-0.1, 0.1],
        height_m: 0.3,
    };
    drive(&mut map, &lidar, &[cart, beside], 5, 0.0, |_| {
        pose(0.0, 0.0, 0.0)
    });
    let t = drive(&mut map, &lidar, &[beside], 1, 0.3, |_| pose(2.0, 0.0, 0.0));
    assert!(occupied_inside(&map, &cart) > 0, "the blind zone keeps it");
    let held_beside = occupied_inside(&map, &beside);
    // Just marked: kept, whatever is under the body (a return in this instant is real).
    assert_eq!(map.forget_under(&Point2::new(2.0, 0.0), 0.25, t), 0);
    let freed = map.forget_under(&Point2::new(2.0, 0.0), 0.25, t + 0.5);
    assert!(freed > 0);
    assert_eq!(occupied_inside(&map, &cart), 0);
    // What lies beyond the body stays.
    assert_eq!(occupied_inside(&map, &beside), held_beside);
    assert!(held_beside > 0);
}

#[test]
fn where_a_peer_stands_is_its_body_even_just_seen() {
    // Another robot's body seen before its odometry was heard: once it is, every cell within
    // its footprint and mask goes at once (it marked them this instant), and nothing beyond.
    let lidar = SceneLidar::humanoid();
    let mut map = LocalMap::new(MapConfig::default());
    let body = BoxObstacle {
        x: [1.8, 2.2],
        y: [-0.2, 0.2],
        height_m: 0.8,
    };
    let wall = BoxObstacle {
        x: [2.6, 2.8],
        y: [0.3, 0.6],
        height_m: 0.8,
    };
    drive(&mut map, &lidar, &[body, wall], 1, 0.0, |_| {
        pose(0.0, 0.0, 0.0)
    });
    let held_wall = occupied_inside(&map, &wall);
    assert!(occupied_inside(&map, &body) > 0 && held_wall > 0);
    let freed = map.forget_peers(&[(Point2::new(2.0, 0.0), 0.2 + 0.1)]);
    assert!(freed > 0);
    assert_eq!(occupied_inside(&map, &body), 0);
    assert_eq!(occupied_inside(&map, &wall), held_wall);
}

fn into_free_inside(map: &LocalMap, b: &BoxObstacle, now_s: f64) -> (usize, usize) {
    map.discs(now_s)
        .filter(|d| b.contains(d.centre_odom.x, d.centre_odom.y, 0.05))
        .fold((0, 0), |(free, other), d| {
            (
                free + usize::from(d.into_free),
                other + usize::from(!d.into_free),
            )
        })
}

/// Contract: cells something walks into, where rays passed half a second before, are marked
/// as come into free space; a wall coming into view as the robot drives along it is not,
/// nor is anything seen in the map's first frames.
#[test]
fn what_walks_into_free_space_is_told_from_a_surface_coming_into_view() {
    let lidar = SceneLidar::humanoid();
    // A person crossing 2.5 m ahead at 0.6 m/s, seen from a robot standing still.
    let mut map = LocalMap::new(MapConfig::default());
    let walker = |i: usize| {
        let y = -1.5 + 0.03 * i as f64;
        BoxObstacle {
            x: [2.3, 2.7],
            y: [y - 0.2, y + 0.2],
            height_m: 1.7,
        }
    };
    let mut points = Vec::new();
    let mut last = walker(0);
    for i in 0..60 {
        points.clear();
        last = walker(i);
        let p = pose(0.0, 0.0, 0.0);
        lidar.scan(&[last], &p, &mut points);
        map.update(&points, &p, [0.0, 0.0, lidar.height_m], i as f64 * 0.05);
    }
    let (free, other) = into_free_inside(&map, &last, 2.95);
    assert!(
        free > 0 && other <= free,
        "walker: {free} into free, {other} not"
    );

    // A wall beside the robot's way, seen anew as the robot drives 2 m along it.
    let wall = BoxObstacle {
        x: [0.0, 8.0],
        y: [0.9, 1.0],
        height_m: 2.0,
    };
    let mut map = LocalMap::new(MapConfig::default());
    let t = drive(&mut map, &lidar, &[wall], 40, 0.0, |i| {
        pose(0.05 * i as f64, 0.0, 0.0)
    });
    let (free, other) = into_free_inside(&map, &wall, t);
    assert!(other > 20, "the wall is mapped: {other} cells");
    assert!(free * 10 <= other, "wall: {free} into free, {other} not");
}
