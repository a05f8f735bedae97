//! Crop box and voxel grid: the points inside the crop box, down-sampled to one centroid
//! per voxel. Cropping first keeps the cells touching the box whole and crops their
//! centroids exactly, so the result equals voxel-then-crop.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::cells::DenseCells;
use super::kernels::{extend_where, floor_i64, in_box};
use super::PerceptionConfig;
use std::collections::HashMap;

/// Largest dense voxel index (cells over the crop box); bigger boxes use a hash map.
const MAX_DENSE_VOXEL_CELLS: usize = 1 << 22;

/// Where voxels are found by cell.
enum VoxelIndex {
    /// A dense array over the cells touching the crop box: cell -> voxel id + 1.
    Dense {
        kmin: [i64; 3],
        dims: [usize; 3],
        slot: Vec<u32>,
        touched: Vec<u32>,
    },
    /// Unbounded (voxel grid before the crop, or a crop box too large for a dense array).
    Sparse(HashMap<[i64; 3], u32>),
}

/// The crop-and-voxel stage with its scratch: after warm-up it allocates nothing per point.
pub(super) struct VoxelCrop {
    index: VoxelIndex,
    /// Per voxel: the sums of x, y, z and the count (then the centroid and the count).
    sums: Vec<[f64; 4]>,
    /// The points the prefilter keeps.
    near: Vec<[f64; 3]>,
    /// Per point of `near`, its voxel cell (see [`DenseCells::codes`]).
    cell_codes: Vec<u32>,
    /// Whether the voxel grid adds points in runs (see [`VoxelRun`]), from the last frame.
    pub(super) voxel_runs: bool,
    /// Voxels of more than one point, by id.
    shared_voxels: Vec<u32>,
}

impl VoxelCrop {
    /// The stage for `config`: a dense voxel index over the crop box when it is small enough.
    pub(super) fn new(config: &PerceptionConfig) -> Self {
        let leaf = config.voxel_leaf;
        let voxel_index = (|| {
            if !config.crop_first || !(leaf > 0.0) {
                return None;
            }
            let mut kmin = [0i64; 3];
            let mut dims = [0usize; 3];
            let mut cells = 1usize;
            for i in 0..3 {
                let lo = (config.crop_min[i] / leaf).floor();
                let hi = (config.crop_max[i] / leaf).floor();
                if !(lo.is_finite() && hi.is_finite() && hi >= lo && hi - lo < 1e7) {
                    return None;
                }
                kmin[i] = lo as i64;
                dims[i] = (hi - lo) as usize + 1;
                cells = cells.checked_mul(dims[i])?;
            }
            (cells <= MAX_DENSE_VOXEL_CELLS).then(|| VoxelIndex::Dense {
                kmin,
                dims,
                slot: vec![0; cells],
                touched: Vec::new(),
            })
        })()
        .unwrap_or_else(|| VoxelIndex::Sparse(HashMap::new()));
        Self {
            index: voxel_index,
            sums: Vec::new(),
            near: Vec::new(),
            cell_codes: Vec::new(),
            voxel_runs: false,
            shared_voxels: Vec::new(),
        }
    }

    /// Fills `cropped` with the cropped voxel centroids; returns (non-finite points, voxels
    /// formed).
    pub(super) fn run(
        &mut self,
        config: &PerceptionConfig,
        points: &[[f64; 3]],
        cropped: &mut Vec<[f64; 3]>,
    ) -> (usize, usize) {
        let (min, max) = (config.crop_min, config.crop_max);
        let inside = |p: &[f64; 3]| in_box(p, &min, &max);
        let leaf = config.voxel_leaf;
        cropped.clear();
        let mut invalid = 0;
        if !(leaf > 0.0) {
            for p in points {
                if !p.iter().all(|c| c.is_finite()) {
                    invalid += 1;
                } else if inside(p) {
                    cropped.push(*p);
                }
            }
            return (invalid, cropped.len());
        }
        self.sums.clear();
        let sums = &mut self.sums;
        // Whether `shared_voxels` lists the voxels of more than one point.
        let mut multi_known = false;
        match &mut self.index {
            VoxelIndex::Dense {
                kmin,
                dims,
                slot,
                touched,
            } => {
                // A cheap branch-free coordinate test first (one leaf of slack: the exact test
                // is on the cell index below), so most points never reach the cell arithmetic.
                let lo = [0, 1, 2].map(|i| (kmin[i] - 1) as f64 * leaf);
                let hi = [0, 1, 2].map(|i| (kmin[i] + dims[i] as i64 + 1) as f64 * leaf);
                if box_prefilter(points, lo, hi, &mut self.near) {
                    invalid += points
                        .iter()
                        .filter(|p| !p.iter().all(|c| c.is_finite()))
                        .count();
                }
                let near = &self.near;
                let cells = DenseCells::new(leaf, *kmin, *dims);
                // Every point's cell first, four points at a time where the CPU allows: the
                // adding loops below then only look their codes up.
                let codes = &mut self.cell_codes;
                cells.codes(near, codes);
                let cell_of = |p: &[f64; 3], code: u32| match code {
                    DenseCells::OUTSIDE => None,
                    DenseCells::UNCLEAR => cells.index(p),
                    cell => Some(cell as usize),
                };
                // Two loops rather than a branch per point: each inlines its own adding.
                if self.voxel_runs {
                    let mut run = VoxelRun::new();
                    for (p, &code) in near.iter().zip(codes.iter()) {
                        if let Some(cell) = cell_of(p, code) {
                            run.add(p, cell, slot, sums, touched);
                        }
                    }
                    run.flush(sums);
                } else {
                    let shared = &mut self.shared_voxels;
                    shared.clear();
                    for (p, &code) in near.iter().zip(codes.iter()) {
                        if let Some(cell) = cell_of(p, code) {
                            add_to_voxel(p, cell, slot, sums, touched, shared);
                        }
                    }
                    multi_known = true;
                }
                // Runs pay off on dense scans (a car's lidar near the robot: several returns
                // per voxel), and cost a little on sparse ones (a humanoid's: about one);
                // the last frame decides.
                self.voxel_runs = near.len() as f64 > 1.5 * sums.len() as f64;
                for &c in touched.iter() {
                    slot[c as usize] = 0;
                }
                touched.clear();
            }
            VoxelIndex::Sparse(map) => {
                map.clear();
                let crop_first = config.crop_first;
                let (lo, hi): ([i64; 3], [i64; 3]) = (
                    min.map(|v| floor_i64(v / leaf)),
                    max.map(|v| floor_i64(v / leaf)),
                );
                for p in points {
                    if !p.iter().all(|c| c.is_finite()) {
                        invalid += 1;
                        continue;
                    }
                    let key = [
                        floor_i64(p[0] / leaf),
                        floor_i64(p[1] / leaf),
                        floor_i64(p[2] / leaf),
                    ];
                    if crop_first && (0..3).any(|i| key[i] < lo[i] || key[i] > hi[i]) {
                        continue;
                    }
                    let id = *map.entry(key).or_insert_with(|| {
                        sums.push([0.0; 4]);
                        sums.len() as u32 - 1
                    });
                    let acc = &mut sums[id as usize];
                    acc[0] += p[0];
                    acc[1] += p[1];
                    acc[2] += p[2];
                    acc[3] += 1.0;
                }
            }
        }
        if !multi_known {
            self.shared_voxels.clear();
            self.shared_voxels
                .extend((0..self.sums.len() as u32).filter(|&i| self.sums[i as usize][3] != 1.0));
        }
        // Most voxels hold one point, whose sums are its centroid: only the others divide
        // (a branch per voxel on the count mispredicted on about one in eight).
        for &i in &self.shared_voxels {
            let s = &mut self.sums[i as usize];
            *s = [s[0] / s[3], s[1] / s[3], s[2] / s[3], s[3]];
        }
        let centroids = self.sums.iter().map(|s| {
            let c = [s[0], s[1], s[2]];
            (c, inside(&c))
        });
        extend_where(cropped, centroids);
        (invalid, self.sums.len())
    }
}

/// Appends to `near` the points inside the box [lo, hi]; returns whether any point has a
/// non-finite coordinate (those are never inside).
///
/// The box test runs branch-free over blocks of 16 points, and a block wholly outside is
/// skipped at once (scan order gives long runs outside). x - x is NaN for NaN and infinities
/// (0 otherwise), so eight running sums flag a frame holding any.
fn box_prefilter(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if super::x86::avx() {
            // SAFETY: the CPU has AVX (checked just above).
            return unsafe { super::x86::box_prefilter_avx(points, lo, hi, near) };
        }
    }
    box_prefilter_body(points, lo, hi, near)
}

// `x - x` is the point: it is NaN exactly when x is not finite.
#[allow(clippy::eq_op)]
#[inline(always)]
fn box_prefilter_body(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    let in_box = |p: &[f64; 3]| in_box(p, &lo, &hi);
    near.clear();
    let mut poison = [0.0f64; 8];
    let blocks = points.chunks_exact(16);
    let tail = blocks.remainder();
    for block in blocks {
        let mut inside = [0u8; 16];
        for (o, p) in inside.iter_mut().zip(block) {
            *o = u8::from(in_box(p));
        }
        for c in block.as_flattened().chunks_exact(8) {
            for k in 0..8 {
                poison[k] += c[k] - c[k];
            }
        }
        if u128::from_le_bytes(inside) == 0 {
            continue;
        }
        extend_where(near, block.iter().zip(inside).map(|(p, o)| (*p, o != 0)));
    }
    for p in tail {
        poison[0] += (p[0] - p[0]) + (p[1] - p[1]) + (p[2] - p[2]);
        if in_box(p) {
            near.push(*p);
        }
    }
    poison.iter().any(|&v| v != 0.0)
}

/// Adds `p` to the voxel at `cell` of the dense index.
#[inline(always)]
fn add_to_voxel(
    p: &[f64; 3],
    cell: usize,
    slot: &mut [u32],
    sums: &mut Vec<[f64; 4]>,
    touched: &mut Vec<u32>,
    shared: &mut Vec<u32>,
) {
    let s = &mut slot[cell];
    if *s == 0 {
        // A new voxel starts with the point itself (no read back of a freshly stored zero).
        sums.push([p[0], p[1], p[2], 1.0]);
        *s = sums.len() as u32;
        touched.push(cell as u32);
        return;
    }
    let acc = &mut sums[*s as usize - 1];
    if acc[3] == 1.0 {
        shared.push(*s - 1);
    }
    acc[0] += p[0];
    acc[1] += p[1];
    acc[2] += p[2];
    acc[3] += 1.0;
}

/// The voxel the last points went to, its sums held in registers: consecutive returns of a
/// scan often share a voxel, and adding each to the sums in memory chains them through a
/// store and a load. The sums are the same, added in the same order.
struct VoxelRun {
    /// `usize::MAX` before the first point.
    cell: usize,
    id: usize,
    acc: [f64; 4],
}

impl VoxelRun {
    fn new() -> Self {
        Self {
            cell: usize::MAX,
            id: 0,
            acc: [0.0; 4],
        }
    }

    #[inline(always)]
    fn add(
        &mut self,
        p: &[f64; 3],
        cell: usize,
        slot: &mut [u32],
        sums: &mut Vec<[f64; 4]>,
        touched: &mut Vec<u32>,
    ) {
        if cell != self.cell {
            self.flush(sums);
            let s = &mut slot[cell];
            if *s == 0 {
                sums.push([0.0; 4]);
                *s = sums.len() as u32;
                touched.push(cell as u32);
                self.acc = [0.0; 4];
            } else {
                self.acc = sums[*s as usize - 1];
            }
            (self.id, self.cell) = (*s as usize - 1, cell);
        }
        self.acc = [
            self.acc[0] + p[0],
            self.acc[1] + p[1],
            self.acc[2] + p[2],
            self.acc[3] + 1.0,
        ];
    }

    fn flush(&self, sums: &mut [[f64; 4]]) {
        if self.cell != usize::MAX {
            sums[self.id] = self.acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::floor::SplitMix64;
    use crate::perception::test_frames::{cluttered, crop_first_and_voxel_first};

    #[test]
    fn cell_codes_match_the_scalar_index() {
        // Four points at a time (AVX) against one at a time, on boundaries, near them,
        // outside the grid on every side, and a tail that is not a multiple of four.
        let leaf = 0.05;
        let cells = DenseCells::new(leaf, [-4, -10, -4], [41, 21, 41]);
        let mut rng = SplitMix64(11);
        let mut pts = Vec::new();
        for k in -60..80 {
            for off in [0.0, 1e-15, -1e-15, 1e-9, -1e-7, 0.013, 0.049] {
                let x = k as f64 * leaf + off;
                pts.push([x, 0.5 * x - 0.3, 1.9 - x]);
            }
        }
        for _ in 0..2001 {
            let u = |r: &mut SplitMix64| (r.next() >> 11) as f64 / (1u64 << 53) as f64;
            pts.push([
                4.0 * u(&mut rng) - 1.5,
                3.0 * u(&mut rng) - 1.5,
                3.0 * u(&mut rng) - 0.7,
            ]);
        }
        let mut codes = Vec::new();
        cells.codes(&pts, &mut codes);
        assert_eq!(codes.len(), pts.len());
        let (mut unclear, mut outside) = (0, 0);
        for (p, &code) in pts.iter().zip(&codes) {
            match code {
                DenseCells::UNCLEAR => unclear += 1,
                DenseCells::OUTSIDE => {
                    outside += 1;
                    assert_eq!(cells.index(p), None, "{p:?}");
                }
                c => assert_eq!(Some(c as usize), cells.index(p), "{p:?}"),
            }
        }
        // Only the vector path leaves points near a boundary to the scalar index.
        #[cfg(target_arch = "x86_64")]
        let vectorised = crate::perception::x86::avx();
        #[cfg(not(target_arch = "x86_64"))]
        let vectorised = false;
        assert!(
            (unclear > 100 || !vectorised) && outside > 500,
            "{unclear} unclear, {outside} outside"
        );
    }

    #[test]
    fn voxel_cells_on_the_boundaries_match_the_division() {
        // Coordinates on and a hair either side of cell boundaries (k x leaf), where the
        // multiply-and-round cell index must defer to floor(p / leaf).
        let leaf = 0.05;
        let mut pts = Vec::new();
        for (i, off) in [0.0, 1e-15, -1e-15, 1e-9, -1e-9, 1e-7, 0.02]
            .iter()
            .enumerate()
        {
            for k in -30..70 {
                let x = k as f64 * leaf + off;
                pts.push([x, (k % 9) as f64 * leaf - off, 0.3 + i as f64 * leaf + off]);
                pts.push([-x, x * 0.5, 1.0 - off]);
            }
        }
        for p in pts.clone() {
            pts.push([f64::from_bits(p[0].to_bits() + 1), p[1], p[2]]);
        }
        let cfg = PerceptionConfig {
            min_cluster: 1,
            ..PerceptionConfig::default()
        };
        let (fast, reference) = crop_first_and_voxel_first(&pts, &cfg);
        assert_eq!(fast.counts.crop, reference.counts.crop);
        assert_eq!(fast.clusters, reference.clusters);
    }

    #[test]
    fn voxels_on_the_grids_edges_keep_all_their_points() {
        // A point at the crop's bound shares its voxel with one just inside the dense grid's
        // far edge; if the prefilter dropped the second, the centroid would move into the box.
        let cfg = PerceptionConfig {
            min_cluster: 1,
            floor_band: -10.0,
            outlier_k: 0.0,
            ..PerceptionConfig::default()
        };
        let leaf = cfg.voxel_leaf;
        let mut pts = Vec::new();
        for axis in 0..3 {
            let (lo, hi) = (cfg.crop_min[axis], cfg.crop_max[axis]);
            let (k_lo, k_hi) = ((lo / leaf).floor(), (hi / leaf).floor());
            for (bound, edge) in [(lo, k_lo * leaf), (hi, (k_hi + 1.0) * leaf)] {
                let mut near_edge = edge;
                for _ in 0..4 {
                    // Just inside the grid: floor(p / leaf) still names an edge cell.
                    near_edge = if bound == lo {
                        near_edge.next_up()
                    } else {
                        near_edge.next_down()
                    };
                    let mut p = [1.0, 0.3, 0.9];
                    p[axis] = bound;
                    pts.push(p);
                    p[axis] = near_edge;
                    pts.push(p);
                }
            }
        }
        let (fast, reference) = crop_first_and_voxel_first(&pts, &cfg);
        assert_eq!(fast.counts.crop, reference.counts.crop);
        assert_eq!(fast.clusters, reference.clusters);
    }

    #[test]
    fn the_prefilter_builds_agree() {
        // Whichever build the CPU runs, the portable one gives the same points and flag.
        let mut pts = cluttered(4, 1.0);
        pts.insert(37, [f64::NAN, 0.0, 0.0]);
        let (lo, hi): ([f64; 3], [f64; 3]) = ([-2.0, -2.5, -0.2], [4.0, 2.5, 1.8]);
        // On the bounds (inside: inclusive) and one ulp beyond, on every axis.
        for axis in 0..3 {
            for (v, beyond) in [
                (lo[axis], lo[axis].next_down()),
                (hi[axis], hi[axis].next_up()),
            ] {
                let mut p = [0.5, 0.5, 0.5];
                p[axis] = v;
                pts.insert(40 + axis, p);
                p[axis] = beyond;
                pts.push(p);
            }
        }
        let (mut a, mut b) = (Vec::new(), Vec::new());
        assert!(box_prefilter(&pts, lo, hi, &mut a));
        assert!(box_prefilter_body(&pts, lo, hi, &mut b));
        assert_eq!(a, b);
        assert!(!box_prefilter_body(&pts[38..], lo, hi, &mut b));
        let inside = |p: &&[f64; 3]| (0..3).all(|i| p[i] >= lo[i] && p[i] <= hi[i]);
        assert_eq!(b.len(), pts[38..].iter().filter(inside).count());
    }
}
