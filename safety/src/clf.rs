//! The CLF nominal controller: V = sum k_i e_i^2 and u = -K (p - p_goal), saturated.
//! Per-axis gains let a humanoid walk slowly forward and quickly sideways, as in the talk.

use nalgebra::{Point2, Vector2};

/// u = -diag(gains) (p - goal), each axis clipped to `max_speed_mps`, in the odometry frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClfNominal {
    /// Gains per axis, 1/s.
    pub gains: Vector2<f64>,
    /// Per-axis speed limit, m/s.
    pub max_speed_mps: Vector2<f64>,
}

impl ClfNominal {
    /// The Lyapunov function V(p) = sum k_i (p_i - goal_i)^2.
    pub fn lyapunov(&self, p: &Point2<f64>, goal: &Point2<f64>) -> f64 {
        let e = p - goal;
        self.gains.x * e.x * e.x + self.gains.y * e.y * e.y
    }

    /// The nominal velocity toward the goal. Saturation scales the whole vector so the
    /// direction toward the goal is kept.
    pub fn command(&self, p: &Point2<f64>, goal: &Point2<f64>) -> Vector2<f64> {
        let e = p - goal;
        let u = -self.gains.component_mul(&e);
        let mut scale: f64 = 1.0;
        for i in 0..2 {
            if u[i].abs() > self.max_speed_mps[i] {
                scale = scale.min(self.max_speed_mps[i] / u[i].abs());
            }
        }
        u * scale
    }
}

impl ClfNominal {
    /// The talk's humanoid gains: vx = 0.05 ex, vy = 0.4 ey (slow forward, quick sideways).
    pub fn talk_humanoid(max_speed_mps: Vector2<f64>) -> Self {
        Self {
            gains: Vector2::new(0.05, 0.4),
            max_speed_mps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_at_goal_and_saturates_keeping_direction() {
        let clf = ClfNominal {
            gains: Vector2::new(1.0, 1.0),
            max_speed_mps: Vector2::new(0.5, 0.5),
        };
        let u = clf.command(&Point2::new(0.0, 0.0), &Point2::new(0.2, -0.1));
        assert!((u - Vector2::new(0.2, -0.1)).norm() < 1e-12);
        let u = clf.command(&Point2::new(0.0, 0.0), &Point2::new(2.0, 1.0));
        assert!((u - Vector2::new(0.5, 0.25)).norm() < 1e-12);
        assert!((clf.lyapunov(&Point2::new(0.0, 0.0), &Point2::new(2.0, 1.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn decreases_lyapunov_along_the_flow() {
        let clf = ClfNominal {
            gains: Vector2::new(0.05, 0.4),
            max_speed_mps: Vector2::new(1.0, 1.0),
        };
        let goal = Point2::new(2.5, 0.3);
        let mut p = Point2::new(0.0, -0.5);
        let mut v = clf.lyapunov(&p, &goal);
        for _ in 0..100 {
            p += clf.command(&p, &goal) * 0.05;
            let v1 = clf.lyapunov(&p, &goal);
            assert!(v1 < v);
            v = v1;
        }
    }
}
