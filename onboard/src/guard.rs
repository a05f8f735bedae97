//! The onboard guard: a CBF safety filter on the robot with the exact QP, against the local
//! map it keeps from its own lidar and odometry (the planner's map implementation). Its
//! settings are in [`crate::guard_config`].

use localmap::{LocalMap, MapDisc};
use nalgebra::{Isometry2, Point2, Rotation3, UnitComplex, Vector2, Vector3};
use protocol::{Kinematics, LidarFrame, Pose2, Twist2};
use safety::back_out::BackOut;
use safety::contact::{
    no_more_than_asked, steered_no_faster_toward, without_closing, Touching, CONTACT_M,
};
use safety::{
    CircleBarrier, ClfNominal, FilterOutcome, FilterSettings, InputBox, InputConstraint,
    KinematicBicycle, LookAhead, SafetyFilter, SweptPath,
};

pub use crate::guard_config::{GuardConfig, GuardNominal};

/// How far along the way through its map the guard's goal nominal aims, metres.
const GUIDE_CARROT_M: f64 = 1.0;

/// Slack (m/s) within which a barrier of what stands counts as kept by a fallen-back answer.
const STANDING_SLACK: f64 = 1e-9;

/// The share of the robot's top speed it is assumed to spend stepping out of the way of
/// what comes at it (the rest is left for the other barriers).
const STEP_ASIDE_SHARE: f64 = 0.5;

/// How long the guard in charge stands after something that walked in touched the footprint
/// and went from view, seconds: against the body (nearer than the lidar's minimum range)
/// it returns nothing, its cells under the footprint are forgotten, and it may still be
/// passing through (a person at 0.5 m/s crosses a 0.5 m body in about 2 s).
const LOST_MOVER_STAND_S: f64 = 2.0;

/// The guard of one robot.
#[derive(Debug)]
pub struct Guard {
    config: GuardConfig,
    filter: SafetyFilter,
    map: LocalMap,
    /// The newest scan's stamp, seconds (robot clock): kept cells age against it.
    scan_s: f64,
    points_base: Vec<[f64; 3]>,
    /// The barriers of the last filter call (or scan), odometry frame.
    discs: Vec<MapDisc>,
    /// The way to the goal through the map, as the planner finds it.
    path: localmap::PathFinder,
    /// The carrot of the newest scan: (scan stamp, goal, carrot).
    carrot: Option<(f64, [f64; 2], Point2<f64>)>,
    constraints: Vec<InputConstraint>,
    /// In charge, when backing away from what comes at the robot cannot keep every barrier:
    /// the barriers of stepping aside instead (what came, as it stands, and its path).
    aside: Vec<InputConstraint>,
    /// A car with reverse, the guard in charge, backs out when its barriers hold it facing
    /// an obstacle.
    back_out: Option<(BackOut, SafetyFilter)>,
    /// Where the goal nominal last aimed (the side a back-out turns the nose to).
    last_aim: Option<Point2<f64>>,
    /// The side (+1 left, -1 right of what comes) the robot in charge steps aside to, kept
    /// while something that just appeared comes at it.
    step_aside: Option<f64>,
    /// The last scan in which something that just appeared touched the footprint.
    mover_touched_s: Option<f64>,
}

/// What the guard decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuardOutput {
    /// Velocity to apply, base frame.
    pub velocity_base: Twist2,
    /// Whether the filter changed its nominal.
    pub changed: bool,
}

/// The isometry a planar pose describes (odometry from base).
pub fn isometry(pose: &Pose2) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(pose.x_m, pose.y_m), pose.yaw_rad)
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
        let car = KinematicBicycle {
            wheelbase_m: config.wheelbase_m,
            max_steer_rad: config.max_steer_deg.to_radians(),
        };
        let hard = match config.kinematics {
            Kinematics::Bicycle => car.steering_constraints().to_vec(),
            _ => Vec::new(),
        };
        let filter = SafetyFilter::new(
            FilterSettings::default()
                .with_input_box(input_box)
                .with_weights(weights),
        )
        .with_hard_constraints(hard);
        // A car with reverse backs out of a stall (only then), within a second cone.
        let reversing_car = config.kinematics == Kinematics::Bicycle && config.speed.can_reverse();
        let back_out = reversing_car.then(|| {
            let filter = filter
                .clone()
                .with_alternative_hard_constraints(car.reverse_steering_constraints().to_vec());
            (BackOut::default(), filter)
        });
        Self {
            config,
            filter,
            map: LocalMap::new(config.map),
            scan_s: 0.0,
            points_base: Vec::new(),
            discs: Vec::new(),
            path: localmap::PathFinder::uncentred(),
            carrot: None,
            constraints: Vec::new(),
            aside: Vec::new(),
            back_out,
            last_aim: None,
            step_aside: None,
            mover_touched_s: None,
        }
    }

    /// Where the goal nominal aims: the planner's way through the map (found once per scan),
    /// or the goal itself when there is none or it is near.
    fn aim(&mut self, p: &Point2<f64>, goal: [f64; 2]) -> Point2<f64> {
        let target = Point2::from(goal);
        if (target - p).norm() <= GUIDE_CARROT_M {
            return target;
        }
        match self.carrot {
            Some((stamp, g, c)) if stamp == self.scan_s && g == goal => c,
            _ => {
                // Looser than the barriers by half a guidance cell: in charge the guard steps
                // aside and backs off (its barriers decide how near), and a way held to the
                // barriers' keep-out led it off its line round what came at it.
                let keep_out = self.config.robot_radius_m - 0.5 * localmap::path::PATH_CELL_M;
                let c = self
                    .path
                    .carrot(
                        &self.map,
                        &[],
                        p,
                        &target,
                        keep_out,
                        GUIDE_CARROT_M,
                        self.scan_s,
                    )
                    .unwrap_or(target);
                self.carrot = Some((self.scan_s, goal, c));
                c
            }
        }
    }

    /// The barriers of the last [`Guard::filter`] call (the nearest kept cell per sector),
    /// odometry frame.
    pub fn obstacles(&self) -> &[MapDisc] {
        &self.discs
    }

    /// The guard's map.
    pub fn map(&self) -> &LocalMap {
        &self.map
    }

    /// Takes a new scan, seen from `odom_from_base` (the pose at the frame's stamp).
    pub fn update_scan(&mut self, frame: &LidarFrame, odom_from_base: &Pose2) {
        let [r, p, y] = frame.base_from_lidar.rpy_rad;
        let rot = Rotation3::from_euler_angles(r, p, y);
        let t = Vector3::from(frame.base_from_lidar.translation_m);
        self.points_base.clear();
        if frame.base_from_lidar.rpy_rad == [0.0; 3] {
            // A level mount (the usual case): a translation only.
            self.points_base
                .extend(frame.points_lidar_m.iter().map(|q| {
                    [
                        f64::from(q[0]) + t.x,
                        f64::from(q[1]) + t.y,
                        f64::from(q[2]) + t.z,
                    ]
                }));
        } else {
            self.points_base
                .extend(frame.points_lidar_m.iter().map(|q| {
                    let b =
                        rot * Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])) + t;
                    [b.x, b.y, b.z]
                }));
        }
        self.scan_s = frame.stamp_robot_ns as f64 * 1e-9;
        let pose = isometry(odom_from_base);
        self.map.update(
            &self.points_base,
            &pose,
            frame.base_from_lidar.translation_m,
            self.scan_s,
        );
        let under = self.config.robot_radius_m - 2.0 * self.map.config().resolution_m;
        let centre = Point2::from(pose.translation.vector);
        self.map.forget_under(&centre, under, self.scan_s);
    }

    /// The guard's own nominal for `pose`, base frame.
    pub fn nominal(
        &mut self,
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
                let goal = self.aim(&p, g);
                self.last_aim = Some(goal);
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
        self.filter_with(pose, nominal, false)
    }

    /// As [`Guard::filter`], for the guard in charge (FALLBACK): with passive safety, what
    /// just appeared in free space is taken to come at the robot at `mover_speed_mps`. (When
    /// it vets the planner's command, the planner's tracks know how things actually move.)
    pub fn filter_in_charge(&mut self, pose: &Pose2, nominal: &Twist2) -> GuardOutput {
        self.filter_with(pose, nominal, true)
    }

    /// Whether something that just appeared in free space touched the footprint within
    /// [`LOST_MOVER_STAND_S`] and touches it no more as the map sees it (lost against the
    /// body); notes the touch when it does.
    fn mover_lost_against_body(&mut self, p: &Point2<f64>) -> bool {
        let reach = self.config.robot_radius_m + CONTACT_M;
        let window = self.config.appeared_window_s;
        let touched = self.discs.iter().any(|o| {
            (o.centre_odom - p).norm() - o.radius_m < reach
                && self.map.appeared(&o.centre_odom, self.scan_s, window)
        });
        if touched {
            self.mover_touched_s = Some(self.scan_s);
            return false;
        }
        self.mover_touched_s
            .is_some_and(|t| self.scan_s - t < LOST_MOVER_STAND_S)
    }

    fn filter_with(&mut self, pose: &Pose2, nominal: &Twist2, passive: bool) -> GuardOutput {
        let p = Point2::new(pose.x_m, pose.y_m);
        let theta = pose.yaw_rad;
        let keep_out = self.config.robot_radius_m + self.config.margin_m;
        self.constraints.clear();
        self.aside.clear();
        self.discs.clear();
        self.map
            .nearest_per_sector(&p, self.scan_s, |_| false, &mut self.discs);
        // Passive safety: what just appeared in free space may be someone walking in; it is
        // taken to come straight at the robot at the configured speed. Only for a robot that
        // can back away: a car without reverse that brakes for it is run into where it stands.
        let can_back_away = self.config.speed.can_reverse();
        let (map, speed, window, scan_s) = (
            &self.map,
            if can_back_away && passive {
                self.config.mover_speed_mps
            } else {
                0.0
            },
            self.config.appeared_window_s,
            self.scan_s,
        );
        let closing = |c: &Point2<f64>| -> Vector2<f64> {
            let away = p - c;
            if speed > 0.0 && away.norm() > 1e-9 && map.appeared(c, scan_s, window) {
                away.normalize() * speed
            } else {
                Vector2::zeros()
            }
        };
        let u_nom = match self.config.kinematics {
            Kinematics::SingleIntegrator => {
                let u_nom = UnitComplex::new(theta) * Vector2::new(nominal.vx_mps, nominal.vy_mps);
                for o in &self.discs {
                    let b = CircleBarrier {
                        centre_odom: o.centre_odom,
                        radius_m: keep_out + o.radius_m,
                    };
                    self.constraints.push(b.single_integrator_moving_constraint(
                        &p,
                        &closing(&o.centre_odom),
                        self.config.alpha,
                    ));
                }
                // What comes at the robot faster than it can back away it steps aside from
                // (see `safety::sweep`), all on one side: the side with room, else its own.
                let escape_mps = STEP_ASIDE_SHARE
                    * self.config.speed.planar_mps()[0].min(self.config.speed.planar_mps()[1]);
                let comers: Vec<SweptPath> = self
                    .discs
                    .iter()
                    .map(|o| SweptPath {
                        centre_odom: o.centre_odom,
                        velocity_mps: closing(&o.centre_odom),
                        radius_m: keep_out + o.radius_m,
                        escape_mps,
                    })
                    .filter(|w| w.velocity_mps.norm() > 0.0)
                    .collect();
                match comers.iter().min_by(|a, b| {
                    (a.centre_odom - p)
                        .norm()
                        .total_cmp(&(b.centre_odom - p).norm())
                }) {
                    None => self.step_aside = None,
                    Some(nearest) => {
                        let discs = &self.discs;
                        let room = |side: f64| {
                            // Beside what stands still (what just appeared is moving on).
                            nearest.escape_point(&p, side).is_some_and(|q| {
                                discs.iter().all(|o| {
                                    map.appeared(&o.centre_odom, scan_s, window)
                                        || (q - o.centre_odom).norm() > keep_out + o.radius_m
                                })
                            })
                        };
                        let side = *self.step_aside.get_or_insert_with(|| {
                            nearest.choose_side(&p, &u_nom, room).unwrap_or(1.0)
                        });
                        // What comes faster than the robot can back away cannot be outrun:
                        // if backing away cannot keep every barrier, stepping aside must.
                        for o in &self.discs {
                            let b = CircleBarrier {
                                centre_odom: o.centre_odom,
                                radius_m: keep_out + o.radius_m,
                            };
                            self.aside.push(b.single_integrator_moving_constraint(
                                &p,
                                &Vector2::zeros(),
                                self.config.alpha,
                            ));
                        }
                        for w in &comers {
                            let c = w.constraint_on_side(&p, side, self.config.alpha);
                            self.constraints.extend(c);
                            self.aside.extend(c);
                        }
                    }
                }
                u_nom
            }
            _ => {
                let la = LookAhead {
                    distance_m: self.config.lookahead_m,
                };
                let u_turn = Vector2::new(nominal.omega_radps, nominal.vx_mps);
                let turning = self.config.kinematics == Kinematics::Unicycle;
                for o in &self.discs {
                    let b = CircleBarrier {
                        centre_odom: o.centre_odom,
                        radius_m: keep_out + o.radius_m,
                    };
                    let v_o = closing(&o.centre_odom);
                    if passive {
                        // In charge, with no tracks to say what moves, the nose keeps the
                        // look-ahead off everything: room to steer off what comes at it.
                        let widened = CircleBarrier {
                            radius_m: b.radius_m + la.distance_m,
                            ..b
                        };
                        let c = la.constraint(&widened, &p, theta, &v_o, self.config.alpha);
                        self.constraints.push(c);
                    } else if let Some(c) = turning
                        .then(|| {
                            la.turning_constraint(&u_turn, &b, &p, theta, &v_o, self.config.alpha)
                        })
                        .flatten()
                    {
                        // Vetting a unicycle's turn in place: the body's barrier alone, as
                        // the planner's.
                        self.constraints.push(c);
                    } else {
                        // Vetting the planner: no stricter than the planner's own barriers.
                        let c = la.body_constraints(&b, &p, theta, &v_o, self.config.alpha);
                        self.constraints.extend(c);
                    }
                }
                let u_nom = Vector2::new(nominal.omega_radps, nominal.vx_mps);
                // In charge, a car backs out of a stall (the barriers still filter it).
                let (lower, upper) = self.config.speed.input_bounds();
                let backing = self
                    .back_out
                    .as_mut()
                    .filter(|_| passive)
                    .and_then(|(b, _)| b.command(self.scan_s, &p, -lower[1], upper[0]));
                backing.unwrap_or(u_nom)
            }
        };
        let result = match &self.back_out {
            Some((b, backing_filter)) if passive && b.backing() => {
                backing_filter.filter(&u_nom, &self.constraints)
            }
            _ => self.filter.filter(&u_nom, &self.constraints),
        };
        // Neither backing away nor stepping aside keeps every barrier: stepping aside as well
        // as it can is taken if it keeps off everything as it stands (the first barriers of
        // `aside`), since backing away runs along the path of what comes, and what comes
        // faster catches the robot there; else backing away.
        let result = if result.fell_back() && !self.aside.is_empty() {
            let aside = self.filter.filter(&u_nom, &self.aside);
            let keeps_off = self.aside[..self.discs.len()]
                .iter()
                .all(|c| c.slack(&aside.u) >= -STANDING_SLACK);
            if !aside.fell_back() || keeps_off {
                aside
            } else {
                result
            }
        } else {
            result
        };
        if let (true, Some((b, _))) = (passive, self.back_out.as_mut()) {
            let ahead = self
                .discs
                .iter()
                .min_by(|a, c| {
                    (a.centre_odom - p)
                        .norm()
                        .total_cmp(&(c.centre_odom - p).norm())
                })
                .map(|d| d.centre_odom);
            let toward = self
                .last_aim
                .unwrap_or(p + Vector2::new(theta.cos(), theta.sin()));
            b.observe(
                self.scan_s,
                (u_nom.y, result.u.y),
                &p,
                theta,
                ahead.as_ref(),
                &toward,
            );
        }
        // The infeasible policy's input moves nothing into what the footprint touches: in
        // charge, nothing within contact range; vetting, only what it actually touches (the
        // planner's tracks know what moves, and stopping beside a mover can be run into).
        let holonomic = self.config.kinematics == Kinematics::SingleIntegrator;
        let u = if holonomic {
            result.u
        } else {
            let near: Vec<Touching> = self
                .discs
                .iter()
                .map(|o| Touching {
                    centre: o.centre_odom,
                    contact_distance_m: o.radius_m + self.config.robot_radius_m,
                })
                .collect();
            let reach_m = self.config.margin_m + self.config.lookahead_m;
            let v = steered_no_faster_toward(result.u.y, u_nom.y, theta, &p, &near, reach_m);
            Vector2::new(result.u.x, v)
        };
        let u = if result.fell_back() {
            let reach = if passive { 0.0 } else { CONTACT_M };
            let touching: Vec<Touching> = self
                .discs
                .iter()
                .map(|o| Touching {
                    centre: o.centre_odom,
                    contact_distance_m: o.radius_m + self.config.robot_radius_m - reach,
                })
                .collect();
            without_closing(holonomic, &u, theta, &p, &touching)
        } else {
            result.u
        };
        // Vetting, the guard only takes away: the planner's tracks see who is where. In
        // charge, it stands while something that walked into it may be passing through unseen.
        let u = if !passive {
            no_more_than_asked(holonomic, &u, &u_nom)
        } else if self.mover_lost_against_body(&p) {
            Vector2::zeros()
        } else {
            u
        };
        let changed = !matches!(result.outcome, FilterOutcome::Unconstrained) || u != result.u;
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
#[path = "guard_tests.rs"]
mod tests;
