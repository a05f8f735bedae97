//! The run summary: stable JSON field names that other scripts read, and a human form.

use serde::{Deserialize, Serialize};

/// p50 / p99 in microseconds.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// Latency in milliseconds, wall clock, sensor data published -> its command received.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct LatencyMs {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// Rejected messages by reason.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct Rejections {
    /// Failed to decode (garbage, truncated, oversize, unknown version, NaN).
    pub decode: u64,
    /// For another robot.
    pub wrong_robot: u64,
    /// Stale, replayed or answering a frame never published.
    pub out_of_order: u64,
    /// Beyond the velocity limits.
    pub out_of_limits: u64,
    /// In a signed run, a command or goal whose tag did not check (forged, unsigned).
    #[serde(default)]
    pub unauthenticated: u64,
}

/// One robot's figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobotSummary {
    /// Robot id.
    pub id: String,
    /// Came within the goal tolerance.
    pub reached_goal: bool,
    /// First time within the goal tolerance, simulated seconds.
    pub time_to_goal_s: Option<f64>,
    /// Smallest footprint-to-obstacle distance over the run, metres (< 0: collision;
    /// 1e9 when the world has no obstacles).
    pub min_clearance_m: f64,
    /// Control ticks with the footprint overlapping an obstacle.
    pub collision_ticks: u64,
    /// Of those, ticks in which the robot's own motion closed on the obstacle (faster than
    /// 0.05 m/s): it drove into it. The others are an obstacle running into a robot at rest
    /// or moving away (passive safety held).
    pub collision_ticks_approaching: u64,
    /// Collision ticks that are the robot's fault: its own motion closed on the obstacle it
    /// touched in that tick or in the tick before (a robot that drove in and then stopped
    /// inside is still at fault; an obstacle running into a robot at rest or moving away
    /// is not).
    #[serde(default)]
    pub collisions_at_fault: u64,
    /// Ticks short of the goal whose commanded direction of travel turned by more than
    /// 120 degrees from 0.5 s before, leading no nearer the goal: swinging between ways
    /// (see [`crate::reversals`]).
    #[serde(default)]
    pub reversals: u64,
    /// Distinct valid commands the agent applied.
    pub commands_applied: u64,
    /// Transitions into FALLBACK.
    pub fallback_engagements: u64,
    /// Time the onboard guard drove, seconds: in FALLBACK after the first command, or from
    /// the start once a budget has passed without one.
    pub fallback_time_s: f64,
    /// Sensor data published -> its command received, wall clock.
    pub latency_ms: LatencyMs,
    /// Messages the agent rejected.
    pub rejected_messages: u64,
    /// The same by reason.
    pub rejected: Rejections,
    /// Distance to the goal at the end, metres, by odometry (the goal's frame).
    pub final_distance_to_goal_m: f64,
    /// Distance between odometry and the true position at the end, metres (0 without drift).
    pub odom_error_m: f64,
    /// Where the robot's odometry puts its goal in the world at the end, metres (world
    /// frame): the goal itself without drift. A drifted goal can lie in a wall.
    #[serde(default)]
    pub goal_in_world_m: [f64; 2],
    /// Lidar frames the agent published over Zenoh.
    pub lidar_frames_published: u64,
    /// Control ticks driven by a planner command computed from a published lidar frame.
    pub ticks_driven_by_planner: u64,
    /// Control ticks in the run.
    pub ticks: u64,
    /// Share of the ticks the robot's agent handled in which a planner command drove it (0-1).
    #[serde(default)]
    pub planner_share: f64,
    /// Ticks in NOMINAL whose applied command was older than the budget, by the simulator's
    /// own clock (now - the stamp of the frame it answers): 0 unless the agent is wrong.
    #[serde(default)]
    pub stale_nominal_ticks: u64,
    /// Lock-step waits that ended by timeout (simulated clock).
    pub lockstep_timeouts: u64,
    /// Ticks for which no actuation came back from the agent in time.
    pub missing_actuations: u64,
    /// Actuations for this robot that the simulator refused because their tag did not check
    /// against the robot's key (signed runs): forged on `hw/actuate`.
    #[serde(default)]
    pub refused_actuations: u64,
    /// Short of its goal and stopped: its planner found no progress (`stuck_reason`
    /// `no_progress`, or `goal_occupied` when the goal lies in what the map holds), or it
    /// moved less than 5 cm over the last 3 s (`not_moving`, e.g. in a trap).
    pub stuck: bool,
    /// Why it is stuck: `no_progress`, `goal_occupied` or `not_moving`; null when not stuck.
    #[serde(default)]
    pub stuck_reason: Option<String>,
    /// Largest time from the sensor stamp of the last fresh command to FALLBACK, robot
    /// clock, ms (at most the budget plus one control tick).
    pub max_engage_delay_ms: f64,
    /// Smallest clearance while the guard drove (1e9 if it never did), metres.
    pub min_clearance_in_fallback_m: f64,
    /// FALLBACK -> NOMINAL transitions.
    pub recoveries: u64,
    /// The mode at the end of the run.
    pub end_mode: protocol::DriveMode,
    /// Planner commands the guard changed in NOMINAL.
    pub guard_vetoes: u64,
    /// Messages the scripted link impairment dropped.
    pub impairment_dropped: u64,
    /// Age of the applied command (robot clock: now - echoed sensor stamp), ms.
    pub command_age_ms: LatencyMs,
    /// When the robot joined the run, simulated seconds (0 for robots there from the start).
    pub joined_s: f64,
    /// When it left, simulated seconds (None: it stayed to the end).
    pub left_s: Option<f64>,
    /// Distinct planner sessions whose commands the agent applied (2 or more: it was taken
    /// over, or its planner restarted; refused senders do not count).
    pub planner_sessions: u64,
    /// For a robot that left: whether the in-process planner stopped its control loop
    /// (within 3 s wall); None if it did not leave or the planner runs elsewhere.
    pub loop_stopped_on_leave: Option<bool>,
}

/// The whole run.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Simulated time covered, seconds.
    pub sim_time_s: f64,
    /// Every `[expect]` holds.
    pub passed: bool,
    /// One sentence per unmet expectation.
    pub failures: Vec<String>,
    /// Per robot.
    pub robots: Vec<RobotSummary>,
    /// Planner perception time per frame (worst robot).
    pub perception_us: Percentiles,
    /// Planner safety-filter time per frame (worst robot).
    pub qp_us: Percentiles,
    /// Frames whose QP was infeasible, all robots.
    pub qp_infeasible: u64,
    /// "simulated" or "realtime".
    pub clock: String,
    /// Wall-clock duration of the run, seconds.
    pub wall_time_s: f64,
    /// Whether the run's messages were signed and checked (`--keys DIR`); false: anyone who
    /// could reach the Zenoh keys could have driven the robots.
    #[serde(default)]
    pub signed: bool,
}

impl Summary {
    /// A few lines for people.
    pub fn human(&self) -> String {
        let mut s = format!(
            "scenario {}: {}  (sim {:.2} s, wall {:.2} s, {} clock)\n",
            self.scenario,
            if self.passed { "PASSED" } else { "FAILED" },
            self.sim_time_s,
            self.wall_time_s,
            self.clock
        );
        for r in &self.robots {
            let presence = match (r.joined_s > 0.0, r.left_s) {
                (false, None) => String::new(),
                (_, Some(left)) => format!(" (present {:.2}-{left:.2} s)", r.joined_s),
                (true, None) => format!(" (joined at {:.2} s)", r.joined_s),
            };
            let goal = match r.time_to_goal_s {
                Some(t) => format!("reached goal at {t:.2} s"),
                None => format!(
                    "did not reach goal ({:.2} m away)",
                    r.final_distance_to_goal_m
                ),
            };
            let clearance = if r.min_clearance_m >= 1e9 {
                "no obstacles".to_owned()
            } else {
                format!("min clearance {:.3} m", r.min_clearance_m)
            };
            s += &format!(
                "  robot {}{presence}: {goal}; {clearance}; collision ticks {} ({} closing in, {} at fault); commands applied {}; rejected {}; \
                 latency p50 {:.2} ms p99 {:.2} ms max {:.2} ms; fallback {} ({:.2} s); planner sessions {}\n",
                r.id,
                r.collision_ticks,
                r.collision_ticks_approaching,
                r.collisions_at_fault,
                r.commands_applied,
                r.rejected_messages,
                r.latency_ms.p50,
                r.latency_ms.p99,
                r.latency_ms.max,
                r.fallback_engagements,
                r.fallback_time_s,
                r.planner_sessions
            );
        }
        s += &format!(
            "  planner: perception p50 {:.1} us p99 {:.1} us; qp p50 {:.1} us p99 {:.1} us; qp infeasible {}\n",
            self.perception_us.p50, self.perception_us.p99, self.qp_us.p50, self.qp_us.p99, self.qp_infeasible
        );
        for f in &self.failures {
            s += &format!("  FAILURE: {f}\n");
        }
        s
    }
}
