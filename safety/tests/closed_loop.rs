//! Contract, in closed loop without perception or network: across random worlds, starts,
//! goals and dynamics, the filtered robot never has h < 0 at any simulation step.
//! Obstacles are true discs; the single integrator steps exactly, the unicycle and the
//! bicycle by exact arcs at 50 Hz.

use nalgebra::{DVector, Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safety::{
    CircleBarrier, ClfNominal, ControlAffine, FilterSettings, InputBox, KinematicBicycle,
    LookAhead, SafetyFilter, SingleIntegrator, Unicycle,
};

const DT: f64 = 0.02;
const ALPHA: f64 = 1.2;

fn world(rng: &mut ChaCha8Rng) -> (Vec<CircleBarrier>, Point2<f64>, Point2<f64>) {
    let start = Point2::new(0.0, 0.0);
    let goal = Point2::new(rng.random_range(3.0..5.0), rng.random_range(-1.0..1.0));
    let n = rng.random_range(1..6);
    let mut obstacles = Vec::new();
    while obstacles.len() < n {
        let c = Point2::new(rng.random_range(0.8..3.5), rng.random_range(-1.2..1.2));
        let r = rng.random_range(0.1..0.4);
        // Keep the start outside every keep-out disc (a start inside is not a safety test).
        if (c - start).norm() > r + 0.6 {
            obstacles.push(CircleBarrier {
                centre_odom: c,
                radius_m: r,
            });
        }
    }
    (obstacles, start, goal)
}

#[test]
fn single_integrator_never_enters_an_obstacle() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let robot_radius = 0.25;
    let filter = SafetyFilter::new(
        FilterSettings::default().with_input_box(InputBox::symmetric(Vector2::new(0.5, 0.5))),
    );
    let clf = ClfNominal {
        gains: Vector2::new(0.8, 0.8),
        max_speed_mps: Vector2::new(0.5, 0.5),
    };
    let mut reached = 0;
    for world_index in 0..300 {
        let (obstacles, start, goal) = world(&mut rng);
        let keep_out: Vec<CircleBarrier> = obstacles
            .iter()
            .map(|o| CircleBarrier {
                radius_m: o.radius_m + robot_radius,
                ..*o
            })
            .collect();
        let mut x = DVector::from_column_slice(&[start.x, start.y]);
        for step in 0..1500 {
            let p = SingleIntegrator.position(&x);
            for b in &keep_out {
                assert!(
                    b.h(&p) >= -1e-9,
                    "world {world_index} step {step}: h = {}",
                    b.h(&p)
                );
            }
            let constraints: Vec<_> = keep_out
                .iter()
                .map(|b| b.single_integrator_constraint(&p, ALPHA))
                .collect();
            let u = filter.filter(&clf.command(&p, &goal), &constraints).u;
            x = SingleIntegrator.step(&x, &u, DT);
        }
        reached += usize::from((SingleIntegrator.position(&x) - goal).norm() < 0.1);
    }
    assert!(reached > 150, "only {reached} of 300 reached their goal");
}

fn run_nonholonomic(bicycle: bool, seed: u64) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let robot_radius = 0.3;
    let la = LookAhead { distance_m: 0.15 };
    let car = KinematicBicycle {
        wheelbase_m: 0.33,
        max_steer_rad: 23f64.to_radians(),
    };
    let v_min = if bicycle { 0.0 } else { -0.6 };
    let settings = FilterSettings::default()
        .with_input_box(InputBox {
            lower: Vector2::new(-1.5, v_min),
            upper: Vector2::new(1.5, 0.6),
        })
        .with_weights(la.weights());
    let hard = if bicycle {
        car.steering_constraints().to_vec()
    } else {
        Vec::new()
    };
    let filter = SafetyFilter::new(settings).with_hard_constraints(hard);
    let clf = ClfNominal {
        gains: Vector2::new(0.8, 0.8),
        max_speed_mps: Vector2::new(0.6, 0.6),
    };
    let mut reached = 0;
    for world_index in 0..200 {
        let (obstacles, start, goal) = world(&mut rng);
        let mut x = DVector::from_column_slice(&[0.0, start.x, start.y]);
        for step in 0..2000 {
            let p = Unicycle.position(&x);
            let theta = x[0];
            for o in &obstacles {
                let body = CircleBarrier {
                    radius_m: o.radius_m + robot_radius,
                    ..*o
                };
                assert!(
                    body.h(&p) >= -1e-9,
                    "world {world_index} step {step}: body h = {}",
                    body.h(&p)
                );
            }
            let q = la.point(&p, theta);
            let constraints: Vec<_> = obstacles
                .iter()
                .map(|o| {
                    let keep_out = CircleBarrier {
                        radius_m: o.radius_m + robot_radius + la.distance_m,
                        ..*o
                    };
                    la.constraint(&keep_out, &p, theta, &Vector2::zeros(), 0.5)
                })
                .collect();
            let u_nom = la.inputs_for(theta, &clf.command(&q, &goal));
            let u = filter.filter(&u_nom, &constraints).u;
            x = if bicycle {
                car.step(&x, &u, DT)
            } else {
                Unicycle.step(&x, &u, DT)
            };
        }
        reached += usize::from((Unicycle.position(&x) - goal).norm() < 0.3);
    }
    reached
}

#[test]
fn unicycle_with_look_ahead_never_enters_an_obstacle() {
    let reached = run_nonholonomic(false, 2);
    assert!(reached > 100, "only {reached} of 200 reached their goal");
}

#[test]
fn bicycle_with_look_ahead_never_enters_an_obstacle() {
    // The car may stall short of goals it cannot turn to; it must never collide, and a
    // filter that only brakes would reach none.
    let reached = run_nonholonomic(true, 3);
    println!("bicycle: {reached} of 200 reached their goal");
    assert!(reached > 80, "only {reached} of 200 reached their goal");
}
