//! Small branch-free helpers the stages share: comparisons without NaN handling, appends
//! that keep items by a flag, and the passes of a counting sort.

#![allow(clippy::neg_cmp_op_on_partial_ord)]

/// The larger of two values by a plain comparison: `f64::max`'s NaN handling costs
/// instructions and keeps loops from vectorising. A NaN `a` loses (clustering sees cropped,
/// finite points, and puts anything else first).
#[inline(always)]
pub(crate) fn larger(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// The smaller of two values (see [`larger`]); a NaN `a` loses.
#[inline(always)]
pub(crate) fn smaller(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// floor(x) as an integer, without the libm call `f64::floor` becomes on baseline x86-64
/// (no SSE4.1); identical results for |x| < 2^63.
#[inline]
pub(crate) fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

/// Appends to `dst` the items paired with `true`, without a branch per item: each is written
/// past the end and the length advances only if it is kept (in scan order points go in and
/// out of a box or a band often, and a branch mispredicts there).
#[inline(always)]
pub(crate) fn extend_where<T: Copy>(
    dst: &mut Vec<T>,
    items: impl ExactSizeIterator<Item = (T, bool)>,
) {
    let n = items.len();
    dst.reserve(n);
    let start = dst.len();
    let spare = &mut dst.spare_capacity_mut()[..n];
    let mut kept = 0;
    for (i, (item, keep)) in items.enumerate() {
        // kept <= i < n: in bounds (the iterator's exact length is only trusted through
        // the bounds check).
        if let Some(slot) = spare.get_mut(kept) {
            slot.write(item);
        }
        kept += usize::from(keep & (i < n));
    }
    // SAFETY: slots start..start + kept were written above (a slot is written before the
    // count passes it) and lie within the capacity reserved.
    unsafe { dst.set_len(start + kept.min(n)) };
}

/// Adds each key's occurrences to `counts[key + 1]`. Consecutive points usually share a cell
/// or a cluster, so a run of equal keys is counted in a register: a `+=` in memory per point
/// chains every point through a store and a load.
pub(crate) fn count_runs(keys: &[u32], counts: &mut [u32]) {
    let Some((&first, rest)) = keys.split_first() else {
        return;
    };
    let (mut key, mut run) = (first, 1);
    for &k in rest {
        if k == key {
            run += 1;
        } else {
            counts[key as usize + 1] += run;
            (key, run) = (k, 1);
        }
    }
    counts[key as usize + 1] += run;
}

/// Each entry becomes the sum of the entries up to it, the total kept in a register (summing
/// in place chains every entry through a store and a load).
pub(crate) fn running_totals(v: &mut [u32]) {
    let mut total = 0;
    for x in v.iter_mut() {
        total += *x;
        *x = total;
    }
}

/// Counting sort's scatter: `out[cursor[keys[i]]++] = i` for every i, with the cursor of a
/// run of equal keys held in a register (see [`count_runs`]).
pub(crate) fn scatter_runs(keys: &[u32], cursor: &mut [u32], out: &mut [u32]) {
    let Some(&first) = keys.first() else {
        return;
    };
    let (mut key, mut at) = (first, cursor[first as usize]);
    for (i, &k) in keys.iter().enumerate() {
        if k != key {
            cursor[key as usize] = at;
            (key, at) = (k, cursor[k as usize]);
        }
        out[at as usize] = i as u32;
        at += 1;
    }
    cursor[key as usize] = at;
}

/// x-y distance (plain sqrt: `hypot` is a slow libm call and these values never overflow).
#[inline]
pub(crate) fn dist2(p: &[f64; 2], q: &[f64; 2]) -> f64 {
    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
    (dx * dx + dy * dy).sqrt()
}

/// Whether `p` lies in the box [lo, hi] (inclusive), without short-circuit branches; false
/// for NaN.
#[inline(always)]
pub(crate) fn in_box(p: &[f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> bool {
    (p[0] >= lo[0])
        & (p[0] <= hi[0])
        & (p[1] >= lo[1])
        & (p[1] <= hi[1])
        & (p[2] >= lo[2])
        & (p[2] <= hi[2])
}

/// 1.5 x 2^52: (q - 1/2) + ROUND_TO_INTEGER rounds q - 1/2 to an integer held in the low
/// mantissa bits (for |q| < 2^51).
pub(crate) const ROUND_TO_INTEGER: f64 = 6_755_399_441_055_744.0;
