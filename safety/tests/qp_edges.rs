//! Contract: the filter's answer depends on the call's data only, whichever backend, and is
//! the optimum to within the backend's tolerance; the infeasible case's max-margin input is
//! found even with the robot exactly on an obstacle's centre (a zero barrier gradient).
//!
//! `tests/fixtures/qp/clarabel_cache_repro.jsonl` holds two feasible instances (look-ahead
//! weights (0.01, 1), 20 constraints `A u >= b`) with quadprog's optimum: solved in the order
//! 7001 then 7753, a solver kept between calls hit its iteration limit on the second and
//! braked to zero, where a fresh solver takes 8 iterations.

use nalgebra::Vector2;
use safety::{FilterOutcome, FilterSettings, InputBox, InputConstraint, QpBackend, SafetyFilter};

struct Instance {
    id: u64,
    weights: Vector2<f64>,
    u_nom: Vector2<f64>,
    constraints: Vec<InputConstraint>,
    input_box: InputBox,
    oracle: Vector2<f64>,
}

fn pair(v: &serde_json::Value) -> Vector2<f64> {
    Vector2::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
}

fn instances() -> Vec<Instance> {
    let text = include_str!("fixtures/qp/clarabel_cache_repro.jsonl");
    text.lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            let constraints = v["A"]
                .as_array()
                .unwrap()
                .iter()
                .zip(v["b"].as_array().unwrap())
                .map(|(a, b)| InputConstraint {
                    normal: pair(a),
                    offset: b.as_f64().unwrap(),
                })
                .collect();
            Instance {
                id: v["id"].as_u64().unwrap(),
                weights: pair(&v["w"]),
                u_nom: pair(&v["u_nom"]),
                constraints,
                input_box: InputBox {
                    lower: pair(&v["lo"]),
                    upper: pair(&v["hi"]),
                },
                oracle: pair(&v["oracle"]),
            }
        })
        .collect()
}

fn filter_for(i: &Instance, backend: QpBackend) -> SafetyFilter {
    SafetyFilter::new(
        FilterSettings::default()
            .with_input_box(i.input_box)
            .with_weights(i.weights)
            .with_backend(backend),
    )
}

#[test]
fn answers_do_not_depend_on_what_was_solved_before() {
    let all = instances();
    assert_eq!(all.iter().map(|i| i.id).collect::<Vec<_>>(), [7001, 7753]);
    for backend in [QpBackend::Clarabel, QpBackend::Exact] {
        // One filter for both, in the order that broke the kept solver.
        let shared = filter_for(&all[0], backend);
        let first = shared.filter(&all[0].u_nom, &all[0].constraints);
        let second = shared.filter(&all[1].u_nom, &all[1].constraints);
        // A fresh filter for the second alone.
        let alone = filter_for(&all[1], backend).filter(&all[1].u_nom, &all[1].constraints);
        assert_eq!(second.u, alone.u, "{backend:?}: history changed the answer");
        let tol = match backend {
            QpBackend::Exact => 1e-12,
            QpBackend::Clarabel => 1e-6,
        };
        for (result, instance) in [(&first, &all[0]), (&second, &all[1])] {
            assert!(
                matches!(result.outcome, FilterOutcome::Filtered { .. }),
                "{backend:?} {}: {:?}",
                instance.id,
                result.outcome
            );
            let err = (result.u - instance.oracle).abs().max();
            assert!(
                err <= tol,
                "{backend:?} {}: {:?} is {err:e} off quadprog's {:?}",
                instance.id,
                result.u,
                instance.oracle
            );
        }
    }
}

#[test]
fn the_infeasible_policy_works_on_an_obstacles_centre() {
    // The robot sits on the centre of one obstacle (zero gradient, h < 0: 0 . u >= 0.4) and
    // another barrier asks u.x >= 0.5 while a third asks -u.x >= 0.5: no input satisfies all.
    let constraints = [
        InputConstraint {
            normal: Vector2::zeros(),
            offset: 0.4,
        },
        InputConstraint {
            normal: Vector2::new(1.0, 0.0),
            offset: 0.5,
        },
        InputConstraint {
            normal: Vector2::new(-2.0, 0.0),
            offset: 1.0,
        },
    ];
    for backend in [QpBackend::Clarabel, QpBackend::Exact] {
        let f = SafetyFilter::new(FilterSettings::default().with_backend(backend));
        let r = f.filter(&Vector2::new(0.7, 0.3), &constraints);
        let FilterOutcome::InfeasibleMaxMargin { worst_margin } = r.outcome else {
            panic!("{backend:?}: {:?}", r.outcome);
        };
        assert!(r.u.x.abs() < 1e-9, "{backend:?}: {:?}", r.u);
        // The free input keeps the nominal's value.
        assert!((r.u.y - 0.3).abs() < 1e-9, "{backend:?}: {:?}", r.u);
        assert!(worst_margin <= -0.4 + 1e-12, "{backend:?}: {worst_margin}");
    }
}
