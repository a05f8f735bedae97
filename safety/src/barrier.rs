//! Barrier functions with the convention h(x) >= 0 safe, and the CBF condition
//! grad h (f + g u) >= -alpha h written as a half-plane on the input.

use nalgebra::{Point2, Vector2};

/// A half-plane on the input: `normal . u >= offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputConstraint {
    /// Normal in input space.
    pub normal: Vector2<f64>,
    /// Right-hand side.
    pub offset: f64,
}

impl InputConstraint {
    /// How far `u` satisfies the constraint (negative when violated), in the units of offset.
    pub fn slack(&self, u: &Vector2<f64>) -> f64 {
        self.normal.dot(u) - self.offset
    }
}

/// A circular keep-out disc around a static obstacle, already inflated by the robot's
/// footprint and margin: h(p) = |p - c|^2 - R^2 (m^2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CircleBarrier {
    /// Centre in the odometry frame, metres.
    pub centre_odom: Point2<f64>,
    /// Keep-out radius, metres.
    pub radius_m: f64,
}

impl CircleBarrier {
    /// h at position `p` (m^2).
    pub fn h(&self, p: &Point2<f64>) -> f64 {
        (p - self.centre_odom).norm_squared() - self.radius_m * self.radius_m
    }

    /// Gradient of h with respect to the position.
    pub fn grad(&self, p: &Point2<f64>) -> Vector2<f64> {
        2.0 * (p - self.centre_odom)
    }

    /// CBF condition for a single integrator (u = [vx, vy] in the odometry frame):
    /// 2 (p - c) . u >= -alpha h.
    pub fn single_integrator_constraint(&self, p: &Point2<f64>, alpha: f64) -> InputConstraint {
        InputConstraint {
            normal: self.grad(p),
            offset: -alpha * self.h(p),
        }
    }

    /// CBF condition for a unicycle (u = [omega, v]) on its centre. omega has zero weight:
    /// the filter can only brake, the "sticking point" of the talk.
    pub fn unicycle_constraint(&self, p: &Point2<f64>, theta: f64, alpha: f64) -> InputConstraint {
        let heading = Vector2::new(theta.cos(), theta.sin());
        InputConstraint {
            normal: Vector2::new(0.0, self.grad(p).dot(&heading)),
            offset: -alpha * self.h(p),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_convention_safe_outside() {
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        assert!((b.h(&Point2::new(0.0, 0.0)) - 0.75).abs() < 1e-12);
        assert!(b.h(&Point2::new(1.2, 0.0)) < 0.0);
        assert_eq!(b.h(&Point2::new(1.5, 0.0)), 0.0);
    }

    #[test]
    fn single_integrator_constraint_by_hand() {
        // p = (0,0), c = (1,0), R = 0.5: grad = (-2, 0), h = 0.75, alpha = 2 -> -2 vx >= -1.5.
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        let c = b.single_integrator_constraint(&Point2::origin(), 2.0);
        assert_eq!(c.normal, Vector2::new(-2.0, 0.0));
        assert!((c.offset + 1.5).abs() < 1e-12);
        assert!(c.slack(&Vector2::new(0.75, 0.0)).abs() < 1e-12);
        assert!(c.slack(&Vector2::new(1.0, 0.0)) < 0.0);
    }

    #[test]
    fn unicycle_constraint_ignores_omega() {
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        let c = b.unicycle_constraint(&Point2::origin(), 0.0, 1.0);
        assert_eq!(c.normal.x, 0.0);
        assert!((c.normal.y + 2.0).abs() < 1e-12);
    }
}
