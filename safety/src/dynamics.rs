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
