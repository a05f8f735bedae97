//! The visibility-aware completion: a lidar sees only an obstacle's near side and misses its
//! edges between two rays, so the silhouette is widened and the hidden side estimated before
//! the enclosing circle is fitted.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::VisibilityParams;
use crate::perception::kernels::{larger, smaller};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::wrapping::{min_enclosing_circle, segment};
    use crate::perception::Circle;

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
}
