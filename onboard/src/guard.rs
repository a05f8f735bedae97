//! The onboard guard: a CBF safety filter on the robot, from its own newest lidar frame, with
//! the exact QP. Points are reduced to the nearest return per angular sector above the floor.
//!
//! Settings (`GuardConfig`, defaults in brackets): `sectors` [72], `z_min_m` [0.15] and
//! `z_max_m` [2.0] in the base frame (a height band instead of a floor fit: the humanoid's
//! 1-2 deg sway moves floor returns at 3 m by under 0.11 m), `range_m` [3.0], `margin_m`
//! [0.03], `alpha` [1.2], `nominal` [goal], `decay_s` [0.5].

use nalgebra::{Point2, Rotation3, UnitComplex, Vector2, Vector3};
use protocol::{Kinematics, LidarFrame, Pose2, RobotDescription, SpeedLimits, Twist2};
use safety::{
    CircleBarrier, ClfNominal, FilterOutcome, FilterSettings, InputBox, InputConstraint,
    KinematicBicycle, LookAhead, SafetyFilter,
};
use serde::{Deserialize, Serialize};

/// What the guard drives toward when it is in charge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuardNominal {
    /// Stand still.
    Stop,
    /// The last good command, decaying with time constant `decay_s`.
    DecayLast,
    /// The goal with an onboard CLF when a goal is known, else stop.
    Goal,
}

/// Guard settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardConfig {
    /// Kinematics.
    pub kinematics: Kinematics,
    /// Footprint radius, m.
    pub robot_radius_m: f64,
    /// Extra keep-out distance, m.
    pub margin_m: f64,
    /// Speed limits.
    pub speed: SpeedLimits,
    /// Look-ahead distance (unicycle, bicycle), m.
    pub lookahead_m: f64,
    /// Wheelbase (bicycle), m.
    pub wheelbase_m: f64,
    /// Steering limit (bicycle), degrees.
    pub max_steer_deg: f64,
    /// CBF gain.
    pub alpha: f64,
    /// Angular sectors.
    pub sectors: usize,
    /// Returns below this height (base frame) are floor, m.
    pub z_min_m: f64,
    /// Returns above this height are overhead, m.
    pub z_max_m: f64,
    /// Returns beyond this range are ignored, m.
    pub range_m: f64,
    /// Nominal in charge.
    pub nominal: GuardNominal,
    /// Decay time constant of `DecayLast`, s.
    pub decay_s: f64,
    /// CLF gain of `Goal`, 1/s.
    pub clf_gain: f64,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            kinematics: Kinematics::SingleIntegrator,
            robot_radius_m: 0.25,
            margin_m: 0.03,
            speed: SpeedLimits::Holonomic {
                vx_mps: 0.5,
                vy_mps: 0.5,
            },
            lookahead_m: 0.15,
            wheelbase_m: 0.33,
            max_steer_deg: 23.0,
            alpha: 1.2,
            sectors: 72,
            z_min_m: 0.15,
            z_max_m: 2.0,
            range_m: 3.0,
            nominal: GuardNominal::Goal,
            decay_s: 0.5,
            clf_gain: 0.8,
        }
    }
}

impl GuardConfig {
    /// The guard of the robot `d` describes, with the default sensing and nominal settings.
    pub fn for_robot(d: &RobotDescription) -> Self {
        Self {
            kinematics: d.kinematics,
            robot_radius_m: d.radius_m,
            speed: d.speed_limits(),
            lookahead_m: d.lookahead_m,
            wheelbase_m: d.wheelbase_m,
            max_steer_deg: d.max_steer_deg,
            ..Self::default()
        }
    }
}

/// The guard of one robot.
#[derive(Debug)]
pub struct Guard {
    config: GuardConfig,
    filter: SafetyFilter,
    /// Nearest return per sector, odometry frame (fixed when the scan arrives).
    obstacles_odom: Vec<Point2<f64>>,
    nearest: Vec<(f64, [f64; 2])>,
    constraints: Vec<InputConstraint>,
}

/// What the guard decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardOutput {
    /// Velocity to apply, base frame.
    pub velocity_base: Twist2,
    /// Whether the filter changed its nominal.
    pub changed: bool,
}

impl Guard {
    /// A guard with these settings.
    pub fn new(config: GuardConfig) -> Self {
        let (lower, upper) = config.speed.input_bounds();
        let input_box = InputBox {
            lower: Vector2::from(lower),
            upper: Vector2::from(upper),
        };
        let weights = match config.kinematics {
            Kinematics::SingleIntegrator => Vector2::new(1.0, 1.0),
            Kinematics::Unicycle | Kinematics::Bicycle => LookAhead {
                distance_m: config.lookahead_m,
            }
            .weights(),
        };
        let hard = match config.kinematics {
            Kinematics::Bicycle => KinematicBicycle {
                wheelbase_m: config.wheelbase_m,
                max_steer_rad: config.max_steer_deg.to_radians(),
            }
            .steering_constraints()
            .to_vec(),
            _ => Vec::new(),
        };
        let filter = SafetyFilter::new(
            FilterSettings::default()
                .with_input_box(input_box)
                .with_weights(weights),
        )
        .with_hard_constraints(hard);
        Self {
            config,
            filter,
            obstacles_odom: Vec::new(),
            nearest: vec![(f64::INFINITY, [0.0; 2]); config.sectors.max(1)],
            constraints: Vec::new(),
        }
    }

    /// The obstacle points in use, odometry frame.
    pub fn obstacles(&self) -> &[Point2<f64>] {
        &self.obstacles_odom
    }

    /// Takes a new scan, seen from `odom_from_base` (the pose at the frame's stamp).
    pub fn update_scan(&mut self, frame: &LidarFrame, odom_from_base: &Pose2) {
        let [r, p, y] = frame.base_from_lidar.rpy_rad;
        let rot = Rotation3::from_euler_angles(r, p, y);
        let t = Vector3::from(frame.base_from_lidar.translation_m);
        let n = self.nearest.len();
        self.nearest.iter_mut().for_each(|s| s.0 = f64::INFINITY);
        let range2 = self.config.range_m * self.config.range_m;
        for q in &frame.points_lidar_m {
            let b = rot * Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])) + t;
            if !(b.z >= self.config.z_min_m && b.z <= self.config.z_max_m) {
                continue;
            }
            let d2 = b.x * b.x + b.y * b.y;
            if d2 > range2 {
                continue;
            }
            let angle = b.y.atan2(b.x) + std::f64::consts::PI;
            let sector = ((angle / std::f64::consts::TAU) * n as f64) as usize % n;
            if d2 < self.nearest[sector].0 {
                self.nearest[sector] = (d2, [b.x, b.y]);
            }
        }
        // The planner's base -> odometry transform, in its addition order (see
        // `offboard::perception::point_to_odom`): recorded runs replay bit for bit.
        let (s, c) = odom_from_base.yaw_rad.sin_cos();
        self.obstacles_odom.clear();
        self.obstacles_odom
            .extend(
                self.nearest
                    .iter()
                    .filter(|(d2, _)| d2.is_finite())
                    .map(|(_, [x, y])| {
                        Point2::new(
                            odom_from_base.x_m + c * x - s * y,
                            odom_from_base.y_m + s * x + c * y,
                        )
                    }),
            );
    }

    /// The guard's own nominal for `pose`, base frame.
    pub fn nominal(
        &self,
        pose: &Pose2,
        goal: Option<[f64; 2]>,
        last: Option<(Twist2, f64)>,
    ) -> Twist2 {
        match (self.config.nominal, goal, last) {
            (GuardNominal::Stop, _, _)
            | (GuardNominal::Goal, None, _)
            | (GuardNominal::DecayLast, _, None) => Twist2::default(),
            (GuardNominal::DecayLast, _, Some((v, age_s))) => {
                let k = (-age_s.max(0.0) / self.config.decay_s.max(1e-3)).exp();
                Twist2 {
                    vx_mps: v.vx_mps * k,
                    vy_mps: v.vy_mps * k,
                    omega_radps: v.omega_radps * k,
                }
            }
            (GuardNominal::Goal, Some(g), _) => {
                let p = Point2::new(pose.x_m, pose.y_m);
                let goal = Point2::from(g);
                let speed = Vector2::from(self.config.speed.planar_mps());
                let clf = ClfNominal {
                    gains: Vector2::repeat(self.config.clf_gain),
                    max_speed_mps: speed,
                };
                match self.config.kinematics {
                    Kinematics::SingleIntegrator => {
                        let u_odom = clf.command(&p, &goal);
                        let u = UnitComplex::new(pose.yaw_rad).inverse_transform_vector(&u_odom);
                        Twist2 {
                            vx_mps: u.x,
                            vy_mps: u.y,
                            omega_radps: 0.0,
                        }
                    }
                    _ => {
                        let la = LookAhead {
                            distance_m: self.config.lookahead_m,
                        };
                        let q = la.point(&p, pose.yaw_rad);
                        let u = la.inputs_for(pose.yaw_rad, &clf.command(&q, &goal));
                        Twist2 {
                            vx_mps: u.y,
                            vy_mps: 0.0,
                            omega_radps: u.x,
                        }
                    }
                }
            }
        }
    }

    /// Filters a base-frame velocity for the robot at `pose` against the scan's obstacles.
    pub fn filter(&mut self, pose: &Pose2, nominal: &Twist2) -> GuardOutput {
        let p = Point2::new(pose.x_m, pose.y_m);
        let theta = pose.yaw_rad;
        let keep_out = self.config.robot_radius_m + self.config.margin_m;
        self.constraints.clear();
        let u_nom = match self.config.kinematics {
            Kinematics::SingleIntegrator => {
                for o in &self.obstacles_odom {
                    let b = CircleBarrier {
                        centre_odom: *o,
                        radius_m: keep_out,
                    };
                    self.constraints
                        .push(b.single_integrator_constraint(&p, self.config.alpha));
                }
                UnitComplex::new(theta) * Vector2::new(nominal.vx_mps, nominal.vy_mps)
            }
            _ => {
                let la = LookAhead {
                    distance_m: self.config.lookahead_m,
                };
                for o in &self.obstacles_odom {
                    let b = CircleBarrier {
                        centre_odom: *o,
                        radius_m: keep_out + la.distance_m,
                    };
                    self.constraints.push(la.constraint(
                        &b,
                        &p,
                        theta,
                        &Vector2::zeros(),
                        self.config.alpha,
                    ));
                }
                Vector2::new(nominal.omega_radps, nominal.vx_mps)
            }
        };
        let result = self.filter.filter(&u_nom, &self.constraints);
        let changed = !matches!(result.outcome, FilterOutcome::Unconstrained);
        let u = result.u;
        let velocity_base = match self.config.kinematics {
            Kinematics::SingleIntegrator => {
                let v =
                    safety::odom_velocity_to_base_within(&u, theta, self.config.speed.planar_mps());
                Twist2 {
                    vx_mps: v.x,
                    vy_mps: v.y,
                    omega_radps: 0.0,
                }
            }
            _ => Twist2 {
                vx_mps: u.y,
                vy_mps: 0.0,
                omega_radps: u.x,
            },
        };
        GuardOutput {
            velocity_base,
            changed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Pose3;

    fn wall_frame(x: f32) -> LidarFrame {
        // A wall across the way at x, 0.4-1.0 m up, plus floor returns (z = -1.2 in the lidar).
        let mut points = Vec::new();
        for i in -20..=20 {
            let y = i as f32 * 0.05;
            for z in [-0.8f32, -0.5, -0.2] {
                points.push([x, y, z]);
            }
            points.push([1.0, y, -1.2]);
        }
        LidarFrame {
            robot_id: "g1".into(),
            seq: 1,
            stamp_robot_ns: 0,
            base_from_lidar: Pose3 {
                translation_m: [0.0, 0.0, 1.2],
                rpy_rad: [0.0; 3],
            },
            points_lidar_m: points,
        }
    }

    #[test]
    fn sectors_keep_the_nearest_return_and_skip_the_floor() {
        let mut g = Guard::new(GuardConfig::default());
        g.update_scan(&wall_frame(1.0), &Pose2::default());
        assert!(!g.obstacles().is_empty());
        // The floor returns at x = 1 sit at z = 0 and are ignored; wall points are at x = 1.
        assert!(g.obstacles().iter().all(|o| (o.x - 1.0).abs() < 1e-6));
        assert!(g.obstacles().len() <= 72);
    }

    #[test]
    fn guard_brakes_before_a_wall_in_closed_loop() {
        let mut g = Guard::new(GuardConfig {
            nominal: GuardNominal::Stop,
            ..GuardConfig::default()
        });
        g.update_scan(&wall_frame(1.0), &Pose2::default());
        let mut x = 0.0;
        for _ in 0..500 {
            let out = g.filter(
                &Pose2 {
                    x_m: x,
                    y_m: 0.0,
                    yaw_rad: 0.0,
                },
                &Twist2 {
                    vx_mps: 0.5,
                    vy_mps: 0.0,
                    omega_radps: 0.0,
                },
            );
            x += out.velocity_base.vx_mps * 0.02;
        }
        // Footprint 0.25 + margin 0.03 from the wall at 1.0.
        assert!(x <= 1.0 - 0.28 + 1e-6 && x > 0.6, "{x}");
    }

    #[test]
    fn nominals() {
        let g = Guard::new(GuardConfig::default());
        let pose = Pose2::default();
        assert!(g.nominal(&pose, Some([1.0, 0.0]), None).vx_mps > 0.0);
        assert_eq!(g.nominal(&pose, None, None), Twist2::default());
        let g = Guard::new(GuardConfig {
            nominal: GuardNominal::DecayLast,
            ..GuardConfig::default()
        });
        let v = g.nominal(
            &pose,
            None,
            Some((
                Twist2 {
                    vx_mps: 0.4,
                    vy_mps: 0.0,
                    omega_radps: 0.0,
                },
                0.5,
            )),
        );
        assert!((v.vx_mps - 0.4 * (-1.0f64).exp()).abs() < 1e-12);
    }
}
