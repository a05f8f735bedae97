//! The CBF-QP safety filter: min ||u - u_nom||^2 subject to every barrier half-plane and the
//! input box, solved with clarabel. The result says what happened, never only a vector.
//!
//! Infeasible policy: when no input satisfies every constraint (or the solver fails), the
//! filter brakes: it returns u = 0 (clipped into the box). For the kinematic models here a
//! zero input is zero velocity, so every barrier value stays where it is: no h decreases.

use crate::barrier::InputConstraint;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::Vector2;

/// Per-input bounds, in the input's units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputBox {
    /// Lower bound per input.
    pub lower: Vector2<f64>,
    /// Upper bound per input.
    pub upper: Vector2<f64>,
}

impl InputBox {
    /// A box symmetric about zero.
    pub fn symmetric(limit: Vector2<f64>) -> Self {
        Self {
            lower: -limit,
            upper: limit,
        }
    }

    /// Whether `u` lies in the box, within `tol`.
    pub fn contains(&self, u: &Vector2<f64>, tol: f64) -> bool {
        (0..2).all(|i| u[i] >= self.lower[i] - tol && u[i] <= self.upper[i] + tol)
    }

    /// `u` clipped into the box.
    pub fn clamp(&self, u: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            u.x.clamp(self.lower.x, self.upper.x),
            u.y.clamp(self.lower.y, self.upper.y),
        )
    }
}

/// Filter settings. Defaults: a +-1 box, feasibility tolerance 1e-7, 50 iterations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterSettings {
    /// Input bounds.
    pub input_box: InputBox,
    /// A constraint counts as satisfied down to this slack (scaled by 1 + |offset|).
    pub feasibility_tol: f64,
    /// clarabel iteration limit.
    pub max_iterations: u32,
}

impl Default for FilterSettings {
    fn default() -> Self {
        Self {
            input_box: InputBox::symmetric(Vector2::new(1.0, 1.0)),
            feasibility_tol: 1e-7,
            max_iterations: 50,
        }
    }
}

impl FilterSettings {
    /// Sets the input box.
    pub fn with_input_box(mut self, input_box: InputBox) -> Self {
        self.input_box = input_box;
        self
    }
}

/// What the filter did.
#[derive(Clone, Debug, PartialEq)]
pub enum FilterOutcome {
    /// u_nom satisfied every constraint and the box: returned unchanged.
    Unconstrained,
    /// The QP moved u_nom; `active` lists the constraints on their boundary.
    Filtered {
        /// Indices of active barrier constraints.
        active: Vec<usize>,
    },
    /// The QP is infeasible; the filter braked (see the module doc).
    InfeasibleBraked,
    /// The solver stopped without a verified solution (status named); the filter braked.
    SolverFailedBraked {
        /// clarabel's status.
        status: String,
    },
}

/// The filtered input and how it was obtained.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterResult {
    /// The input to apply.
    pub u: Vector2<f64>,
    /// What happened.
    pub outcome: FilterOutcome,
    /// Solver iterations (0 when no QP was needed).
    pub iterations: u32,
}

impl FilterResult {
    /// Whether the filter had to brake instead of solving.
    pub fn braked(&self) -> bool {
        matches!(
            self.outcome,
            FilterOutcome::InfeasibleBraked | FilterOutcome::SolverFailedBraked { .. }
        )
    }
}

/// The CBF-QP safety filter for two inputs.
#[derive(Clone, Debug)]
pub struct SafetyFilter {
    settings: FilterSettings,
}

impl SafetyFilter {
    /// A filter with these settings.
    pub fn new(settings: FilterSettings) -> Self {
        Self { settings }
    }

    /// The settings.
    pub fn settings(&self) -> &FilterSettings {
        &self.settings
    }

    fn satisfied(&self, c: &InputConstraint, u: &Vector2<f64>) -> bool {
        c.slack(u) >= -self.settings.feasibility_tol * (1.0 + c.offset.abs())
    }

    fn brake(&self, outcome: FilterOutcome, iterations: u32) -> FilterResult {
        FilterResult {
            u: self.settings.input_box.clamp(&Vector2::zeros()),
            outcome,
            iterations,
        }
    }

    /// Filters `u_nom` against `constraints` (each `normal . u >= offset`).
    pub fn filter(&self, u_nom: &Vector2<f64>, constraints: &[InputConstraint]) -> FilterResult {
        let bx = &self.settings.input_box;
        if !u_nom.iter().all(|v| v.is_finite())
            || constraints
                .iter()
                .any(|c| !(c.offset.is_finite() && c.normal.iter().all(|v| v.is_finite())))
        {
            return self.brake(
                FilterOutcome::SolverFailedBraked {
                    status: "non-finite input".into(),
                },
                0,
            );
        }
        if bx.contains(u_nom, 0.0) && constraints.iter().all(|c| c.slack(u_nom) >= 0.0) {
            return FilterResult {
                u: *u_nom,
                outcome: FilterOutcome::Unconstrained,
                iterations: 0,
            };
        }

        // clarabel form: min 1/2 u'Pu + q'u, A u + s = b, s >= 0.
        let rows = constraints.len() + 4;
        let mut colptr = Vec::with_capacity(3);
        let mut rowval = Vec::with_capacity(2 * rows);
        let mut nzval = Vec::with_capacity(2 * rows);
        colptr.push(0);
        for j in 0..2 {
            for (i, c) in constraints.iter().enumerate() {
                if c.normal[j] != 0.0 {
                    rowval.push(i);
                    nzval.push(-c.normal[j]);
                }
            }
            let base = constraints.len();
            rowval.push(base + 2 * j);
            nzval.push(1.0);
            rowval.push(base + 2 * j + 1);
            nzval.push(-1.0);
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(rows, 2, colptr, rowval, nzval);
        let mut b: Vec<f64> = constraints.iter().map(|c| -c.offset).collect();
        for j in 0..2 {
            b.push(bx.upper[j]);
            b.push(-bx.lower[j]);
        }
        let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![2.0, 2.0]);
        let q = [-2.0 * u_nom.x, -2.0 * u_nom.y];
        let cones = [NonnegativeConeT(rows)];
        let settings = match DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(self.settings.max_iterations)
            .build()
        {
            Ok(s) => s,
            Err(e) => {
                return self.brake(
                    FilterOutcome::SolverFailedBraked {
                        status: e.to_string(),
                    },
                    0,
                )
            }
        };
        let mut solver = match DefaultSolver::new(&p, &q, &a, &b, &cones, settings) {
            Ok(s) => s,
            Err(e) => {
                return self.brake(
                    FilterOutcome::SolverFailedBraked {
                        status: format!("{e:?}"),
                    },
                    0,
                )
            }
        };
        solver.solve();
        let iterations = solver.info.iterations;
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &solver.solution.x;
                let u = bx.clamp(&Vector2::new(x[0], x[1]));
                if !constraints.iter().all(|c| self.satisfied(c, &u)) {
                    return self.brake(
                        FilterOutcome::SolverFailedBraked {
                            status: "solution failed verification".into(),
                        },
                        iterations,
                    );
                }
                let active = constraints
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.slack(&u) <= 1e-6 * (1.0 + c.offset.abs()))
                    .map(|(i, _)| i)
                    .collect();
                FilterResult {
                    u,
                    outcome: FilterOutcome::Filtered { active },
                    iterations,
                }
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                self.brake(FilterOutcome::InfeasibleBraked, iterations)
            }
            other => self.brake(
                FilterOutcome::SolverFailedBraked {
                    status: format!("{other:?}"),
                },
                iterations,
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filter(limit: f64) -> SafetyFilter {
        SafetyFilter::new(
            FilterSettings::default()
                .with_input_box(InputBox::symmetric(Vector2::new(limit, limit))),
        )
    }

    fn half_plane(nx: f64, ny: f64, offset: f64) -> InputConstraint {
        InputConstraint {
            normal: Vector2::new(nx, ny),
            offset,
        }
    }

    #[test]
    fn passes_a_safe_command_through() {
        let r = filter(1.0).filter(&Vector2::new(0.3, 0.1), &[half_plane(1.0, 0.0, -1.0)]);
        assert_eq!(r.outcome, FilterOutcome::Unconstrained);
        assert_eq!(r.u, Vector2::new(0.3, 0.1));
    }

    #[test]
    fn projects_onto_one_half_plane() {
        // -u_x >= -0.2 (at most 0.2 forward): u_nom (0.5, 0.3) -> (0.2, 0.3).
        let r = filter(1.0).filter(&Vector2::new(0.5, 0.3), &[half_plane(-1.0, 0.0, -0.2)]);
        assert!((r.u - Vector2::new(0.2, 0.3)).norm() < 1e-6, "{r:?}");
        assert_eq!(r.outcome, FilterOutcome::Filtered { active: vec![0] });
    }

    #[test]
    fn projects_onto_a_slanted_half_plane() {
        // u_x + u_y <= 0 as -(u_x + u_y) >= 0; u_nom (1, 0) -> (0.5, -0.5).
        let r = filter(2.0).filter(&Vector2::new(1.0, 0.0), &[half_plane(-1.0, -1.0, 0.0)]);
        assert!((r.u - Vector2::new(0.5, -0.5)).norm() < 1e-6, "{r:?}");
    }

    #[test]
    fn two_constraints_meet_at_a_corner() {
        // u_x <= 0.1 and u_y <= 0.2; u_nom (1, 1) -> (0.1, 0.2), both active.
        let r = filter(2.0).filter(
            &Vector2::new(1.0, 1.0),
            &[half_plane(-1.0, 0.0, -0.1), half_plane(0.0, -1.0, -0.2)],
        );
        assert!((r.u - Vector2::new(0.1, 0.2)).norm() < 1e-6, "{r:?}");
        assert_eq!(r.outcome, FilterOutcome::Filtered { active: vec![0, 1] });
    }

    #[test]
    fn clips_to_the_input_box() {
        let r = filter(0.5).filter(&Vector2::new(2.0, -0.1), &[]);
        assert!((r.u - Vector2::new(0.5, -0.1)).norm() < 1e-6, "{r:?}");
    }

    #[test]
    fn single_integrator_barrier_by_hand() {
        // Robot at 0, obstacle disc c = (1,0), R = 0.5, alpha = 1: -2 vx >= -0.75, vx <= 0.375.
        use crate::barrier::CircleBarrier;
        use nalgebra::Point2;
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        let c = b.single_integrator_constraint(&Point2::origin(), 1.0);
        let r = filter(1.0).filter(&Vector2::new(1.0, 0.0), &[c]);
        assert!((r.u - Vector2::new(0.375, 0.0)).norm() < 1e-6, "{r:?}");
    }

    #[test]
    fn infeasible_brakes_and_says_so() {
        // u_x >= 2 with |u| <= 1.
        let r = filter(1.0).filter(&Vector2::new(0.5, 0.5), &[half_plane(1.0, 0.0, 2.0)]);
        assert_eq!(r.outcome, FilterOutcome::InfeasibleBraked);
        assert_eq!(r.u, Vector2::zeros());
        assert!(r.braked());
        // Two contradicting constraints.
        let r = filter(1.0).filter(
            &Vector2::new(0.5, 0.0),
            &[half_plane(1.0, 0.0, 0.5), half_plane(-1.0, 0.0, 0.5)],
        );
        assert!(r.braked());
    }

    #[test]
    fn nan_never_leaks_out() {
        let r = filter(1.0).filter(&Vector2::new(f64::NAN, 0.0), &[]);
        assert!(r.braked() && r.u.iter().all(|v| v.is_finite()));
        let r = filter(1.0).filter(&Vector2::new(0.1, 0.0), &[half_plane(f64::NAN, 0.0, 0.0)]);
        assert!(r.braked() && r.u.iter().all(|v| v.is_finite()));
    }
}
