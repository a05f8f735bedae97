//! Convex hulls: the octagon filter that leaves only the hull's possible vertices, the sort
//! and Andrew's monotone chain, and the parry2d polygon of the `hull` wrapping.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::octagon::OctagonEdges;
use crate::perception::kernels::{extend_where, larger, running_totals, smaller};
#[cfg(target_arch = "x86_64")]
use crate::perception::x86;

/// The points not strictly inside the octagon of the extremes in x, y, x + y and x - y
/// (Akl and Toussaint's filter) into `out`, in their order: every convex hull vertex is
/// among them, and on a cluster of lidar returns they are a fraction of its points (a
/// quarter to a half on the talk's frame), so the hull's sort and chain see few. A point
/// within a relative 1e-12 of an edge counts as outside: rounding never drops a vertex, and
/// what is dropped lies too far inside for the chain's own rounding to keep it. With fewer
/// than three distinct extremes every point is kept.
pub fn hull_candidates(points: &[[f64; 2]], out: &mut Vec<[f64; 2]>) {
    #[cfg(target_arch = "x86_64")]
    {
        if x86::avx() {
            // SAFETY: the CPU has AVX (checked just above).
            unsafe { x86::hull_candidates_avx(points, out) };
            return;
        }
    }
    hull_candidates_portable(points, out);
}

/// [`hull_candidates`] without intrinsics (where extremes tie it may pick another of the
/// tied points: another octagon, with the same guarantee).
fn hull_candidates_portable(points: &[[f64; 2]], out: &mut Vec<[f64; 2]>) {
    out.clear();
    let Some(&first) = points.first() else {
        return;
    };
    // Minimised: x, x + y, y, y - x, then maximised: the same four. The extremes in that
    // order (lowest x, x + y, y, y - x, then highest) go counter-clockwise from the leftmost.
    let values = |p: &[f64; 2]| [p[0], p[0] + p[1], p[1], p[1] - p[0]];
    let (mut low, mut high) = (values(&first), values(&first));
    let mut extreme = [first; 8];
    for p in points {
        let v = values(p);
        for k in 0..4 {
            // Plain comparisons: they become selects, not branches.
            extreme[k] = if v[k] < low[k] { *p } else { extreme[k] };
            low[k] = if v[k] < low[k] { v[k] } else { low[k] };
            extreme[k + 4] = if v[k] > high[k] { *p } else { extreme[k + 4] };
            high[k] = if v[k] > high[k] { v[k] } else { high[k] };
        }
    }
    let Some(edges) = OctagonEdges::new(&extreme, (high[0] - low[0]) + (high[2] - low[2])) else {
        out.extend_from_slice(points);
        return;
    };
    extend_where(out, points.iter().map(|p| (*p, !edges.inside(p))));
}

/// Scratch buffers for [`hull_vertices_into`] and [`sorted_by_x_then_y`].
#[derive(Debug, Default)]
pub struct HullScratch {
    sorted: Vec<[f64; 2]>,
    bucket_start: Vec<u32>,
}

/// The convex hull's vertices of x-y points into `out` (Andrew's monotone chain, f64, no
/// allocation once `scratch` and `out` have grown): a cheap reduction before the enclosing
/// circle, which depends only on these. Collinear or coincident inputs give their extremes.
pub fn hull_vertices_into(points: &[[f64; 2]], scratch: &mut HullScratch, out: &mut Vec<[f64; 2]>) {
    hull_vertices_of_sorted(sorted_by_x_then_y(points, scratch), out);
}

/// [`hull_vertices_into`] for points already ordered by x then y (as
/// [`sorted_by_x_then_y`] orders them).
pub fn hull_vertices_of_sorted(sorted: &[[f64; 2]], out: &mut Vec<[f64; 2]>) {
    out.clear();
    if sorted.len() < 3 {
        out.extend_from_slice(sorted);
        return;
    }
    let cross = |o: &[f64; 2], a: &[f64; 2], b: &[f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    for pass in 0..2 {
        let start = out.len();
        let visit = |p: &[f64; 2], out: &mut Vec<[f64; 2]>| {
            while out.len() >= start + 2
                && cross(&out[out.len() - 2], &out[out.len() - 1], p) <= 0.0
            {
                out.pop();
            }
            out.push(*p);
        };
        if pass == 0 {
            sorted.iter().for_each(|p| visit(p, out));
        } else {
            sorted.iter().rev().for_each(|p| visit(p, out));
        }
        // The last point of each chain starts the other.
        out.pop();
    }
}

/// `points` into `scratch.sorted`, ordered by x then y (`f64::total_cmp`). Beyond a few dozen
/// points, a bucket pass on x first (one bucket per point over the x range, monotone in x),
/// then a sort within each bucket: expected linear, where a comparison sort of a cluster's
/// hundreds of points was the costliest step of the wrapping.
pub fn sorted_by_x_then_y<'a>(points: &[[f64; 2]], scratch: &'a mut HullScratch) -> &'a [[f64; 2]] {
    let by_xy = |a: &[f64; 2], b: &[f64; 2]| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1]));
    let sorted = &mut scratch.sorted;
    sorted.clear();
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (smaller(p[0], lo), larger(p[0], hi))
        });
    let n = points.len();
    let scale = n as f64 / (hi - lo);
    if n < 48 || !(scale.is_finite() && scale > 0.0) {
        sorted.extend_from_slice(points);
        sorted.sort_unstable_by(by_xy);
        return sorted;
    }
    let bucket = |p: &[f64; 2]| (((p[0] - lo) * scale) as usize).min(n - 1);
    let start = &mut scratch.bucket_start;
    start.clear();
    start.resize(n + 1, 0);
    for p in points {
        start[bucket(p) + 1] += 1;
    }
    running_totals(start);
    sorted.resize(n, [0.0; 2]);
    // Plain counting and scattering: consecutive points seldom share a bucket, so the cluster
    // stage's run-keeping helpers would only mispredict here (measured: 10 us slower at 30k).
    for p in points {
        let b = bucket(p);
        sorted[start[b] as usize] = *p;
        start[b] += 1;
    }
    // start[b] is now the end of bucket b, the start of b + 1.
    let mut begin = 0;
    for &end in &start[..n] {
        let end = end as usize;
        if end - begin > 1 {
            sorted[begin..end].sort_unstable_by(by_xy);
        }
        begin = end;
    }
    sorted
}

/// The indices of the convex hull's vertices of x-y points, counter-clockwise (parry2d's
/// quickhull, in f32); `None` for fewer than three points or a degenerate (collinear or
/// coincident) set.
pub fn convex_hull_indices(points: &[[f64; 2]]) -> Option<Vec<usize>> {
    if points.len() < 3 {
        return None;
    }
    let pts: Vec<parry2d::math::Vector> = points
        .iter()
        .map(|p| parry2d::math::Vector::new(p[0] as f32, p[1] as f32))
        .collect();
    // Degenerate sets (all coincident or collinear) have no polygon.
    let (a, rest) = pts.split_first()?;
    let far = rest
        .iter()
        .copied()
        .max_by(|p, q| (*p - *a).length().total_cmp(&(*q - *a).length()))?;
    let axis = far - *a;
    if !(axis.length() > 1e-6) {
        return None;
    }
    let off_line = rest
        .iter()
        .map(|p| (axis.x * (p.y - a.y) - axis.y * (p.x - a.x)).abs() / axis.length())
        .fold(0.0f32, f32::max);
    if !(off_line > 1e-6) {
        return None;
    }
    let hull = parry2d::transformation::convex_hull_idx(&pts);
    (hull.len() >= 3).then_some(hull)
}

/// The convex hull of x-y points, counter-clockwise; see [`convex_hull_indices`].
pub fn convex_hull(points: &[[f64; 2]]) -> Option<Vec<[f64; 2]>> {
    convex_hull_indices(points).map(|idx| idx.into_iter().map(|i| points[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::wrapping::min_enclosing_circle;

    #[test]
    fn monotone_chain_keeps_the_extremes() {
        let (mut sorted, mut out) = (HullScratch::default(), Vec::new());
        let square = [
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.2, 0.7],
        ];
        hull_vertices_into(&square, &mut sorted, &mut out);
        assert_eq!(out.len(), 4, "{out:?}");
        let line = [[0.0, 0.0], [2.0, 2.0], [1.0, 1.0], [0.5, 0.5]];
        hull_vertices_into(&line, &mut sorted, &mut out);
        assert!(
            out.contains(&[0.0, 0.0]) && out.contains(&[2.0, 2.0]),
            "{out:?}"
        );
        hull_vertices_into(&[[1.0, 1.0]; 3], &mut sorted, &mut out);
        assert!(!out.is_empty());
        // Same enclosing circle as all the points.
        let pts: Vec<[f64; 2]> = (0..50)
            .map(|i| {
                let a = i as f64 * 0.37;
                [a.cos() * (1.0 + 0.1 * (i % 3) as f64), a.sin()]
            })
            .collect();
        hull_vertices_into(&pts, &mut sorted, &mut out);
        let (a, b) = (
            min_enclosing_circle(&pts).unwrap(),
            min_enclosing_circle(&out).unwrap(),
        );
        assert!((a.r - b.r).abs() < 1e-12 && (a.cx - b.cx).abs() < 1e-12);
        // Stacks of points sharing x (a lidar's beams on a vertical surface), enough to take
        // the bucket sort: the same hull as a plain sort and chain over all the points.
        let stacks: Vec<[f64; 2]> = (0..300)
            .map(|i| {
                let a = (i % 20) as f64 * 0.08;
                [a.cos(), a.sin() + 0.001 * ((i * 7919) % 16) as f64]
            })
            .collect();
        hull_vertices_into(&stacks, &mut sorted, &mut out);
        let mut by_sort = stacks.clone();
        by_sort.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        let mut chain: Vec<[f64; 2]> = Vec::new();
        for pass in 0..2 {
            let start = chain.len();
            let order: Vec<&[f64; 2]> = if pass == 0 {
                by_sort.iter().collect()
            } else {
                by_sort.iter().rev().collect()
            };
            for p in order {
                while chain.len() >= start + 2 && {
                    let (o, a) = (chain[chain.len() - 2], chain[chain.len() - 1]);
                    (a[0] - o[0]) * (p[1] - o[1]) - (a[1] - o[1]) * (p[0] - o[0]) <= 0.0
                } {
                    chain.pop();
                }
                chain.push(*p);
            }
            chain.pop();
        }
        assert_eq!(out, chain);
    }

    /// The chain over `points` sorted, as the wrapping ran it before the octagon filter.
    fn hull_of_all(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        hull_vertices_into(points, &mut HullScratch::default(), &mut out);
        out
    }

    /// The octagon filter keeps every hull vertex: the chain over the candidates gives the
    /// same vertices, in the same order, as the chain over all the points (both paths).
    fn assert_candidates_keep_the_hull(points: &[[f64; 2]]) {
        let expected = hull_of_all(points);
        let mut candidates = Vec::new();
        type Candidates = fn(&[[f64; 2]], &mut Vec<[f64; 2]>);
        let mut paths: Vec<Candidates> = vec![hull_candidates, hull_candidates_portable];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above).
            paths.push(|p, out| unsafe { x86::hull_candidates_avx(p, out) });
        }
        for path in paths {
            candidates.push([f64::NAN; 2]);
            path(points, &mut candidates);
            assert!(candidates.len() <= points.len());
            assert!(candidates.iter().all(|c| points.contains(c)));
            assert_eq!(hull_of_all(&candidates), expected, "{points:?}");
        }
    }

    #[test]
    fn hull_candidates_of_hard_sets() {
        // Collinear, coincident, a grid (points on the octagon's edges), a tiny cluster far
        // from the origin, a circle (every point a vertex), and an empty or single point.
        let line: Vec<[f64; 2]> = (0..40).map(|i| [i as f64 * 0.1, 0.5 * i as f64]).collect();
        let grid: Vec<[f64; 2]> = (0..100)
            .map(|i| [(i % 10) as f64 * 0.05, (i / 10) as f64 * 0.05])
            .collect();
        let far: Vec<[f64; 2]> = (0..60)
            .map(|i| {
                let a = i as f64 * 0.71;
                [1e4 + 1e-3 * a.cos() * (i % 5) as f64, -3e3 + 1e-3 * a.sin()]
            })
            .collect();
        let circle: Vec<[f64; 2]> = (0..64)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 64.0;
                [a.cos(), a.sin()]
            })
            .collect();
        for set in [
            &line,
            &grid,
            &far,
            &circle,
            &vec![[1.0, 1.0]; 9],
            &vec![],
            &vec![[2.0, 3.0]],
        ] {
            assert_candidates_keep_the_hull(set);
        }
        // Most of a filled disc is inside the octagon.
        let disc: Vec<[f64; 2]> = (0..400)
            .map(|i| {
                let (a, r) = (i as f64 * 2.39996, (i as f64 / 400.0).sqrt());
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let mut candidates = Vec::new();
        hull_candidates(&disc, &mut candidates);
        assert!(candidates.len() < disc.len() / 2, "{}", candidates.len());
        assert_candidates_keep_the_hull(&disc);
    }

    proptest::proptest! {
        #[test]
        fn hull_candidates_keep_every_vertex(
            pts in proptest::collection::vec((-4i32..4, -4i32..4, 0.0f64..1.0, 0.0f64..1.0), 0..150),
            offset in proptest::prop_oneof![proptest::strategy::Just(0.0), -1e4f64..1e4],
            scale in proptest::prop_oneof![proptest::strategy::Just(1.0), 1e-4f64..1e2],
            snapped in proptest::bool::ANY,
        ) {
            // Snapped to a grid, points repeat and line up; otherwise jittered in their cell.
            let points: Vec<[f64; 2]> = pts
                .iter()
                .map(|&(i, j, u, v)| {
                    let (du, dv) = if snapped { (0.0, 0.0) } else { (u, v) };
                    [offset + scale * (f64::from(i) + du), offset * 0.5 + scale * (f64::from(j) + dv)]
                })
                .collect();
            assert_candidates_keep_the_hull(&points);
        }
    }

    #[test]
    fn hull_of_degenerate_sets() {
        assert!(convex_hull(&[[0.0, 0.0]; 4]).is_none());
        assert!(convex_hull(&[[0.0, 0.0], [1.0, 0.0]]).is_none());
        let h = convex_hull(&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.2, 0.2]]).unwrap();
        assert_eq!(h.len(), 3);
        // Collinear points: no polygon, and no panic.
        assert!(convex_hull(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.5, 0.5]]).is_none());
    }
}
