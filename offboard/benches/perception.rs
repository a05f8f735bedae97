//! The perception pipeline per frame, one thread: the reference 1501-point humanoid frame
//! (`tests/fixtures/perception/frame_0000.csv`) with the talk's crop box (2 m ahead,
//! +-0.5 m) and with the planner's default box, and synthetic 16-beam frames of about
//! 30,000 and 120,000 points (a lidar 0.8 m up, 16 beams from -15 to +15 deg, among poles
//! and boxes). Run: `cargo bench -p offboard --bench perception`.

use offboard::perception::{read_csv_frame, PerceptionConfig, Pipeline};

fn main() {
    divan::main();
}

fn fixture_frame() -> Vec<[f64; 3]> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/perception/frame_0000.csv"
    );
    let text =
        std::fs::read_to_string(path).expect("the reference frame (tests/fixtures/perception)");
    read_csv_frame(&text).expect("a valid CSV frame")
}

/// The talk's crop (the fixture's parameters), cropping before the voxel grid.
fn talk_config() -> PerceptionConfig {
    PerceptionConfig {
        crop_min: [0.0, -0.5, -0.2],
        crop_max: [2.0, 0.5, 1.8],
        ..PerceptionConfig::default()
    }
}

/// A 16-beam lidar 0.8 m up with `azimuth_steps` columns, ray-cast against the floor and
/// vertical cylinders (x, y, radius, height), base frame.
fn synthetic_frame(azimuth_steps: usize) -> Vec<[f64; 3]> {
    let cylinders = [
        (1.5, 0.3, 0.1, 1.5),
        (2.5, -1.0, 0.3, 1.0),
        (3.0, 1.5, 0.25, 1.7),
        (-1.5, -0.5, 0.4, 0.8),
        (0.5, -2.0, 0.05, 1.2),
        (-1.0, 2.0, 0.6, 1.0),
    ];
    let h = 0.8;
    let mut pts = Vec::with_capacity(16 * azimuth_steps);
    for beam in 0..16 {
        let el = (-15.0 + 2.0 * beam as f64).to_radians();
        for k in 0..azimuth_steps {
            let az = std::f64::consts::TAU * k as f64 / azimuth_steps as f64;
            let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            let mut best = 30.0;
            if d[2] < 0.0 {
                best = f64::min(best, h / -d[2]);
            }
            let horiz = (d[0] * d[0] + d[1] * d[1]).sqrt();
            for &(cx, cy, r, top) in &cylinders {
                // Horizontal distance along the ray's ground track to the circle.
                let (ux, uy) = (d[0] / horiz, d[1] / horiz);
                let along = cx * ux + cy * uy;
                let off2 = cx * cx + cy * cy - along * along;
                if off2 > r * r || along <= 0.0 {
                    continue;
                }
                let t = (along - (r * r - off2).sqrt()) / horiz;
                let z = h + t * d[2];
                if (0.0..=top).contains(&z) && t < best {
                    best = t;
                }
            }
            // A deterministic millimetre of "noise".
            let noise = 0.002 * (((k * 7919 + beam * 104_729) % 1000) as f64 / 1000.0 - 0.5);
            let t = best + noise;
            pts.push([t * d[0], t * d[1], h + t * d[2]]);
        }
    }
    pts
}

/// Prints each stage's share of the median frame (the pipeline times its stages).
fn report_shares(name: &str, pipeline: &mut Pipeline, points: &[[f64; 3]]) {
    let mut stages: [Vec<u64>; 4] = Default::default();
    for _ in 0..300 {
        let t = pipeline.process(points, [0.0, 0.0]).times_ns;
        for (v, x) in stages
            .iter_mut()
            .zip([t.voxel_crop, t.floor, t.cluster, t.wrap])
        {
            v.push(x);
        }
    }
    let med: Vec<f64> = stages
        .iter_mut()
        .map(|v| {
            v.sort_unstable();
            v[v.len() / 2] as f64
        })
        .collect();
    let total: f64 = med.iter().sum();
    eprintln!(
        "{name} ({} points): crop+voxel {:.0}%, floor {:.0}%, cluster {:.0}%, wrap {:.0}% of {:.1} us",
        points.len(),
        100.0 * med[0] / total,
        100.0 * med[1] / total,
        100.0 * med[2] / total,
        100.0 * med[3] / total,
        total / 1e3
    );
}

#[divan::bench]
fn humanoid_frame_1500_talk_crop(bencher: divan::Bencher) {
    let points = fixture_frame();
    let mut pipeline = Pipeline::new(talk_config());
    report_shares("talk crop", &mut pipeline, &points);
    bencher.bench_local(|| pipeline.process(divan::black_box(&points), [0.0, 0.0]));
}

#[divan::bench]
fn humanoid_frame_1500_default_crop(bencher: divan::Bencher) {
    let points = fixture_frame();
    let mut pipeline = Pipeline::new(PerceptionConfig::default());
    report_shares("default crop", &mut pipeline, &points);
    bencher.bench_local(|| pipeline.process(divan::black_box(&points), [0.0, 0.0]));
}

/// 16 beams x 1875 columns (0.19 deg) = 30,000 points; x 7500 columns = 120,000.
#[divan::bench(args = [1875, 7500])]
fn sixteen_beam_frame(bencher: divan::Bencher, columns: usize) {
    let points = synthetic_frame(columns);
    let mut pipeline = Pipeline::new(PerceptionConfig {
        lidar_azimuth_step_deg: Some(360.0 / columns as f64),
        ..PerceptionConfig::default()
    });
    report_shares("16 beams", &mut pipeline, &points);
    bencher
        .counter(divan::counter::ItemsCount::new(points.len()))
        .bench_local(|| pipeline.process(divan::black_box(&points), [0.0, 0.0]));
}
