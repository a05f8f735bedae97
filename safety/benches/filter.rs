//! QP solve per control tick: the exact two-input path at 10 and 100 obstacle constraints,
//! and clarabel at 10. Run: `cargo bench -p safety --bench filter`.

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
