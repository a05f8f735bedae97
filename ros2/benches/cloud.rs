//! Decoding a PointCloud2 sample (CDR bytes as they arrive) into the agent's points: a
//! Livox Mid-360 frame (20,000 points) and a 128-beam frame (130,000 points).

use ros2::cloud::{points, xyzi_cloud};
use ros2::msgs::PointCloud2;

fn main() {
    divan::main();
}

fn sample(n: usize) -> Vec<u8> {
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let a = i as f32 * 0.001;
            [10.0 * a.cos(), 10.0 * a.sin(), (i % 32) as f32 * 0.05]
        })
        .collect();
    ros2::encode(&xyzi_cloud(&pts, "lidar"))
}

/// What the agent does with each sample: the layout decoded, the data borrowed.
#[divan::bench(args = [20_000, 130_000])]
fn cdr_to_points(bencher: divan::Bencher, n: usize) {
    let bytes = sample(n);
    bencher.bench(|| {
        let cloud = ros2::decode_cloud(divan::black_box(&bytes), 64 << 20).unwrap();
        ros2::points_of(&cloud.view(), 1 << 20)
            .unwrap()
            .points_m
            .len()
    });
}

/// The same through serde's owned PointCloud2 (the data copied twice).
#[divan::bench(args = [20_000, 130_000])]
fn cdr_to_points_owned(bencher: divan::Bencher, n: usize) {
    let bytes = sample(n);
    bencher.bench(|| {
        let cloud: PointCloud2 = ros2::decode(divan::black_box(&bytes), 64 << 20).unwrap();
        points(&cloud, 1 << 20).unwrap().points_m.len()
    });
}
