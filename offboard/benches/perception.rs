//! The perception pipeline per frame on the reference 1501-point humanoid frame
//! (`../shared/fixtures/perception/frame_0000.csv`). Run: `cargo bench -p offboard --bench perception`.

use offboard::perception::{perceive, PerceptionConfig};

fn main() {
    divan::main();
}

fn frame() -> Vec<[f64; 3]> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/fixtures/perception/frame_0000.csv"
    );
    let text = std::fs::read_to_string(path).expect("the reference frame (../shared/fixtures)");
    text.lines()
        .filter_map(|l| {
            let v: Vec<f64> = l.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            (v.len() == 3).then(|| [v[0], v[1], v[2]])
        })
        .collect()
}

#[divan::bench]
fn humanoid_frame_1500(bencher: divan::Bencher) {
    let points = frame();
    let config = PerceptionConfig {
        crop_min: [0.0, -0.5, -0.2],
        crop_max: [2.0, 0.5, 1.8],
        ..PerceptionConfig::default()
    };
    bencher.bench(|| perceive(divan::black_box(&points), &config));
}
