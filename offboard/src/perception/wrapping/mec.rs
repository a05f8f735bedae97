//! The exact minimum enclosing circle: support sets (Elzinga-Hearn: each round adds the
//! point farthest outside), with Welzl's algorithm as the fallback and the tests' oracle.

// `!(x > y)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::perception::Circle;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::wrapping::segment;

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
}
