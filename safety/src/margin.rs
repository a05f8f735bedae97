//! The infeasible case's policy in two inputs: the input that violates the barrier
//! constraints least, max t s.t. (n_i . u - b_i) / |n_i| >= t, hard constraints and box kept.
//!
//! Solved by bisection on t over exact 2-D feasibility ([`crate::exact::solve`] on the
//! constraints shifted by t): deterministic, no solver state, to 1e-12 in t. Among the inputs
//! with that margin, the one nearest the nominal (in the filter's weights) is returned.

use crate::barrier::InputConstraint;
use crate::exact::{self, ExactSolution};
use nalgebra::Vector2;

/// A constraint whose normal is shorter than this does not depend on the input (a robot
/// exactly on an obstacle's centre has a zero barrier gradient): it is left out of the
/// optimisation and only its slack is reported.
const DEGENERATE_NORMAL: f64 = 1e-9;

/// Bisection steps at most (each halves the bracket; 80 take any bracket to rounding).
const STEPS: usize = 80;

/// The answer: the input and the smallest normalised slack of the barrier constraints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaxMargin {
    /// Input.
    pub u: Vector2<f64>,
    /// min over the barrier constraints of slack / |normal| (slack alone for a degenerate
    /// normal); negative here, as the problem had no solution with every slack >= 0.
    pub worst_margin: f64,
}

/// The input of largest worst margin over `soft`, with `hard` and the box enforced, nearest
/// `u_nom` in `weights`; `None` when the hard constraints and the box leave no input.
pub fn max_margin(
    u_nom: &Vector2<f64>,
    soft: &[InputConstraint],
    hard: &[InputConstraint],
    lower: &Vector2<f64>,
    upper: &Vector2<f64>,
    weights: &Vector2<f64>,
) -> Option<MaxMargin> {
    let unit: Vec<InputConstraint> = soft
        .iter()
        .filter_map(|c| {
            let n = c.normal.norm();
            (n >= DEGENERATE_NORMAL).then(|| InputConstraint {
                normal: c.normal / n,
                offset: c.offset / n,
            })
        })
        .collect();
    let margin_at = |u: &Vector2<f64>| {
        soft.iter()
            .map(|c| {
                let n = c.normal.norm();
                if n >= DEGENERATE_NORMAL {
                    c.slack(u) / n
                } else {
                    c.slack(u)
                }
            })
            .fold(f64::INFINITY, f64::min)
    };
    // One buffer for the shifted constraints of every bisection step.
    let mut shifted = unit.clone();
    let mut feasible_at = |t: f64, target: &Vector2<f64>| {
        for (s, c) in shifted.iter_mut().zip(&unit) {
            s.offset = c.offset + t;
        }
        match exact::solve(target, hard, &shifted, lower, upper, weights) {
            ExactSolution::Optimal(u) => Some(u),
            ExactSolution::Infeasible => None,
        }
    };
    // Some input the hard constraints and the box allow: the bracket's low end.
    let mut best = match exact::solve(u_nom, hard, &[], lower, upper, weights) {
        ExactSolution::Optimal(u) => u,
        ExactSolution::Infeasible => return None,
    };
    if unit.is_empty() {
        return Some(MaxMargin {
            u: best,
            worst_margin: margin_at(&best),
        });
    }
    let unit_margin = |u: &Vector2<f64>| {
        unit.iter()
            .map(|c| c.slack(u))
            .fold(f64::INFINITY, f64::min)
    };
    let mut lo = unit_margin(&best);
    // No input in the box does better than each constraint's best corner.
    let corners = [
        Vector2::new(lower.x, lower.y),
        Vector2::new(lower.x, upper.y),
        Vector2::new(upper.x, lower.y),
        Vector2::new(upper.x, upper.y),
    ];
    let mut hi = unit
        .iter()
        .map(|c| {
            corners
                .iter()
                .map(|k| c.slack(k))
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .fold(f64::INFINITY, f64::min);
    for _ in 0..STEPS {
        if hi - lo <= 1e-12 * (1.0 + lo.abs()) {
            break;
        }
        let mid = 0.5 * (lo + hi);
        match feasible_at(mid, &best) {
            Some(u) => {
                best = u;
                lo = mid.max(unit_margin(&u));
            }
            None => hi = mid,
        }
    }
    // The input with (about) that margin nearest the nominal, rounding kept inside the box.
    if let Some(u) = feasible_at(lo, u_nom) {
        best = u;
    }
    let best = Vector2::new(
        best.x.clamp(lower.x, upper.x),
        best.y.clamp(lower.y, upper.y),
    );
    Some(MaxMargin {
        u: best,
        worst_margin: margin_at(&best),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn c(nx: f64, ny: f64, b: f64) -> InputConstraint {
        InputConstraint {
            normal: Vector2::new(nx, ny),
            offset: b,
        }
    }

    const ONE: Vector2<f64> = Vector2::new(1.0, 1.0);

    #[test]
    fn opposite_demands_meet_half_way() {
        // u.x >= 0.5 and -u.x >= 0.5 cannot both hold: the best is u.x = 0, margin -0.5.
        let m = max_margin(
            &Vector2::new(0.3, 0.2),
            &[c(1.0, 0.0, 0.5), c(-1.0, 0.0, 0.5)],
            &[],
            &-ONE,
            &ONE,
            &ONE,
        )
        .unwrap();
        assert!(m.u.x.abs() < 1e-10, "{m:?}");
        assert!((m.worst_margin + 0.5).abs() < 1e-10, "{m:?}");
        // u.y is free: the nearest to the nominal keeps its 0.2.
        assert!((m.u.y - 0.2).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn a_robot_on_an_obstacles_centre_gets_an_answer() {
        // Zero gradient: 0 . u >= 0.3, which no input meets; the other barrier still counts.
        let m = max_margin(
            &Vector2::zeros(),
            &[c(0.0, 0.0, 0.3), c(1.0, 0.0, 2.0)],
            &[],
            &-ONE,
            &ONE,
            &ONE,
        )
        .unwrap();
        assert!((m.u.x - 1.0).abs() < 1e-10, "{m:?}");
        assert!(m.worst_margin <= -0.3 + 1e-12, "{m:?}");
        assert!(m.u.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn hard_constraints_hold_and_an_empty_box_is_none() {
        let m = max_margin(
            &Vector2::zeros(),
            &[c(1.0, 0.0, 5.0)],
            &[c(-1.0, 0.0, -0.2)],
            &-ONE,
            &ONE,
            &ONE,
        )
        .unwrap();
        assert!((m.u.x - 0.2).abs() < 1e-10, "{m:?}");
        assert!(max_margin(
            &Vector2::zeros(),
            &[],
            &[c(1.0, 0.0, 2.0)],
            &-ONE,
            &ONE,
            &ONE
        )
        .is_none());
    }

    proptest! {
        /// No point of a fine grid over the box does better than the answer.
        #[test]
        fn no_grid_point_beats_the_answer(
            rows in prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0, -2.0f64..4.0), 1..12),
        ) {
            let soft: Vec<InputConstraint> = rows.iter().map(|&(x, y, b)| c(x, y, b)).collect();
            let m = max_margin(&Vector2::zeros(), &soft, &[], &-ONE, &ONE, &ONE).unwrap();
            prop_assert!(m.u.x.abs() <= 1.0 + 1e-12 && m.u.y.abs() <= 1.0 + 1e-12);
            let margin = |u: &Vector2<f64>| soft.iter().map(|c| {
                let n = c.normal.norm();
                if n >= DEGENERATE_NORMAL { c.slack(u) / n } else { c.slack(u) }
            }).fold(f64::INFINITY, f64::min);
            let mut grid_best = f64::NEG_INFINITY;
            for i in 0..=40 {
                for j in 0..=40 {
                    let u = Vector2::new(-1.0 + 0.05 * f64::from(i), -1.0 + 0.05 * f64::from(j));
                    grid_best = grid_best.max(margin(&u));
                }
            }
            prop_assert!(m.worst_margin >= grid_best - 1e-9, "{} < grid {}", m.worst_margin, grid_best);
        }
    }
}
