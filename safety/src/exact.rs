//! Exact solver for the two-input safety QP: min (u - u_nom)' W (u - u_nom) over half-planes
//! and a box, by incremental projection (each violated constraint re-solves a 1-D problem).
//!
//! With W = diag(w) the substitution z = W^(1/2) u makes it a Euclidean projection onto a
//! convex polygon. Constraints are added one at a time; if the current optimum violates the
//! next one, the new optimum lies on that constraint's line, where every earlier constraint
//! is an interval bound: O(m) expected, O(m^2) worst case, no allocation.

use crate::barrier::InputConstraint;
use nalgebra::Vector2;

/// The exact solver's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ExactSolution {
    /// The optimum, in input coordinates.
    Optimal(Vector2<f64>),
    /// No input satisfies every constraint and the box.
    Infeasible,
}

/// Tolerance on constraint residuals in the scaled coordinates.
const EPS: f64 = 1e-12;

/// A half-plane n . z >= b in scaled coordinates.
#[derive(Clone, Copy)]
struct HalfPlane {
    n: Vector2<f64>,
    b: f64,
}

/// Solves min (u - u_nom)' diag(weights) (u - u_nom) s.t. every constraint of `hard` and
/// `soft` (both are enforced; the names only say which are the robot's own input limits)
/// and `lower <= u <= upper`. Weights must be positive and finite.
pub fn solve(
    u_nom: &Vector2<f64>,
    hard: &[InputConstraint],
    constraints: &[InputConstraint],
    lower: &Vector2<f64>,
    upper: &Vector2<f64>,
    weights: &Vector2<f64>,
) -> ExactSolution {
    let sw = Vector2::new(weights.x.sqrt(), weights.y.sqrt());
    // Scaled problem: z = sw .* u; n . u >= b becomes (n ./ sw) . z >= b.
    let z_nom = u_nom.component_mul(&sw);
    let lo = lower.component_mul(&sw);
    let hi = upper.component_mul(&sw);
    if lo.x > hi.x || lo.y > hi.y {
        return ExactSolution::Infeasible;
    }
    let scaled = |c: &InputConstraint| HalfPlane {
        n: c.normal.component_div(&sw),
        b: c.offset,
    };
    // The box alone: clamping is its exact projection.
    let mut z = Vector2::new(z_nom.x.clamp(lo.x, hi.x), z_nom.y.clamp(lo.y, hi.y));
    for (k, c) in hard.iter().chain(constraints).enumerate() {
        let h = scaled(c);
        if h.n.dot(&z) >= h.b - EPS * (1.0 + h.b.abs()) {
            continue;
        }
        let earlier: [&[InputConstraint]; 2] = if k < hard.len() {
            [&hard[..k], &[]]
        } else {
            [hard, &constraints[..k - hard.len()]]
        };
        match project_on_line(&z_nom, &h, earlier, &scaled, &lo, &hi) {
            Some(next) => z = next,
            None => return ExactSolution::Infeasible,
        }
    }
    ExactSolution::Optimal(z.component_div(&sw))
}

/// The point of the line n . z = b closest to `z_nom` that satisfies the earlier
/// constraints and the box, or None if that segment is empty.
fn project_on_line(
    z_nom: &Vector2<f64>,
    line: &HalfPlane,
    earlier: [&[InputConstraint]; 2],
    scaled: &impl Fn(&InputConstraint) -> HalfPlane,
    lo: &Vector2<f64>,
    hi: &Vector2<f64>,
) -> Option<Vector2<f64>> {
    let nn = line.n.norm_squared();
    if nn < EPS * EPS {
        // 0 >= b: either always true (then never violated) or never.
        return None;
    }
    let p0 = line.n * (line.b / nn);
    let d = Vector2::new(-line.n.y, line.n.x) / nn.sqrt();
    let (mut t_lo, mut t_hi) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut bound = |n: Vector2<f64>, b: f64| -> bool {
        // n . (p0 + t d) >= b  <=>  (n . d) t >= b - n . p0
        let nd = n.dot(&d);
        let rhs = b - n.dot(&p0);
        let scale = 1.0 + b.abs() + n.norm() * p0.norm();
        if nd.abs() <= EPS * n.norm().max(1.0) {
            return rhs <= EPS * scale;
        }
        let t = rhs / nd;
        if nd > 0.0 {
            t_lo = t_lo.max(t);
        } else {
            t_hi = t_hi.min(t);
        }
        true
    };
    let box_planes = [
        (Vector2::new(1.0, 0.0), lo.x),
        (Vector2::new(-1.0, 0.0), -hi.x),
        (Vector2::new(0.0, 1.0), lo.y),
        (Vector2::new(0.0, -1.0), -hi.y),
    ];
    for (n, b) in box_planes {
        if !bound(n, b) {
            return None;
        }
    }
    for c in earlier[0].iter().chain(earlier[1]) {
        let h = scaled(c);
        if !bound(h.n, h.b) {
            return None;
        }
    }
    let width_tol = 1e-10 * (1.0 + t_lo.abs().min(t_hi.abs()));
    if t_lo > t_hi + width_tol {
        return None;
    }
    let t = d.dot(&(z_nom - p0)).clamp(t_lo, t_hi.max(t_lo));
    Some(p0 + d * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hp(nx: f64, ny: f64, b: f64) -> InputConstraint {
        InputConstraint {
            normal: Vector2::new(nx, ny),
            offset: b,
        }
    }

    fn solve_unit(u: Vector2<f64>, cs: &[InputConstraint], limit: f64) -> ExactSolution {
        solve(
            &u,
            &[],
            cs,
            &Vector2::new(-limit, -limit),
            &Vector2::new(limit, limit),
            &Vector2::new(1.0, 1.0),
        )
    }

    #[test]
    fn hand_computed_cases() {
        assert_eq!(
            solve_unit(Vector2::new(0.5, 0.3), &[hp(-1.0, 0.0, -0.2)], 1.0),
            ExactSolution::Optimal(Vector2::new(0.2, 0.3))
        );
        let ExactSolution::Optimal(u) =
            solve_unit(Vector2::new(1.0, 0.0), &[hp(-1.0, -1.0, 0.0)], 2.0)
        else {
            panic!()
        };
        assert!((u - Vector2::new(0.5, -0.5)).norm() < 1e-12);
        let ExactSolution::Optimal(u) = solve_unit(
            Vector2::new(1.0, 1.0),
            &[hp(-1.0, 0.0, -0.1), hp(0.0, -1.0, -0.2)],
            2.0,
        ) else {
            panic!()
        };
        assert!((u - Vector2::new(0.1, 0.2)).norm() < 1e-12);
        // The box corner wins over the half-plane's own projection.
        let ExactSolution::Optimal(u) =
            solve_unit(Vector2::new(2.0, 2.0), &[hp(-1.0, -1.0, -1.5)], 1.0)
        else {
            panic!()
        };
        assert!((u - Vector2::new(0.75, 0.75)).norm() < 1e-12, "{u}");
        assert_eq!(
            solve_unit(Vector2::new(0.0, 0.0), &[hp(1.0, 0.0, 2.0)], 1.0),
            ExactSolution::Infeasible
        );
        assert_eq!(
            solve_unit(
                Vector2::new(0.0, 0.0),
                &[hp(1.0, 0.0, 0.5), hp(-1.0, 0.0, 0.5)],
                1.0
            ),
            ExactSolution::Infeasible
        );
    }

    #[test]
    fn weights_change_which_input_moves() {
        // u_x + u_y <= 0 from (1, 0): with weight 100 on x, y gives way.
        let ExactSolution::Optimal(u) = solve(
            &Vector2::new(1.0, 0.0),
            &[],
            &[hp(-1.0, -1.0, 0.0)],
            &Vector2::new(-5.0, -5.0),
            &Vector2::new(5.0, 5.0),
            &Vector2::new(100.0, 1.0),
        ) else {
            panic!()
        };
        assert!((u.x + u.y).abs() < 1e-12 && u.x > 0.98, "{u}");
    }
}
