//! The onboard guard per tick on the 1501-point reference humanoid frame: its map's update
//! with the new scan, the nearest kept cell per sector, and the exact-QP filter. Run: `cargo bench -p onboard --bench guard`.

use onboard::guard::{Guard, GuardConfig};
use protocol::{LidarFrame, Pose2, Pose3, Twist2};

fn main() {
    divan::main();
}

fn frame() -> LidarFrame {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/perception/frame_0000.csv"
    );
    let text =
        std::fs::read_to_string(path).expect("the reference frame (tests/fixtures/perception)");
    // The fixture is in the base frame, the humanoid's lidar 1.2 m up: shifting the points
    // down by the mount height gives them in the lidar frame.
    let points_lidar_m = text
        .lines()
        .filter_map(|l| {
            let v: Vec<f32> = l.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            (v.len() == 3).then(|| [v[0], v[1], v[2] - 1.2])
        })
        .collect();
    LidarFrame {
        robot_id: "g1".into(),
        seq: 1,
        stamp_robot_ns: 0,
        boot_id: 0,
        base_from_lidar: Pose3 {
            translation_m: [0.0, 0.0, 1.2],
            rpy_rad: [0.0; 3],
        },
        points_lidar_m,
    }
}

#[divan::bench]
fn scan_and_filter_1500_points(bencher: divan::Bencher) {
    let frame = frame();
    let mut guard = Guard::new(GuardConfig::default());
    let pose = Pose2::default();
    let nominal = Twist2 {
        vx_mps: 0.5,
        vy_mps: 0.0,
        omega_radps: 0.0,
    };
    let mut frame = frame;
    bencher.bench_local(|| {
        // A new frame each time: its map keeps what the frames before it saw.
        frame.stamp_robot_ns += 50_000_000;
        guard.update_scan(divan::black_box(&frame), &pose);
        guard.filter(&pose, divan::black_box(&nominal))
    });
}

#[divan::bench]
fn filter_only(bencher: divan::Bencher) {
    let frame = frame();
    let mut guard = Guard::new(GuardConfig::default());
    let pose = Pose2::default();
    guard.update_scan(&frame, &pose);
    let nominal = Twist2 {
        vx_mps: 0.5,
        vy_mps: 0.0,
        omega_radps: 0.0,
    };
    bencher.bench_local(|| guard.filter(&pose, divan::black_box(&nominal)));
}
