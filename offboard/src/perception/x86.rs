//! The x86-64 kernels (AVX, AVX2) of the perception stages. Each computes exactly what the
//! portable code beside its stage computes; `PERCEPTION_PORTABLE=1` in the environment forces
//! the portable paths (CI runs the perception tests both ways).

use super::kernels::{in_box, ROUND_TO_INTEGER};
use super::wrapping::octagon::OctagonEdges;
use std::sync::OnceLock;

/// Whether `PERCEPTION_PORTABLE` is set (to anything but "" or "0"), read once.
pub(super) fn portable_forced() -> bool {
    static FORCED: OnceLock<bool> = OnceLock::new();
    *FORCED.get_or_init(|| {
        std::env::var_os("PERCEPTION_PORTABLE").is_some_and(|v| !v.is_empty() && v != "0")
    })
}

/// Whether the AVX kernels may run: the CPU has AVX and the portable paths are not forced.
#[inline]
pub(super) fn avx() -> bool {
    !portable_forced() && std::arch::is_x86_feature_detected!("avx")
}

/// Whether the AVX2 kernels may run (see [`avx`]).
#[inline]
pub(super) fn avx2() -> bool {
    !portable_forced() && std::arch::is_x86_feature_detected!("avx2")
}

/// [`box_prefilter_body`] in AVX intrinsics: a block's coordinates are compared as they lie
/// in memory (x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3) against bounds laid out the same way,
/// so no lane shuffling, and the per-coordinate results become one bit mask in a register.
/// The same comparisons, so the same points; the non-finite flag ORs x - x (+0 when finite).
///
/// # Safety
/// The CPU must support AVX (see [`avx`]).
#[target_feature(enable = "avx")]
pub(super) unsafe fn box_prefilter_avx(
    points: &[[f64; 3]],
    lo: [f64; 3],
    hi: [f64; 3],
    near: &mut Vec<[f64; 3]>,
) -> bool {
    use std::arch::x86_64::*;
    near.clear();
    near.reserve(points.len());
    // Lane j of the vector starting at flat index 4 g holds coordinate (4 g + j) mod 3.
    let laid_out =
        |b: [f64; 3], s: usize| _mm256_setr_pd(b[s % 3], b[(s + 1) % 3], b[(s + 2) % 3], b[s % 3]);
    let lo_v = [laid_out(lo, 0), laid_out(lo, 1), laid_out(lo, 2)];
    let hi_v = [laid_out(hi, 0), laid_out(hi, 1), laid_out(hi, 2)];
    let mut bad = _mm256_setzero_pd();
    let blocks = points.chunks_exact(16);
    let tail = blocks.remainder();
    for block in blocks {
        // Bit 3 i + c: coordinate c of point i is within its bounds.
        let mut mask = 0u64;
        for (t, four_points) in block.as_flattened().chunks_exact(12).enumerate() {
            let mut bits = 0u64;
            for (s, four) in four_points.chunks_exact(4).enumerate() {
                let v = _mm256_loadu_pd(four.as_ptr());
                let ok = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(v, lo_v[s]),
                    _mm256_cmp_pd::<_CMP_LE_OQ>(v, hi_v[s]),
                );
                bits |= (_mm256_movemask_pd(ok) as u64) << (4 * s);
                bad = _mm256_or_pd(bad, _mm256_sub_pd(v, v));
            }
            mask |= bits << (12 * t);
        }
        const EVERY_POINT: u64 = 0x2492_4924_9249;
        let mut inside = mask & (mask >> 1) & (mask >> 2) & EVERY_POINT;
        if inside == EVERY_POINT {
            near.extend_from_slice(block);
            continue;
        }
        while inside != 0 {
            near.push(block[inside.trailing_zeros() as usize / 3]);
            inside &= inside - 1;
        }
    }
    let flagged = _mm256_cmp_pd::<_CMP_NEQ_UQ>(bad, _mm256_setzero_pd());
    let mut any_bad = _mm256_movemask_pd(flagged) != 0;
    for p in tail {
        any_bad |= !p.iter().all(|c| c.is_finite());
        if in_box(p, &lo, &hi) {
            near.push(*p);
        }
    }
    any_bad
}

/// The dense voxel index's cell codes (see `DenseCells::codes`) of the points in whole
/// groups of four, in AVX intrinsics; returns how many points it coded (the caller codes the
/// rest): four points' coordinates transposed to one vector
/// per axis, then the fast path's rounding, boundary and range tests in f64 lanes (the
/// integers involved are exact there).
///
/// # Safety
/// The CPU must support AVX (see [`avx`]).
#[target_feature(enable = "avx")]
pub(super) unsafe fn cell_codes_avx(
    inv_leaf: f64,
    kmin: [i64; 3],
    dims: [u64; 3],
    points: &[[f64; 3]],
    out: &mut Vec<u32>,
) -> usize {
    use std::arch::x86_64::*;
    out.reserve(points.len());
    let round = _mm256_set1_pd(ROUND_TO_INTEGER);
    let half = _mm256_set1_pd(0.5);
    let inv = _mm256_set1_pd(inv_leaf);
    let (near_lo, near_hi) = (_mm256_set1_pd(1e-6), _mm256_set1_pd(1.0 - 1e-6));
    let zero = _mm256_setzero_pd();
    let kmin = kmin.map(|k| _mm256_set1_pd(k as f64));
    let dims = dims.map(|d| _mm256_set1_pd(d as f64));
    // As i32 lanes: -1 is OUTSIDE, -2 UNCLEAR.
    let (outside, unclear) = (_mm256_set1_pd(-1.0), _mm256_set1_pd(-2.0));
    let blocks = points.chunks_exact(4);
    let tail = blocks.remainder();
    for four in blocks {
        let at = four.as_flattened().as_ptr();
        // x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3
        let (v0, v1, v2) = (
            _mm256_loadu_pd(at),
            _mm256_loadu_pd(at.add(4)),
            _mm256_loadu_pd(at.add(8)),
        );
        let lo = _mm256_permute2f128_pd::<0x30>(v0, v1); // x0 y0 | x2 y2
        let mid = _mm256_permute2f128_pd::<0x21>(v0, v2); // z0 x1 | z2 x3
        let hi = _mm256_permute2f128_pd::<0x30>(v1, v2); // y1 z1 | y3 z3
        let axes = [
            _mm256_blend_pd::<0b1010>(lo, mid),
            _mm256_shuffle_pd::<0b0101>(lo, hi),
            _mm256_blend_pd::<0b1010>(mid, hi),
        ];
        let mut clear = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
        let mut inside = clear;
        let mut rel = [zero; 3];
        for a in 0..3 {
            let q = _mm256_mul_pd(axes[a], inv);
            let k = _mm256_sub_pd(_mm256_add_pd(_mm256_sub_pd(q, half), round), round);
            let f = _mm256_sub_pd(q, k);
            clear = _mm256_and_pd(
                clear,
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GT_OQ>(f, near_lo),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(f, near_hi),
                ),
            );
            rel[a] = _mm256_sub_pd(k, kmin[a]);
            inside = _mm256_and_pd(
                inside,
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(rel[a], zero),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(rel[a], dims[a]),
                ),
            );
        }
        let index = _mm256_add_pd(
            _mm256_mul_pd(
                _mm256_add_pd(_mm256_mul_pd(rel[0], dims[1]), rel[1]),
                dims[2],
            ),
            rel[2],
        );
        let code = _mm256_blendv_pd(unclear, _mm256_blendv_pd(outside, index, inside), clear);
        let lanes = _mm256_cvttpd_epi32(code);
        let spare = out.spare_capacity_mut();
        // SAFETY: four slots were reserved per four points.
        _mm_storeu_si128(spare.as_mut_ptr().cast(), lanes);
        out.set_len(out.len() + 4);
    }
    points.len() - tail.len()
}

/// The key with exactly `rank` keys below it, if one has (none when equal keys straddle
/// `rank`). `scratch` takes the keys as signed integers (the order kept: the sign bit
/// flipped), padded to a multiple of four with the largest, which is below none.
///
/// # Safety
/// The CPU must support AVX2 (see [`avx2`]).
#[target_feature(enable = "avx2")]
pub(super) unsafe fn key_of_rank_avx2(
    keys: &[u64],
    rank: usize,
    scratch: &mut Vec<i64>,
) -> Option<u64> {
    use std::arch::x86_64::*;
    scratch.clear();
    scratch.extend(keys.iter().map(|&k| (k ^ 1 << 63) as i64));
    scratch.resize(keys.len().next_multiple_of(4), i64::MAX);
    for (i, &key) in scratch[..keys.len()].iter().enumerate() {
        let this = _mm256_set1_epi64x(key);
        let mut below = _mm256_setzero_si256();
        for four in scratch.chunks_exact(4) {
            let v = _mm256_loadu_si256(four.as_ptr().cast());
            // All ones (-1) where v < this: subtracting counts it.
            below = _mm256_sub_epi64(below, _mm256_cmpgt_epi64(this, v));
        }
        let mut lanes = [0i64; 4];
        _mm256_storeu_si256(lanes.as_mut_ptr().cast(), below);
        if (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) == rank as i64 {
            return Some(keys[i]);
        }
    }
    None
}

/// [`hull_candidates`] in AVX intrinsics: the four values of a point in one vector's lanes
/// for the extremes (two points per step, in two sets of running extremes), then four points
/// per step against each edge, the same arithmetic as [`OctagonEdges::inside`].
///
/// # Safety
/// The CPU must support AVX (see [`avx`]).
#[target_feature(enable = "avx")]
pub(super) unsafe fn hull_candidates_avx(points: &[[f64; 2]], out: &mut Vec<[f64; 2]>) {
    use std::arch::x86_64::*;
    out.clear();
    let Some(&first) = points.first() else {
        return;
    };
    // x A + y B = (x, x + y, y, y - x): exact (a product by 0 or 1 is, and x + 0 = x).
    let along_x = _mm256_setr_pd(1.0, 1.0, 0.0, -1.0);
    let along_y = _mm256_setr_pd(0.0, 1.0, 1.0, 1.0);
    let values = |p: &[f64; 2]| {
        let (x, y) = (_mm256_set1_pd(p[0]), _mm256_set1_pd(p[1]));
        (
            _mm256_add_pd(_mm256_mul_pd(x, along_x), _mm256_mul_pd(y, along_y)),
            x,
            y,
        )
    };
    // Per set: lowest and highest values, and the x and y of the points holding them.
    let (v0, x0, y0) = values(&first);
    let mut sets = [[v0, x0, y0, v0, x0, y0]; 2];
    let pairs = points.chunks_exact(2);
    let odd = pairs.remainder();
    let visit = |set: &mut [__m256d; 6], p: &[f64; 2]| {
        let (v, x, y) = values(p);
        let lower = _mm256_cmp_pd::<_CMP_LT_OQ>(v, set[0]);
        let higher = _mm256_cmp_pd::<_CMP_GT_OQ>(v, set[3]);
        set[0] = _mm256_blendv_pd(set[0], v, lower);
        set[1] = _mm256_blendv_pd(set[1], x, lower);
        set[2] = _mm256_blendv_pd(set[2], y, lower);
        set[3] = _mm256_blendv_pd(set[3], v, higher);
        set[4] = _mm256_blendv_pd(set[4], x, higher);
        set[5] = _mm256_blendv_pd(set[5], y, higher);
    };
    for pair in pairs {
        let [a, b] = &mut sets;
        visit(a, &pair[0]);
        visit(b, &pair[1]);
    }
    for p in odd {
        visit(&mut sets[0], p);
    }
    // The two sets merged, then spilled: lane k of the low vectors is extreme k.
    let [a, b] = sets;
    let lower = _mm256_cmp_pd::<_CMP_LT_OQ>(b[0], a[0]);
    let higher = _mm256_cmp_pd::<_CMP_GT_OQ>(b[3], a[3]);
    let merged = [
        _mm256_blendv_pd(a[0], b[0], lower),
        _mm256_blendv_pd(a[1], b[1], lower),
        _mm256_blendv_pd(a[2], b[2], lower),
        _mm256_blendv_pd(a[3], b[3], higher),
        _mm256_blendv_pd(a[4], b[4], higher),
        _mm256_blendv_pd(a[5], b[5], higher),
    ];
    let mut lanes = [[0.0f64; 4]; 6];
    for (lane, v) in lanes.iter_mut().zip(merged) {
        _mm256_storeu_pd(lane.as_mut_ptr(), v);
    }
    let [low, low_x, low_y, high, high_x, high_y] = lanes;
    let mut extreme = [[0.0; 2]; 8];
    for k in 0..4 {
        extreme[k] = [low_x[k], low_y[k]];
        extreme[k + 4] = [high_x[k], high_y[k]];
    }
    let Some(edges) = OctagonEdges::new(&extreme, (high[0] - low[0]) + (high[2] - low[2])) else {
        out.extend_from_slice(points);
        return;
    };
    let edge = edges.edges.map(|e| e.map(|c| _mm256_set1_pd(c)));
    out.reserve(points.len());
    let fours = points.chunks_exact(4);
    let tail = fours.remainder();
    for four in fours {
        let at = four.as_flattened().as_ptr();
        // x0 y0 x1 y1 | x2 y2 x3 y3 -> x0 y0 x2 y2 | x1 y1 x3 y3 -> x0 x1 x2 x3, y0 y1 y2 y3
        let (v0, v1) = (_mm256_loadu_pd(at), _mm256_loadu_pd(at.add(4)));
        let (t0, t1) = (
            _mm256_permute2f128_pd::<0x20>(v0, v1),
            _mm256_permute2f128_pd::<0x31>(v0, v1),
        );
        let (x, y) = (_mm256_unpacklo_pd(t0, t1), _mm256_unpackhi_pd(t0, t1));
        let mut inside = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
        for e in &edge {
            let cross = _mm256_sub_pd(
                _mm256_mul_pd(e[2], _mm256_sub_pd(y, e[1])),
                _mm256_mul_pd(e[3], _mm256_sub_pd(x, e[0])),
            );
            inside = _mm256_and_pd(inside, _mm256_cmp_pd::<_CMP_GT_OQ>(cross, e[4]));
        }
        let mut outside = !_mm256_movemask_pd(inside) & 0b1111;
        while outside != 0 {
            out.push(four[outside.trailing_zeros() as usize]);
            outside &= outside - 1;
        }
    }
    out.extend(tail.iter().filter(|p| !edges.inside(p)));
}
