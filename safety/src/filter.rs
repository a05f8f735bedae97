//! The CBF-QP safety filter: min (u - u_nom)' W (u - u_nom) subject to every barrier
//! half-plane and the input box, by the exact two-input solver (default) or clarabel.
//!
//! Both backends are history-free: an answer depends on that call's data only (clarabel gets
//! a fresh solver per call; a kept one carries the first problem's scaling into the next).
//!
//! Infeasible policy: when no input satisfies every constraint and the box, the filter
//! returns the input in the box that maximises the smallest normalised margin
//! (n_i . u - b_i) / |n_i| (an LP in two inputs, solved exactly: [`crate::margin`]): the
//! input that violates the worst constraint least, i.e. that pushes hardest back toward
//! safety. If the robot's own hard constraints leave no input, it brakes (u = 0 clipped into
//! the box): zero velocity keeps every static h constant. The result says which happened;
//! the input is never NaN.

use crate::barrier::InputConstraint;
use crate::exact::{self, ExactSolution};
use crate::margin;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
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

/// Which QP solver the filter uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpBackend {
    /// The exact two-input solver (`exact`): sub-microsecond at 10 constraints.
    Exact,
    /// clarabel's interior-point solver.
    Clarabel,
}

/// Filter settings. Defaults: a +-1 box, unit weights, the exact backend, feasibility
/// tolerance 1e-7, clarabel tolerances 1e-9 and 100 iterations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterSettings {
    /// Input bounds.
    pub input_box: InputBox,
    /// Diagonal objective weights W (positive).
    pub weights: Vector2<f64>,
    /// Solver.
    pub backend: QpBackend,
    /// A constraint counts as satisfied down to this slack (scaled by 1 + |offset|).
    pub feasibility_tol: f64,
    /// clarabel's gap and feasibility tolerances (1e-9 here; clarabel's own defaults are
    /// 1e-8, which leaves answers up to 4e-4 off the optimum on the look-ahead weights).
    pub clarabel_tol: f64,
    /// clarabel iteration limit.
    pub max_iterations: u32,
}

impl Default for FilterSettings {
    fn default() -> Self {
        Self {
            input_box: InputBox::symmetric(Vector2::new(1.0, 1.0)),
            weights: Vector2::new(1.0, 1.0),
            backend: QpBackend::Exact,
            feasibility_tol: 1e-7,
            clarabel_tol: 1e-9,
            max_iterations: 100,
        }
    }
}

impl FilterSettings {
    /// Sets the input box.
    pub fn with_input_box(mut self, input_box: InputBox) -> Self {
        self.input_box = input_box;
        self
    }

    /// Sets the objective weights.
    pub fn with_weights(mut self, weights: Vector2<f64>) -> Self {
        self.weights = weights;
        self
    }

    /// Sets the solver.
    pub fn with_backend(mut self, backend: QpBackend) -> Self {
        self.backend = backend;
        self
    }

    /// Sets clarabel's tolerances.
    pub fn with_clarabel_tol(mut self, tol: f64) -> Self {
        self.clarabel_tol = tol;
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
    /// The QP is infeasible; the filter returned the max-min-margin input (module doc).
    InfeasibleMaxMargin {
        /// The smallest normalised margin achieved (< 0: some constraint still violated).
        worst_margin: f64,
    },
    /// No verified solution (status named); the filter braked.
    SolverFailedBraked {
        /// What failed.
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
    /// clarabel iterations (0 for the exact path).
    pub iterations: u32,
}

impl FilterResult {
    /// Whether the QP had no verified solution and the policy chose the input instead.
    pub fn fell_back(&self) -> bool {
        matches!(
            self.outcome,
            FilterOutcome::InfeasibleMaxMargin { .. } | FilterOutcome::SolverFailedBraked { .. }
        )
    }
}

/// The CBF-QP safety filter for two inputs.
#[derive(Clone, Debug)]
pub struct SafetyFilter {
    settings: FilterSettings,
    hard: Vec<InputConstraint>,
    /// Other sets the hard constraints may hold instead (the input set is their union: a car
    /// with reverse steers within one cone forward and another backward).
    alternatives: Vec<Vec<InputConstraint>>,
}

enum Solved {
    Optimal(Vector2<f64>, u32),
    Infeasible(u32),
    Failed(String, u32),
}

impl SafetyFilter {
    /// A filter with these settings.
    pub fn new(settings: FilterSettings) -> Self {
        Self {
            settings,
            hard: Vec::new(),
            alternatives: Vec::new(),
        }
    }

    /// Adds the robot's own input constraints (e.g. a car's steering limit): always enforced,
    /// and never traded away by the infeasible policy.
    pub fn with_hard_constraints(mut self, hard: Vec<InputConstraint>) -> Self {
        self.hard = hard;
        self
    }

    /// Adds another set of hard constraints the input may satisfy instead of the first (the
    /// allowed inputs are the union; each set is solved and the input nearest the nominal
    /// kept, a verified solution before the infeasible policy's).
    pub fn with_alternative_hard_constraints(mut self, hard: Vec<InputConstraint>) -> Self {
        self.alternatives.push(hard);
        self
    }

    /// The settings.
    pub fn settings(&self) -> &FilterSettings {
        &self.settings
    }

    fn satisfied(&self, c: &InputConstraint, u: &Vector2<f64>) -> bool {
        c.slack(u) >= -self.settings.feasibility_tol * (1.0 + c.offset.abs())
    }

    fn brake(&self, status: String, iterations: u32) -> FilterResult {
        FilterResult {
            u: self.settings.input_box.clamp(&Vector2::zeros()),
            outcome: FilterOutcome::SolverFailedBraked { status },
            iterations,
        }
    }

    fn clarabel_settings(&self) -> Result<DefaultSettings<f64>, String> {
        let tol = self.settings.clarabel_tol;
        DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(self.settings.max_iterations)
            .tol_gap_abs(tol)
            .tol_gap_rel(tol)
            .tol_feas(tol)
            .tol_ktratio(tol.clamp(1e-10, 1e-6))
            .presolve_enable(false)
            .build()
            .map_err(|e| e.to_string())
    }

    /// Filters `u_nom` against `constraints` (each `normal . u >= offset`) and the hard ones.
    pub fn filter(&self, u_nom: &Vector2<f64>, constraints: &[InputConstraint]) -> FilterResult {
        let mut best = self.filter_within(u_nom, constraints, &self.hard);
        for hard in &self.alternatives {
            let other = self.filter_within(u_nom, constraints, hard);
            if self.better(&other, &best, u_nom) {
                best = other;
            }
        }
        best
    }

    /// Whether `a` is a better answer than `b`: a verified one before the infeasible
    /// policy's, then the nearer the nominal (or the larger margin), ties to `b`.
    fn better(&self, a: &FilterResult, b: &FilterResult, u_nom: &Vector2<f64>) -> bool {
        let w = &self.settings.weights;
        let cost = |r: &FilterResult| {
            let d = r.u - u_nom;
            w.x * d.x * d.x + w.y * d.y * d.y
        };
        let rank = |r: &FilterResult| match r.outcome {
            FilterOutcome::Unconstrained | FilterOutcome::Filtered { .. } => 0,
            FilterOutcome::InfeasibleMaxMargin { .. } => 1,
            FilterOutcome::SolverFailedBraked { .. } => 2,
        };
        match (rank(a), rank(b)) {
            (x, y) if x != y => x < y,
            (1, 1) => match (&a.outcome, &b.outcome) {
                (
                    FilterOutcome::InfeasibleMaxMargin { worst_margin: ma },
                    FilterOutcome::InfeasibleMaxMargin { worst_margin: mb },
                ) => ma > mb,
                _ => false,
            },
            _ => cost(a) < cost(b) - 1e-12,
        }
    }

    fn filter_within(
        &self,
        u_nom: &Vector2<f64>,
        constraints: &[InputConstraint],
        hard: &[InputConstraint],
    ) -> FilterResult {
        let bx = &self.settings.input_box;
        let w = &self.settings.weights;
        let finite =
            |c: &InputConstraint| c.offset.is_finite() && c.normal.iter().all(|v| v.is_finite());
        if !u_nom.iter().all(|v| v.is_finite())
            || !w.iter().all(|v| v.is_finite() && *v > 0.0)
            || !constraints.iter().chain(hard).all(finite)
        {
            return self.brake("non-finite input or weights".into(), 0);
        }
        if bx.contains(u_nom, 0.0)
            && constraints
                .iter()
                .chain(hard)
                .all(|c| c.slack(u_nom) >= 0.0)
        {
            return FilterResult {
                u: *u_nom,
                outcome: FilterOutcome::Unconstrained,
                iterations: 0,
            };
        }
        // A constraint that no input can meet (a zero normal with a positive offset: the robot
        // exactly on an obstacle's centre) makes the problem infeasible whatever the solver.
        if constraints
            .iter()
            .any(|c| c.normal.norm() < 1e-12 && c.offset > self.settings.feasibility_tol)
        {
            return self.max_margin(u_nom, constraints, hard, 0);
        }
        let solved = match self.settings.backend {
            QpBackend::Exact => {
                match exact::solve(u_nom, hard, constraints, &bx.lower, &bx.upper, w) {
                    ExactSolution::Optimal(u) => Solved::Optimal(u, 0),
                    ExactSolution::Infeasible => Solved::Infeasible(0),
                }
            }
            QpBackend::Clarabel => self.solve_clarabel(u_nom, constraints, hard),
        };
        match solved {
            Solved::Optimal(u, iterations) => {
                let u = bx.clamp(&u);
                if !constraints
                    .iter()
                    .chain(hard)
                    .all(|c| self.satisfied(c, &u))
                {
                    return self.max_margin(u_nom, constraints, hard, iterations);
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
            Solved::Infeasible(iterations) => self.max_margin(u_nom, constraints, hard, iterations),
            Solved::Failed(status, iterations) => self.brake(status, iterations),
        }
    }

    fn solve_clarabel(
        &self,
        u_nom: &Vector2<f64>,
        constraints: &[InputConstraint],
        hard: &[InputConstraint],
    ) -> Solved {
        let bx = &self.settings.input_box;
        let w = &self.settings.weights;
        let count = constraints.len() + hard.len();
        // A column by column: the half-plane rows (-n . u <= -b), then the box rows.
        let rows = constraints.iter().chain(hard);
        let mut nz = Vec::with_capacity(2 * (count + 2));
        for j in 0..2 {
            nz.extend(rows.clone().map(|c| -c.normal[j]));
            nz.extend([1.0, -1.0]);
        }
        let mut b: Vec<f64> = rows.map(|c| -c.offset).collect();
        for j in 0..2 {
            b.push(bx.upper[j]);
            b.push(-bx.lower[j]);
        }
        let q = vec![-2.0 * w.x * u_nom.x, -2.0 * w.y * u_nom.y];
        let mut solver = match self.build_clarabel(count, nz, &b, &q) {
            Ok(solver) => solver,
            Err(e) => return Solved::Failed(e, 0),
        };
        solver.solve();
        let it = solver.info.iterations;
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                Solved::Optimal(Vector2::new(solver.solution.x[0], solver.solution.x[1]), it)
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Solved::Infeasible(it)
            }
            other => Solved::Failed(format!("{other:?}"), it),
        }
    }

    /// A solver for `count` half-plane rows plus the box (every entry of A stored, zeros
    /// included: the layout does not depend on the values).
    fn build_clarabel(
        &self,
        count: usize,
        nzval: Vec<f64>,
        b: &[f64],
        q: &[f64],
    ) -> Result<DefaultSolver<f64>, String> {
        let w = &self.settings.weights;
        let rows = count + 4;
        let mut colptr = vec![0];
        let mut rowval = Vec::with_capacity(2 * (count + 2));
        for j in 0..2 {
            rowval.extend(0..count);
            rowval.extend([count + 2 * j, count + 2 * j + 1]);
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(rows, 2, colptr, rowval, nzval);
        let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![2.0 * w.x, 2.0 * w.y]);
        let settings = self.clarabel_settings()?;
        DefaultSolver::new(&p, q, &a, b, &[NonnegativeConeT(rows)], settings)
            .map_err(|e| format!("{e:?}"))
    }

    /// The infeasible policy: max t s.t. (n_i . u - b_i) / |n_i| >= t for the barrier
    /// constraints, the hard constraints as they are, and u in the box ([`crate::margin`]).
    fn max_margin(
        &self,
        u_nom: &Vector2<f64>,
        constraints: &[InputConstraint],
        hard: &[InputConstraint],
        iterations: u32,
    ) -> FilterResult {
        let bx = &self.settings.input_box;
        match margin::max_margin(
            u_nom,
            constraints,
            hard,
            &bx.lower,
            &bx.upper,
            &self.settings.weights,
        ) {
            Some(m) => FilterResult {
                u: bx.clamp(&m.u),
                outcome: FilterOutcome::InfeasibleMaxMargin {
                    worst_margin: m.worst_margin,
                },
                iterations,
            },
            None => self.brake(
                "the hard constraints leave no input in the box".into(),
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
    fn infeasible_takes_the_max_margin_input_and_says_so() {
        // u_x >= 2 with |u| <= 1: the best is u_x = 1 (margin -1).
        let r = filter(1.0).filter(&Vector2::new(0.5, 0.5), &[half_plane(1.0, 0.0, 2.0)]);
        let FilterOutcome::InfeasibleMaxMargin { worst_margin } = r.outcome else {
            panic!("{r:?}")
        };
        assert!(
            (r.u.x - 1.0).abs() < 1e-6 && (worst_margin + 1.0).abs() < 1e-6,
            "{r:?}"
        );
        assert!(r.fell_back());
        // Two contradicting constraints: u_x >= 0.5 and u_x <= -0.5 -> u_x = 0, margin -0.5.
        let r = filter(1.0).filter(
            &Vector2::new(0.5, 0.0),
            &[half_plane(1.0, 0.0, 0.5), half_plane(-1.0, 0.0, 0.5)],
        );
        let FilterOutcome::InfeasibleMaxMargin { worst_margin } = r.outcome else {
            panic!("{r:?}")
        };
        assert!(
            r.u.x.abs() < 1e-6 && (worst_margin + 0.5).abs() < 1e-6,
            "{r:?}"
        );
        // Same with clarabel as the QP backend.
        let f = SafetyFilter::new(FilterSettings::default().with_backend(QpBackend::Clarabel));
        let r = f.filter(&Vector2::new(0.5, 0.5), &[half_plane(1.0, 0.0, 2.0)]);
        assert!(
            matches!(r.outcome, FilterOutcome::InfeasibleMaxMargin { .. }),
            "{r:?}"
        );
    }

    #[test]
    fn a_reused_clarabel_solver_matches_a_fresh_one() {
        let reused = SafetyFilter::new(FilterSettings::default().with_backend(QpBackend::Clarabel));
        for k in 0..20 {
            let a = k as f64 * 0.3;
            let cs = [
                half_plane(a.cos(), a.sin(), -0.1),
                half_plane(-1.0, 0.2 * a.sin(), -0.3),
            ];
            let u = Vector2::new(0.9 * a.sin(), 0.8);
            let fresh =
                SafetyFilter::new(FilterSettings::default().with_backend(QpBackend::Clarabel))
                    .filter(&u, &cs);
            let again = reused.filter(&u, &cs);
            assert!(
                (fresh.u - again.u).norm() < 1e-7,
                "{k}: {fresh:?} vs {again:?}"
            );
            let exact = filter(1.0).filter(&u, &cs);
            assert!(
                (exact.u - again.u).norm() < 1e-6,
                "{k}: {exact:?} vs {again:?}"
            );
        }
    }

    #[test]
    fn both_backends_agree_on_hand_cases() {
        let cases = [
            (Vector2::new(0.5, 0.3), vec![half_plane(-1.0, 0.0, -0.2)]),
            (
                Vector2::new(1.0, 1.0),
                vec![half_plane(-1.0, 0.0, -0.1), half_plane(0.0, -1.0, -0.2)],
            ),
            (Vector2::new(2.0, 2.0), vec![half_plane(-1.0, -1.0, -1.5)]),
        ];
        for (u, cs) in cases {
            let a = filter(1.0).filter(&u, &cs);
            let b = SafetyFilter::new(FilterSettings::default().with_backend(QpBackend::Clarabel))
                .filter(&u, &cs);
            assert!((a.u - b.u).norm() < 1e-6, "{a:?} {b:?}");
        }
    }

    #[test]
    fn nan_never_leaks_out() {
        let r = filter(1.0).filter(&Vector2::new(f64::NAN, 0.0), &[]);
        assert!(r.fell_back() && r.u.iter().all(|v| v.is_finite()));
        let r = filter(1.0).filter(&Vector2::new(0.1, 0.0), &[half_plane(f64::NAN, 0.0, 0.0)]);
        assert!(r.fell_back() && r.u.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_car_with_reverse_steers_within_either_cone() {
        let car = crate::KinematicBicycle {
            wheelbase_m: 0.33,
            max_steer_rad: 23f64.to_radians(),
        };
        let settings = FilterSettings::default().with_input_box(InputBox {
            lower: Vector2::new(-1.0, -0.3),
            upper: Vector2::new(1.0, 0.6),
        });
        let forward =
            SafetyFilter::new(settings).with_hard_constraints(car.steering_constraints().to_vec());
        let both = forward
            .clone()
            .with_alternative_hard_constraints(car.reverse_steering_constraints().to_vec());
        // Backing straight: only the filter with the backward cone lets it through.
        let back = Vector2::new(0.0, -0.3);
        assert_eq!(forward.filter(&back, &[]).u, Vector2::zeros());
        assert_eq!(both.filter(&back, &[]).u, back);
        // Backing while turning: the yaw rate is held to the steering limit at that speed.
        let k = 23f64.to_radians().tan() / 0.33;
        let u = both.filter(&Vector2::new(0.9, -0.3), &[]).u;
        assert!(
            (u.y + 0.3).abs() < 1e-9 && (u.x - 0.3 * k).abs() < 1e-9,
            "{u:?}"
        );
        // Forward commands are as before.
        let ahead = Vector2::new(0.1, 0.5);
        assert_eq!(both.filter(&ahead, &[]).u, forward.filter(&ahead, &[]).u);
    }
}
