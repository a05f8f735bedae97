//! PID nominal controllers with output saturation and anti-windup: per-axis position PID for
//! the single integrator, heading + distance PID for the unicycle.

use nalgebra::{Point2, Vector2};

/// One PID loop. Anti-windup by conditional integration: the integral does not grow while
/// the output is saturated in the direction of the error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pid {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, 1/s.
    pub ki: f64,
    /// Derivative gain, s.
    pub kd: f64,
    /// |output| limit.
    pub limit: f64,
    integral: f64,
    previous_error: Option<f64>,
}

impl Pid {
    /// A loop with zeroed state.
    pub fn new(kp: f64, ki: f64, kd: f64, limit: f64) -> Self {
        Self {
            kp,
            ki,
            kd,
            limit,
            integral: 0.0,
            previous_error: None,
        }
    }

    /// Clears the integral and derivative memory.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.previous_error = None;
    }

    /// The integral state (for tests and logs).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// One update with `error` after `dt_s` seconds.
    pub fn update(&mut self, error: f64, dt_s: f64) -> f64 {
        let derivative = match self.previous_error {
            Some(prev) if dt_s > 0.0 => (error - prev) / dt_s,
            _ => 0.0,
        };
        self.previous_error = Some(error);
        let unsaturated =
            self.kp * error + self.ki * (self.integral + error * dt_s) + self.kd * derivative;
        let output = unsaturated.clamp(-self.limit, self.limit);
        let saturated_same_way = unsaturated != output && unsaturated.signum() == error.signum();
        if !saturated_same_way {
            self.integral += error * dt_s;
        }
        output
    }
}

/// Per-axis position PID for the single integrator: u = PID(goal - p) per axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionPid {
    /// x axis loop.
    pub x: Pid,
    /// y axis loop.
    pub y: Pid,
}

impl PositionPid {
    /// The velocity command toward `goal`.
    pub fn command(&mut self, p: &Point2<f64>, goal: &Point2<f64>, dt_s: f64) -> Vector2<f64> {
        let e = goal - p;
        Vector2::new(self.x.update(e.x, dt_s), self.y.update(e.y, dt_s))
    }
}

/// Heading + distance PID for the unicycle: omega from the heading error to the goal, v from
/// the distance, scaled by cos(heading error) so the robot turns before it drives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadingDistancePid {
    /// Heading loop (output omega, rad/s).
    pub heading: Pid,
    /// Distance loop (output v, m/s).
    pub distance: Pid,
}

/// An angle wrapped into [-pi, pi).
pub fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

impl HeadingDistancePid {
    /// (omega, v) toward `goal` from pose (`p`, `theta`).
    pub fn command(
        &mut self,
        p: &Point2<f64>,
        theta: f64,
        goal: &Point2<f64>,
        dt_s: f64,
    ) -> Vector2<f64> {
        let e = goal - p;
        let heading_error = wrap_angle(e.y.atan2(e.x) - theta);
        let omega = self.heading.update(heading_error, dt_s);
        let v = self.distance.update(e.norm(), dt_s) * heading_error.cos().max(0.0);
        Vector2::new(omega, v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturates_and_does_not_wind_up() {
        let mut pid = Pid::new(1.0, 1.0, 0.0, 0.5);
        for _ in 0..100 {
            assert_eq!(pid.update(10.0, 0.1), 0.5);
        }
        assert!(
            pid.integral() < 1e-12,
            "integral wound up: {}",
            pid.integral()
        );
        // Small error: integrates normally.
        let mut pid = Pid::new(0.1, 1.0, 0.0, 5.0);
        pid.update(1.0, 0.5);
        assert!((pid.integral() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn position_pid_converges_on_a_single_integrator() {
        let mut pid = PositionPid {
            x: Pid::new(1.0, 0.1, 0.05, 0.5),
            y: Pid::new(1.0, 0.1, 0.05, 0.5),
        };
        let goal = Point2::new(2.0, -1.0);
        let mut p = Point2::origin();
        for _ in 0..400 {
            p += pid.command(&p, &goal, 0.05) * 0.05;
        }
        assert!((p - goal).norm() < 0.02, "{p}");
    }

    #[test]
    fn heading_distance_pid_turns_then_drives() {
        let mut pid = HeadingDistancePid {
            heading: Pid::new(2.0, 0.0, 0.0, 1.5),
            distance: Pid::new(0.8, 0.0, 0.0, 0.5),
        };
        let u = pid.command(&Point2::origin(), 0.0, &Point2::new(0.0, 1.0), 0.05);
        assert!(u.x > 1.0 && u.y.abs() < 1e-9, "pure turn first: {u}");
        let (mut p, mut th) = (Point2::origin(), 0.0);
        let goal = Point2::new(-1.0, 2.0);
        for _ in 0..600 {
            let u = pid.command(&p, th, &goal, 0.02);
            th += u.x * 0.02;
            p += Vector2::new(th.cos(), th.sin()) * u.y * 0.02;
        }
        assert!((p - goal).norm() < 0.05, "{p}");
    }
}
