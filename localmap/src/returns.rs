//! Per-return geometry of a lidar frame, for the map's ray summary: each return's bearing
//! sector, range bin, slope and odometry-frame cell, computed a chunk at a time branch-free.
//!
//! The loop is written so the compiler vectorises it; on x86-64 with AVX2 the same body is
//! compiled a second time for 8 lanes and chosen at run time. Both give the same bits (IEEE
//! add, multiply, divide and square root are exact to the rounding in any width).

use crate::angle::fast_atan2;
use std::f32::consts::PI;

/// Range bins per bearing sector of the per-frame ray summary.
pub(crate) const RANGE_BINS: usize = 64;

/// Returns handled per chunk (the per-chunk arrays live on the stack).
pub(crate) const CHUNK: usize = 256;

/// What a return's geometry depends on: the lidar's place, the pose, the summary's grid.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FrameGeometry {
    /// Lidar position in the base frame, metres.
    pub lidar_base: [f32; 3],
    /// `odom_from_base` as (cos, sin, x, y).
    pub odom_from_base: [f64; 4],
    /// Cells per metre.
    pub cells_per_m: f64,
    /// Sectors per radian, and the last sector's index plus one half.
    pub sectors_per_rad: f32,
    pub top_sector: f32,
    /// Range bins per metre, and the last bin's index plus one half.
    pub bins_per_m: f32,
    pub top_bin: f32,
    /// Square of the summary's range, metres squared.
    pub max_range2: f32,
    /// Obstacle band, metres above the base.
    pub z_min: f32,
    pub z_max: f32,
}

/// One chunk's returns, index by index.
#[derive(Clone, Debug)]
pub(crate) struct ChunkGeometry {
    /// Sector x bins + bin, or -1 for a return the summary skips (out of range, at the
    /// lidar, or not finite).
    pub key: [i32; CHUNK],
    /// Horizontal range from the lidar, metres.
    pub range: [f32; CHUNK],
    /// (z - lidar z) / range.
    pub slope: [f32; CHUNK],
    /// In the obstacle band.
    pub in_band: [bool; CHUNK],
    /// Odometry-frame cell.
    pub cell: [[i64; 2]; CHUNK],
}

impl Default for ChunkGeometry {
    fn default() -> Self {
        Self {
            key: [0; CHUNK],
            range: [0.0; CHUNK],
            slope: [0.0; CHUNK],
            in_band: [false; CHUNK],
            cell: [[0; 2]; CHUNK],
        }
    }
}

/// Fills `out` for `chunk` (at most [`CHUNK`] returns, base frame, metres).
pub(crate) fn chunk_geometry(
    geometry: &FrameGeometry,
    chunk: &[[f64; 3]],
    out: &mut ChunkGeometry,
) {
    debug_assert!(chunk.len() <= CHUNK);
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { chunk_geometry_avx2(geometry, chunk, out) };
        return;
    }
    chunk_geometry_body(geometry, chunk, out);
}

/// Whether the 8-lane build may run: the CPU has AVX2 and `LOCALMAP_PORTABLE` is not set
/// (to anything but "" or "0").
#[cfg(target_arch = "x86_64")]
fn avx2() -> bool {
    use std::sync::OnceLock;
    static AVX2: OnceLock<bool> = OnceLock::new();
    *AVX2.get_or_init(|| {
        let forced =
            std::env::var_os("LOCALMAP_PORTABLE").is_some_and(|v| !v.is_empty() && v != "0");
        !forced && std::arch::is_x86_feature_detected!("avx2")
    })
}

/// [`chunk_geometry_body`] compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn chunk_geometry_avx2(
    geometry: &FrameGeometry,
    chunk: &[[f64; 3]],
    out: &mut ChunkGeometry,
) {
    chunk_geometry_body(geometry, chunk, out);
}

#[inline(always)]
// Index loops: the indices are below both lengths, which lets the loops vectorise.
#[allow(clippy::needless_range_loop)]
fn chunk_geometry_body(g: &FrameGeometry, chunk: &[[f64; 3]], out: &mut ChunkGeometry) {
    // Settings into locals: the loop body then reads registers only.
    let [lx, ly, lz] = g.lidar_base;
    let [cos, sin, tx, ty] = g.odom_from_base;
    let (per_rad, top_sector, per_m, top_bin) =
        (g.sectors_per_rad, g.top_sector, g.bins_per_m, g.top_bin);
    let (max_r2, z_min, z_max, cells_per_m) = (g.max_range2, g.z_min, g.z_max, g.cells_per_m);
    // Indices known below both lengths: no bounds checks, so the loop vectorises.
    let n = chunk.len().min(CHUNK);
    for i in 0..n {
        let p = &chunk[i];
        let (x, y, z) = (p[0] as f32, p[1] as f32, p[2] as f32);
        let (dx, dy) = (x - lx, y - ly);
        let r2 = dx * dx + dy * dy;
        let r = r2.sqrt();
        let sector = floor_small(((fast_atan2(dy, dx) + PI) * per_rad).min(top_sector));
        let bin = floor_small((r * per_m).min(top_bin));
        // NaN fails every comparison: such a return is skipped.
        let usable = r2 <= max_r2 && r >= 1e-3 && !z.is_nan();
        out.key[i] = if usable {
            sector * RANGE_BINS as i32 + bin
        } else {
            -1
        };
        out.range[i] = r;
        out.slope[i] = (z - lz) / r;
        out.in_band[i] = z >= z_min && z <= z_max;
    }
    // The cells in a loop of their own: f64 lanes are half as many as f32 ones.
    for i in 0..n {
        let p = &chunk[i];
        let (ox, oy) = (tx + cos * p[0] - sin * p[1], ty + sin * p[0] + cos * p[1]);
        out.cell[i] = [floor_cell(ox * cells_per_m), floor_cell(oy * cells_per_m)];
    }
}

/// The floor of `x` for |x| < 2^22, branch-free so that loops of it vectorise (Rust's
/// saturating casts do not): the float's own rounding to nearest, then one down where that
/// went up. Exact: a wall face on a cell edge (walls at round coordinates) lands in the
/// cell above the edge, as `floor` puts it.
#[inline(always)]
pub(crate) fn floor_small(x: f32) -> i32 {
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: the mantissa then holds the integer.
    let shifted = x + SHIFT;
    let rounded = shifted - SHIFT;
    let n = shifted.to_bits().wrapping_sub(SHIFT.to_bits()) as i32;
    n - i32::from(rounded > x)
}

/// A cell index: the floor of `x` for |x| < 2^50, exact and branch-free like
/// [`floor_small`].
#[inline(always)]
pub(crate) fn floor_cell(x: f64) -> i64 {
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
    let shifted = x + SHIFT;
    let rounded = shifted - SHIFT;
    let n = shifted.to_bits().wrapping_sub(SHIFT.to_bits()) as i64;
    n - i64::from(rounded > x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn geometry(heading: f64) -> FrameGeometry {
        FrameGeometry {
            lidar_base: [0.1, -0.05, 1.2],
            odom_from_base: [heading.cos(), heading.sin(), 3.0, -7.0],
            cells_per_m: 20.0,
            sectors_per_rad: 180.0 / std::f32::consts::TAU,
            top_sector: 179.5,
            bins_per_m: 64.0 / 6.0,
            top_bin: 63.5,
            max_range2: 36.0,
            z_min: 0.15,
            z_max: 1.8,
        }
    }

    proptest! {
        #[test]
        fn floors_are_exact(x in -4_000_000.0f32..4_000_000.0, k in -5000i32..5000) {
            prop_assert_eq!(floor_small(x), x.floor() as i32);
            let y = f64::from(x) * 1.37;
            prop_assert_eq!(floor_cell(y), y.floor() as i64);
            // Integers and the values either side of them.
            let e = k as f32;
            for v in [e, e.next_down(), e.next_up(), e + 0.5] {
                prop_assert_eq!(floor_small(v), v.floor() as i32, "{}", v);
                let w = f64::from(v);
                prop_assert_eq!(floor_cell(w), w.floor() as i64, "{}", w);
            }
        }

        #[test]
        fn returns_land_in_their_own_sector_bin_and_cell(
            pts in prop::collection::vec((-8.0f64..8.0, -8.0f64..8.0, -1.0f64..3.0), 1..CHUNK),
            heading in -3.2f64..3.2,
        ) {
            let g = geometry(heading);
            let chunk: Vec<[f64; 3]> = pts.iter().map(|&(x, y, z)| [x, y, z]).collect();
            let mut out = ChunkGeometry::default();
            chunk_geometry(&g, &chunk, &mut out);
            let mut portable = ChunkGeometry::default();
            chunk_geometry_body(&g, &chunk, &mut portable);
            let mut usable = 0;
            for (i, p) in chunk.iter().enumerate() {
                // The dispatched build gives the portable build's bits.
                prop_assert_eq!(out.key[i], portable.key[i]);
                prop_assert_eq!(out.slope[i].to_bits(), portable.slope[i].to_bits());
                prop_assert_eq!(out.cell[i], portable.cell[i]);
                let (dx, dy) = (p[0] - 0.1, p[1] + 0.05);
                let r = dx.hypot(dy);
                if !(0.01..=5.99).contains(&r) {
                    continue;
                }
                usable += 1;
                let k = out.key[i];
                let bearing = dy.atan2(dx) + std::f64::consts::PI;
                let sector = f64::from(k / 64);
                let width = std::f64::consts::TAU / 180.0;
                prop_assert!(bearing >= sector * width - 1e-4 && bearing <= (sector + 1.0) * width + 1e-4);
                let bin = f64::from(k % 64);
                prop_assert!(r >= bin * 6.0 / 64.0 - 1e-4 && r <= (bin + 1.0) * 6.0 / 64.0 + 1e-4);
                let (c, s) = (heading.cos(), heading.sin());
                let (ox, oy) = (3.0 + c * p[0] - s * p[1], -7.0 + s * p[0] + c * p[1]);
                prop_assert_eq!(out.cell[i], [(ox * 20.0).floor() as i64, (oy * 20.0).floor() as i64]);
                prop_assert!((f64::from(out.slope[i]) - (p[2] - 1.2) / r).abs() < 1e-4);
            }
            prop_assume!(usable > 0);
        }
    }

    #[test]
    fn non_finite_and_far_returns_are_skipped() {
        let g = geometry(0.0);
        let chunk = [
            [f64::NAN, 1.0, 0.5],
            [1.0, f64::INFINITY, 0.5],
            [1.0, 1.0, f64::NAN],
            [9.0, 0.0, 0.5],
            [0.1, -0.05, 0.5],
            [1.0, 1.0, 0.5],
        ];
        let mut out = ChunkGeometry::default();
        chunk_geometry(&g, &chunk, &mut out);
        assert_eq!(&out.key[..6], &[-1, -1, -1, -1, -1, out.key[5]]);
        assert!(out.key[5] >= 0);
    }
}
