//! One simulated robot: its true and odometry poses, the exact integration of its commands,
//! and what the run measures of it (clearance, collisions, goal, stuck).

use super::*;
use nalgebra::{Isometry2, Point2, UnitComplex};

/// Distance from a disc footprint to the nearest obstacle or other robot (negative: overlap).
pub(super) fn clearance_among(
    world: &World,
    others: &[([f64; 2], f64)],
    p: [f64; 2],
    radius_m: f64,
) -> f64 {
    others
        .iter()
        .map(|(q, r)| (p[0] - q[0]).hypot(p[1] - q[1]) - r - radius_m)
        .fold(world.clearance(p, radius_m), f64::min)
}

/// A robot in contact that closes on the obstacle faster than this is at fault (passive
/// safety allows contact only by an obstacle coming at a robot at rest or moving away).
pub(super) const APPROACH_MPS: f64 = 0.05;

/// Ticks over which a robot that moved less than 5 cm counts as stuck (3 s at 50 Hz).
pub(super) const STUCK_WINDOW_TICKS: usize = 150;

/// One simulated robot.
pub(super) struct SimRobot {
    pub(super) spec: RobotSpec,
    pub(super) lidar: LidarModel,
    pub(super) rng: ChaCha8Rng,
    pub(super) position: [f64; 2],
    pub(super) yaw_rad: f64,
    /// What odometry reports, `[x, y, yaw]` in the odometry frame (the truth without drift).
    pub(super) odom: [f64; 3],
    pub(super) velocity_base: Twist2,
    pub(super) last_actuation_ns: u64,
    pub(super) lidar_seq: u64,
    pub(super) min_clearance_m: f64,
    /// Clearance at this tick (set by `observe`; positions hold until `integrate`).
    pub(super) clearance_m: f64,
    pub(super) collision_ticks: u64,
    pub(super) collision_ticks_approaching: u64,
    pub(super) collisions_at_fault: u64,
    /// Ticks whose direction of travel swung back (see [`crate::reversals`]).
    pub(super) reversals: crate::reversals::ReversalCounter,
    /// The robot's motion in the last tick closed on the nearest obstacle.
    pub(super) closed_in_last_tick: bool,
    pub(super) time_to_goal_s: Option<f64>,
    pub(super) missing_actuations: u64,
    /// Actuations for this robot the simulator refused: not tagged with the robot's key.
    pub(super) refused_actuations: u64,
    pub(super) recent_positions: VecDeque<[f64; 2]>,
    pub(super) mode: DriveMode,
    pub(super) ever_nominal: bool,
    /// The latency budget, seconds: a robot never handed to its planner counts as in
    /// FALLBACK once it has waited this long (the agent's rule, `guard_in_charge`).
    pub(super) budget_s: f64,
    pub(super) min_clearance_fallback_m: f64,
    /// (seq, stamp) of recent lidar frames, to age the commands that answer them.
    pub(super) lidar_stamps: VecDeque<(u64, u64)>,
    pub(super) command_age_ms: Option<f64>,
    /// Ticks in NOMINAL whose command was older than the budget by this clock (or answered a
    /// frame too old to be remembered).
    pub(super) stale_nominal_ticks: u64,
    /// The robot's hardware link while it is in the run (None before it joins, after it
    /// leaves).
    pub(super) link: Option<SimLink>,
    pub(super) joined_s: Option<f64>,
    pub(super) left_s: Option<f64>,
    /// Agent and planner figures queried as the robot left.
    pub(super) stats_at_leave: Option<RobotStats>,
    pub(super) loop_stopped_on_leave: Option<bool>,
    pub(super) join_started: bool,
}

/// What the simulator publishes to one robot.
pub(super) struct SimLink {
    pub(super) state_pub: zenoh::pubsub::Publisher<'static>,
    pub(super) goal_pub: zenoh::pubsub::Publisher<'static>,
    /// The operator's seal on the goals.
    pub(super) goal_seal: auth::Seal,
    /// The robot's seal on the hardware link: the state the simulator sends and the
    /// actuations it believes (hw/** go around the agent and its guard).
    pub(super) hw_seal: auth::Seal,
}

impl SimLink {
    /// Publishes the robot's hardware state, tagged with the robot's key when signed.
    pub(super) fn send_state(&self, state: &protocol::HwState) -> Result<(), RunError> {
        self.hw_seal
            .put(&self.state_pub, protocol::encode(state))
            .map_err(|e| RunError::Zenoh(e.to_string()))
    }

    /// Publishes `goal`, tagged as the operator's when the run is signed.
    pub(super) fn send_goal(&self, goal: &Goal) -> Result<(), RunError> {
        self.goal_seal
            .put(&self.goal_pub, protocol::encode(goal))
            .map_err(|e| RunError::Zenoh(e.to_string()))
    }
}

impl SimRobot {
    /// A robot at its start, at rest, its lidar random stream seeded with `seed`; `link` is
    /// its hardware link when it is there from the start.
    pub(super) fn new(spec: &RobotSpec, seed: u64, link: Option<SimLink>) -> Self {
        let mut lidar = super::configs::lidar_model(spec.lidar);
        if let Some(noise) = spec.lidar_range_noise_m {
            lidar.range_noise_m = noise;
        }
        Self {
            spec: spec.clone(),
            lidar,
            rng: ChaCha8Rng::seed_from_u64(seed),
            position: spec.start,
            yaw_rad: spec.start_yaw_deg.to_radians(),
            odom: [
                spec.start[0],
                spec.start[1],
                spec.start_yaw_deg.to_radians(),
            ],
            velocity_base: Twist2::default(),
            last_actuation_ns: 0,
            lidar_seq: 0,
            min_clearance_m: f64::INFINITY,
            clearance_m: f64::INFINITY,
            collision_ticks: 0,
            collision_ticks_approaching: 0,
            collisions_at_fault: 0,
            reversals: Default::default(),
            closed_in_last_tick: false,
            time_to_goal_s: None,
            missing_actuations: 0,
            refused_actuations: 0,
            recent_positions: VecDeque::with_capacity(STUCK_WINDOW_TICKS),
            mode: DriveMode::Fallback,
            ever_nominal: false,
            budget_s: 0.25,
            min_clearance_fallback_m: f64::INFINITY,
            lidar_stamps: VecDeque::new(),
            command_age_ms: None,
            stale_nominal_ticks: 0,
            joined_s: link.is_some().then_some(0.0),
            link,
            left_s: None,
            stats_at_leave: None,
            loop_stopped_on_leave: None,
            join_started: spec.join_s == 0.0,
        }
    }

    /// What the robot's hardware tells its agent at tick `tick` (robot time `now_ns`):
    /// odometry, and a lidar scan of `world` when one is due.
    pub(super) fn hw_state(
        &mut self,
        world: &World,
        tick: u64,
        now_ns: u64,
        lidar_due: bool,
        lockstep: bool,
        final_tick: bool,
    ) -> HwState {
        let t_s = now_ns as f64 * 1e-9;
        let odometry = Odometry {
            robot_id: self.spec.id.to_string(),
            seq: tick,
            stamp_robot_ns: now_ns,
            boot_id: 0,
            odom_from_base: Pose2 {
                x_m: self.odom[0],
                y_m: self.odom[1],
                yaw_rad: self.odom[2],
            },
            velocity_base: self.odom_velocity(),
        };
        let lidar = lidar_due.then(|| {
            self.lidar_seq += 1;
            if self.lidar_stamps.len() == 64 {
                self.lidar_stamps.pop_front();
            }
            self.lidar_stamps.push_back((self.lidar_seq, now_ns));
            protocol::LidarFrame {
                robot_id: self.spec.id.to_string(),
                seq: self.lidar_seq,
                stamp_robot_ns: now_ns,
                boot_id: 0,
                base_from_lidar: self.lidar.base_from_lidar,
                points_lidar_m: self.lidar.scan(
                    world,
                    [self.position[0], self.position[1], self.yaw_rad],
                    t_s,
                    &mut self.rng,
                ),
            }
        });
        HwState {
            robot_id: self.spec.id.to_string(),
            tick,
            stamp_robot_ns: now_ns,
            odometry,
            lidar,
            lockstep,
            final_tick,
        }
    }

    /// Distance to the goal as the robot knows it: the goal is in the odometry frame, so an
    /// odometry that drifts ends the robot off the true goal (see `odom_error_m`).
    pub(super) fn distance_to_goal(&self) -> f64 {
        (self.odom[0] - self.spec.goal[0]).hypot(self.odom[1] - self.spec.goal[1])
    }

    /// The goal (odometry frame) where the odometry's error at this moment puts it in the
    /// world: world-from-odometry is the true pose after the inverse of the odometry pose.
    pub(super) fn goal_in_world(&self) -> [f64; 2] {
        let pose = |x: f64, y: f64, yaw: f64| Isometry2::new(Vector2::new(x, y), yaw);
        let world = pose(self.position[0], self.position[1], self.yaw_rad);
        let odom = pose(self.odom[0], self.odom[1], self.odom[2]);
        let g = world * odom.inverse() * Point2::new(self.spec.goal[0], self.spec.goal[1]);
        [g.x, g.y]
    }

    /// How far odometry is from the truth, metres.
    pub(super) fn odom_error_m(&self) -> f64 {
        (self.odom[0] - self.position[0]).hypot(self.odom[1] - self.position[1])
    }

    pub(super) fn observe(&mut self, world: &World, others: &[([f64; 2], f64)], t_s: f64) {
        let c = clearance_among(world, others, self.position, self.spec.radius_m);
        self.clearance_m = c;
        self.min_clearance_m = self.min_clearance_m.min(c);
        // The mode of the tick that led here.
        let waited_s = t_s - self.joined_s.unwrap_or(0.0);
        if self.mode == DriveMode::Fallback && (self.ever_nominal || waited_s > self.budget_s) {
            self.min_clearance_fallback_m = self.min_clearance_fallback_m.min(c);
        }
        // The robot's own motion over the next 20 ms, the world held still: does it close on
        // (or, in a collision, dig deeper into) the nearest obstacle?
        let v = self.velocity_base;
        let v_world = UnitComplex::new(self.yaw_rad) * Vector2::new(v.vx_mps, v.vy_mps);
        let step = 0.02;
        let ahead = [
            self.position[0] + v_world.x * step,
            self.position[1] + v_world.y * step,
        ];
        let closing = c.is_finite()
            && clearance_among(world, others, ahead, self.spec.radius_m) - c < -APPROACH_MPS * step;
        if c < 0.0 {
            self.collision_ticks += 1;
            self.collision_ticks_approaching += u64::from(closing);
            self.collisions_at_fault += u64::from(closing || self.closed_in_last_tick);
        }
        self.closed_in_last_tick = closing;
        // The direction of travel toward the goal, both in the odometry frame (the goal's).
        let v_odom = UnitComplex::new(self.odom[2]) * Vector2::new(v.vx_mps, v.vy_mps);
        let to_goal = Vector2::new(
            self.spec.goal[0] - self.odom[0],
            self.spec.goal[1] - self.odom[1],
        );
        if self.time_to_goal_s.is_none() {
            self.reversals.observe(t_s, v_odom, to_goal);
        }
        if self.time_to_goal_s.is_none() && self.distance_to_goal() <= self.spec.goal_tolerance_m {
            self.time_to_goal_s = Some(t_s - self.joined_s.unwrap_or(0.0));
        }
    }

    /// The hardware clamps what it is told to its limits; non-finite means stop.
    pub(super) fn set_velocity(&mut self, v: Twist2, now_ns: u64) {
        let ok = v.vx_mps.is_finite() && v.vy_mps.is_finite() && v.omega_radps.is_finite();
        let [lx, ly] = self.spec.max_speed_mps;
        let w = self.spec.max_omega_radps;
        self.velocity_base = match (ok, self.spec.dynamics) {
            (false, _) => Twist2::default(),
            (true, Dynamics::SingleIntegrator) => Twist2 {
                vx_mps: v.vx_mps.clamp(-lx, lx),
                vy_mps: v.vy_mps.clamp(-ly, ly),
                omega_radps: 0.0,
            },
            (true, Dynamics::Unicycle) => Twist2 {
                vx_mps: v.vx_mps.clamp(-lx, lx),
                vy_mps: 0.0,
                omega_radps: v.omega_radps.clamp(-w, w),
            },
            // A car backs up only if its description gives it reverse.
            (true, Dynamics::Bicycle) => Twist2 {
                vx_mps: v
                    .vx_mps
                    .clamp(-self.spec.reverse_mps.unwrap_or(0.0).min(lx), lx),
                vy_mps: 0.0,
                omega_radps: v.omega_radps.clamp(-w, w),
            },
        };
        self.last_actuation_ns = now_ns;
    }

    pub(super) fn integrate(&mut self, dt_s: f64) {
        let v = self.velocity_base;
        match self.spec.dynamics {
            Dynamics::SingleIntegrator => {
                let (s, c) = self.yaw_rad.sin_cos();
                self.position[0] += (c * v.vx_mps - s * v.vy_mps) * dt_s;
                self.position[1] += (s * v.vx_mps + c * v.vy_mps) * dt_s;
            }
            Dynamics::Unicycle | Dynamics::Bicycle => {
                let x =
                    DVector::from_column_slice(&[self.yaw_rad, self.position[0], self.position[1]]);
                let u = Vector2::new(v.omega_radps, v.vx_mps);
                let next = if self.spec.dynamics == Dynamics::Bicycle {
                    KinematicBicycle {
                        wheelbase_m: self.spec.wheelbase_m,
                        max_steer_rad: self.spec.max_steer_deg.to_radians(),
                    }
                    .step(&x, &u, dt_s)
                } else {
                    Unicycle.step(&x, &u, dt_s)
                };
                self.yaw_rad = next[0];
                self.position = [next[1], next[2]];
            }
        }
        self.integrate_odometry(dt_s);
        if self.recent_positions.len() == STUCK_WINDOW_TICKS {
            self.recent_positions.pop_front();
        }
        self.recent_positions.push_back(self.position);
    }

    /// Odometry: the truth when there is no drift, else the applied velocity scaled by the
    /// scale error and turned by the heading bias, integrated.
    pub(super) fn integrate_odometry(&mut self, dt_s: f64) {
        let (scale, bias) = (
            self.spec.odom_scale_error,
            self.spec.odom_yaw_drift_degps.to_radians(),
        );
        if scale == 0.0 && bias == 0.0 {
            self.odom = [self.position[0], self.position[1], self.yaw_rad];
            return;
        }
        let v = self.velocity_base;
        let k = 1.0 + scale;
        let [x, y, yaw] = self.odom;
        let v_odom = UnitComplex::new(yaw) * Vector2::new(v.vx_mps, v.vy_mps);
        self.odom = [
            x + k * v_odom.x * dt_s,
            y + k * v_odom.y * dt_s,
            yaw + (k * v.omega_radps + bias) * dt_s,
        ];
    }

    /// The reported odometry velocity (the applied one, scaled like the odometry).
    pub(super) fn odom_velocity(&self) -> Twist2 {
        let k = 1.0 + self.spec.odom_scale_error;
        Twist2 {
            vx_mps: k * self.velocity_base.vx_mps,
            vy_mps: k * self.velocity_base.vy_mps,
            omega_radps: k * self.velocity_base.omega_radps,
        }
    }

    /// Short of the goal and (nearly) motionless over the last window.
    pub(super) fn stuck(&self) -> bool {
        let (Some(a), Some(b)) = (self.recent_positions.front(), self.recent_positions.back())
        else {
            return false;
        };
        self.time_to_goal_s.is_none()
            && self.recent_positions.len() == STUCK_WINDOW_TICKS
            && (a[0] - b[0]).hypot(a[1] - b[1]) < 0.05
    }

    pub(super) fn goal_message(&self, seq: u64) -> Goal {
        Goal {
            robot_id: self.spec.id.to_string(),
            seq,
            goal_odom_m: self.spec.goal,
            tolerance_m: self.spec.goal_tolerance_m,
        }
    }

    /// The robot's summary at the end of the run: what the simulator measured, with the
    /// agent's own counters from `status` (None: the agent did not answer), over `ticks`
    /// control ticks of `dt_s`, commanded by `planner_sessions` planner sessions, the newest
    /// command reporting `planner_report`.
    pub(super) fn summary(
        &self,
        status: Option<&RobotStatus>,
        ticks: u64,
        dt_s: f64,
        planner_sessions: u64,
        planner_report: Option<protocol::FilterReport>,
    ) -> RobotSummary {
        // The planner's own verdict first (it knows why); else the simulator's measure.
        let stuck_reason = match planner_report {
            _ if self.time_to_goal_s.is_some() => None,
            Some(protocol::FilterReport::NoProgress) => Some("no_progress"),
            Some(protocol::FilterReport::GoalOccupied) => Some("goal_occupied"),
            _ if self.stuck() => Some("not_moving"),
            _ => None,
        };
        let c = status.map(|s| s.counters).unwrap_or_default();
        let l = status.map(|s| s.latency_ms).unwrap_or_default();
        RobotSummary {
            id: self.spec.id.to_string(),
            reached_goal: self.time_to_goal_s.is_some(),
            time_to_goal_s: self.time_to_goal_s,
            min_clearance_m: if self.min_clearance_m.is_finite() {
                self.min_clearance_m
            } else {
                1e9
            },
            collision_ticks: self.collision_ticks,
            collision_ticks_approaching: self.collision_ticks_approaching,
            collisions_at_fault: self.collisions_at_fault,
            reversals: self.reversals.reversals,
            commands_applied: c.commands_applied,
            fallback_engagements: c.fallback_engagements,
            fallback_time_s: c.fallback_ticks as f64 * dt_s,
            latency_ms: LatencyMs {
                p50: l.p50,
                p99: l.p99,
                max: l.max,
            },
            rejected_messages: c.rejected_total(),
            rejected: Rejections {
                decode: c.rejected_decode,
                wrong_robot: c.rejected_wrong_robot,
                out_of_order: c.rejected_out_of_order,
                out_of_limits: c.rejected_out_of_limits,
                unauthenticated: c.rejected_unauthenticated,
            },
            final_distance_to_goal_m: self.distance_to_goal(),
            odom_error_m: self.odom_error_m(),
            goal_in_world_m: self.goal_in_world(),
            lidar_frames_published: c.lidar_published,
            ticks_driven_by_planner: c.ticks_driven_by_planner,
            ticks,
            planner_share: c.ticks_driven_by_planner as f64 / c.odom_published.max(1) as f64,
            stale_nominal_ticks: self.stale_nominal_ticks,
            lockstep_timeouts: c.lockstep_timeouts,
            missing_actuations: self.missing_actuations,
            refused_actuations: self.refused_actuations,
            stuck: stuck_reason.is_some(),
            stuck_reason: stuck_reason.map(str::to_owned),
            max_engage_delay_ms: c.max_engage_delay_ns as f64 / 1e6,
            min_clearance_in_fallback_m: if self.min_clearance_fallback_m.is_finite() {
                self.min_clearance_fallback_m
            } else {
                1e9
            },
            recoveries: c.recoveries,
            end_mode: self.mode,
            guard_vetoes: c.guard_vetoes,
            impairment_dropped: c.impairment_dropped,
            command_age_ms: status.map_or(LatencyMs::default(), |s| LatencyMs {
                p50: s.command_age_ms.p50,
                p99: s.command_age_ms.p99,
                max: s.command_age_ms.max,
            }),
            joined_s: self.joined_s.unwrap_or(self.spec.join_s),
            left_s: self.left_s,
            planner_sessions,
            loop_stopped_on_leave: self.loop_stopped_on_leave,
        }
    }
}
