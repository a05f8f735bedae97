//! The agent's added latency on a ROS 2 robot: from a PointCloud2 sample's put on the
//! robot's rmw_zenoh key to the agent's lidar frame arriving on the planner's key, in one
//! Zenoh session (no network), clouds of 20,000 points at 20 Hz, odometry at 50 Hz; the
//! agent's control loop and guard run as on the robot. Prints p50 / p99 / max, and the
//! same two Zenoh hops without the agent (a subscriber that forwards a frame-sized payload
//! at once), which the agent's added latency is the rest of.
//! Run: `cargo bench -p onboard --bench ros2_latency` (`-- N` clouds, default 200).

use onboard::{Agent, AgentConfig, Ros2Io};
use protocol::{KeyScheme, RobotId, Topic};
use ros2::msgs;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn main() {
    // As `onboard run` does.
    onboard::heap::keep_large_buffers();
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(200);
    let mut config = zconfig::ZenohArgs::endpoints(&[], &[]).to_config().unwrap();
    config.insert_json5("listen/endpoints", "[]").unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let robot = RobotId::new("g1").unwrap();
    let keys = KeyScheme::default();
    let ros2_config = ros2::Ros2Config::default();
    let mut io = Ros2Io::new(
        &session,
        &keys,
        &robot,
        ros2_config.clone(),
        auth::Seal::new(None),
    )
    .unwrap();
    let mut agent = Agent::new(&session, AgentConfig::new(robot.clone())).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_c = stop.clone();
    let agent_thread = std::thread::spawn(move || agent.run(&mut io, &stop_c));

    let arrivals: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::default();
    let arrivals_c = arrivals.clone();
    let _frames = session
        .declare_subscriber(keys.key(&robot, Topic::Lidar))
        .callback(move |sample| {
            let at = Instant::now();
            if let Ok(f) = protocol::decode::<protocol::LidarFrame>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) {
                arrivals_c.lock().unwrap().push((f.seq, at));
            }
        })
        .wait()
        .unwrap();
    let odom_key = ros2::wire::rmw_key(0, &ros2_config.odom_topic, &msgs::ODOMETRY, true);
    let points_key = ros2::wire::rmw_key(0, &ros2_config.points_topic, &msgs::POINT_CLOUD2, true);
    let odom_pub = session.declare_publisher(odom_key).wait().unwrap();
    let points_pub = session.declare_publisher(points_key).wait().unwrap();
    let odom = ros2::encode(&msgs::Odometry {
        header: msgs::Header::default(),
        child_frame_id: "base_link".into(),
        pose: msgs::PoseWithCovariance {
            pose: msgs::Pose::default(),
            covariance: [0.0; 36],
        },
        twist: msgs::TwistWithCovariance {
            twist: msgs::Twist::default(),
            covariance: [0.0; 36],
        },
    });
    let pts: Vec<[f32; 3]> = (0..20_000)
        .map(|i| {
            let a = i as f32 * 0.0031;
            [6.0 * a.cos(), 6.0 * a.sin(), (i % 40) as f32 * 0.05 - 1.0]
        })
        .collect();
    let cloud = ros2::encode(&ros2::cloud::xyzi_cloud(&pts, "lidar"));
    let mut sent = Vec::with_capacity(n);
    let start = Instant::now();
    for k in 0..(n * 5 + 25) {
        let due = start + Duration::from_millis(20 * k as u64);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        odom_pub.put(odom.clone()).wait().unwrap();
        // A cloud every 50 ms, after half a second of odometry.
        if k >= 25 && (k - 25) % 5 == 2 && sent.len() < n {
            let t = Instant::now();
            points_pub.put(cloud.clone()).wait().unwrap();
            sent.push(t);
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let _ = agent_thread.join();
    let arrivals = arrivals.lock().unwrap();
    let mut lat_us: Vec<f64> = arrivals
        .iter()
        .filter_map(|(seq, at)| {
            let put = sent.get((*seq as usize).checked_sub(1)?)?;
            Some(at.duration_since(*put).as_secs_f64() * 1e6)
        })
        .collect();
    let answered = lat_us.len();
    lat_us.resize(sent.len().max(answered), f64::INFINITY);
    lat_us.sort_by(f64::total_cmp);
    let q = |p: f64| lat_us[((p * lat_us.len() as f64).ceil() as usize).clamp(1, lat_us.len()) - 1];
    println!(
        "ros2 cloud (20000 points, 20 Hz) to agent lidar frame: p50 {:.0} us, p99 {:.0} us, max {:.0} us; {answered} of {} frames",
        q(0.5),
        q(0.99),
        lat_us.last().copied().unwrap_or(f64::NAN),
        sent.len()
    );
    drop(arrivals);
    let hops = transport_only(&session, &cloud, n);
    println!(
        "the same two hops without the agent: p50 {:.0} us, p99 {:.0} us",
        hops[hops.len() / 2],
        hops[((0.99 * hops.len() as f64).ceil() as usize).clamp(1, hops.len()) - 1]
    );
}

/// Put `cloud` on one key, forward a frame-sized payload from its subscriber to another key
/// and time the arrival there: the Zenoh part of the figure above, n times at 20 Hz.
fn transport_only(session: &zenoh::Session, cloud: &[u8], n: usize) -> Vec<f64> {
    let frame = vec![7u8; 240_060];
    let forward = session.declare_publisher("bench/frame").wait().unwrap();
    let _hop = session
        .declare_subscriber("bench/cloud")
        .callback(move |_| {
            let _ = forward.put(frame.clone()).wait();
        })
        .wait()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _end = session
        .declare_subscriber("bench/frame")
        .callback(move |_| {
            let _ = tx.send(Instant::now());
        })
        .wait()
        .unwrap();
    let cloud_pub = session.declare_publisher("bench/cloud").wait().unwrap();
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        cloud_pub.put(cloud.to_vec()).wait().unwrap();
        if let Ok(at) = rx.recv_timeout(Duration::from_secs(1)) {
            out.push(at.duration_since(t).as_secs_f64() * 1e6);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    out.sort_by(f64::total_cmp);
    out
}
