//! The dense voxel index's cell arithmetic: floor(p / leaf) per axis without divisions, exact
//! (near a cell boundary the division decides).

use super::kernels::{floor_i64, ROUND_TO_INTEGER};

/// Cell indices of the dense voxel index over the crop box.
///
/// floor(p / leaf) without divisions: q = p x (1 / leaf) is within 4e-7 of p / leaf while
/// cell indices stay below 2^30, so the floors agree unless q lies that close to an integer,
/// and there the division decides. Adding 1.5 x 2^52 rounds q - 1/2 to an integer held in
/// the low mantissa bits.
pub(super) struct DenseCells {
    leaf: f64,
    inv_leaf: f64,
    kmin: [i64; 3],
    dims: [u64; 3],
    small_cells: bool,
}

impl DenseCells {
    /// 1.5 x 2^52: (q - 1/2) + ROUND rounds q - 1/2 to an integer held in the low mantissa
    /// bits (for |q| < 2^51).
    pub(super) const ROUND: f64 = ROUND_TO_INTEGER;

    pub(super) fn new(leaf: f64, kmin: [i64; 3], dims: [usize; 3]) -> Self {
        let dims = dims.map(|d| d as u64);
        Self {
            leaf,
            inv_leaf: 1.0 / leaf,
            kmin,
            dims,
            small_cells: kmin
                .iter()
                .zip(dims.iter())
                .all(|(&k, &d)| k.unsigned_abs() + d + 1 < 1 << 30),
        }
    }

    /// [`Self::codes`] for a point outside the grid.
    pub(super) const OUTSIDE: u32 = u32::MAX;
    /// [`Self::codes`] for a point within 1e-6 of a cell boundary: [`Self::index`] decides.
    pub(super) const UNCLEAR: u32 = u32::MAX - 1;

    /// Per point, its cell index, [`Self::OUTSIDE`] or [`Self::UNCLEAR`], into `out`: the
    /// arithmetic of [`Self::index`]'s fast path, four points at a time with AVX.
    pub(super) fn codes(&self, points: &[[f64; 3]], out: &mut Vec<u32>) {
        out.clear();
        #[cfg(target_arch = "x86_64")]
        {
            // Cell indices below 2^31 convert exactly to i32 lanes (and leave the two codes
            // free).
            let cells_fit = self.dims.iter().product::<u64>() < 1 << 31;
            if self.small_cells && cells_fit && super::x86::avx() {
                // SAFETY: the CPU has AVX (checked just above).
                let done = unsafe {
                    super::x86::cell_codes_avx(self.inv_leaf, self.kmin, self.dims, points, out)
                };
                out.extend(points[done..].iter().map(|p| self.code(p)));
                return;
            }
        }
        out.extend(points.iter().map(|p| self.code(p)));
    }

    pub(super) fn code(&self, p: &[f64; 3]) -> u32 {
        self.index(p).map_or(Self::OUTSIDE, |c| c as u32)
    }

    /// The index of `p`'s cell, if inside the grid.
    #[inline(always)]
    pub(super) fn index(&self, p: &[f64; 3]) -> Option<usize> {
        const ROUND: f64 = DenseCells::ROUND;
        let inv = self.inv_leaf;
        let q = [p[0] * inv, p[1] * inv, p[2] * inv];
        let y = [
            (q[0] - 0.5) + ROUND,
            (q[1] - 0.5) + ROUND,
            (q[2] - 0.5) + ROUND,
        ];
        let f = [
            q[0] - (y[0] - ROUND),
            q[1] - (y[1] - ROUND),
            q[2] - (y[2] - ROUND),
        ];
        let clear = self.small_cells
            & (f[0] > 1e-6)
            & (f[0] < 1.0 - 1e-6)
            & (f[1] > 1e-6)
            & (f[1] < 1.0 - 1e-6)
            & (f[2] > 1e-6)
            & (f[2] < 1.0 - 1e-6);
        let k = if clear {
            let round_bits = ROUND.to_bits() as i64;
            y.map(|c| c.to_bits() as i64 - round_bits)
        } else {
            p.map(|c| floor_i64(c / self.leaf))
        };
        let [kx, ky, kz] = [0, 1, 2].map(|i| (k[i] - self.kmin[i]) as u64);
        let d = self.dims;
        // One unsigned comparison per axis also rejects negatives.
        if (kx >= d[0]) | (ky >= d[1]) | (kz >= d[2]) {
            return None;
        }
        Some(((kx * d[1] + ky) * d[2] + kz) as usize)
    }
}
