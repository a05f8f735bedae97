//! A car's last way onto its goal: the arc through the goal tangent to its heading when its
//! steering can follow that arc, else straight on (or round) until it can.
//!
//! A car without reverse cannot reach a point inside its turning circle by steering at it: a
//! look-ahead controller asks a turn rate the steering cannot give, and the car creeps to a
//! stop beside the goal. Driving straight keeps the goal's sideways offset and grows its
//! distance, so the arc it needs flattens until the steering can follow it; from then on that
//! arc passes through the goal.

use crate::config::{Dynamics, RobotModel};
use nalgebra::{Point2, Vector2};
use safety::CircleBarrier;

/// Share of the steering's largest curvature the arc may ask: room for the filter's own turns.
const CURVATURE_SHARE: f64 = 0.85;

/// Slowest nominal speed on the way in, m/s: the car must move to turn at all.
const MIN_SPEED_MPS: f64 = 0.1;

/// Whether a car is on its arc onto the goal, kept from tick to tick.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct CarWay {
    onto_goal: bool,
}

impl CarWay {
    /// The point a car (`robot`) at `p` heading `theta` takes the arc to this tick, and what
    /// kind of point it is; None for the look-ahead nominal. Onto a goal free of every barrier
    /// in `discs` when that is what the planner heads for (no carrot, detour or standing
    /// aside), and kept to until well away from it: handing a goal it drove past back to the
    /// look-ahead nominal would ask it to reverse. A car without reverse asked for any point
    /// behind it turns round to it, for the same reason.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn way(
        &mut self,
        robot: &RobotModel,
        carrot_m: f64,
        p: &Point2<f64>,
        theta: f64,
        (goal, discs): (&Point2<f64>, &[(CircleBarrier, Vector2<f64>)]),
        heading_for: &Point2<f64>,
        standing_aside: bool,
    ) -> Option<(Point2<f64>, Target)> {
        if robot.dynamics != Dynamics::Bicycle {
            self.onto_goal = false;
            return None;
        }
        let turn_room_m = 2.0 * robot.wheelbase_m / robot.max_steer_deg.to_radians().tan();
        let distance = (goal - p).norm();
        // Free: the robot standing on it would keep every barrier.
        let goal_free = || {
            discs
                .iter()
                .all(|(d, _)| (goal - d.centre_odom).norm() > d.radius_m)
        };
        self.onto_goal = !standing_aside
            && (heading_for == goal || self.onto_goal && distance < carrot_m + turn_room_m)
            && goal_free();
        let behind = (heading_for - p).dot(&Vector2::new(theta.cos(), theta.sin())) < 0.0;
        let no_reverse = robot.speed_limits().input_bounds().0[1] >= 0.0;
        if self.onto_goal {
            Some((*goal, Target::Fixed))
        } else if behind && no_reverse {
            Some((*heading_for, Target::Moving))
        } else {
            None
        }
    }
}

/// What the car heads for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Target {
    /// A fixed point (the goal): driving straight on flattens the arc it needs.
    Fixed,
    /// A point that moves on with the car (a carrot on the way, a detour point): straight on
    /// could chase it for ever, so the car only ever turns to it.
    Moving,
}

/// The nominal (omega, v) that brings a car at `p` heading `theta` onto `goal`: `max_curvature`
/// is 1 / the smallest turning radius (1/m), the speed `gain_per_s` times the distance up to
/// `max_speed_mps`.
pub(crate) fn onto_goal(
    p: &Point2<f64>,
    theta: f64,
    goal: &Point2<f64>,
    target: Target,
    max_curvature: f64,
    max_speed_mps: f64,
    gain_per_s: f64,
) -> Vector2<f64> {
    let to_goal = goal - p;
    let (s, c) = theta.sin_cos();
    // The goal in the car's frame: x ahead, y to the left.
    let ahead = c * to_goal.x + s * to_goal.y;
    let left = -s * to_goal.x + c * to_goal.y;
    let distance_sq = to_goal.norm_squared();
    let speed =
        (gain_per_s * distance_sq.sqrt()).clamp(MIN_SPEED_MPS.min(max_speed_mps), max_speed_mps);
    if distance_sq < 1e-12 {
        return Vector2::zeros();
    }
    let limit = CURVATURE_SHARE * max_curvature;
    // The circle tangent to the heading through the goal has curvature 2 y / d^2.
    let needed = 2.0 * left / distance_sq;
    let full_lock = limit * if left < 0.0 { -1.0 } else { 1.0 };
    let curvature = if needed.abs() > limit {
        match target {
            // The goal lies inside that turning circle: straight on flattens the arc.
            Target::Fixed => 0.0,
            Target::Moving => full_lock,
        }
    } else if ahead < 0.0 {
        // Behind the car: the arc through it can be kilometres round; turn round on the
        // tightest the steering allows, to the goal's side.
        full_lock
    } else {
        needed
    };
    Vector2::new(speed * curvature, speed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives a kinematic car with the nominal alone; returns the nearest it came to `goal`
    /// (stopping within 0.1 m).
    fn drive(start: Point2<f64>, theta0: f64, goal: Point2<f64>) -> f64 {
        let (wheelbase_m, max_steer) = (0.33_f64, 23.0_f64.to_radians());
        let max_curvature = max_steer.tan() / wheelbase_m;
        let (mut p, mut theta, dt) = (start, theta0, 0.02);
        let mut nearest = f64::INFINITY;
        for _ in 0..2000 {
            let u = onto_goal(&p, theta, &goal, Target::Fixed, max_curvature, 0.6, 0.8);
            // The car itself: its turn rate is bounded by its steering at its speed.
            let omega = u.x.clamp(-u.y * max_curvature, u.y * max_curvature);
            p += Vector2::new(theta.cos(), theta.sin()) * u.y * dt;
            theta += omega * dt;
            nearest = nearest.min((goal - p).norm());
            if nearest < 0.1 {
                break;
            }
        }
        nearest
    }

    #[test]
    fn a_car_reaches_goals_inside_its_turning_circle_and_behind_it() {
        let origin = Point2::origin();
        // Beside it, 0.4 m to the left (turning radius 0.78 m), ahead and left, behind.
        for goal in [
            Point2::new(0.0, 0.4),
            Point2::new(0.2, -0.35),
            Point2::new(0.3, 0.5),
            Point2::new(-2.0, 0.0),
            Point2::new(-1.0, -0.3),
            Point2::new(3.0, 0.2),
        ] {
            let nearest = drive(origin, 0.0, goal);
            // Well inside a goal tolerance of 0.25 m.
            assert!(nearest < 0.1, "goal {goal:?}: nearest {nearest:.3} m");
        }
    }

    #[test]
    fn the_arc_asked_is_one_the_steering_can_follow() {
        let max_curvature = 23.0_f64.to_radians().tan() / 0.33;
        for i in 0..200 {
            let a = f64::from(i) * 0.37;
            let goal = Point2::new(2.0 * a.cos(), 1.3 * (1.7 * a).sin());
            for target in [Target::Fixed, Target::Moving] {
                let u = onto_goal(
                    &Point2::origin(),
                    0.3,
                    &goal,
                    target,
                    max_curvature,
                    0.6,
                    0.8,
                );
                assert!(u.y > 0.0, "{goal:?}");
                assert!(u.x.abs() <= u.y * max_curvature + 1e-12, "{goal:?}: {u:?}");
            }
        }
    }
}
