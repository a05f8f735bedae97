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

#[path = "planner_control.rs"]
mod control;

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
    /// A unicycle turning where it stands toward its way (see `turn_in_place`).
    turning_in_place: bool,
    /// Time the last frame's way through the map took, microseconds (world model, not QP).
    guidance_us: f64,
    /// Tracks seen moving with free space round them, inside the map's window: they stay
    /// movers while they move, when they pass beside something else (a person walking by
    /// one standing still is still a person walking).
    trusted_movers: std::collections::HashSet<u64>,
    /// Where each track was first seen (odometry frame), and the tracks that have gone
    /// [`MOVED_M`] from there: a person standing still may step off again, so its outline
    /// is kept whole (see `within_passing_rays`); a post's centre only slides with the view.
    first_seen: std::collections::HashMap<u64, Point2<f64>>,
    ever_moved: std::collections::HashSet<u64>,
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
            turning_in_place: false,
            guidance_us: 0.0,
            trusted_movers: std::collections::HashSet::new(),
            first_seen: std::collections::HashMap::new(),
            ever_moved: std::collections::HashSet::new(),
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
        self.pipeline.learn_sensor(&frame.points_lidar_m);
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
        // What each track's cluster in this frame says of its extent: its returns' enclosing
        // circle and its top (base frame).
        let seen_now: Vec<Option<(Circle, f64)>> = {
            let mut v = vec![None; self.tracker.tracks().len()];
            for (c, &ti) in perception.clusters.iter().zip(&track_idx) {
                if let Some(slot) = v.get_mut(ti) {
                    *slot = Some((c.mec, c.top_m));
                }
            }
            v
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
            // Only peers whose body can reach into the map's window (which holds the robot,
            // so lies within its extent of it) can have cells there.
            let extent = self.config.map.extent_m;
            let bodies: Vec<(Point2<f64>, f64)> = peers
                .iter()
                .map(|o| {
                    let reach = o.circle.r + self.config.fleet.peer_mask_m;
                    (Point2::new(o.circle.cx, o.circle.cy), reach)
                })
                .filter(|(c, reach)| {
                    (c.x - robot.x).abs() - reach <= extent
                        && (c.y - robot.y).abs() - reach <= extent
                })
                .collect();
            self.map.forget_peers(&bodies);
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
        self.ever_moved.retain(|id| live.contains(id));
        self.first_seen.retain(|id, _| live.contains(id));
        for track in self.tracker.tracks() {
            let at = Point2::new(track.circle.cx, track.circle.cy);
            let first = *self.first_seen.entry(track.id).or_insert(at);
            if (at - first).norm() > MOVED_M {
                self.ever_moved.insert(track.id);
            }
        }
        let ever_moved = &self.ever_moved;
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
            .zip(&seen_now)
            .map(|((track, hull), seen)| {
                let v = track.velocity(min_updates);
                let still = v.norm() < VELOCITY_DEADBAND_MPS;
                let circle = match seen {
                    Some((mec, top_m))
                        if still
                            && !track.remembered
                            && mec.r <= SMALL_OBJECT_R_M
                            && !ever_moved.contains(&track.id) =>
                    {
                        within_passing_rays(
                            &track.circle,
                            mec,
                            *top_m,
                            odom_from_base,
                            |c, r, top| {
                                crate::perception::passing_rays_allow(
                                    &self.points_base,
                                    mount,
                                    c,
                                    r,
                                    top,
                                )
                            },
                        )
                    }
                    _ => track.circle,
                };
                PerceivedObstacle {
                    circle,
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
}

/// The isometry of a planar pose (odometry from base).
pub fn pose_isometry(pose: &Pose2) -> nalgebra::Isometry2<f64> {
    nalgebra::Isometry2::new(Vector2::new(pose.x_m, pose.y_m), pose.yaw_rad)
}

/// A still object's circle (odometry frame) no wider than this frame's rays past it allow:
/// shrunk about its centre to the nearest ray that went past below its top (`allow`: centre
/// and radius in the base frame, and the top), never inside what its own returns span (`mec`,
/// base frame) and the range noise. The silhouette widening by an azimuth step and the
/// envelope of recent views made a 0.06 m pole a 0.21 m circle, closing gaps the lidar saw open.
fn within_passing_rays(
    circle: &Circle,
    mec: &Circle,
    top_m: f64,
    odom_from_base: &Pose2,
    allow: impl Fn([f64; 2], f64, f64) -> f64,
) -> Circle {
    let centre = crate::perception::point_to_base([circle.cx, circle.cy], odom_from_base);
    let own = (centre[0] - mec.cx).hypot(centre[1] - mec.cy) + mec.r + OWN_RETURNS_NOISE_M;
    let r = allow(centre, circle.r, top_m).max(own).min(circle.r);
    Circle { r, ..*circle }
}

/// Objects whose returns span at most this radius are small (poles, posts and clumps of
/// them, a chair's legs): their outline is bounded by the rays past them, metres.
const SMALL_OBJECT_R_M: f64 = 0.15;

/// A track whose centre has gone this far from where it was first seen has moved, metres:
/// more than a small thing's centre slides as the view of it changes.
const MOVED_M: f64 = 0.3;

/// What a still object's outline keeps beyond its own returns, metres: the lidar's range noise.
const OWN_RETURNS_NOISE_M: f64 = 0.02;
