//! The local map per frame: update (summary, clearing, marking) plus the barriers round the
//! robot, on the 1501-point reference humanoid frame and on a 30,000-point frame (16 beams x
//! 1875 columns among walls and poles); and the way through the map for the nominal.
//! Run: `cargo bench -p localmap --bench map`.

use localmap::scene::{BoxObstacle, SceneLidar};
use localmap::{LocalMap, MapConfig, PathFinder};
use nalgebra::{Isometry2, Point2, Vector2};

fn main() {
    divan::main();
}

/// The reference frame, base frame (the humanoid's lidar 1.2 m up).
fn fixture_frame() -> Vec<[f64; 3]> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/perception/frame_0000.csv"
    );
    let text =
        std::fs::read_to_string(path).expect("the reference frame (tests/fixtures/perception)");
    text.lines()
        .filter_map(|l| {
            let v: Vec<f64> = l.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            (v.len() == 3).then(|| [v[0], v[1], v[2]])
        })
        .collect()
}

fn room() -> Vec<BoxObstacle> {
    let wall = |x: [f64; 2], y: [f64; 2]| BoxObstacle {
        x,
        y,
        height_m: 4.0,
    };
    let mut b = vec![
        wall([-1.0, 6.0], [1.2, 1.4]),
        wall([-1.0, 6.0], [-1.4, -1.2]),
        wall([-1.2, -1.0], [-1.4, 1.4]),
        wall([6.0, 6.2], [-1.4, 1.4]),
        BoxObstacle {
            x: [2.0, 2.4],
            y: [-0.2, 0.2],
            height_m: 0.3,
        },
    ];
    for k in 0..8 {
        let x = 0.8 + 0.6 * f64::from(k);
        let y = if k % 2 == 0 { 0.7 } else { -0.7 };
        b.push(BoxObstacle {
            x: [x, x + 0.1],
            y: [y, y + 0.1],
            height_m: 1.2,
        });
    }
    b
}

fn frame_of(lidar: &SceneLidar) -> Vec<[f64; 3]> {
    let mut points = Vec::new();
    lidar.scan(&room(), &Isometry2::identity(), &mut points);
    points
}

/// A map that has taken `points` for a second already (steady state), then one more frame.
fn bench_update(bencher: divan::Bencher, points: &[[f64; 3]], lidar_height_m: f64) {
    let mut map = LocalMap::new(MapConfig::default());
    let pose = Isometry2::new(Vector2::new(0.0, 0.0), 0.0);
    let mount = [0.0, 0.0, lidar_height_m];
    for i in 0..20 {
        map.update(points, &pose, mount, f64::from(i) * 0.05);
    }
    let mut t = 1.0;
    let mut discs = Vec::new();
    bencher.bench_local(|| {
        t += 0.05;
        map.update(divan::black_box(points), &pose, mount, t);
        discs.clear();
        map.nearest_per_sector(&Point2::origin(), t, |_| false, &mut discs);
        discs.len()
    });
}

#[divan::bench]
fn update_and_barriers_1501_point_reference_frame(bencher: divan::Bencher) {
    bench_update(bencher, &fixture_frame(), 1.2);
}

#[divan::bench]
fn update_and_barriers_30000_point_frame(bencher: divan::Bencher) {
    let lidar = SceneLidar {
        elevations_rad: (0..16)
            .map(|i| (-15.0 + 2.0 * f64::from(i)).to_radians())
            .collect(),
        azimuth_step_rad: std::f64::consts::TAU / 1875.0,
        height_m: 0.8,
        max_range_m: 30.0,
    };
    let points = frame_of(&lidar);
    assert!(points.len() >= 29_000, "{} points", points.len());
    bench_update(bencher, &points, 0.8);
}

#[divan::bench]
fn update_only_1501_point_reference_frame(bencher: divan::Bencher) {
    let points = fixture_frame();
    let mut map = LocalMap::new(MapConfig::default());
    let pose = Isometry2::identity();
    let mut t = 0.0;
    bencher.bench_local(|| {
        t += 0.05;
        map.update(divan::black_box(&points), &pose, [0.0, 0.0, 1.2], t);
    });
}

#[divan::bench]
fn way_through_the_map(bencher: divan::Bencher) {
    let lidar = SceneLidar::humanoid();
    let points = frame_of(&lidar);
    let mut map = LocalMap::new(MapConfig::default());
    for i in 0..5 {
        map.update(
            &points,
            &Isometry2::identity(),
            [0.0, 0.0, 1.2],
            f64::from(i) * 0.05,
        );
    }
    let mut finder = PathFinder::default();
    bencher.bench_local(|| {
        finder.carrot(
            &map,
            &[],
            &Point2::origin(),
            divan::black_box(&Point2::new(7.0, 0.0)),
            0.2,
            1.0,
            0.25,
        )
    });
}
