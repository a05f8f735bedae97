//! The per-cluster outlier filter: points farther from the cluster's coordinate-wise median
//! point than median + k MAD of those distances are dropped, so one stray return cannot
//! inflate a circle while a real obstacle's far edge is kept.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::kernels::{dist2, larger};
use super::PerceptionConfig;

/// The outlier filter with its scratch: after warm-up it allocates nothing per point.
#[derive(Default)]
pub(super) struct OutlierFilter {
    keys: Vec<u64>,
    /// Scratch for [`median_by_key`].
    rank_scratch: Vec<i64>,
    /// Per point of the last cluster (member order), its distance to the median point.
    dists: Vec<f64>,
}

impl OutlierFilter {
    /// The distance to the median point beyond which points of the cluster `xy` are
    /// outliers, if at least one lies beyond it (then [`Self::dists`] holds every point's
    /// distance); None when the filter keeps them all.
    pub(super) fn limit(&mut self, cfg: &PerceptionConfig, xy: &[[f64; 2]]) -> Option<f64> {
        if !(cfg.outlier_k > 0.0 && xy.len() >= 3) {
            return None;
        }
        let keys = &mut self.keys;
        let mut median = [0.0; 2];
        for (axis, m) in median.iter_mut().enumerate() {
            keys.clear();
            keys.extend(xy.iter().map(|p| order_key(p[axis])));
            *m = median_by_key(keys, &mut self.rank_scratch);
        }
        // Each point's distance, kept for the caller's tests (no second sqrt).
        let dists = &mut self.dists;
        dists.clear();
        dists.extend(xy.iter().map(|p| dist2(p, &median)));
        let farthest = dists.iter().copied().fold(0.0, larger);
        keys.clear();
        keys.extend(dists.iter().map(|&d| order_key(d)));
        let med_d = median_by_key(keys, &mut self.rank_scratch);
        // The limit is at least the median distance and the floor: when no point lies beyond
        // those, the deviations cannot drop any.
        if !(farthest > larger(med_d, cfg.outlier_min_m)) {
            return None;
        }
        for k in keys.iter_mut() {
            *k = order_key((from_order_key(*k) - med_d).abs());
        }
        let mad = median_by_key(keys, &mut self.rank_scratch);
        let limit = (med_d + cfg.outlier_k * mad).max(cfg.outlier_min_m);
        (farthest > limit).then_some(limit)
    }

    /// Per point of the last cluster [`Self::limit`] dropped points of, its distance to the
    /// median point.
    pub(super) fn dists(&self) -> &[f64] {
        &self.dists
    }
}

/// A u64 whose unsigned order is `f64::total_cmp`'s: integer comparisons select faster.
#[inline]
fn order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 {
        !b
    } else {
        b | 1 << 63
    }
}

/// The inverse of [`order_key`].
#[inline]
fn from_order_key(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

/// The median (upper median for even counts, the element of rank n / 2 in `f64::total_cmp`'s
/// order) of the values `keys` hold as [`order_key`]s, 0 for none; reorders `keys`.
///
/// Up to [`RANK_SELECT_MAX`] keys, with AVX2, the element with exactly n / 2 keys below it
/// is looked for first, counting four keys per comparison: a cluster's few dozen values
/// take a fraction of a selection's time, whose partitions branch on the data. Ties across
/// the middle leave no such element, and the selection decides.
fn median_by_key(keys: &mut [u64], scratch: &mut Vec<i64>) -> f64 {
    if keys.is_empty() {
        return 0.0;
    }
    let mid = keys.len() / 2;
    #[cfg(target_arch = "x86_64")]
    {
        if keys.len() <= RANK_SELECT_MAX && super::x86::avx2() {
            // SAFETY: the CPU has AVX2 (checked just above).
            if let Some(k) = unsafe { super::x86::key_of_rank_avx2(keys, mid, scratch) } {
                return from_order_key(k);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = scratch;
    from_order_key(*keys.select_nth_unstable(mid).1)
}

/// The most keys [`median_by_key`] counts ranks over (the counting grows as n^2).
const RANK_SELECT_MAX: usize = 96;

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #[test]
        fn median_by_key_is_the_element_of_rank_half(
            values in proptest::collection::vec(
                proptest::prop_oneof![
                    proptest::sample::select(vec![0.0, -0.0, 1.5, -2.0, 1e-300, f64::INFINITY]),
                    -10.0f64..10.0,
                ],
                0..130,
            ),
        ) {
            let mut keys: Vec<u64> = values.iter().map(|&v| order_key(v)).collect();
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let expected = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
            let got = median_by_key(&mut keys, &mut Vec::new());
            proptest::prop_assert_eq!(got.to_bits(), expected.to_bits(), "{:?}", values);
        }
    }

    #[test]
    fn order_keys_sort_as_total_cmp_and_round_trip() {
        let values = [
            f64::NEG_INFINITY,
            -3.5,
            -1e-300,
            -f64::MIN_POSITIVE / 2.0,
            -0.0,
            0.0,
            f64::MIN_POSITIVE / 2.0,
            1e-300,
            0.25,
            7.0,
            f64::INFINITY,
        ];
        for a in values {
            assert_eq!(from_order_key(order_key(a)).to_bits(), a.to_bits());
            for b in values {
                assert_eq!(order_key(a).cmp(&order_key(b)), a.total_cmp(&b), "{a} {b}");
            }
        }
        let mut keys: Vec<u64> = [0.3, -2.0, 5.0, -0.1, 0.3].map(order_key).to_vec();
        assert_eq!(median_by_key(&mut keys, &mut Vec::new()), 0.3);
        assert_eq!(median_by_key(&mut [], &mut Vec::new()), 0.0);
    }
}
