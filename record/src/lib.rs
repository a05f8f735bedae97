//! Records a robot system's topics to MCAP files that Foxglove opens, serves the same topics
//! live over Foxglove's WebSocket protocol, and reads recordings back for replay and checks.
#![warn(missing_docs)]

pub mod read;
pub mod records;
mod writer;

pub use read::{
    read_channels, read_replay_events, ChannelSummary, ReadError, ReplayEvent, TopicMessages,
};
pub use records::{
    BarrierRecord, CommandRecord, LidarMetaRecord, PlannerAliveRecord, PlannerConfigRecord,
};
pub use writer::{RecordError, Recorder, RecorderOptions, RecordingStats, TrueObstacle};

/// Channel topics of a recording (`<robot>` is the robot id).
pub mod topics {
    /// Lidar points in the lidar frame (foxglove.PointCloud).
    pub fn lidar(robot: &str) -> String {
        format!("/{robot}/lidar")
    }
    /// Lidar frame metadata, exact (JSON `LidarMetaRecord`).
    pub fn lidar_meta(robot: &str) -> String {
        format!("/{robot}/lidar_meta")
    }
    /// Odometry, exact (JSON `protocol::Odometry`).
    pub fn odom(robot: &str) -> String {
        format!("/{robot}/odom")
    }
    /// Base pose in the odometry frame (foxglove.PoseInFrame).
    pub fn pose(robot: &str) -> String {
        format!("/{robot}/pose")
    }
    /// Velocity commands (JSON `CommandRecord`).
    pub fn cmd(robot: &str) -> String {
        format!("/{robot}/cmd")
    }
    /// Barrier values of each command (JSON `BarrierRecord`).
    pub fn barrier(robot: &str) -> String {
        format!("/{robot}/barrier")
    }
    /// Perceived obstacles as cylinders in the odometry frame (foxglove.SceneUpdate).
    pub fn obstacles(robot: &str) -> String {
        format!("/{robot}/obstacles")
    }
    /// Tracks with velocities (JSON `protocol::ObstacleList`).
    pub fn tracks(robot: &str) -> String {
        format!("/{robot}/tracks")
    }
    /// Agent status (JSON `protocol::RobotStatus`).
    pub fn status(robot: &str) -> String {
        format!("/{robot}/status")
    }
    /// Goal (JSON `protocol::Goal`).
    pub fn goal(robot: &str) -> String {
        format!("/{robot}/goal")
    }
    /// The robot's planner starting or stopping (JSON `PlannerAliveRecord`).
    pub fn planner_alive(robot: &str) -> String {
        format!("/{robot}/planner_alive")
    }
    /// Simulator ground truth of a robot (JSON).
    pub fn truth(robot: &str) -> String {
        format!("/{robot}/truth")
    }
    /// Coordinate frames (foxglove.FrameTransforms).
    pub const TF: &str = "/tf";
    /// The simulator's true obstacles in the world frame (foxglove.SceneUpdate).
    pub const WORLD_OBSTACLES: &str = "/world/obstacles";
    /// Planner configurations (JSON `PlannerConfigRecord`).
    pub const PLANNER_CONFIG: &str = "/config/planner";
}

/// Coordinate frame names used in recordings.
pub mod frames {
    /// The simulator's world frame.
    pub const WORLD: &str = "world";
    /// A robot's odometry frame.
    pub fn odom(robot: &str) -> String {
        format!("{robot}/odom")
    }
    /// A robot's base frame.
    pub fn base(robot: &str) -> String {
        format!("{robot}/base")
    }
    /// A robot's lidar frame.
    pub fn lidar(robot: &str) -> String {
        format!("{robot}/lidar")
    }
}
