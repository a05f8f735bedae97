//! The robot I/O boundary: what the agent needs from a robot (a control tick with its
//! sensors) and gives back (a velocity to apply). The simulator and real drivers implement it.

use protocol::{DriveMode, LidarFrame, Odometry, Twist2};

/// One control tick as the robot reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotTick {
    /// Tick index.
    pub tick: u64,
    /// Robot monotonic clock, nanoseconds.
    pub stamp_robot_ns: u64,
    /// Odometry at this tick.
    pub odometry: Odometry,
    /// A lidar frame acquired since the previous tick.
    pub lidar: Option<LidarFrame>,
    /// Simulated clock: wait for the planner's answer to `lidar` before acting.
    pub lockstep: bool,
    /// Last tick of the run.
    pub final_tick: bool,
}

/// What the agent applies for one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuation {
    /// Velocity in the base frame.
    pub velocity_base: Twist2,
    /// Who decided it.
    pub mode: DriveMode,
    /// Lidar frame the applied command answers.
    pub answers_lidar_seq: Option<u64>,
}

/// Failures of the robot I/O.
#[derive(Debug, thiserror::Error)]
pub enum RobotIoError {
    /// The transport failed.
    #[error("robot I/O transport: {0}")]
    Transport(String),
}

/// A robot as the agent sees it.
pub trait RobotIo {
    /// Waits a short while for the next control tick; `None` if none came (the caller
    /// checks for shutdown and calls again).
    fn next_tick(&mut self) -> Result<Option<RobotTick>, RobotIoError>;
    /// Applies the actuation for `tick`.
    fn apply(&mut self, tick: u64, actuation: &Actuation) -> Result<(), RobotIoError>;
}
