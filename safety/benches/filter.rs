//! QP solve per control tick: the exact two-input path at 10 and 100 obstacle constraints,
//! clarabel (a fresh solver per call) at 10, and the infeasible case's max-margin input.
//! Run: `cargo bench -p safety --bench filter`.

use nalgebra::Vector2;
use safety::{FilterSettings, InputBox, InputConstraint, QpBackend, SafetyFilter};

fn main() {
    divan::main();
}

/// Obstacles on a ring around the robot, some close enough to bind against u_nom.
fn instance(n: usize) -> (Vector2<f64>, Vec<InputConstraint>) {
    let constraints = (0..n)
        .map(|i| {
            let a = i as f64 * 2.399_963; // golden angle
            let d = 0.6 + (i % 7) as f64 * 0.3;
            let normal = -Vector2::new(a.cos(), a.sin()) * 2.0 * d;
            let h = d * d - 0.36;
            InputConstraint {
                normal,
                offset: -1.2 * h,
            }
        })
        .collect();
    (Vector2::new(0.5, 0.1), constraints)
}

fn filter(backend: QpBackend) -> SafetyFilter {
    SafetyFilter::new(
        FilterSettings::default()
            .with_input_box(InputBox::symmetric(Vector2::new(0.5, 0.5)))
            .with_backend(backend),
    )
}

#[divan::bench(args = [10, 100])]
fn exact(bencher: divan::Bencher, n: usize) {
    let (u, cs) = instance(n);
    let f = filter(QpBackend::Exact);
    bencher.bench_local(|| f.filter(divan::black_box(&u), divan::black_box(&cs)));
}

#[divan::bench(args = [10])]
fn clarabel(bencher: divan::Bencher, n: usize) {
    let (u, cs) = instance(n);
    let f = filter(QpBackend::Clarabel);
    bencher.bench_local(|| f.filter(divan::black_box(&u), divan::black_box(&cs)));
}

/// The infeasible case: the robot boxed in (every constraint asks it away from a ring of
/// obstacles closer than it can back off), so the filter returns the max-margin input.
fn infeasible(n: usize) -> (Vector2<f64>, Vec<InputConstraint>) {
    let constraints = (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            InputConstraint {
                normal: -Vector2::new(a.cos(), a.sin()),
                offset: 0.2 + 0.01 * (i % 5) as f64,
            }
        })
        .collect();
    (Vector2::new(0.5, 0.1), constraints)
}

#[divan::bench(args = [10, 100])]
fn max_margin_exact(bencher: divan::Bencher, n: usize) {
    let (u, cs) = infeasible(n);
    let f = filter(QpBackend::Exact);
    assert!(f.filter(&u, &cs).fell_back());
    bencher.bench_local(|| f.filter(divan::black_box(&u), divan::black_box(&cs)));
}

#[divan::bench(args = [10, 100])]
fn max_margin_clarabel(bencher: divan::Bencher, n: usize) {
    let (u, cs) = infeasible(n);
    let f = filter(QpBackend::Clarabel);
    assert!(f.filter(&u, &cs).fell_back());
    bencher.bench_local(|| f.filter(divan::black_box(&u), divan::black_box(&cs)));
}
