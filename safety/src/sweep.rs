//! The path a moving obstacle sweeps, as a barrier: a robot in the way of something faster
//! than itself cannot outrun it, so it must leave the path sideways while there is time.
//!
//! A mover at `c` with velocity `v` (odometry frame) and a robot at `p`, keep-out `R`
//! (footprint, margin and the mover's size): with `r = p - c`, the robot is `a = r . v/|v|`
//! ahead of the mover and `l = (v/|v|) x r` beside its path, and the mover reaches it in
//! `tau = a / |v|`. The barrier
//!
//! `h = |l| - R + s tau`
//!
//! is >= 0 when the robot is out of the path, or could still leave it by moving sideways at
//! the escape speed `s` before the mover arrives. Since `dh/dt = -s` (the mover comes on),
//! the CBF condition `grad h . u - s >= -alpha h` holds by moving sideways faster than `s`
//! and never by running ahead of something faster: running ahead gains `s |u| / |v|`, less
//! than `s`. The barrier applies while the robot is ahead of the mover (`a > 0`) and the
//! mover moves at least [`SWEEP_MIN_MPS`]; behind it, the mover's disc barrier holds alone.

use crate::barrier::InputConstraint;
use nalgebra::{Point2, Vector2};

/// Slower movers are left to their disc barriers: a walker's or a car's crawl, or an
/// estimate's noise on something at rest, is no run at the robot.
pub const SWEEP_MIN_MPS: f64 = 0.3;

/// Within this far of the path's centre line the robot is on it: it leaves on the side its
/// nominal motion already takes (else to the mover's left), not on the side a lidar's noise
/// puts it on from one frame to the next.
pub const ON_LINE_M: f64 = 0.02;

/// A mover's swept path (see the module's top comment).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweptPath {
    /// The mover's centre, odometry frame, metres.
    pub centre_odom: Point2<f64>,
    /// Its velocity, odometry frame, m/s.
    pub velocity_mps: Vector2<f64>,
    /// Keep-out radius about the path's centre line (footprint, margin and the mover's
    /// radius), metres.
    pub radius_m: f64,
    /// The sideways speed the robot is assumed to have for leaving the path, m/s.
    pub escape_mps: f64,
}

/// `h` at a point and its gradient in that point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepValue {
    /// `h`, metres.
    pub h_m: f64,
    /// Gradient of `h` with respect to the robot's position.
    pub grad: Vector2<f64>,
}

impl SweptPath {
    /// `h` and its gradient at `p`, or `None` where the barrier does not apply (the mover is
    /// slow, or the robot is not ahead of it). `toward` breaks the tie on the path's centre
    /// line: the side it points to (the robot's nominal velocity).
    pub fn value(&self, p: &Point2<f64>, toward: &Vector2<f64>) -> Option<SweepValue> {
        self.value_on_side(p, self.side(p, toward)?)
    }

    /// The mover's left (unit), or `None` for a mover too slow (or not finite) to count.
    fn left(&self) -> Option<(Vector2<f64>, Vector2<f64>, f64)> {
        let speed = self.velocity_mps.norm();
        if !speed.is_finite() || speed < SWEEP_MIN_MPS || !self.radius_m.is_finite() {
            return None;
        }
        let along = self.velocity_mps / speed;
        Some((along, Vector2::new(-along.y, along.x), speed))
    }

    /// The side of the path the robot at `p` leaves by: +1 the mover's left, -1 its right;
    /// the side it is on, on the centre line the side `toward` points to (else the left).
    pub fn side(&self, p: &Point2<f64>, toward: &Vector2<f64>) -> Option<f64> {
        let (_, left, _) = self.left()?;
        let lateral = (p - self.centre_odom).dot(&left);
        Some(if lateral.abs() > ON_LINE_M {
            lateral.signum()
        } else if toward.dot(&left).abs() > 1e-9 {
            toward.dot(&left).signum()
        } else {
            1.0
        })
    }

    /// The side the robot at `p` leaves by, once: its own side ([`SweptPath::side`]),
    /// unless that side has no room and the other has (`room(side)`, for example the
    /// [`SweptPath::escape_point`] free of walls) and crossing in front of the mover still
    /// leaves time: the other side's barrier holds now (`h >= 0`). A robot already inside
    /// the path is never sent across the mover's front.
    pub fn choose_side(
        &self,
        p: &Point2<f64>,
        toward: &Vector2<f64>,
        room: impl Fn(f64) -> bool,
    ) -> Option<f64> {
        let natural = self.side(p, toward)?;
        let across_in_time = || {
            self.value_on_side(p, -natural)
                .is_some_and(|v| v.h_m >= 0.0)
        };
        Some(if !room(natural) && room(-natural) && across_in_time() {
            -natural
        } else {
            natural
        })
    }

    /// Where the robot at `p` stands once out of the path on `side`: moved square to the
    /// path until `radius_m` beside its centre line.
    pub fn escape_point(&self, p: &Point2<f64>, side: f64) -> Option<Point2<f64>> {
        let (_, left, _) = self.left()?;
        let lateral = (p - self.centre_odom).dot(&left);
        Some(p + left * (side * self.radius_m - lateral))
    }

    /// `h` and its gradient for leaving by `side` (+1 left, -1 right of the mover): on the
    /// other side, `h` counts the way across the centre line as still to go.
    pub fn value_on_side(&self, p: &Point2<f64>, side: f64) -> Option<SweepValue> {
        let (along, left, speed) = self.left()?;
        let r = p - self.centre_odom;
        let ahead = r.dot(&along);
        if ahead <= 0.0 {
            return None;
        }
        let side = if side < 0.0 { -1.0 } else { 1.0 };
        let tau = ahead / speed;
        Some(SweepValue {
            h_m: side * r.dot(&left) - self.radius_m + self.escape_mps * tau,
            grad: left * side + along * (self.escape_mps / speed),
        })
    }

    /// The CBF condition `grad h . u - s >= -alpha h` for a single integrator at `p`
    /// (u = [vx, vy], odometry frame), or `None` where the barrier does not apply.
    pub fn single_integrator_constraint(
        &self,
        p: &Point2<f64>,
        toward: &Vector2<f64>,
        alpha: f64,
    ) -> Option<InputConstraint> {
        self.constraint_on_side(p, self.side(p, toward)?, alpha)
    }

    /// [`Self::single_integrator_constraint`] for leaving by `side`.
    pub fn constraint_on_side(
        &self,
        p: &Point2<f64>,
        side: f64,
        alpha: f64,
    ) -> Option<InputConstraint> {
        self.value_on_side(p, side).map(|v| InputConstraint {
            normal: v.grad,
            offset: self.escape_mps - alpha * v.h_m,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runner() -> SweptPath {
        // Running along -x at 1.2 m/s from x = 3, at a robot at the origin.
        SweptPath {
            centre_odom: Point2::new(3.0, 0.0),
            velocity_mps: Vector2::new(-1.2, 0.0),
            radius_m: 0.5,
            escape_mps: 0.25,
        }
    }

    /// Contract: a robot whose own side is walled is sent to the other side only while
    /// crossing the mover's front still leaves time; inside the path it keeps its side.
    #[test]
    fn the_far_side_is_taken_only_while_crossing_leaves_time() {
        // The runner's left (+1) is -y; a robot 0.1 m to its left, with no room there.
        let room = |side: f64| side < 0.0;
        let far = runner();
        let p = Point2::new(0.0, -0.1);
        assert_eq!(far.side(&p, &Vector2::zeros()), Some(1.0));
        // 2.5 s out: h on the far side = -0.1 - 0.5 + 0.625 > 0, so it crosses.
        assert_eq!(far.choose_side(&p, &Vector2::zeros(), room), Some(-1.0));
        // 0.8 s out: crossing would need 0.6 m in front of it; it keeps its own side.
        let near = SweptPath {
            centre_odom: Point2::new(1.0, 0.0),
            ..runner()
        };
        assert!(near.value_on_side(&p, -1.0).unwrap().h_m < 0.0);
        assert_eq!(near.choose_side(&p, &Vector2::zeros(), room), Some(1.0));
        // Both sides open: its own.
        assert_eq!(far.choose_side(&p, &Vector2::zeros(), |_| true), Some(1.0));
    }

    #[test]
    fn running_ahead_of_a_faster_mover_does_not_satisfy_it_and_stepping_aside_does() {
        let p = Point2::origin();
        let c = runner()
            .single_integrator_constraint(&p, &Vector2::zeros(), 1.0)
            .expect("the robot is in the runner's way");
        // tau = 2.5 s: h = 0 - 0.5 + 0.625 = 0.125.
        let away = Vector2::new(-0.5, 0.0);
        // On the centre line it leaves by the mover's left: -y.
        let aside = Vector2::new(0.0, -0.5);
        assert!(
            c.slack(&away) < 0.0,
            "fleeing at 0.5 m/s: {}",
            c.slack(&away)
        );
        assert!(c.slack(&aside) > 0.0, "stepping aside: {}", c.slack(&aside));
    }

    #[test]
    fn the_barrier_is_positive_out_of_the_path_and_when_the_mover_is_far() {
        let r = runner();
        let beside = r.value(&Point2::new(0.0, 0.6), &Vector2::zeros()).unwrap();
        assert!(beside.h_m > 0.0);
        let far = SweptPath {
            centre_odom: Point2::new(10.0, 0.0),
            ..r
        };
        assert!(far.value(&Point2::origin(), &Vector2::zeros()).unwrap().h_m > 0.0);
        let near = r.value(&Point2::new(2.0, 0.0), &Vector2::zeros()).unwrap();
        assert!(
            near.h_m < 0.0,
            "1 m ahead of a runner, on its line: {near:?}"
        );
    }

    #[test]
    fn behind_the_mover_or_for_a_slow_one_it_does_not_apply() {
        let r = runner();
        assert!(r.value(&Point2::new(4.0, 0.0), &Vector2::zeros()).is_none());
        let slow = SweptPath {
            velocity_mps: Vector2::new(-0.2, 0.0),
            ..r
        };
        assert!(slow.value(&Point2::origin(), &Vector2::zeros()).is_none());
        let nan = SweptPath {
            velocity_mps: Vector2::new(f64::NAN, 0.0),
            ..r
        };
        assert!(nan.value(&Point2::origin(), &Vector2::zeros()).is_none());
    }

    #[test]
    fn on_the_line_the_robot_leaves_on_the_side_it_was_heading_for() {
        let r = runner();
        let right = r.value(&Point2::origin(), &Vector2::new(0.0, 0.3)).unwrap();
        // The runner heads -x: its left is -y.
        assert!(right.grad.y > 0.0, "{right:?}");
        let default = r.value(&Point2::origin(), &Vector2::zeros()).unwrap();
        assert!(default.grad.y < 0.0, "to the mover's left: {default:?}");
    }

    #[test]
    fn leaving_by_the_far_side_counts_the_crossing_still_to_go() {
        let r = runner();
        let p = Point2::new(0.0, 0.1);
        // The runner heads -x: its left is -y; the robot is on its right (+y).
        assert_eq!(r.side(&p, &Vector2::zeros()), Some(-1.0));
        let near = r.value_on_side(&p, -1.0).unwrap();
        let far = r.value_on_side(&p, 1.0).unwrap();
        assert!((near.h_m - far.h_m - 0.2).abs() < 1e-12, "{near:?} {far:?}");
        assert!(far.grad.y < 0.0);
        let out = r.escape_point(&p, 1.0).unwrap();
        assert!((out.y + 0.5).abs() < 1e-12 && out.x == 0.0, "{out}");
        assert!(r.value_on_side(&out, 1.0).unwrap().h_m > 0.0);
    }

    #[test]
    fn the_gradient_matches_finite_differences() {
        let r = runner();
        let p = Point2::new(0.7, 0.2);
        let v = r.value(&p, &Vector2::zeros()).unwrap();
        let e = 1e-6;
        for k in 0..2 {
            let mut q = p;
            q[k] += e;
            let dh = (r.value(&q, &Vector2::zeros()).unwrap().h_m - v.h_m) / e;
            assert!((dh - v.grad[k]).abs() < 1e-5, "{k}: {dh} vs {}", v.grad[k]);
        }
    }
}
