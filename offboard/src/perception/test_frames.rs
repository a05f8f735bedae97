//! Synthetic frames the stages' tests share.

use super::floor::SplitMix64;
use super::{perceive, PerceptionConfig, PerceptionOutput};

pub(super) fn floor_and_pole() -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    for i in 0..40 {
        for j in 0..40 {
            pts.push([i as f64 * 0.1, -2.0 + j as f64 * 0.1, 0.0]);
        }
    }
    for k in 0..20 {
        let a = k as f64 * 0.3;
        for z in 1..10 {
            pts.push([2.0 + 0.2 * a.cos(), 0.5 + 0.2 * a.sin(), z as f64 * 0.1]);
        }
    }
    pts
}

/// A frame of floor (tilted by `tilt_deg` about x and y) and a few objects, seeded.
pub(super) fn cluttered(seed: u64, tilt_deg: f64) -> Vec<[f64; 3]> {
    let mut rng = SplitMix64(seed);
    let mut u = move || (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
    let (sa, ca) = tilt_deg.to_radians().sin_cos();
    let mut pts = Vec::new();
    for _ in 0..3000 {
        let (x, y) = (-2.0 + 6.0 * u(), -2.5 + 5.0 * u());
        // Floor z = tan(tilt) * (x + y) / sqrt 2, with 5 mm noise.
        let z = sa / ca * (x + y) / 2f64.sqrt() + 0.005 * (u() - 0.5);
        pts.push([x, y, z]);
    }
    // Beyond the crop box (on the floor and above it): cropped away.
    for _ in 0..500 {
        let (x, y) = (4.0 + 6.0 * u(), -6.0 + 12.0 * u());
        pts.push([x, y, 2.0 * u()]);
    }
    for (cx, cy, r) in [(1.0, 1.0, 0.1), (2.5, -1.0, 0.3), (-1.0, 0.0, 0.2)] {
        for _ in 0..150 {
            let a = std::f64::consts::TAU * u();
            pts.push([cx + r * a.cos(), cy + r * a.sin(), 0.1 + 1.2 * u()]);
        }
    }
    pts
}

/// The pipeline on `pts` with `cfg` cropping first (the dense voxel index and its
/// prefilter), and voxelising the whole frame first (the reference path).
pub(super) fn crop_first_and_voxel_first(
    pts: &[[f64; 3]],
    cfg: &PerceptionConfig,
) -> (PerceptionOutput, PerceptionOutput) {
    let crop_first = PerceptionConfig {
        crop_first: true,
        ..cfg.clone()
    };
    let voxel_first = PerceptionConfig {
        crop_first: false,
        ..cfg.clone()
    };
    (perceive(pts, &crop_first), perceive(pts, &voxel_first))
}
