//! One robot's planning step, pure and synchronous: frame -> obstacles (and their tracked
//! velocities) in the odometry frame -> nominal -> CBF-QP -> a base-frame command.

use crate::car_approach::CarWay;
use crate::coasting::CoastCheck;
use crate::config::{ControllerConfig, Dynamics, Nominal, PlannerConfig, UnicycleBarrier};
use crate::head_on::HeadOnLatch;
use crate::movers::{
    car_held_for_movers, clear_way, holds_up, lost_against_body, walked_into_free_space, Sweeps,
    CUT_MARGIN_M, FREE_RING_CELLS, FREE_RING_M, MOVER_MASK_M, SMALL_OUTSIDE_MAX_R_M,
    SWEEP_ESCAPE_SHARE, VELOCITY_DEADBAND_MPS,
};
use crate::obstacle::{keep_right_of_peers, mask_peers};
pub use crate::obstacle::{PerceivedObstacle, MAP_CELL_BIT, PEER_TRACK_BIT};
use crate::perception::{circle_to_odom, lidar_to_base, point_to_odom, Circle, Pipeline};
use crate::progress::Progress;
use crate::tracking::{Detection, Tracker, TrackerConfig};
use crate::yield_way::GiveWay;
use nalgebra::{Point2, Vector2};
use protocol::{
    CommandDiagnostics, FilterReport, Goal, LidarFrame, Pose2, Twist2, VelocityCommand,
};
use safety::back_out::BackOut;
use safety::contact::{without_closing, Touching, CONTACT_M};
use safety::{
    CircleBarrier, ClfNominal, FilterOutcome, FilterSettings, FrontalPriority, HeadingDistancePid,
    InputBox, InputConstraint, KinematicBicycle, LookAhead, Pid, PositionPid, SafetyFilter,
};
use std::time::Instant;

/// What one planning step produced.
#[derive(Clone, Debug)]
pub struct PlanOutput {
    /// The command to publish.
    pub command: VelocityCommand,
    /// Perceived obstacles, odometry frame.
    pub obstacles: Vec<PerceivedObstacle>,
    /// Whether the QP was infeasible (the filter's fallback policy chose the input).
    pub infeasible: bool,
}

/// How far beyond a mover's keep-out the robot stands aside when giving way, metres.
const GIVE_WAY_ROOM_M: f64 = 0.2;

/// What the controller chose for one frame.
struct Control {
    /// Filtered command, base frame.
    velocity: Twist2,
    /// Nominal command before the filter, base frame.
    nominal: Twist2,
    report: FilterReport,
    infeasible: bool,
    min_barrier: f64,
}

impl Control {
    /// Standing still, as with no goal or at the goal.
    fn hold(report: FilterReport, min_barrier: f64) -> Self {
        Self {
            velocity: Twist2::default(),
            nominal: Twist2::default(),
            report,
            infeasible: false,
            min_barrier,
        }
    }
}

/// The planner of one robot.
pub struct RobotPlanner {
    robot_id: String,
    config: PlannerConfig,
    filter: SafetyFilter,
    session: u128,
    seq: u64,
    points_base: Vec<[f64; 3]>,
    pipeline: Pipeline,
    tracker: Tracker,
    position_pid: PositionPid,
    heading_pid: HeadingDistancePid,
    last_stamp_ns: Option<u64>,
    map: localmap::LocalMap,
    map_discs: Vec<localmap::MapDisc>,
    head_on: HeadOnLatch,
    give_way: GiveWay,
    progress: Progress,
    /// A car's arc onto a free goal (see `car_approach`).
    onto_goal: CarWay,
    path: localmap::PathFinder,
    /// A car with reverse backs out when its barriers hold it facing an obstacle.
    back_out: Option<(BackOut, SafetyFilter)>,
    /// Time the last frame's way through the map took, microseconds (world model, not QP).
    guidance_us: f64,
    /// Tracks seen moving with free space round them, inside the map's window: they stay
    /// movers while they move, when they pass beside something else (a person walking by
    /// one standing still is still a person walking).
    trusted_movers: std::collections::HashSet<u64>,
    /// Coasting movers whose place a frame sees empty are dropped (`crate::coasting`).
    coast_check: CoastCheck,
    /// The movers' swept paths (`crate::movers`).
    sweeps: Sweeps,
}

fn pid(gains: [f64; 3], limit: f64) -> Pid {
    Pid::new(gains[0], gains[1], gains[2], limit)
}

impl RobotPlanner {
    /// A planner for `robot_id`; `session` identifies this planner instance to the robot.
    pub fn new(robot_id: &str, config: PlannerConfig, session: u128) -> Self {
        let r = &config.robot;
        let c = &config.controller;
        let (lower, upper) = r.speed_limits().input_bounds();
        let input_box = InputBox {
            lower: Vector2::from(lower),
            upper: Vector2::from(upper),
        };
        let weights = match r.dynamics {
            Dynamics::Unicycle | Dynamics::Bicycle if c.weighted => LookAhead {
                distance_m: r.lookahead_m,
            }
            .weights(),
            _ => Vector2::new(1.0, 1.0),
        };
        let car = KinematicBicycle {
            wheelbase_m: r.wheelbase_m,
            max_steer_rad: r.max_steer_deg.to_radians(),
        };
        let hard = if r.dynamics == Dynamics::Bicycle {
            car.steering_constraints().to_vec()
        } else {
            Vec::new()
        };
        let filter = SafetyFilter::new(
            FilterSettings::default()
                .with_input_box(input_box)
                .with_weights(weights),
        )
        .with_hard_constraints(hard);
        // A car with reverse backs out of a stall, steering within a second cone backwards
        // (only then: backing away from what comes at it, it can end up chased).
        let reversing_car = r.dynamics == Dynamics::Bicycle && r.speed_limits().can_reverse();
        let back_out = reversing_car.then(|| {
            let filter = filter
                .clone()
                .with_alternative_hard_constraints(car.reverse_steering_constraints().to_vec());
            (BackOut::default(), filter)
        });
        let speed = r.speed_limits().planar_mps();
        Self {
            robot_id: robot_id.to_owned(),
            filter,
            session,
            seq: 0,
            points_base: Vec::new(),
            pipeline: Pipeline::new(config.perception.clone()),
            tracker: Tracker::new(TrackerConfig {
                memory_s: config.perception.memory_s,
                ..TrackerConfig::default()
            }),
            position_pid: PositionPid {
                x: pid(c.pid_gains, speed[0]),
                y: pid(c.pid_gains, speed[1]),
            },
            heading_pid: HeadingDistancePid {
                heading: pid(c.heading_gains, r.max_omega_radps),
                distance: pid(c.pid_gains, speed[0]),
            },
            last_stamp_ns: None,
            map: localmap::LocalMap::new(config.map),
            map_discs: Vec::new(),
            head_on: HeadOnLatch::default(),
            give_way: GiveWay::default(),
            progress: Progress::default(),
            onto_goal: CarWay::default(),
            path: localmap::PathFinder::default(),
            back_out,
            guidance_us: 0.0,
            trusted_movers: std::collections::HashSet::new(),
            coast_check: CoastCheck::default(),
            sweeps: Sweeps::default(),
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PlannerConfig {
        &self.config
    }

    /// The local map of static obstacles.
    pub fn map(&self) -> &localmap::LocalMap {
        &self.map
    }

    /// Plans for `frame`, with the robot at `odom_from_base` at the frame's stamp.
    pub fn plan(
        &mut self,
        frame: &LidarFrame,
        odom_from_base: &Pose2,
        goal: Option<&Goal>,
    ) -> PlanOutput {
        self.plan_among(frame, odom_from_base, goal, &[])
    }

    /// As [`RobotPlanner::plan`], with other robots of the fleet as moving obstacles
    /// (odometry frame, velocities from their odometry).
    ///
    /// The lidar points on a peer's body are taken out first (see
    /// [`crate::FleetConfig::peer_mask_m`]).
    pub fn plan_among(
        &mut self,
        frame: &LidarFrame,
        odom_from_base: &Pose2,
        goal: Option<&Goal>,
        peers: &[PerceivedObstacle],
    ) -> PlanOutput {
        let t0 = Instant::now();
        lidar_to_base(
            &frame.points_lidar_m,
            &frame.base_from_lidar,
            &mut self.points_base,
        );
        mask_peers(
            &mut self.points_base,
            odom_from_base,
            peers,
            self.config.fleet.peer_mask_m,
        );
        let mount = frame.base_from_lidar.translation_m;
        let perception = self
            .pipeline
            .process(&self.points_base, [mount[0], mount[1]]);
        let detections: Vec<Detection> = perception
            .clusters
            .iter()
            .map(|c| {
                let [x, y] = point_to_odom([c.centroid[0], c.centroid[1]], odom_from_base);
                Detection {
                    centroid: Vector2::new(x, y),
                    circle: circle_to_odom(&c.obstacle, odom_from_base),
                }
            })
            .collect();
        let t_s = frame.stamp_robot_ns as f64 * 1e-9;
        let view = self
            .config
            .perception
            .view(odom_from_base, [mount[0], mount[1]]);
        self.coast_check.drop_seen_empty(
            &mut self.tracker,
            &self.points_base,
            mount,
            odom_from_base,
            self.config.robot.radius_m,
        );
        let track_idx = self.tracker.update(t_s, &detections, |c| view.sees(c));
        self.coast_check
            .note(&self.tracker, &perception.clusters, &track_idx);
        let min_updates = self.tracker.config().min_updates;
        let hulls: Vec<Option<&Vec<[f64; 2]>>> = {
            let mut h = vec![None; self.tracker.tracks().len()];
            for (c, &ti) in perception.clusters.iter().zip(&track_idx) {
                if let Some(slot) = h.get_mut(ti) {
                    *slot = c.hull.as_ref();
                }
            }
            h
        };
        let use_map = self.config.map.enabled;
        if use_map {
            self.map.update(
                &self.points_base,
                &pose_isometry(odom_from_base),
                frame.base_from_lidar.translation_m,
                t_s,
            );
            let under = self.config.robot.radius_m - 2.0 * self.config.map.resolution_m;
            let robot = Point2::new(odom_from_base.x_m, odom_from_base.y_m);
            self.map.forget_under(&robot, under, t_s);
        }
        let moving = |v: &Vector2<f64>| v.norm() >= VELOCITY_DEADBAND_MPS;
        // A cluster is a thing of its own only with free space round it: map cells just
        // beyond its circle mean it is a piece of larger structure (a stretch of wall, whose
        // centroid slides along it as the view changes), which the map's cells stand for.
        let map = &self.map;
        // A mover counts only what is in view round it now: behind a walking person lies
        // a trail its body shadows, kept by the map until seen.
        // Only where the map holds the whole ring (inside its window) can it tell.
        let half_window = 0.5 * self.config.map.extent_m - self.config.map.resolution_m;
        let inside_window = |c: &Circle| {
            let reach = c.r + FREE_RING_M;
            (c.cx - odom_from_base.x_m).abs() + reach <= half_window
                && (c.cy - odom_from_base.y_m).abs() + reach <= half_window
        };
        let free_standing = |c: &Circle, mover: bool| {
            let reach = c.r + FREE_RING_M;
            let inside = inside_window(c);
            // Beyond the window, a small thing is believed (a person coming at the robot); a
            // large one is a stretch of wall the window cuts, its velocity a slide.
            (inside || c.r <= SMALL_OUTSIDE_MAX_R_M || mover)
                && map.cells_in_ring(&Point2::new(c.cx, c.cy), c.r, reach, mover, t_s)
                    < FREE_RING_CELLS
        };
        let robot_at = Point2::new(odom_from_base.x_m, odom_from_base.y_m);
        let trusted = &mut self.trusted_movers;
        let live: std::collections::HashSet<u64> =
            self.tracker.tracks().iter().map(|t| t.id).collect();
        trusted.retain(|id| live.contains(id));
        let mut obstacles: Vec<PerceivedObstacle> = self
            .tracker
            .tracks()
            .iter()
            .zip(&hulls)
            // With the map, tracks stand for what moves and for compact obstacles seen in
            // this frame (a smooth circle steers round them); the map holds the rest.
            .filter(|(track, _)| {
                let mover = self.config.controller.obstacle_velocity
                    && moving(&track.velocity(min_updates));
                let compact =
                    !track.remembered && track.circle.r <= self.config.map.compact_radius_m;
                let v = track.velocity(min_updates);
                let whole = mover
                    && !view.cuts(&track.circle, CUT_MARGIN_M)
                    && clear_way(map, &track.circle, &v, &robot_at, t_s);
                // Beside a wall the ring is not free, but a person walking there still
                // walks into free space; the map has held a piece of the wall for longer.
                let alone = mover
                    && (free_standing(&track.circle, true)
                        || whole
                            && track.circle.r <= SMALL_OUTSIDE_MAX_R_M
                            && walked_into_free_space(map, &track.circle, t_s));
                if alone && whole && inside_window(&track.circle) {
                    trusted.insert(track.id);
                } else if !mover && !track.remembered {
                    trusted.remove(&track.id);
                }
                // A mover lost from view (in the blind zone, against the body) is where it
                // walks to: what is in view round it now says nothing of it.
                !use_map
                    || alone
                    || mover && (whole || track.coasting) && trusted.contains(&track.id)
                    || compact && free_standing(&track.circle, false)
            })
            .map(|(track, hull)| {
                let v = track.velocity(min_updates);
                PerceivedObstacle {
                    circle: track.circle,
                    velocity: if self.config.controller.obstacle_velocity
                        && v.norm() >= VELOCITY_DEADBAND_MPS
                    {
                        v
                    } else {
                        Vector2::zeros()
                    },
                    track_id: track.id,
                    velocity_cov: track.velocity_covariance(),
                    remembered: track.remembered,
                    updates: track.updates,
                    hull: hull
                        .map(|h| {
                            h.iter()
                                .map(|p| point_to_odom(*p, odom_from_base))
                                .collect()
                        })
                        .unwrap_or_default(),
                }
            })
            .collect();
        // Only a whole thing's velocity is a run at the robot: a piece the crop box cuts
        // slides with the cut.
        self.sweeps.ids = obstacles
            .iter()
            .filter(|o| {
                o.velocity.norm() >= safety::sweep::SWEEP_MIN_MPS
                    && !view.cuts(&o.circle, CUT_MARGIN_M)
                    && (!use_map || clear_way(&self.map, &o.circle, &o.velocity, &robot_at, t_s))
            })
            .map(|o| o.track_id)
            .collect();
        if use_map {
            // Cells a track's circle stands for: inside it, or near a mover's.
            let movers: Vec<(Point2<f64>, f64)> = obstacles
                .iter()
                .map(|o| {
                    let mask = if moving(&o.velocity) {
                        MOVER_MASK_M
                    } else {
                        0.0
                    };
                    (Point2::new(o.circle.cx, o.circle.cy), o.circle.r + mask)
                })
                .collect();
            self.map_discs.clear();
            self.map.nearest_per_sector(
                &Point2::new(odom_from_base.x_m, odom_from_base.y_m),
                t_s,
                |c| movers.iter().any(|(m, r)| (c - m).norm() <= *r),
                &mut self.map_discs,
            );
            obstacles.extend(
                self.map_discs
                    .iter()
                    .enumerate()
                    .map(|(i, d)| PerceivedObstacle {
                        circle: Circle {
                            cx: d.centre_odom.x,
                            cy: d.centre_odom.y,
                            r: d.radius_m,
                        },
                        velocity: Vector2::zeros(),
                        track_id: MAP_CELL_BIT | i as u64,
                        velocity_cov: nalgebra::Matrix2::zeros(),
                        remembered: d.age_s > 0.0,
                        updates: 0,
                        hull: Vec::new(),
                    }),
            );
        }
        obstacles.extend_from_slice(peers);
        let perception_us = t0.elapsed().as_secs_f64() * 1e6;

        let t1 = Instant::now();
        let dt_s = self.last_stamp_ns.map_or(0.05, |s| {
            frame.stamp_robot_ns.saturating_sub(s) as f64 * 1e-9
        });
        self.last_stamp_ns = Some(frame.stamp_robot_ns);
        self.guidance_us = 0.0;
        let control = self.control(odom_from_base, goal, &obstacles, dt_s, t_s);
        // The way through the map belongs to the world model's time, not the QP's.
        let qp_us = (t1.elapsed().as_secs_f64() * 1e6 - self.guidance_us).max(0.0);
        let perception_us = perception_us + self.guidance_us;

        self.seq += 1;
        PlanOutput {
            command: VelocityCommand {
                robot_id: self.robot_id.clone(),
                planner_session: self.session,
                seq: self.seq,
                answers_stamp_robot_ns: frame.stamp_robot_ns,
                answers_lidar_seq: frame.seq,
                answers_boot_id: frame.boot_id,
                velocity_base: control.velocity,
                diagnostics: CommandDiagnostics {
                    perception_us: perception_us as f32,
                    qp_us: qp_us as f32,
                    obstacles: obstacles.len() as u32,
                    filter: control.report,
                    min_barrier: control.min_barrier,
                    goal_seq: goal.map_or(0, |g| g.seq),
                    nominal_base: control.nominal,
                },
            },
            obstacles,
            infeasible: control.infeasible,
        }
    }

    /// Nominal and filter for the robot at `pose` among `obstacles`.
    fn control(
        &mut self,
        pose: &Pose2,
        goal: Option<&Goal>,
        obstacles: &[PerceivedObstacle],
        dt_s: f64,
        t_s: f64,
    ) -> Control {
        let p = Point2::new(pose.x_m, pose.y_m);
        let theta = pose.yaw_rad;
        let robot = &self.config.robot;
        let ctl: &ControllerConfig = &self.config.controller;
        let inflate = robot.radius_m + ctl.safety_margin_m;
        let lead_s = ctl.mover_lead_s;
        let discs: Vec<(CircleBarrier, Vector2<f64>)> = obstacles
            .iter()
            .map(|o| {
                (
                    CircleBarrier {
                        centre_odom: Point2::new(o.circle.cx, o.circle.cy) + o.velocity * lead_s,
                        radius_m: o.circle.r + inflate,
                    },
                    o.velocity,
                )
            })
            .collect();
        let min_barrier = discs
            .iter()
            .map(|(b, _)| b.h(&p))
            .fold(f64::INFINITY, f64::min);
        let (goal_point, tolerance) = match goal {
            None => return Control::hold(FilterReport::NoGoal, min_barrier),
            // The goal's own tolerance; the configured one when the goal gives none.
            Some(g) => {
                let tolerance = if g.tolerance_m > 0.0 {
                    g.tolerance_m
                } else {
                    ctl.goal_tolerance_m
                };
                (Point2::from(g.goal_odom_m), tolerance)
            }
        };
        // Stop well inside the tolerance.
        let distance = (p - goal_point).norm();
        if distance <= tolerance * 0.5 {
            return Control::hold(FilterReport::GoalReached, min_barrier);
        }
        let held_up = holds_up(obstacles, &p, robot.radius_m);
        if held_up {
            self.progress.held_up(t_s);
        }
        if self.progress.stalled(
            [goal_point.x, goal_point.y],
            distance,
            self.path.remaining_m(&goal_point),
            t_s,
            ctl.no_progress_s,
            ctl.progress_m,
        ) {
            // A goal the robot's footprint cannot stand on: the map holds it as occupied.
            let occupied = self.map.clearance(&goal_point, t_s) < robot.radius_m;
            let report = if occupied {
                FilterReport::GoalOccupied
            } else {
                FilterReport::NoProgress
            };
            return Control::hold(report, min_barrier);
        }
        let mut constraints: Vec<InputConstraint> = Vec::with_capacity(discs.len() * 2 + 2);
        // Exactly head-on (robot, obstacle and goal in a row) the barrier gradient has no
        // sideways part and every CBF filter stalls; steer the nominal to a point beside the
        // obstacle's left edge until the symmetry is broken (the obstacle passes on the right).
        let origin = match robot.dynamics {
            Dynamics::SingleIntegrator => p,
            Dynamics::Unicycle | Dynamics::Bicycle => LookAhead {
                distance_m: robot.lookahead_m,
            }
            .point(&p, theta),
        };
        // Detours go round whole obstacles (tracked circles, peers): a map cell is a piece of
        // a surface, and a point beside it can lie inside its neighbours' keep-out.
        let whole: Vec<(CircleBarrier, Vector2<f64>)> = discs
            .iter()
            .zip(obstacles)
            .filter(|(_, o)| !o.is_map_cell())
            .map(|(d, _)| *d)
            .collect();
        // The way through the map, when there is one; straight at the goal otherwise.
        let t_guide = Instant::now();
        // Near the goal, the goal itself (the carrot is a cell centre).
        let guide = if ctl.path_guidance && self.config.map.enabled && distance > ctl.carrot_m {
            crate::guidance::carrot(
                &mut self.path,
                &self.map,
                obstacles,
                &discs,
                robot,
                ctl,
                &p,
                &goal_point,
                t_s,
            )
        } else {
            goal_point
        };
        self.guidance_us = t_guide.elapsed().as_secs_f64() * 1e6;
        // A detour point inside what the map holds (a fragment of a wall) is no way round.
        let map = &self.map;
        let free = |q: &Point2<f64>| map.clearance(q, t_s) >= inflate;
        let give_way_s = ctl.give_way_s.unwrap_or(match robot.dynamics {
            Dynamics::Bicycle => 12.0,
            _ => 0.0,
        });
        let heading = Vector2::new(theta.cos(), theta.sin());
        let aside = self
            .give_way
            .stand_aside(&p, &heading, &discs, give_way_s, GIVE_WAY_ROOM_M);
        let aside = aside.map(|a| {
            // A steered robot moves sideways only by driving on: it aims as far ahead as aside.
            if robot.dynamics == Dynamics::SingleIntegrator {
                a
            } else {
                a + heading * (a - p).norm()
            }
        });
        let nominal_goal = match aside {
            Some(point) => point,
            None => self
                .head_on
                .detour(&origin, &guide, &whole, ctl.head_on_band_m, free)
                .unwrap_or(guide),
        };
        let car_way = self.onto_goal.way(
            robot,
            ctl.carrot_m,
            &p,
            theta,
            (&goal_point, &discs),
            &nominal_goal,
            aside.is_some(),
        );
        let nominal_goal = car_way.map_or(nominal_goal, |(target, _)| target);
        let u_nom = match robot.dynamics {
            Dynamics::SingleIntegrator => {
                let speed = Vector2::from(robot.speed_limits().planar_mps());
                let u_nom = match ctl.nominal {
                    Nominal::Clf => ClfNominal {
                        gains: Vector2::from(ctl.clf_gains),
                        max_speed_mps: speed,
                    }
                    .command(&p, &nominal_goal),
                    Nominal::ClfTalk => ClfNominal::talk_humanoid(speed).command(&p, &nominal_goal),
                    Nominal::Pid => self.position_pid.command(&p, &nominal_goal, dt_s),
                };
                let u_nom = keep_right_of_peers(&u_nom, &p, obstacles, &self.config.fleet);
                let frontal = FrontalPriority {
                    gain: ctl.frontal_gain,
                };
                for ((disc, v_o), o) in discs.iter().zip(obstacles) {
                    // A map cell is a piece of a surface the way goes round: shifted, it
                    // would push the robot round the wrong side of a corner, into the wall.
                    let b = if o.is_map_cell() {
                        *disc
                    } else {
                        disc.head_on_tie_break(&p, &u_nom, ctl.head_on_band_m)
                    };
                    constraints.push(b.single_integrator_moving_constraint(&p, v_o, ctl.alpha));
                    if ctl.frontal_priority {
                        constraints.push(frontal.constraints(&b, &p, theta, ctl.alpha)[0]);
                    }
                }
                // Something faster than the robot, coming at it: leave its path sideways.
                self.sweeps.single_integrator_constraints(
                    &discs,
                    obstacles,
                    &p,
                    &u_nom,
                    SWEEP_ESCAPE_SHARE * speed.min(),
                    ctl.alpha,
                    free,
                    &mut constraints,
                );
                u_nom
            }
            Dynamics::Unicycle | Dynamics::Bicycle => {
                let la = LookAhead {
                    distance_m: robot.lookahead_m,
                };
                let q = la.point(&p, theta);
                let heading = Vector2::new(theta.cos(), theta.sin());
                let u_nom = match (ctl.nominal, car_way) {
                    // A car onto a free goal, or turning round to a point behind it.
                    (Nominal::Clf | Nominal::ClfTalk, Some((target, kind))) => {
                        crate::car_approach::onto_goal(
                            &p,
                            theta,
                            &target,
                            kind,
                            robot.max_steer_deg.to_radians().tan() / robot.wheelbase_m,
                            robot.speed_limits().planar_mps()[0],
                            ctl.clf_gains[0],
                        )
                    }
                    (Nominal::Clf | Nominal::ClfTalk, None) => {
                        let gains = if ctl.nominal == Nominal::Clf {
                            Vector2::from(ctl.clf_gains)
                        } else {
                            Vector2::new(0.05, 0.4)
                        };
                        let clf = ClfNominal {
                            gains,
                            max_speed_mps: Vector2::from(robot.speed_limits().planar_mps()),
                        };
                        // Steer q to the point l beyond the goal on the way in, so that the
                        // body, l behind q, ends on the goal.
                        let to_goal = nominal_goal - p;
                        let aim = if to_goal.norm() > la.distance_m {
                            nominal_goal + to_goal.normalize() * la.distance_m
                        } else {
                            nominal_goal
                        };
                        la.inputs_for(theta, &clf.command(&q, &aim))
                    }
                    (Nominal::Pid, _) => self.heading_pid.command(&p, theta, &nominal_goal, dt_s),
                };
                // Backing out of a stall overrides the nominal (the barriers still filter it).
                let backing = self.back_out.as_mut().and_then(|(b, _)| {
                    let (lower, upper) = robot.speed_limits().input_bounds();
                    b.command(t_s, &p, -lower[1], upper[0])
                });
                let u_nom = backing.unwrap_or(u_nom);
                for (disc, v_o) in &discs {
                    match ctl.unicycle_barrier {
                        UnicycleBarrier::Lookahead => {
                            let b = disc.head_on_tie_break(&q, &heading, ctl.head_on_band_m);
                            constraints.extend(la.body_constraints(&b, &p, theta, v_o, ctl.alpha));
                        }
                        UnicycleBarrier::WidenedLookahead => {
                            let widened = CircleBarrier {
                                radius_m: disc.radius_m + la.distance_m,
                                ..*disc
                            };
                            let b = widened.head_on_tie_break(&q, &heading, ctl.head_on_band_m);
                            constraints.push(la.constraint(&b, &p, theta, v_o, ctl.alpha));
                        }
                        UnicycleBarrier::Plain => {
                            let mut c = disc.unicycle_constraint(&p, theta, ctl.alpha);
                            c.offset += safety::barrier::conservative_drift(&disc.grad(&p), v_o);
                            constraints.push(c);
                        }
                    }
                }
                u_nom
            }
        };
        let result = match &self.back_out {
            Some((b, backing_filter)) if b.backing() => backing_filter.filter(&u_nom, &constraints),
            _ => self.filter.filter(&u_nom, &constraints),
        };
        if let Some((b, _)) = self.back_out.as_mut() {
            let ahead = discs
                .iter()
                .min_by(|a, b| a.0.h(&p).total_cmp(&b.0.h(&p)))
                .map(|(d, _)| d.centre_odom);
            b.observe(
                t_s,
                (u_nom.y, result.u.y),
                &p,
                theta,
                ahead.as_ref(),
                &nominal_goal,
            );
        }
        let report = match result.outcome {
            FilterOutcome::Unconstrained => FilterReport::Unconstrained,
            FilterOutcome::Filtered { .. } => FilterReport::Filtered,
            FilterOutcome::InfeasibleMaxMargin { .. }
            | FilterOutcome::SolverFailedBraked { .. } => FilterReport::Infeasible,
        };
        let to_base = |u: &Vector2<f64>| match robot.dynamics {
            Dynamics::SingleIntegrator => {
                let v = safety::odom_velocity_to_base_within(
                    u,
                    theta,
                    robot.speed_limits().planar_mps(),
                );
                Twist2 {
                    vx_mps: v.x,
                    vy_mps: v.y,
                    omega_radps: 0.0,
                }
            }
            Dynamics::Unicycle | Dynamics::Bicycle => Twist2 {
                vx_mps: u.y,
                vy_mps: 0.0,
                omega_radps: u.x,
            },
        };
        // The infeasible policy's input moves nothing into what the footprint touches.
        // Something moving counts only once actually touched: moving away from what comes at
        // the robot can mean moving toward where it is now.
        let u = if result.fell_back() {
            let touching: Vec<Touching> = discs
                .iter()
                .map(|(d, v_o)| Touching {
                    centre: d.centre_odom,
                    contact_distance_m: d.radius_m
                        - ctl.safety_margin_m
                        - if v_o.norm() < 0.1 { 0.0 } else { CONTACT_M },
                })
                .collect();
            let holonomic = robot.dynamics == Dynamics::SingleIntegrator;
            without_closing(holonomic, &result.u, theta, &p, &touching)
        } else {
            result.u
        };
        let lost = lost_against_body(
            self.tracker.tracks(),
            &self.trusted_movers,
            self.tracker.config().min_updates,
            &p,
            robot.radius_m,
            t_s,
        );
        let u = match robot.dynamics {
            _ if lost => Vector2::zeros(),
            Dynamics::SingleIntegrator => u,
            _ => car_held_for_movers(&u, &discs, &p, theta, ctl.safety_margin_m),
        };
        Control {
            velocity: to_base(&u),
            nominal: to_base(&u_nom),
            report,
            infeasible: result.fell_back(),
            min_barrier,
        }
    }
}
/// The isometry of a planar pose (odometry from base).
pub fn pose_isometry(pose: &Pose2) -> nalgebra::Isometry2<f64> {
    nalgebra::Isometry2::new(Vector2::new(pose.x_m, pose.y_m), pose.yaw_rad)
}
