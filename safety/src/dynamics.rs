//! Control-affine models x_dot = f(x) + g(x) u with two inputs, and their integrators.
//! States and inputs are in the odometry (world) frame unless a model says otherwise.

use nalgebra::{DMatrix, DVector, Point2, Vector2};

/// A control-affine system with two inputs.
pub trait ControlAffine {
    /// Length of the state vector.
    const STATE_DIM: usize;
    /// Drift f(x).
    fn f(&self, x: &DVector<f64>) -> DVector<f64>;
    /// Input matrix g(x), STATE_DIM x 2.
    fn g(&self, x: &DVector<f64>) -> DMatrix<f64>;
    /// The planar position of the robot's reference point in the state.
    fn position(&self, x: &DVector<f64>) -> Point2<f64>;
    /// One integration step of length `dt_s` with the input held constant.
    fn step(&self, x: &DVector<f64>, u: &Vector2<f64>, dt_s: f64) -> DVector<f64>;
}

/// x = [px, py] (m), u = [vx, vy] (m/s), f = 0, g = I: the humanoid's walking model.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleIntegrator;

impl ControlAffine for SingleIntegrator {
    const STATE_DIM: usize = 2;
    fn f(&self, _x: &DVector<f64>) -> DVector<f64> {
        DVector::zeros(2)
    }
    fn g(&self, _x: &DVector<f64>) -> DMatrix<f64> {
        DMatrix::identity(2, 2)
    }
    fn position(&self, x: &DVector<f64>) -> Point2<f64> {
        Point2::new(x[0], x[1])
    }
    /// Exact for a constant input.
    fn step(&self, x: &DVector<f64>, u: &Vector2<f64>, dt_s: f64) -> DVector<f64> {
        DVector::from_column_slice(&[x[0] + u.x * dt_s, x[1] + u.y * dt_s])
    }
}

/// x = [theta, px, py], u = [omega, v]: x_dot = [omega, v cos(theta), v sin(theta)].
#[derive(Clone, Copy, Debug, Default)]
pub struct Unicycle;

impl ControlAffine for Unicycle {
    const STATE_DIM: usize = 3;
    fn f(&self, _x: &DVector<f64>) -> DVector<f64> {
        DVector::zeros(3)
    }
    fn g(&self, x: &DVector<f64>) -> DMatrix<f64> {
        let (s, c) = x[0].sin_cos();
        DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, c, 0.0, s])
    }
    fn position(&self, x: &DVector<f64>) -> Point2<f64> {
        Point2::new(x[1], x[2])
    }
    /// Exact arc integration for a constant (omega, v).
    fn step(&self, x: &DVector<f64>, u: &Vector2<f64>, dt_s: f64) -> DVector<f64> {
        let (theta, omega, v) = (x[0], u.x, u.y);
        let theta_next = theta + omega * dt_s;
        let (dx, dy) = if omega.abs() < 1e-9 {
            (v * theta.cos() * dt_s, v * theta.sin() * dt_s)
        } else {
            let r = v / omega;
            (
                r * (theta_next.sin() - theta.sin()),
                -r * (theta_next.cos() - theta.cos()),
            )
        };
        DVector::from_column_slice(&[theta_next, x[1] + dx, x[2] + dy])
    }
}

/// The Ackermann car as a kinematic bicycle: x = [theta, px, py] (rear axle), speed v and
/// steering angle delta with theta_dot = v tan(delta) / L. Not affine in delta, so the
/// filter works in the unicycle inputs u = [omega, v] and the steering limit becomes two
/// linear input constraints, |omega| <= v tan(delta_max) / L (which also forbids reversing).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KinematicBicycle {
    /// Wheelbase L, metres.
    pub wheelbase_m: f64,
    /// Steering limit delta_max, radians.
    pub max_steer_rad: f64,
}

impl KinematicBicycle {
    /// The steering limit as half-planes on u = [omega, v]: k v - omega >= 0, k v + omega >= 0.
    pub fn steering_constraints(&self) -> [crate::barrier::InputConstraint; 2] {
        let k = self.max_steer_rad.tan() / self.wheelbase_m;
        [
            crate::barrier::InputConstraint {
                normal: Vector2::new(-1.0, k),
                offset: 0.0,
            },
            crate::barrier::InputConstraint {
                normal: Vector2::new(1.0, k),
                offset: 0.0,
            },
        ]
    }

    /// The steering limit backwards (v <= 0), as half-planes on u = [omega, v]:
    /// -k v - omega >= 0, -k v + omega >= 0. With [`Self::steering_constraints`] the two cones
    /// make the inputs of a car that reverses (a union: the filter solves each).
    pub fn reverse_steering_constraints(&self) -> [crate::barrier::InputConstraint; 2] {
        let k = self.max_steer_rad.tan() / self.wheelbase_m;
        [
            crate::barrier::InputConstraint {
                normal: Vector2::new(-1.0, -k),
                offset: 0.0,
            },
            crate::barrier::InputConstraint {
                normal: Vector2::new(1.0, -k),
                offset: 0.0,
            },
        ]
    }

    /// The steering angle that realises yaw rate `omega` at speed `v`, clipped to the limit.
    pub fn steering_for(&self, omega: f64, v: f64) -> f64 {
        if v.abs() < 1e-9 {
            return 0.0;
        }
        (omega * self.wheelbase_m / v)
            .atan()
            .clamp(-self.max_steer_rad, self.max_steer_rad)
    }

    /// One exact step with speed `v` and steering `delta` held constant.
    pub fn step_steering(&self, x: &DVector<f64>, v: f64, delta: f64, dt_s: f64) -> DVector<f64> {
        let delta = delta.clamp(-self.max_steer_rad, self.max_steer_rad);
        let omega = v * delta.tan() / self.wheelbase_m;
        Unicycle.step(x, &Vector2::new(omega, v), dt_s)
    }
}

impl ControlAffine for KinematicBicycle {
    const STATE_DIM: usize = 3;
    fn f(&self, x: &DVector<f64>) -> DVector<f64> {
        Unicycle.f(x)
    }
    /// In the unicycle inputs [omega, v].
    fn g(&self, x: &DVector<f64>) -> DMatrix<f64> {
        Unicycle.g(x)
    }
    fn position(&self, x: &DVector<f64>) -> Point2<f64> {
        Unicycle.position(x)
    }
    /// Applies the steering limit to u = [omega, v], then integrates exactly.
    fn step(&self, x: &DVector<f64>, u: &Vector2<f64>, dt_s: f64) -> DVector<f64> {
        let delta = self.steering_for(u.x, u.y);
        self.step_steering(x, u.y, delta, dt_s)
    }
}

#[cfg(test)]
mod bicycle_tests {
    use super::*;

    #[test]
    fn steering_limit_bounds_the_turn_rate() {
        let car = KinematicBicycle {
            wheelbase_m: 0.33,
            max_steer_rad: 0.4,
        };
        let [a, b] = car.steering_constraints();
        let k = 0.4f64.tan() / 0.33;
        let ok = Vector2::new(0.9 * k, 1.0);
        let bad = Vector2::new(1.1 * k, 1.0);
        assert!(a.slack(&ok) >= 0.0 && b.slack(&ok) >= 0.0);
        assert!(a.slack(&bad) < 0.0);
        assert!(a.slack(&Vector2::new(0.0, -0.1)) < 0.0, "no reversing");
        assert!((car.steering_for(10.0, 1.0) - 0.4).abs() < 1e-12);
        let x = DVector::from_column_slice(&[0.0, 0.0, 0.0]);
        let x1 = car.step(&x, &Vector2::new(k, 1.0), 0.1);
        assert!((x1[0] - k * 0.1).abs() < 1e-9);
    }
}

/// A single-integrator velocity from the odometry frame into the base frame (heading
/// `yaw`), scaled toward zero until each base axis is within `limits`. Scaling keeps every
/// barrier constraint that holds with h >= 0: a.u >= -alpha h (<= 0) also holds for s u,
/// 0 <= s <= 1.
pub fn odom_velocity_to_base_within(
    u_odom: &Vector2<f64>,
    yaw: f64,
    limits: [f64; 2],
) -> Vector2<f64> {
    let v = nalgebra::UnitComplex::new(yaw).inverse_transform_vector(u_odom);
    let (vx, vy) = (v.x, v.y);
    let k = (limits[0] / vx.abs().max(1e-12))
        .min(limits[1] / vy.abs().max(1e-12))
        .min(1.0);
    Vector2::new(vx * k, vy * k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_integrator_moves_by_u_dt() {
        let x = DVector::from_column_slice(&[1.0, 2.0]);
        let x1 = SingleIntegrator.step(&x, &Vector2::new(0.5, -1.0), 0.1);
        assert!((x1[0] - 1.05).abs() < 1e-12 && (x1[1] - 1.9).abs() < 1e-12);
        assert_eq!(SingleIntegrator.g(&x), DMatrix::identity(2, 2));
    }

    #[test]
    fn unicycle_arc_matches_fine_euler() {
        let x0 = DVector::from_column_slice(&[0.3, 0.0, 0.0]);
        let u = Vector2::new(0.8, 0.5);
        let exact = Unicycle.step(&x0, &u, 1.0);
        let mut x = x0.clone();
        for _ in 0..100_000 {
            let xdot = Unicycle.f(&x) + Unicycle.g(&x) * DVector::from_column_slice(&[u.x, u.y]);
            x += xdot * 1e-5;
        }
        assert!((exact - x).norm() < 1e-4);
    }
}
