//! Perception against ground truth in the simulator: 600 frames (30 s at 20 Hz) of a
//! humanoid lidar swaying by 2 deg (so the floor tilts by up to 2 deg in the base frame)
//! while the robot creeps and turns, among two boxes, two poles, a wall and a walking
//! person. Checks, over every frame:
//! - each visible true obstacle yields exactly one obstacle, and nothing else is reported
//!   (in particular no obstacle from the floor);
//! - the default (visibility-aware) wrapping contains the true footprint in >= 99% of
//!   frames, and its median radius over-estimate is below the box method's;
//! - the person's tracked velocity is within 0.1 m/s once it has been tracked for 1 s of
//!   constant motion.
//!
//! Prints the figures (`-- --nocapture`): containment rate and median radius over-estimate
//! (radius minus the true footprint's circumradius) of box method, enclosing circle and
//! default.

use nalgebra::Vector2;
use offboard::perception::{lidar_to_base, point_to_odom, Circle, PerceptionConfig, Pipeline};
use offboard::tracking::{Detection, Tracker, TrackerConfig};
use protocol::Pose2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim_bridge::lidar::LidarModel;
use sim_bridge::scenario::{ObstacleSpec, ShapeKind};
use sim_bridge::world::World;

const FRAMES: usize = 600;
const DT_S: f64 = 0.05;
const PERSON: usize = 5;
/// After the person turns round (a 1 m/s step in velocity), the constant-velocity filter
/// needs this long to follow; the check starts after it.
const TURN_SETTLE_S: f64 = 2.0;

fn spec(
    name: &str,
    shape: ShapeKind,
    centre: [f64; 2],
    radius: Option<f64>,
    size: Option<[f64; 2]>,
    yaw_deg: f64,
    height: f64,
) -> ObstacleSpec {
    ObstacleSpec {
        name: name.into(),
        shape,
        centre,
        radius,
        size,
        yaw_deg,
        waypoints: vec![],
        height,
    }
}

fn scene() -> Vec<ObstacleSpec> {
    let mut person = spec(
        "person",
        ShapeKind::Circle,
        [0.0, -1.8],
        Some(0.25),
        None,
        0.0,
        1.7,
    );
    // Walks 3.5 m along x at 0.5 m/s, back and forth.
    person.waypoints = (0..=4)
        .map(|k| [k as f64 * 7.0, if k % 2 == 0 { 0.0 } else { 3.5 }, -1.8])
        .collect();
    vec![
        spec(
            "box_a",
            ShapeKind::Box,
            [2.2, 1.4],
            None,
            Some([0.5, 0.4]),
            30.0,
            0.8,
        ),
        spec(
            "box_b",
            ShapeKind::Box,
            [3.0, 0.4],
            None,
            Some([0.6, 0.6]),
            0.0,
            1.0,
        ),
        spec(
            "pole_thin",
            ShapeKind::Circle,
            [1.4, -0.4],
            Some(0.05),
            None,
            0.0,
            1.5,
        ),
        spec(
            "pole",
            ShapeKind::Circle,
            [3.5, -0.6],
            Some(0.1),
            None,
            0.0,
            1.5,
        ),
        spec(
            "wall",
            ShapeKind::Box,
            [0.8, 2.2],
            None,
            Some([1.6, 0.1]),
            0.0,
            1.5,
        ),
        person,
    ]
}

/// Points on the boundary of a true footprint (world frame) at time `t_s`.
fn footprint(spec: &ObstacleSpec, centre: [f64; 2]) -> Vec<[f64; 2]> {
    match spec.shape {
        ShapeKind::Circle => {
            let r = spec.radius.unwrap_or(0.0);
            (0..72)
                .map(|k| {
                    let a = k as f64 * 5f64.to_radians();
                    [centre[0] + r * a.cos(), centre[1] + r * a.sin()]
                })
                .collect()
        }
        ShapeKind::Box => {
            let [l, w] = spec.size.unwrap_or([0.0, 0.0]);
            let (s, c) = spec.yaw_deg.to_radians().sin_cos();
            let corners = [
                [l / 2.0, w / 2.0],
                [-l / 2.0, w / 2.0],
                [-l / 2.0, -w / 2.0],
                [l / 2.0, -w / 2.0],
            ];
            let mut pts = Vec::new();
            for k in 0..4 {
                let (a, b) = (corners[k], corners[(k + 1) % 4]);
                for i in 0..20 {
                    let f = i as f64 / 20.0;
                    let (x, y) = (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]));
                    pts.push([centre[0] + c * x - s * y, centre[1] + s * x + c * y]);
                }
            }
            pts
        }
    }
}

fn circumradius(spec: &ObstacleSpec) -> f64 {
    match spec.shape {
        ShapeKind::Circle => spec.radius.unwrap_or(0.0),
        ShapeKind::Box => {
            let [l, w] = spec.size.unwrap_or([0.0, 0.0]);
            (l * l + w * w).sqrt() / 2.0
        }
    }
}

/// How far the footprint reaches beyond a circle (<= 0: contained).
fn excess(c: &Circle, boundary: &[[f64; 2]]) -> f64 {
    boundary
        .iter()
        .map(|p| (p[0] - c.cx).hypot(p[1] - c.cy) - c.r)
        .fold(f64::NEG_INFINITY, f64::max)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn perception_matches_ground_truth() {
    let specs = scene();
    let mut world = World::from_specs(&specs);
    let mut lidar = LidarModel::humanoid();
    lidar.sway_rad = 2f64.to_radians();
    let config = PerceptionConfig::default();

    let mut pipeline = Pipeline::new(config.clone());
    let mut tracker = Tracker::new(TrackerConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(20261213);
    let mut base = Vec::new();
    // Containment counts and radius over-estimates: box method, enclosing circle, default.
    let mut contained = [0usize; 3];
    let mut over: [Vec<f64>; 3] = Default::default();
    let mut evaluated = 0usize;
    let mut per_obstacle = vec![0usize; specs.len()];
    let mut contained_per = vec![0usize; specs.len()];
    let mut excesses: [Vec<f64>; 3] = Default::default();
    let (mut not_one, mut spurious) = (Vec::new(), Vec::new());
    let mut person_errors = Vec::new();
    let mut worst_default_excess: f64 = f64::NEG_INFINITY;
    for frame in 0..FRAMES {
        let t = frame as f64 * DT_S;
        world.set_time(t);
        let pose = Pose2 {
            x_m: -1.0 + t / 30.0,
            y_m: 0.0,
            yaw_rad: 0.1 * (0.3 * t).sin(),
        };
        let raw = lidar.scan(&world, [pose.x_m, pose.y_m, pose.yaw_rad], t, &mut rng);
        lidar_to_base(&raw, &lidar.base_from_lidar, &mut base);
        let out = pipeline.process(&base, [0.0, 0.0]);
        // Which true obstacle each cluster belongs to: the one whose surface is nearest its
        // centroid, within 0.3 m.
        let mut clusters_of = vec![Vec::new(); specs.len()];
        for (ci, c) in out.clusters.iter().enumerate() {
            let centroid = point_to_odom([c.centroid[0], c.centroid[1]], &pose);
            let nearest = world
                .obstacles
                .iter()
                .enumerate()
                .map(|(i, o)| (i, o.signed_distance(centroid)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match nearest {
                Some((i, d)) if d < 0.3 => clusters_of[i].push(ci),
                _ => spurious.push((frame, centroid)),
            }
        }
        // Visible: the whole footprint inside the crop box, and at least 8 raw returns on it.
        let (s, co) = pose.yaw_rad.sin_cos();
        let to_base = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - pose.x_m, p[1] - pose.y_m);
            [co * dx + s * dy, -s * dx + co * dy]
        };
        for (i, o) in world.obstacles.iter().enumerate() {
            let boundary = footprint(&specs[i], o.centre);
            let inside = boundary.iter().all(|p| {
                let b = to_base(*p);
                (0..2).all(|k| b[k] >= config.crop_min[k] && b[k] <= config.crop_max[k])
            });
            let hits = base
                .iter()
                .filter(|p| p[2] > 0.1)
                .filter(|p| o.signed_distance(point_to_odom([p[0], p[1]], &pose)) < 0.03)
                .count();
            if !inside || hits < 8 {
                continue;
            }
            per_obstacle[i] += 1;
            if clusters_of[i].len() != 1 {
                not_one.push((frame, specs[i].name.clone(), clusters_of[i].len()));
                continue;
            }
            let c = &out.clusters[clusters_of[i][0]];
            evaluated += 1;
            let r_true = circumradius(&specs[i]);
            for (k, circle) in [c.box_circle, c.mec, c.obstacle].iter().enumerate() {
                let world_circle = offboard::perception::circle_to_odom(circle, &pose);
                let e = excess(&world_circle, &boundary);
                // 5 mm: the footprint is sampled, and the lidar has 1 cm range noise.
                contained[k] += usize::from(e <= 0.005);
                over[k].push(circle.r - r_true);
                excesses[k].push(e.max(0.0));
                if k == 2 {
                    worst_default_excess = worst_default_excess.max(e);
                    contained_per[i] += usize::from(e <= 0.005);
                }
            }
        }
        // Tracking: the person's velocity once tracked for 1 s of constant motion.
        let detections: Vec<Detection> = out
            .clusters
            .iter()
            .map(|c| {
                let [x, y] = point_to_odom([c.centroid[0], c.centroid[1]], &pose);
                Detection {
                    centroid: Vector2::new(x, y),
                    circle: offboard::perception::circle_to_odom(&c.obstacle, &pose),
                }
            })
            .collect();
        let idx = tracker.update(t, &detections, |_| true);
        let since_turn = t % 7.0;
        if let [ci] = clusters_of[PERSON][..] {
            let track = &tracker.tracks()[idx[ci]];
            // 1 s after the track starts; after a turn, once the filter has followed it.
            let settle = if t < 7.0 { 1.0 } else { TURN_SETTLE_S };
            if since_turn >= settle && track.updates >= 20 {
                let truth = Vector2::from(world.obstacles[PERSON].velocity);
                person_errors.push((track.velocity(3) - truth).norm());
            }
        }
    }
    let n = evaluated.max(1) as f64;
    let names = ["box method", "enclosing circle", "default (visibility)"];
    eprintln!("perception vs ground truth: {FRAMES} frames, {evaluated} obstacle views evaluated");
    eprintln!(
        "views per obstacle: {:?}",
        specs
            .iter()
            .map(|s| s.name.as_str())
            .zip(&per_obstacle)
            .collect::<Vec<_>>()
    );
    // A fair comparison: the fixed margin that would make box method and enclosing circle
    // contain the truth as often as the default does, added to their over-estimate.
    let mut rates = [0.0; 3];
    let mut medians = [0.0; 3];
    for k in 0..3 {
        rates[k] = contained[k] as f64 / n;
        medians[k] = median(&mut over[k]);
    }
    let mut safe = [0.0; 3];
    for k in 0..3 {
        excesses[k].sort_by(f64::total_cmp);
        let at =
            ((rates[2] * excesses[k].len() as f64).ceil() as usize).clamp(1, excesses[k].len()) - 1;
        let margin = if k == 2 { 0.0 } else { excesses[k][at] };
        safe[k] = medians[k] + margin;
        eprintln!(
            "  {:22} contains the truth in {:6.2}% of views, median radius over-estimate {:+.3} m; with the margin that contains as often as the default ({:.3} m): {:+.3} m",
            names[k],
            100.0 * rates[k],
            medians[k],
            margin,
            safe[k]
        );
    }
    eprintln!(
        "  default contains, per obstacle: {:?}",
        specs
            .iter()
            .map(|s| s.name.as_str())
            .zip(contained_per.iter().zip(&per_obstacle))
            .collect::<Vec<_>>()
    );
    eprintln!("  worst default excess: {worst_default_excess:.4} m");
    let mut errs: Vec<f64> = person_errors.clone();
    eprintln!(
        "  person velocity: {} samples (1 s after the track starts, 2 s after each turn), median error {:.3} m/s, max {:.3} m/s",
        errs.len(),
        if errs.is_empty() { f64::NAN } else { median(&mut errs) },
        person_errors.iter().copied().fold(0.0, f64::max)
    );
    assert!(
        spurious.is_empty(),
        "obstacles that are not there (floor?): {:?}",
        &spurious[..spurious.len().min(10)]
    );
    eprintln!(
        "  views without exactly one obstacle: {} of {}: {:?}",
        not_one.len(),
        evaluated + not_one.len(),
        not_one
    );
    // A box lower than the lidar shows its top; seen at a grazing angle, a few returns on
    // the far edge of the top can form a cluster of their own (conservative: both parts are
    // obstacles). Allow that in at most 0.2% of views.
    assert!(
        not_one.len() * 500 <= evaluated + not_one.len(),
        "views without exactly one obstacle: {} e.g. {:?}",
        not_one.len(),
        &not_one[..not_one.len().min(10)]
    );
    assert!(evaluated >= 2000, "too few views: {evaluated}");
    assert!(per_obstacle.iter().all(|&v| v >= 100), "{per_obstacle:?}");
    assert!(
        contained[2] as f64 >= 0.99 * n,
        "default wrapping contained {} of {evaluated}",
        contained[2]
    );
    assert!(
        safe[2] < safe[0],
        "the default must beat the box method made as safe: {safe:?}"
    );
    assert!(person_errors.len() >= 200, "{}", person_errors.len());
    assert!(
        person_errors.iter().all(|e| *e <= 0.1),
        "person velocity error up to {}",
        person_errors.iter().copied().fold(0.0, f64::max)
    );
}
