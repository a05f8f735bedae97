//! The messages on the wire. Units are SI, angles radians; every pose names its frames
//! (`odom_from_base` maps base-frame coordinates into the odometry frame).

use serde::{Deserialize, Serialize};

/// A planar pose: position in metres and heading in radians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// x of the child frame's origin in the parent frame, metres.
    pub x_m: f64,
    /// y of the child frame's origin in the parent frame, metres.
    pub y_m: f64,
    /// Rotation of the child frame about z, radians.
    pub yaw_rad: f64,
}

/// A 3-D pose: translation in metres, then roll, pitch, yaw (applied as Rz Ry Rx) in radians.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose3 {
    /// Translation of the child frame's origin in the parent frame, metres.
    pub translation_m: [f64; 3],
    /// Roll, pitch, yaw of the child frame, radians.
    pub rpy_rad: [f64; 3],
}

/// A planar velocity in the robot's base frame (x forward, y left).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist2 {
    /// Forward velocity, m/s.
    pub vx_mps: f64,
    /// Leftward velocity, m/s (zero for non-holonomic robots).
    pub vy_mps: f64,
    /// Yaw rate, rad/s.
    pub omega_radps: f64,
}

/// One lidar sweep: 3-D points in the lidar frame and where the lidar sits on the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LidarFrame {
    /// Robot that produced the frame.
    pub robot_id: String,
    /// Sequence number, increasing by one per frame.
    pub seq: u64,
    /// Robot monotonic clock at acquisition, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Boot id of the agent that published the frame: drawn at random when the agent
    /// starts and again when the robot's clock restarts, so that a frame, and a command
    /// answering it, of one boot never passes for another's (0: from the hardware, before the
    /// agent stamped it).
    pub boot_id: u64,
    /// Mount pose of the lidar on the robot.
    pub base_from_lidar: Pose3,
    /// Returns in the lidar frame, metres.
    pub points_lidar_m: Vec<[f32; 3]>,
}

/// Odometry: the base pose in the odometry frame and the body velocity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Robot that produced the sample.
    pub robot_id: String,
    /// Sequence number.
    pub seq: u64,
    /// Robot monotonic clock, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Boot id of the agent that published the sample (see [`LidarFrame::boot_id`]).
    pub boot_id: u64,
    /// Base pose in the odometry frame.
    pub odom_from_base: Pose2,
    /// Measured velocity in the base frame.
    pub velocity_base: Twist2,
}

/// What the planner's safety filter did for a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FilterReport {
    /// The nominal command satisfied every barrier; passed through.
    Unconstrained,
    /// The QP changed the nominal command.
    Filtered,
    /// The QP had no solution; the planner sent the filter's documented fallback input.
    Infeasible,
    /// No goal is known yet; the planner holds the robot still.
    NoGoal,
    /// The goal is reached; the planner holds the robot still.
    GoalReached,
    /// No progress toward the goal for the configured time (a dead end, a trap): the
    /// planner holds the robot still until a new goal comes.
    NoProgress,
    /// As `NoProgress`, and the goal lies inside what the map holds as occupied.
    GoalOccupied,
}

/// Planner-side figures carried by each command, for diagnosis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandDiagnostics {
    /// Perception time for the frame, microseconds.
    pub perception_us: f32,
    /// Safety-filter time, microseconds.
    pub qp_us: f32,
    /// Number of obstacles given to the filter.
    pub obstacles: u32,
    /// What the filter did.
    pub filter: FilterReport,
    /// Smallest barrier value h over the obstacles at the frame's pose (m^2; +inf if none).
    pub min_barrier: f64,
    /// The nominal controller's command before the safety filter, base frame.
    pub nominal_base: Twist2,
    /// Sequence number of the goal the command drives to (0: no goal yet).
    pub goal_seq: u64,
}

/// A velocity command answering one sensor frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VelocityCommand {
    /// Robot the command is for.
    pub robot_id: String,
    /// Random 128-bit id of the planner session that sent it (drawn from the operating
    /// system's generator); sequence numbers are per session. With keys it is signed with
    /// the rest of the command, so it cannot be borrowed without the planner's key.
    pub planner_session: u128,
    /// Sequence number within the planner session.
    pub seq: u64,
    /// Robot-clock stamp of the sensor frame this command was computed from, echoed.
    pub answers_stamp_robot_ns: u64,
    /// Sequence number of the lidar frame this command was computed from, echoed.
    pub answers_lidar_seq: u64,
    /// Boot id of that frame, echoed: the agent applies only commands answering its own
    /// boot's frames (a command captured before a restart never drives after it).
    pub answers_boot_id: u64,
    /// Commanded velocity in the base frame.
    pub velocity_base: Twist2,
    /// Planner figures.
    pub diagnostics: CommandDiagnostics,
}
/// Who drives the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveMode {
    /// Offboard commands, validated.
    Nominal,
    /// No command younger than the latency budget: the onboard guard drives.
    Fallback,
}

/// Latency summary, milliseconds on the monotonic wall clock.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummaryMs {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Number of samples.
    pub count: u64,
}

/// Counters of the onboard agent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentCounters {
    /// Lidar frames published.
    pub lidar_published: u64,
    /// Odometry samples published.
    pub odom_published: u64,
    /// Distinct valid commands put into effect.
    pub commands_applied: u64,
    /// Control ticks that applied a command computed from a published lidar frame.
    pub ticks_driven_by_planner: u64,
    /// Control ticks with no fresh command (the robot held still).
    pub ticks_without_command: u64,
    /// Rejected: bytes that failed to decode (truncated, oversize, bad version, NaN...).
    pub rejected_decode: u64,
    /// Rejected: addressed to another robot.
    pub rejected_wrong_robot: u64,
    /// Rejected: older than a command already accepted, or answering a frame never sent.
    pub rejected_out_of_order: u64,
    /// Rejected: velocity outside the robot's limits.
    pub rejected_out_of_limits: u64,
    /// Lock-step waits for a command that ended by the wall-clock timeout.
    pub lockstep_timeouts: u64,
    /// Transitions into FALLBACK.
    pub fallback_engagements: u64,
    /// Control ticks spent in FALLBACK after the first command arrived.
    pub fallback_ticks: u64,
    /// Transitions back to NOMINAL after a FALLBACK.
    pub recoveries: u64,
    /// Largest time from the sensor stamp of the last fresh command to the FALLBACK
    /// engagement it caused, robot clock, ns (at most the budget plus one control tick).
    pub max_engage_delay_ns: u64,
    /// Commands the guard changed in NOMINAL mode (vetting against the newest local scan).
    pub guard_vetoes: u64,
    /// Messages the scripted link impairment dropped (both directions).
    pub impairment_dropped: u64,
    /// Rejected: commands and goals whose tag did not check against the key the agent was
    /// given (unsigned, forged, altered, or signed for another key), in a signed deployment.
    pub rejected_unauthenticated: u64,
    /// Distinct planner sessions at least one of whose commands was applied.
    pub planner_sessions_applied: u64,
}

impl AgentCounters {
    /// All rejected messages.
    pub fn rejected_total(&self) -> u64 {
        self.rejected_decode
            + self.rejected_wrong_robot
            + self.rejected_out_of_order
            + self.rejected_out_of_limits
            + self.rejected_unauthenticated
    }
}

/// The agent's status, published periodically and answered on its stats queryable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// Robot.
    pub robot_id: String,
    /// Sequence number.
    pub seq: u64,
    /// Robot clock, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Last control tick handled.
    pub last_tick: u64,
    /// Current mode.
    pub mode: DriveMode,
    /// Counters.
    pub counters: AgentCounters,
    /// Sensor published -> its command received, wall clock.
    pub latency_ms: LatencySummaryMs,
    /// Age of the applied command (now - its echoed sensor stamp), robot clock, ms.
    pub command_age_ms: LatencySummaryMs,
    /// The most recent mode transition.
    pub last_transition: Option<ModeTransition>,
}

/// A change of drive mode and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeTransition {
    /// Robot clock at the switch, ns.
    pub stamp_robot_ns: u64,
    /// The new mode.
    pub to: DriveMode,
    /// Why, in words.
    pub reason: String,
}

/// A goal for the planner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Goal {
    /// Robot.
    pub robot_id: String,
    /// Sequence number; a newer goal replaces an older one.
    pub seq: u64,
    /// Goal position in the odometry frame, metres.
    pub goal_odom_m: [f64; 2],
    /// Distance at which the goal counts as reached, metres.
    pub tolerance_m: f64,
}

/// Percentile summary in microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummaryUs {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Number of samples.
    pub count: u64,
}

/// The planner's figures for one robot, answered on its stats queryable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannerStats {
    /// Robot.
    pub robot_id: String,
    /// Lidar frames processed.
    pub frames: u64,
    /// Commands published.
    pub commands: u64,
    /// Frames, odometry and goals that failed to decode or validate (including those below).
    pub rejected_frames: u64,
    /// Of those, in a signed deployment, the ones whose tag did not check.
    pub rejected_unauthenticated: u64,
    /// Perception time per frame.
    pub perception_us: TimingSummaryUs,
    /// Safety-filter time per frame.
    pub qp_us: TimingSummaryUs,
    /// Frames whose QP was infeasible.
    pub qp_infeasible: u64,
}

/// The simulated robot's hardware state for one control tick, simulator -> agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HwState {
    /// Robot.
    pub robot_id: String,
    /// Control tick index, increasing by one.
    pub tick: u64,
    /// Robot clock, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Odometry at this tick.
    pub odometry: Odometry,
    /// A new lidar frame, when one was acquired at this tick.
    pub lidar: Option<LidarFrame>,
    /// Simulated clock: the agent waits (wall-clock bounded) for the planner's answer to
    /// this tick's lidar frame before answering, which makes runs deterministic.
    pub lockstep: bool,
    /// The last tick of the run.
    pub final_tick: bool,
}

/// What the agent puts into effect for one tick, agent -> simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HwActuation {
    /// Robot.
    pub robot_id: String,
    /// The tick this answers.
    pub tick: u64,
    /// Velocity to apply until the next tick, base frame.
    pub velocity_base: Twist2,
    /// Drive mode during this tick.
    pub mode: DriveMode,
    /// Lidar sequence number the applied command answers, if a command is applied.
    pub answers_lidar_seq: Option<u64>,
}

/// One tracked obstacle, odometry frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackedObstacle {
    /// Track id, stable while the track lives.
    pub track_id: u64,
    /// Centre of the wrapping circle, metres.
    pub centre_odom_m: [f64; 2],
    /// Radius of the wrapping circle (its margin included, robot radius not), metres.
    pub radius_m: f64,
    /// Tracked velocity, m/s (zero until trusted or while remembered).
    pub velocity_odom_mps: [f64; 2],
    /// Velocity covariance, row-major 2x2, m^2/s^2.
    pub velocity_cov: [f64; 4],
    /// Kalman updates received.
    pub updates: u32,
    /// Not seen in this frame: kept from memory (blind zone).
    pub remembered: bool,
    /// Convex outline, counter-clockwise, metres (empty unless the hull wrapping is on).
    pub hull_odom_m: Vec<[f64; 2]>,
}

/// The planner's obstacles for one robot after one lidar frame, planner -> viewers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObstacleList {
    /// Robot.
    pub robot_id: String,
    /// Stamp of the lidar frame, robot clock, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Sequence number of the lidar frame.
    pub lidar_seq: u64,
    /// The obstacles.
    pub obstacles: Vec<TrackedObstacle>,
}

/// How a robot moves: the one kinematics type of the system (the agent describes its robot
/// with it, the planner's `[robot] dynamics` and the scenario files name it in snake case).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kinematics {
    /// Holonomic: commands (vx, vy), as the humanoid.
    SingleIntegrator,
    /// Differential drive: commands (v, omega).
    Unicycle,
    /// Ackermann car: (v, omega) within a steering limit, no reverse.
    Bicycle,
}

/// What a robot is, answered by its agent on `<prefix>/<robot>/description`, so that a
/// planner can serve a robot it discovers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotDescription {
    /// Robot.
    pub robot_id: String,
    /// Kinematics.
    pub kinematics: Kinematics,
    /// Footprint radius, metres.
    pub radius_m: f64,
    /// Speed limits: (vx, vy) for the single integrator, (v, unused) otherwise, m/s.
    pub max_speed_mps: [f64; 2],
    /// Yaw-rate limit, rad/s.
    pub max_omega_radps: f64,
    /// Wheelbase, metres (bicycle).
    pub wheelbase_m: f64,
    /// Steering limit, degrees (bicycle).
    pub max_steer_deg: f64,
    /// Look-ahead distance the guard uses, metres (unicycle, bicycle).
    pub lookahead_m: f64,
    /// Backward speed limit, m/s (0: the robot does not drive backwards; a car without
    /// reverse). A holonomic robot's `max_speed_mps` bounds it backwards too.
    pub reverse_mps: f64,
    /// Lidar mount in the base frame, if known.
    pub base_from_lidar: Option<Pose3>,
    /// The agent's latency budget, milliseconds.
    pub latency_budget_ms: f64,
}
