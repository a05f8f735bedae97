//! Contract: the exact two-input solver equals clarabel (tolerances tightened to 1e-12) to
//! 1e-6 on random instances (100,000 in release builds, 10,000 in debug), feasible by
//! construction, and reports infeasibility exactly when an instance is built infeasible.

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safety::exact::{self, ExactSolution};
use safety::{FilterOutcome, FilterSettings, InputBox, InputConstraint, QpBackend, SafetyFilter};

const INSTANCES: usize = if cfg!(debug_assertions) {
    10_000
} else {
    100_000
};

fn random_feasible(
    rng: &mut ChaCha8Rng,
) -> (Vector2<f64>, Vec<InputConstraint>, InputBox, Vector2<f64>) {
    let limit = Vector2::new(rng.random_range(0.2..2.0), rng.random_range(0.2..2.0));
    let bx = InputBox::symmetric(limit);
    // A point strictly inside the box that every constraint admits with margin.
    let inside = Vector2::new(
        rng.random_range(-0.9..0.9) * limit.x,
        rng.random_range(-0.9..0.9) * limit.y,
    );
    let m = rng.random_range(1..=12);
    let constraints = (0..m)
        .map(|_| {
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let scale: f64 = rng.random_range(0.1..5.0);
            let normal = Vector2::new(angle.cos(), angle.sin()) * scale;
            let offset = normal.dot(&inside) - rng.random_range(1e-3..1.0) * scale;
            InputConstraint { normal, offset }
        })
        .collect();
    let u_nom = Vector2::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
    let weights = Vector2::new(rng.random_range(0.1..10.0), rng.random_range(0.1..10.0));
    (u_nom, constraints, bx, weights)
}

#[test]
fn exact_solver_equals_clarabel_on_random_feasible_instances() {
    let mut rng = ChaCha8Rng::seed_from_u64(20_240_607);
    let mut filtered = 0;
    let mut worst: f64 = 0.0;
    for k in 0..INSTANCES {
        let (u_nom, cs, bx, w) = random_feasible(&mut rng);
        let settings = FilterSettings::default()
            .with_input_box(bx)
            .with_weights(w)
            .with_clarabel_tol(1e-12);
        let e = SafetyFilter::new(settings.with_backend(QpBackend::Exact)).filter(&u_nom, &cs);
        let c = SafetyFilter::new(settings.with_backend(QpBackend::Clarabel)).filter(&u_nom, &cs);
        assert!(
            !e.fell_back() && !c.fell_back(),
            "instance {k}: {e:?} vs {c:?}"
        );
        let gap = (e.u - c.u).norm();
        worst = worst.max(gap);
        assert!(
            gap < 1e-6,
            "instance {k}: exact {:?} clarabel {:?} gap {gap}",
            e.u,
            c.u
        );
        filtered += usize::from(matches!(e.outcome, FilterOutcome::Filtered { .. }));
    }
    // Most instances must exercise the solver, not the pass-through.
    assert!(filtered > INSTANCES / 2, "{filtered}");
    eprintln!("{INSTANCES} instances, {filtered} filtered, worst gap {worst:e}");
}

#[test]
fn exact_solver_detects_infeasible_instances() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for k in 0..INSTANCES / 10 {
        let (u_nom, mut cs, bx, w) = random_feasible(&mut rng);
        // Two opposite half-planes with a gap between them: nothing satisfies both.
        let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let n = Vector2::new(angle.cos(), angle.sin());
        let at: f64 = rng.random_range(-1.0..1.0);
        let gap: f64 = rng.random_range(1e-3..0.5);
        cs.insert(
            rng.random_range(0..=cs.len()),
            InputConstraint {
                normal: n,
                offset: at + gap,
            },
        );
        cs.insert(
            rng.random_range(0..=cs.len()),
            InputConstraint {
                normal: -n,
                offset: -at,
            },
        );
        let r = exact::solve(&u_nom, &[], &cs, &bx.lower, &bx.upper, &w);
        assert_eq!(r, ExactSolution::Infeasible, "instance {k}");
        let filtered =
            SafetyFilter::new(FilterSettings::default().with_input_box(bx).with_weights(w))
                .filter(&u_nom, &cs);
        assert!(matches!(
            filtered.outcome,
            FilterOutcome::InfeasibleMaxMargin { .. } | FilterOutcome::SolverFailedBraked { .. }
        ));
        assert!(filtered.u.iter().all(|v| v.is_finite()) && bx.contains(&filtered.u, 1e-9));
    }
}
