//! Planner capacity: one planner process (one Zenoh session, a control loop per robot)
//! serving N robots at 20 Hz with ~1500-point frames from a load generator in its own
//! session over TCP loopback; prints p50/p99 sensor-to-command latency per fleet size (a
//! frame never answered counts as infinitely late).
//! The first second is a warm-up, not measured.
//! Robots' lidars are not phase-locked, so by default robot i publishes i/N of a period
//! after robot 0; `--in-phase` sends every robot's frame at once (the worst burst).
//! Run: `cargo bench -p sim-bridge --bench capacity` (`-- 1 10 50` for other sizes).

use offboard::{PlannerConfig, PlannerNode};
use protocol::{encode, Goal, KeyScheme, LidarFrame, Odometry, Pose2, RobotId, Topic, Twist2};
use rand::SeedableRng;
use sim_bridge::lidar::LidarModel;
use sim_bridge::scenario::{ObstacleSpec, ShapeKind};
use sim_bridge::world::World;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

fn frame_points() -> Vec<[f32; 3]> {
    let pole = |x: f64, y: f64| ObstacleSpec {
        name: String::new(),
        shape: ShapeKind::Circle,
        centre: [x, y],
        radius: Some(0.2),
        size: None,
        yaw_deg: 0.0,
        waypoints: Vec::new(),
        height: 1.0,
    };
    let world = World::from_specs(&[pole(1.5, 0.3), pole(2.5, -0.8), pole(3.0, 1.0)]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    LidarModel::humanoid().scan(&world, [0.0, 0.0, 0.0], 0.0, &mut rng)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn run(n: usize, points: &[[f32; 3]], seconds: f64, in_phase: bool) -> (f64, f64, usize, usize) {
    let keys = KeyScheme::default();
    let ep = zconfig::free_local_endpoint().expect("a free port");
    let planner_session = zenoh::open(
        zconfig::ZenohArgs::endpoints(std::slice::from_ref(&ep), &[])
            .to_config()
            .expect("config"),
    )
    .wait()
    .expect("planner session");
    let load = zenoh::open(
        zconfig::ZenohArgs::endpoints(&[], std::slice::from_ref(&ep))
            .to_config()
            .expect("config"),
    )
    .wait()
    .expect("load session");
    let ids: Vec<RobotId> = (0..n)
        .map(|i| RobotId::new(&format!("r{i}")).expect("id"))
        .collect();
    let nodes: Vec<PlannerNode> = ids
        .iter()
        .map(|id| {
            PlannerNode::spawn(&planner_session, &keys, id, PlannerConfig::default()).expect("node")
        })
        .collect();
    let sent: Arc<Mutex<HashMap<(usize, u64), Instant>>> = Arc::default();
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
    let (s, l) = (sent.clone(), latencies.clone());
    let _commands = load
        .declare_subscriber(keys.key_all_robots(Topic::Cmd))
        .callback(move |sample| {
            if let Ok(c) = protocol::decode::<protocol::VelocityCommand>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) {
                let i: usize = c.robot_id[1..].parse().unwrap_or(usize::MAX);
                if let Some(t0) = s.lock().unwrap().remove(&(i, c.answers_lidar_seq)) {
                    l.lock().unwrap().push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
        })
        .wait()
        .expect("subscriber");
    let publishers: Vec<_> = ids
        .iter()
        .map(|id| {
            let p = |t| {
                load.declare_publisher(keys.key(id, t))
                    .congestion_control(CongestionControl::Drop)
                    .priority(Priority::DataHigh)
                    .wait()
                    .expect("publisher")
            };
            (p(Topic::Odom), p(Topic::Lidar), p(Topic::Goal))
        })
        .collect();
    let deadline = Instant::now() + Duration::from_secs(10);
    for (_, lidar, goal) in &publishers {
        zconfig::wait_for_subscriber(lidar, deadline).expect("matching");
        zconfig::wait_for_subscriber(goal, deadline).expect("matching");
    }
    for (i, (_, _, goal)) in publishers.iter().enumerate() {
        let g = Goal {
            robot_id: format!("r{i}"),
            seq: 1,
            goal_odom_m: [50.0, 0.0],
            tolerance_m: 0.1,
        };
        goal.put(encode(&g)).wait().expect("goal");
    }
    let period = Duration::from_millis(50);
    let start = Instant::now();
    // The first second (threads and routes warming up) is sent but not measured.
    let warmup = 20;
    let ticks = warmup + (seconds / 0.05) as u64;
    let mut published = 0;
    for k in 1..=ticks {
        let stamp = k * 50_000_000;
        for (i, (odom, lidar, _)) in publishers.iter().enumerate() {
            if !in_phase {
                let due = start + period * (k as u32 - 1) + period * (i as u32) / (n as u32);
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            let o = Odometry {
                robot_id: format!("r{i}"),
                seq: k,
                stamp_robot_ns: stamp,
                boot_id: 0,
                odom_from_base: Pose2::default(),
                velocity_base: Twist2::default(),
            };
            let f = LidarFrame {
                robot_id: format!("r{i}"),
                seq: k,
                stamp_robot_ns: stamp,
                boot_id: 0,
                base_from_lidar: LidarModel::humanoid().base_from_lidar,
                points_lidar_m: points.to_vec(),
            };
            let _ = odom.put(encode(&o)).wait();
            if k > warmup {
                sent.lock().unwrap().insert((i, k), Instant::now());
            }
            let _ = lidar.put(encode(&f)).wait();
            if k > warmup {
                published += 1;
            }
        }
        let next = start + period * (k as u32);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    let mut lat = latencies.lock().unwrap().clone();
    let answered = lat.len();
    // A frame never answered is a miss: infinitely late, not left out of the percentiles.
    lat.resize(answered.max(published), f64::INFINITY);
    lat.sort_by(f64::total_cmp);
    for node in nodes {
        node.stop();
    }
    let _ = load.close().wait();
    let _ = planner_session.close().wait();
    (
        percentile(&lat, 0.5),
        percentile(&lat, 0.99),
        answered,
        published,
    )
}

fn main() {
    let in_phase = std::env::args().any(|a| a == "--in-phase");
    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let sizes = if sizes.is_empty() {
        vec![1, 10, 50, 100, 200]
    } else {
        sizes
    };
    let points = frame_points();
    println!(
        "planner capacity: 20 Hz, {} points per frame, 5 s per fleet size, {}",
        points.len(),
        if in_phase {
            "every robot's frame at once"
        } else {
            "robots' frames spread over the period"
        }
    );
    println!("| robots | p50 ms | p99 ms | commands / frames |");
    println!("| --- | --- | --- | --- |");
    for n in sizes {
        let (p50, p99, answered, published) = run(n, &points, 5.0, in_phase);
        println!("| {n} | {p50:.2} | {p99:.2} | {answered} / {published} |");
    }
}
