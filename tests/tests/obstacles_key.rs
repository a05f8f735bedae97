//! Contract: the planner publishes its tracked obstacles on `<prefix>/<robot>/obstacles`
//! (`ObstacleList`) for viewers, one list per lidar frame, in the odometry frame.

use protocol::{decode, DecodeLimits, KeyScheme, ObstacleList, RobotId, Topic};
use sim_bridge::{run, RunOptions, Scenario};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::{scenario_path, within};
use zenoh::Wait;

#[test]
fn tracked_obstacles_are_published_for_viewers() {
    let scenario = Scenario::from_file(&scenario_path("humanoid/approaching.toml")).unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let options = RunOptions {
        planner_listen: Some(planner_ep.clone()),
        ..RunOptions::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let viewer_stop = stop.clone();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let viewer = std::thread::spawn(move || {
        let session = tests::session_connecting_early(&[planner_ep]);
        let key = KeyScheme::default().key(&RobotId::new("g1").unwrap(), Topic::Obstacles);
        let sub = session
            .declare_subscriber(key)
            .with(zenoh::handlers::FifoChannel::new(4096))
            .wait()
            .unwrap();
        let _ = ready_tx.send(());
        let mut lists = Vec::new();
        while !viewer_stop.load(Ordering::Relaxed) {
            if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(20)) {
                let bytes = sample.payload().to_bytes();
                lists.push(decode::<ObstacleList>(&bytes, &DecodeLimits::default()).unwrap());
            }
        }
        while let Ok(Some(sample)) = sub.try_recv() {
            let bytes = sample.payload().to_bytes();
            lists.push(decode::<ObstacleList>(&bytes, &DecodeLimits::default()).unwrap());
        }
        lists
    });
    // The viewer dials every 20 ms from before the run starts, so it hears the whole run.
    ready
        .recv_timeout(Duration::from_secs(30))
        .expect("the viewer session opens");
    let summary = within(Duration::from_secs(120), move || {
        run(&scenario, &options).expect("run completes")
    });
    stop.store(true, Ordering::Relaxed);
    let lists = viewer.join().unwrap();
    assert!(summary.passed, "{}", summary.human());
    assert!(lists.len() > 50, "only {} obstacle lists", lists.len());
    assert!(lists.iter().all(|l| l.robot_id == "g1"));
    // Frames in order, each answered once.
    assert!(lists.windows(2).all(|w| w[0].lidar_seq < w[1].lidar_seq));
    // The walking person is tracked with a velocity (the scenario's person walks at the
    // robot along -x).
    let moving = lists
        .iter()
        .flat_map(|l| &l.obstacles)
        .filter(|o| o.updates >= 20 && o.velocity_odom_mps[0] < -0.2)
        .count();
    assert!(moving > 10, "no moving track among {:?}", lists.last());
    assert!(lists
        .iter()
        .flat_map(|l| &l.obstacles)
        .all(|o| o.radius_m >= 0.0 && o.velocity_cov[0] >= 0.0));
}
