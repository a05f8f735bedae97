//! Shape wrapping: one cluster's x-y points -> an obstacle outline (box circle, exact
//! minimum enclosing circle, convex hull, or the visibility-aware default).
//!
//! The visibility-aware wrapping exists because a lidar sees only the near side of an
//! obstacle: a circle fitted to the visible points can be smaller than the obstacle and sit
//! too close to the sensor. It completes the hidden side before fitting (see
//! [`hidden_side_estimate`]) and adds a small margin.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::{larger, running_totals, smaller, Circle};
use serde::{Deserialize, Serialize};

/// Which outline the planner uses for a cluster.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Wrapping {
    /// The talk's box method: centre of the x-y bounding box, radius to a corner.
    Box,
    /// Minimum enclosing circle of the visible points (exact; see [`min_enclosing_circle`]).
    Mec,
    /// Convex hull (parry2d) of the visible points and the hidden-side estimate; the circle
    /// is its enclosing circle.
    Hull,
    /// Enclosing circle of the visible points and the hidden-side estimate, plus a margin.
    #[default]
    Visibility,
}

/// Parameters of the visibility-aware wrapping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisibilityParams {
    /// Assumed depth of an obstacle seen face-on, as a fraction of its visible width.
    pub hidden_depth_ratio: f64,
    /// The assumed depth never exceeds this, metres.
    pub hidden_depth_max_m: f64,
    /// Added to every radius (range noise, voxel centroids), metres.
    pub margin_m: f64,
    /// The lidar's azimuth step: an obstacle's edge may lie this far (in angle) beyond the
    /// outermost return, radians.
    pub angular_step_rad: f64,
}

/// The box-method circle of x-y points: bounding-box centre, radius to a corner.
pub fn box_circle(points: &[[f64; 2]]) -> Circle {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    // Plain comparisons (NaN never wins, as with `f64::min`): they vectorise.
    for p in points {
        for k in 0..2 {
            lo[k] = if p[k] < lo[k] { p[k] } else { lo[k] };
            hi[k] = if p[k] > hi[k] { p[k] } else { hi[k] };
        }
    }
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    Circle {
        cx,
        cy,
        r: ((hi[0] - cx).powi(2) + (hi[1] - cy).powi(2)).sqrt(),
    }
}

/// Squared radius with a little slack, so that the circle's own support points count.
fn slack(c: &Circle) -> f64 {
    (c.r * (1.0 + 1e-12) + 1e-12).powi(2)
}

fn contains(c: &Circle, r2: f64, p: &[f64; 2]) -> bool {
    let (dx, dy) = (p[0] - c.cx, p[1] - c.cy);
    dx * dx + dy * dy <= r2
}

/// Rounds of [`min_enclosing_circle`] before it hands over to Welzl's construction (the
/// radius grows every round, so rounds are few: about as many as the circle has supports,
/// plus the points that were nearly on it).
const MAX_SUPPORT_ROUNDS: usize = 64;

/// The minimum enclosing circle of x-y points (exact), in any order.
///
/// Support sets of at most three points, each round adding the point farthest outside the
/// current circle (Elzinga and Hearn's method): the circle of the support set together with
/// that point has it on its boundary, so it is the smallest of six candidates that encloses
/// the four, and its radius strictly grows. When the farthest point is inside, the circle
/// encloses everything and no smaller one can enclose its supports: it is the minimum. Each
/// round is one branch-light pass over the points, with no shuffling and no dependence on
/// their order.
pub fn min_enclosing_circle(points: &[[f64; 2]]) -> Option<Circle> {
    let first = *points.first()?;
    let mut support = [first; 3];
    let mut held = 1;
    let mut c = Circle {
        cx: first[0],
        cy: first[1],
        r: 0.0,
    };
    for _ in 0..MAX_SUPPORT_ROUNDS {
        let (mut far, mut far_d2) = (0, f64::NEG_INFINITY);
        for (i, p) in points.iter().enumerate() {
            let (dx, dy) = (p[0] - c.cx, p[1] - c.cy);
            let d2 = dx * dx + dy * dy;
            if d2 > far_d2 {
                (far, far_d2) = (i, d2);
            }
        }
        if !(far_d2 > slack(&c)) {
            return Some(c);
        }
        let q = points[far];
        (c, support, held) = circle_with_boundary_point(&support[..held], q);
    }
    Some(welzl(points))
}

/// The minimum enclosing circle of `held` (at most three points) and `q`, given that `q` lies
/// on it (it is outside the circle of `held`), and the points it rests on.
fn circle_with_boundary_point(held: &[[f64; 2]], q: [f64; 2]) -> (Circle, [[f64; 2]; 3], usize) {
    let encloses = |c: &Circle| {
        let r2 = slack(c);
        held.iter().all(|p| contains(c, r2, p))
    };
    let mut best: Option<(Circle, [[f64; 2]; 3], usize)> = None;
    let mut consider = |c: Circle, on: [[f64; 2]; 3], count: usize| {
        if best.as_ref().is_none_or(|b| c.r < b.0.r) && encloses(&c) {
            best = Some((c, on, count));
        }
    };
    for (i, a) in held.iter().enumerate() {
        consider(circle_on_two(&q, a), [q, *a, *a], 2);
        for b in &held[i + 1..] {
            consider(circle_on_three(&q, a, b), [q, *a, *b], 3);
        }
    }
    // Some candidate always encloses (in exact arithmetic the true circle is among them);
    // rounding could reject them all, and then the circle on all of them is kept, resting
    // on `q` and the first held points (still the circle of a subset, so a final circle
    // that encloses everything is still the minimum).
    best.unwrap_or_else(|| {
        let mut all = held.to_vec();
        all.push(q);
        let mut on = [q; 3];
        for (slot, p) in on[1..].iter_mut().zip(held) {
            *slot = *p;
        }
        (welzl(&all), on, all.len().min(3))
    })
}

/// Welzl's incremental construction of the minimum enclosing circle: exact, expected linear
/// on a random order, quadratic or worse on an adversarial one (points in order around a
/// circle). The fallback of [`min_enclosing_circle`], and its test oracle.
fn welzl(points: &[[f64; 2]]) -> Circle {
    let Some(first) = points.first() else {
        return Circle {
            cx: 0.0,
            cy: 0.0,
            r: 0.0,
        };
    };
    let mut c = Circle {
        cx: first[0],
        cy: first[1],
        r: 0.0,
    };
    let mut r2 = slack(&c);
    for i in 1..points.len() {
        if contains(&c, r2, &points[i]) {
            continue;
        }
        c = Circle {
            cx: points[i][0],
            cy: points[i][1],
            r: 0.0,
        };
        r2 = slack(&c);
        for j in 0..i {
            if contains(&c, r2, &points[j]) {
                continue;
            }
            c = circle_on_two(&points[i], &points[j]);
            r2 = slack(&c);
            for k in 0..j {
                if !contains(&c, r2, &points[k]) {
                    c = circle_on_three(&points[i], &points[j], &points[k]);
                    r2 = slack(&c);
                }
            }
        }
    }
    c
}

fn circle_on_two(a: &[f64; 2], b: &[f64; 2]) -> Circle {
    Circle {
        cx: (a[0] + b[0]) / 2.0,
        cy: (a[1] + b[1]) / 2.0,
        r: ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() / 2.0,
    }
}

fn circle_on_three(a: &[f64; 2], b: &[f64; 2], c: &[f64; 2]) -> Circle {
    let (bx, by, cx, cy) = (b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]);
    let d = 2.0 * (bx * cy - by * cx);
    if d.abs() < 1e-18 {
        // Collinear: the circle on the farthest pair.
        return [
            circle_on_two(a, b),
            circle_on_two(a, c),
            circle_on_two(b, c),
        ]
        .into_iter()
        .fold(
            Circle {
                cx: a[0],
                cy: a[1],
                r: -1.0,
            },
            |m, p| if p.r > m.r { p } else { m },
        );
    }
    let (b2, c2) = (bx * bx + by * by, cx * cx + cy * cy);
    let ux = (cy * b2 - by * c2) / d;
    let uy = (bx * c2 - cx * b2) / d;
    Circle {
        cx: a[0] + ux,
        cy: a[1] + uy,
        r: (ux * ux + uy * uy).sqrt(),
    }
}

/// Appends to `out` an estimate of the hidden side of an obstacle whose visible x-y points
/// are `visible` (centred on `centre`), seen from `sensor`; returns false when the geometry
/// gives no estimate (the sensor inside the cluster's angular span, or fewer than two
/// points). Only the convex hull of `visible` matters, so callers may pass its vertices.
///
/// Two rules, both exact for some shapes:
/// - point reflection of the visible points through the midpoint of the two angular extremes
///   (the silhouette): exact for any rectangle seen at an angle (its hidden corner is the
///   reflection of the visible one) and for a circle seen from far away;
/// - before both, the two extremes are widened by one azimuth step about the sensor (the
///   obstacle's edge can hide between two rays);
/// - when that still leaves the obstacle shallower than `hidden_depth_ratio` times its width
///   (a face seen head-on), the visible points pushed back along the bearing by the
///   missing depth: exact for a square seen face-on.
pub fn hidden_side_estimate(
    visible: &[[f64; 2]],
    centre: [f64; 2],
    sensor: [f64; 2],
    params: &VisibilityParams,
    out: &mut Vec<[f64; 2]>,
) -> bool {
    let n = visible.len();
    if n < 2 {
        return false;
    }
    let (mx, my) = (centre[0] - sensor[0], centre[1] - sensor[1]);
    let norm = (mx * mx + my * my).sqrt();
    if !(norm > 1e-9) {
        return false;
    }
    // Bearing b (sensor -> cluster) and its left normal.
    let (bx, by) = (mx / norm, my / norm);
    let (px, py) = (-by, bx);
    let (mut lo, mut hi) = ((f64::INFINITY, 0usize), (f64::NEG_INFINITY, 0usize));
    let (mut front, mut back) = (f64::INFINITY, f64::NEG_INFINITY);
    for (i, p) in visible.iter().enumerate() {
        let (dx, dy) = (p[0] - sensor[0], p[1] - sensor[1]);
        let along = bx * dx + by * dy;
        if along <= 1e-6 {
            return false;
        }
        // Tangent of the angle off the bearing: monotone in the angle, finds the silhouette.
        let slope = (px * dx + py * dy) / along;
        if slope < lo.0 {
            lo = (slope, i);
        }
        if slope > hi.0 {
            hi = (slope, i);
        }
        // The new value first: a NaN loses, as with `f64::min`.
        front = smaller(along, front);
        back = larger(along, back);
    }
    // The true silhouette can reach up to one azimuth step beyond the outermost returns:
    // widen the two extremes by that angle about the sensor.
    let step = params.angular_step_rad;
    // One sine and cosine for both turns: sin(-x) = -sin x.
    let (sin, cos) = step.sin_cos();
    let turn = |p: [f64; 2], s: f64| {
        let (dx, dy) = (p[0] - sensor[0], p[1] - sensor[1]);
        [sensor[0] + cos * dx - s * dy, sensor[1] + s * dx + cos * dy]
    };
    let (a, c) = (turn(visible[lo.1], -sin), turn(visible[hi.1], sin));
    let mid = [(a[0] + c[0]) / 2.0, (a[1] + c[1]) / 2.0];
    let width = (px * (c[0] - a[0]) + py * (c[1] - a[1])).abs();
    let start = out.len();
    if step > 0.0 {
        out.push(a);
        out.push(c);
    }
    let widened = [a, c];
    let all = || {
        visible
            .iter()
            .chain(if step > 0.0 { &widened[..] } else { &[] })
    };
    for p in all() {
        let q = [2.0 * mid[0] - p[0], 2.0 * mid[1] - p[1]];
        back = larger(bx * (q[0] - sensor[0]) + by * (q[1] - sensor[1]), back);
        out.push(q);
    }
    let wanted = (params.hidden_depth_ratio * width).min(params.hidden_depth_max_m);
    let missing = wanted - (back - front);
    if missing > 0.0 {
        out.extend(all().map(|p| [p[0] + missing * bx, p[1] + missing * by]));
    }
    out.len() > start
}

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
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above).
            unsafe { hull_candidates_avx(points, out) };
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
    super::extend_where(out, points.iter().map(|p| (*p, !edges.inside(p))));
}

/// The octagon's edges, each as its start (x, y), direction (ex, ey) and tolerance: a point
/// is strictly inside when ex (p_y - a_y) - ey (p_x - a_x) exceeds the tolerance for every
/// edge. Differences first: rounding then scales with the cluster's extent, not with its
/// distance from the origin. A repeated vertex gives an edge every point passes.
struct OctagonEdges {
    edges: [[f64; 5]; 8],
}

impl OctagonEdges {
    /// None when fewer than three edges are proper or the extent is not positive.
    fn new(extreme: &[[f64; 2]; 8], extent: f64) -> Option<Self> {
        let mut edges = [[0.0, 0.0, 0.0, 0.0, -1.0]; 8];
        let mut proper = 0;
        for (k, edge) in edges.iter_mut().enumerate() {
            let (a, b) = (extreme[k], extreme[(k + 1) % 8]);
            if a == b {
                continue;
            }
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            *edge = [a[0], a[1], ex, ey, 1e-12 * (ex.abs() + ey.abs()) * extent];
            proper += 1;
        }
        (proper >= 3 && extent > 0.0).then_some(Self { edges })
    }

    #[inline(always)]
    fn inside(&self, p: &[f64; 2]) -> bool {
        self.edges.iter().fold(true, |all, e| {
            all & (e[2] * (p[1] - e[1]) - e[3] * (p[0] - e[0]) > e[4])
        })
    }
}

/// [`hull_candidates`] in AVX intrinsics: the four values of a point in one vector's lanes
/// for the extremes (two points per step, in two sets of running extremes), then four points
/// per step against each edge, the same arithmetic as [`OctagonEdges::inside`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn hull_candidates_avx(points: &[[f64; 2]], out: &mut Vec<[f64; 2]>) {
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

    const PARAMS: VisibilityParams = VisibilityParams {
        hidden_depth_ratio: 1.0,
        hidden_depth_max_m: 1.0,
        margin_m: 0.0,
        angular_step_rad: 0.0,
    };

    fn wrap(visible: &[[f64; 2]], sensor: [f64; 2]) -> Circle {
        let mut all = visible.to_vec();
        let n = visible.len() as f64;
        let centre = visible
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
        assert!(hidden_side_estimate(
            visible, centre, sensor, &PARAMS, &mut all
        ));
        min_enclosing_circle(&all).unwrap()
    }

    fn segment(a: [f64; 2], b: [f64; 2], n: usize) -> Vec<[f64; 2]> {
        (0..=n)
            .map(|i| {
                let f = i as f64 / n as f64;
                [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
            })
            .collect()
    }

    fn assert_same_circle(points: &[[f64; 2]]) {
        let (fast, oracle) = (min_enclosing_circle(points).unwrap(), welzl(points));
        let scale = 1.0 + oracle.r;
        assert!(
            (fast.r - oracle.r).abs() < 1e-9 * scale
                && (fast.cx - oracle.cx).abs() < 1e-9 * scale
                && (fast.cy - oracle.cy).abs() < 1e-9 * scale,
            "{fast:?} vs Welzl {oracle:?}"
        );
        let r2 = (fast.r * (1.0 + 1e-9) + 1e-9).powi(2);
        assert!(points.iter().all(|p| contains(&fast, r2, p)));
    }

    #[test]
    fn enclosing_circle_of_hard_orders() {
        // In order around a circle (Welzl's worst order), on a line, all duplicates, and a
        // square's corners (four points on one circle).
        let ring: Vec<[f64; 2]> = (0..400)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 400.0;
                [3.0 + 2.0 * a.cos(), -1.0 + 2.0 * a.sin()]
            })
            .collect();
        assert_same_circle(&ring);
        assert_same_circle(&segment([0.0, 0.0], [4.0, 3.0], 50));
        assert_same_circle(&[[1.5, -2.0]; 7]);
        assert_same_circle(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]);
    }

    proptest::proptest! {
        #[test]
        fn enclosing_circle_matches_welzl(
            pts in proptest::collection::vec((-5.0f64..5.0, -5.0f64..5.0), 1..120),
            repeat in 0usize..4,
        ) {
            let mut points: Vec<[f64; 2]> = pts.iter().map(|&(x, y)| [x, y]).collect();
            // Some exact duplicates, as voxel centroids of stacked returns can be.
            let copies: Vec<[f64; 2]> = points.iter().take(repeat * 5).copied().collect();
            points.extend(copies);
            assert_same_circle(&points);
        }
    }

    #[test]
    fn enclosing_circle_by_hand() {
        let c = min_enclosing_circle(&[[0.0, 0.0], [2.0, 0.0], [1.0, 0.1]]).unwrap();
        assert!((c.cx - 1.0).abs() < 1e-12 && c.cy.abs() < 1e-12 && (c.r - 1.0).abs() < 1e-12);
        let h = 3f64.sqrt() / 2.0;
        let c = min_enclosing_circle(&[[0.0, 0.0], [1.0, 0.0], [0.5, h]]).unwrap();
        assert!((c.r - 1.0 / 3f64.sqrt()).abs() < 1e-12);
        assert!(min_enclosing_circle(&[]).is_none());
        // Duplicates and a single point.
        let c = min_enclosing_circle(&[[1.0, 1.0]; 5]).unwrap();
        assert_eq!(c.r, 0.0);
    }

    #[test]
    fn a_face_on_square_is_completed_exactly() {
        // Face of a 0.4 m square at x = 2, seen from the origin.
        let face = segment([2.0, -0.2], [2.0, 0.2], 20);
        let c = wrap(&face, [0.0, 0.0]);
        assert!((c.cx - 2.2).abs() < 1e-9 && c.cy.abs() < 1e-9, "{c:?}");
        assert!((c.r - 0.2 * 2f64.sqrt()).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn a_diagonal_square_is_completed_exactly() {
        // A 0.4 m square centred at (2, 0) rotated 45 deg: the near corner and two faces.
        let s = 0.2 * 2f64.sqrt();
        let (left, near, right) = ([2.0, s], [2.0 - s, 0.0], [2.0, -s]);
        let mut v = segment(left, near, 10);
        v.extend(segment(near, right, 10));
        let c = wrap(&v, [0.0, 0.0]);
        assert!((c.cx - 2.0).abs() < 1e-9 && c.cy.abs() < 1e-9, "{c:?}");
        assert!((c.r - s).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn a_circle_seen_from_its_side_is_nearly_contained() {
        // The visible arc of a 0.25 m circle at distance 3: tangent points at acos(R/D).
        let (r, d) = (0.25f64, 3.0f64);
        let theta = (r / d).acos();
        let arc: Vec<[f64; 2]> = (0..=30)
            .map(|i| {
                let a = std::f64::consts::PI - theta + 2.0 * theta * i as f64 / 30.0;
                [d + r * a.cos(), r * a.sin()]
            })
            .collect();
        let c = wrap(&arc, [0.0, 0.0]);
        // Distance from the wrap's centre to the far side of the true circle.
        let need = (c.cx - d).hypot(c.cy) + r;
        assert!(need - c.r < 0.03, "misses by {} ({c:?})", need - c.r);
        assert!(c.r < 1.2 * r, "{c:?}");
    }

    #[test]
    fn no_estimate_around_the_sensor() {
        let ring: Vec<[f64; 2]> = (0..12)
            .map(|i| {
                let a = i as f64 * 0.5;
                [a.cos(), a.sin()]
            })
            .collect();
        let mut out = Vec::new();
        assert!(!hidden_side_estimate(
            &ring,
            [0.0, 0.0],
            [0.0, 0.0],
            &PARAMS,
            &mut out
        ));
        assert!(!hidden_side_estimate(
            &ring[..1],
            [1.0, 0.0],
            [0.0, 0.0],
            &PARAMS,
            &mut out
        ));
    }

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
            paths.push(|p, out| unsafe { hull_candidates_avx(p, out) });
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
