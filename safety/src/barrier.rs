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

/// The look-ahead point of a unicycle or car: q = p + l (cos theta, sin theta). Its velocity
/// q_dot = v (cos, sin) + omega l (-sin, cos) contains both inputs, so a barrier on q can
/// steer, not only brake. A keep-out radius R for the body is R + l for q: then
/// |p - c| >= |q - c| - l >= R.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LookAhead {
    /// Distance l ahead of the reference point, metres.
    pub distance_m: f64,
}

impl LookAhead {
    /// The point q.
    pub fn point(&self, p: &Point2<f64>, theta: f64) -> Point2<f64> {
        p + Vector2::new(theta.cos(), theta.sin()) * self.distance_m
    }

    /// The objective weights diag(l^2, 1) on (omega, v): ||q_dot - q_dot_nom||^2 in input terms.
    pub fn weights(&self) -> Vector2<f64> {
        Vector2::new(self.distance_m * self.distance_m, 1.0)
    }

    /// The CBF condition on q for the disc `barrier` (radius already widened by l), moving at
    /// `obstacle_velocity`: grad h(q) . (q_dot - v_o) >= -alpha h(q), on u = [omega, v].
    pub fn constraint(
        &self,
        barrier: &CircleBarrier,
        p: &Point2<f64>,
        theta: f64,
        obstacle_velocity: &Vector2<f64>,
        alpha: f64,
    ) -> InputConstraint {
        let q = self.point(p, theta);
        let grad = barrier.grad(&q);
        let (s, c) = theta.sin_cos();
        InputConstraint {
            normal: Vector2::new(
                grad.dot(&Vector2::new(-s, c)) * self.distance_m,
                grad.dot(&Vector2::new(c, s)),
            ),
            offset: -alpha * barrier.h(&q) + conservative_drift(&grad, obstacle_velocity),
        }
    }

    /// The CBF condition on a round body that turns where it stands (`u_nom` is a turn in
    /// place, v = 0): the centre's alone, since turning moves no part of the body. It keeps
    /// h >= 0 by itself (standing still always satisfies it); q's, which only steers, would
    /// wedge a body between two obstacles q swings toward. None for any other input.
    pub fn turning_constraint(
        &self,
        u_nom: &Vector2<f64>,
        barrier: &CircleBarrier,
        p: &Point2<f64>,
        theta: f64,
        obstacle_velocity: &Vector2<f64>,
        alpha: f64,
    ) -> Option<InputConstraint> {
        (u_nom.y == 0.0 && u_nom.x != 0.0).then(|| {
            let mut centre = barrier.unicycle_constraint(p, theta, alpha);
            centre.offset += conservative_drift(&barrier.grad(p), obstacle_velocity);
            centre
        })
    }

    /// The CBF conditions that keep the body out of `barrier` (radius inflated by the body,
    /// not by l) and still let the filter steer: one on the centre p, exact for the body but
    /// braking only, and one on q, which turns the nose off before the body arrives. q's disc
    /// is widened by l times the squared cosine of the obstacle's bearing from the heading:
    /// by all of l dead ahead, where a car needs that room to steer round (or off something
    /// coming at it), by nothing abeam, so that a gap as wide as the body passes. (Widened by
    /// l all round, a gap needs l more on each side, and a car creeps to a stop in gaps it
    /// fits through.) Only the centre condition carries the safety; the bearing's change
    /// with the heading is left out of q's.
    pub fn body_constraints(
        &self,
        barrier: &CircleBarrier,
        p: &Point2<f64>,
        theta: f64,
        obstacle_velocity: &Vector2<f64>,
        alpha: f64,
    ) -> [InputConstraint; 2] {
        let mut centre = barrier.unicycle_constraint(p, theta, alpha);
        centre.offset += conservative_drift(&barrier.grad(p), obstacle_velocity);
        let to_obstacle = barrier.centre_odom - p;
        let ahead = to_obstacle.dot(&Vector2::new(theta.cos(), theta.sin()));
        let cos_bearing = if ahead > 0.0 {
            ahead / to_obstacle.norm()
        } else {
            0.0
        };
        let nose = CircleBarrier {
            radius_m: barrier.radius_m + self.distance_m * cos_bearing * cos_bearing,
            ..*barrier
        };
        [
            centre,
            self.constraint(&nose, p, theta, obstacle_velocity, alpha),
        ]
    }

    /// The velocity q_dot_des turned into (omega, v): the inverse of the near-identity map.
    pub fn inputs_for(&self, theta: f64, q_dot: &Vector2<f64>) -> Vector2<f64> {
        let (s, c) = theta.sin_cos();
        Vector2::new(
            (-s * q_dot.x + c * q_dot.y) / self.distance_m,
            c * q_dot.x + s * q_dot.y,
        )
    }
}

/// The obstacle-motion term grad h . v_o of a time-varying barrier, counted only when the
/// obstacle closes in (> 0): an estimate that says "moving away" never loosens the filter.
pub fn conservative_drift(grad: &Vector2<f64>, obstacle_velocity: &Vector2<f64>) -> f64 {
    grad.dot(obstacle_velocity).max(0.0)
}

impl CircleBarrier {
    /// The CBF condition for a single integrator against a moving obstacle:
    /// grad h . (u - v_o) >= -alpha h (with the drift term made conservative).
    pub fn single_integrator_moving_constraint(
        &self,
        p: &Point2<f64>,
        obstacle_velocity: &Vector2<f64>,
        alpha: f64,
    ) -> InputConstraint {
        let mut c = self.single_integrator_constraint(p, alpha);
        c.offset += conservative_drift(&c.normal, obstacle_velocity);
        c
    }

    /// Deterministic symmetry breaking for the exactly head-on case. When the obstacle centre
    /// lies within `band_m` of the line through `p` along `direction` (robot, obstacle and
    /// goal in a row, where every CBF filter stalls), the barrier used is this one with its
    /// centre moved `band_m` to the right of the direction of travel and its radius widened
    /// by `band_m`: it still contains the true disc, and its gradient now has a sideways
    /// part, so the robot always passes with the obstacle on its right (it swerves left).
    pub fn head_on_tie_break(
        &self,
        p: &Point2<f64>,
        direction: &Vector2<f64>,
        band_m: f64,
    ) -> CircleBarrier {
        let norm = direction.norm();
        if norm < 1e-9 {
            return *self;
        }
        let d = direction / norm;
        let rel = self.centre_odom - p;
        let ahead = rel.dot(&d);
        let lateral = d.x * rel.y - d.y * rel.x;
        if ahead <= 0.0 || lateral.abs() >= band_m {
            return *self;
        }
        let right = Vector2::new(d.y, -d.x);
        CircleBarrier {
            centre_odom: self.centre_odom + right * band_m,
            radius_m: self.radius_m + band_m,
        }
    }
}

/// The talk's frontal-priority barrier, in the robot frame (x forward, y left), for a single
/// integrator: h = dx^2 + ((|dy| + 1)^3 - 1) - R^2 with (dx, dy) the robot's offset from the
/// obstacle, and alpha_i = gain / (1 + |y_i|)^3 with y_i the obstacle's lateral offset.
///
/// Its lateral term exceeds dy^2, so h >= 0 does NOT keep the robot outside the disc (at
/// dx = 0, |dy| = 0.3 and R = 0.5, h = 0.95 > 0 inside the disc): use it beside the circle
/// barrier, never instead of it (`frontal_priority_constraints` returns both).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrontalPriority {
    /// Safety gain (1.2 in the talk).
    pub gain: f64,
}

impl FrontalPriority {
    /// h in the robot frame.
    pub fn h(&self, dx: f64, dy: f64, radius_m: f64) -> f64 {
        dx * dx + ((dy.abs() + 1.0).powi(3) - 1.0) - radius_m * radius_m
    }

    /// The frontal-priority constraint and the circle constraint for a robot at `p` with
    /// heading `yaw`, against `barrier`; u = [vx, vy] in the odometry frame.
    pub fn constraints(
        &self,
        barrier: &CircleBarrier,
        p: &Point2<f64>,
        yaw: f64,
        alpha_circle: f64,
    ) -> [InputConstraint; 2] {
        let (s, c) = yaw.sin_cos();
        let rel = p - barrier.centre_odom;
        // Robot offset from the obstacle, robot frame.
        let (dx, dy) = (c * rel.x + s * rel.y, -s * rel.x + c * rel.y);
        let lateral_of_obstacle = -dy;
        let alpha = self.gain / (1.0 + lateral_of_obstacle.abs()).powi(3);
        // |dy| has a kink on the centre line; take the symmetric subgradient 0 there.
        let side = if dy == 0.0 { 0.0 } else { dy.signum() };
        let grad_robot = Vector2::new(2.0 * dx, 3.0 * (dy.abs() + 1.0).powi(2) * side);
        // Back to the odometry frame.
        let grad = Vector2::new(
            c * grad_robot.x - s * grad_robot.y,
            s * grad_robot.x + c * grad_robot.y,
        );
        [
            InputConstraint {
                normal: grad,
                offset: -alpha * self.h(dx, dy, barrier.radius_m),
            },
            barrier.single_integrator_constraint(p, alpha_circle),
        ]
    }
}

/// A convex polygon obstacle (parry2d), with h = signed distance - R (metres).
#[derive(Clone, Debug)]
pub struct PolygonBarrier {
    /// The polygon in the odometry frame.
    pub polygon: parry2d::shape::ConvexPolygon,
    /// Keep-out distance from the polygon (robot radius + margin), metres.
    pub radius_m: f64,
}

impl PolygonBarrier {
    /// A barrier around the convex hull of `vertices` (odometry frame); None if degenerate.
    pub fn from_points(vertices: &[Point2<f64>], radius_m: f64) -> Option<Self> {
        let pts: Vec<parry2d::math::Vector> = vertices
            .iter()
            .map(|v| parry2d::math::Vector::new(v.x as f32, v.y as f32))
            .collect();
        parry2d::shape::ConvexPolygon::from_convex_hull(&pts)
            .map(|polygon| Self { polygon, radius_m })
    }

    /// h and its gradient (the outward unit normal at the closest point) at `p`.
    pub fn h_and_grad(&self, p: &Point2<f64>) -> (f64, Vector2<f64>) {
        use parry2d::query::PointQuery;
        let pt = parry2d::math::Vector::new(p.x as f32, p.y as f32);
        let proj = self.polygon.project_local_point(pt, false);
        let diff = Vector2::new(
            f64::from(pt.x - proj.point.x),
            f64::from(pt.y - proj.point.y),
        );
        let dist = diff.norm();
        let (signed, normal) = if dist < 1e-9 {
            (0.0, Vector2::new(1.0, 0.0))
        } else if proj.is_inside {
            (-dist, -diff / dist)
        } else {
            (dist, diff / dist)
        };
        (signed - self.radius_m, normal)
    }

    /// CBF condition for a single integrator: n . u >= -alpha h.
    pub fn single_integrator_constraint(&self, p: &Point2<f64>, alpha: f64) -> InputConstraint {
        let (h, grad) = self.h_and_grad(p);
        InputConstraint {
            normal: grad,
            offset: -alpha * h,
        }
    }
}

#[cfg(test)]
mod more_tests {
    use super::*;

    #[test]
    fn the_body_constraints_hold_the_body_and_widen_the_nose_only_ahead() {
        let la = LookAhead { distance_m: 0.15 };
        let p = Point2::origin();
        // Abeam, 0.4 m off a 0.38 m keep-out: outside the body's disc, inside the disc
        // widened by l all round. Standing still keeps both body conditions; the widened
        // one already asks the car to move.
        let abeam = CircleBarrier {
            centre_odom: Point2::new(0.0, 0.4),
            radius_m: 0.38,
        };
        let still = Vector2::zeros();
        for c in la.body_constraints(&abeam, &p, 0.0, &still, 1.0) {
            assert!(c.slack(&still) >= 0.0, "{c:?}");
        }
        let widened = CircleBarrier {
            radius_m: 0.38 + 0.15,
            ..abeam
        };
        assert!(la.constraint(&widened, &p, 0.0, &still, 1.0).slack(&still) < 0.0);
        // Dead ahead the nose's disc is widened by all of l: q, 0.45 m from the centre of a
        // 0.38 m keep-out 0.6 m ahead, is inside 0.38 + 0.15.
        let ahead = CircleBarrier {
            centre_odom: Point2::new(0.6, 0.0),
            radius_m: 0.38,
        };
        let [centre, nose] = la.body_constraints(&ahead, &p, 0.0, &still, 1.0);
        assert!(centre.slack(&still) >= 0.0);
        assert!(nose.slack(&still) < 0.0, "{nose:?}");
        // The centre condition is exact for the body: it only brakes (omega has no say).
        assert_eq!(centre.normal.x, 0.0);
    }

    #[test]
    fn look_ahead_gives_omega_a_say() {
        let b = CircleBarrier {
            centre_odom: Point2::new(2.0, 0.3),
            radius_m: 0.5,
        };
        let la = LookAhead { distance_m: 0.2 };
        let c = la.constraint(&b, &Point2::origin(), 0.0, &Vector2::zeros(), 1.0);
        assert!(c.normal.x.abs() > 1e-3, "{c:?}");
        // inputs_for inverts the map.
        let u = la.inputs_for(0.3, &Vector2::new(0.2, 0.1));
        let (s, co) = 0.3f64.sin_cos();
        let q_dot = Vector2::new(co, s) * u.y + Vector2::new(-s, co) * u.x * 0.2;
        assert!((q_dot - Vector2::new(0.2, 0.1)).norm() < 1e-12);
    }

    #[test]
    fn moving_obstacle_closing_in_tightens_only() {
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        let still = b.single_integrator_constraint(&Point2::origin(), 1.0);
        let closing =
            b.single_integrator_moving_constraint(&Point2::origin(), &Vector2::new(-0.5, 0.0), 1.0);
        let leaving =
            b.single_integrator_moving_constraint(&Point2::origin(), &Vector2::new(0.5, 0.0), 1.0);
        // grad = (-2, 0); grad . v_o = 1 when closing.
        assert!((closing.offset - (still.offset + 1.0)).abs() < 1e-12);
        assert_eq!(leaving.offset, still.offset);
    }

    #[test]
    fn tie_break_moves_the_centre_right_and_contains_the_disc() {
        let b = CircleBarrier {
            centre_odom: Point2::new(2.0, 0.0),
            radius_m: 0.5,
        };
        let t = b.head_on_tie_break(&Point2::origin(), &Vector2::new(1.0, 0.0), 0.02);
        assert!(t.centre_odom.y < 0.0 && t.radius_m > b.radius_m);
        // Any point outside t is outside b.
        for k in 0..360 {
            let a = (k as f64).to_radians();
            let q = t.centre_odom + Vector2::new(a.cos(), a.sin()) * (t.radius_m + 1e-9);
            assert!(b.h(&q) >= -1e-9);
        }
        // Not head-on: untouched.
        let off = CircleBarrier {
            centre_odom: Point2::new(2.0, 0.3),
            radius_m: 0.5,
        };
        assert_eq!(
            off.head_on_tie_break(&Point2::origin(), &Vector2::new(1.0, 0.0), 0.02),
            off
        );
    }

    #[test]
    fn frontal_priority_is_not_safe_alone() {
        let fp = FrontalPriority { gain: 1.2 };
        assert!(fp.h(0.0, 0.3, 0.5) > 0.0, "inside the disc yet h > 0");
        let b = CircleBarrier {
            centre_odom: Point2::new(1.0, 0.0),
            radius_m: 0.5,
        };
        let [frontal, circle] = fp.constraints(&b, &Point2::origin(), 0.0, 1.2);
        // Head-on, dy = 0: the frontal gradient is 2 dx along x, as the circle's.
        assert!((frontal.normal - circle.normal).norm() < 1e-12);
    }

    #[test]
    fn polygon_distance_and_normal() {
        let square = [
            Point2::new(1.0, -0.5),
            Point2::new(2.0, -0.5),
            Point2::new(2.0, 0.5),
            Point2::new(1.0, 0.5),
        ];
        let b = PolygonBarrier::from_points(&square, 0.25).unwrap();
        let (h, g) = b.h_and_grad(&Point2::origin());
        assert!((h - 0.75).abs() < 1e-6 && (g - Vector2::new(-1.0, 0.0)).norm() < 1e-6);
        let (h, _) = b.h_and_grad(&Point2::new(1.5, 0.0));
        assert!(h < -0.25);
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
