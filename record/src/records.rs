//! The JSON messages of a recording's channels that have no Foxglove schema: exact copies of
//! the wire messages (so a recording can be replayed), with infinities written as null.

use protocol::{FilterReport, Pose3, Twist2, VelocityCommand};
use serde::{Deserialize, Serialize};

/// A velocity command as recorded on `/<robot>/cmd`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    /// Robot the command is for.
    pub robot_id: String,
    /// Planner session that sent it.
    pub planner_session: u128,
    /// Sequence number within the planner session.
    pub seq: u64,
    /// Robot-clock stamp of the sensor frame it answers, ns.
    pub answers_stamp_robot_ns: u64,
    /// Lidar frame it answers.
    pub answers_lidar_seq: u64,
    /// Commanded velocity, base frame.
    pub velocity_base: Twist2,
    /// Planner's perception time, us.
    pub perception_us: f32,
    /// Planner's safety-filter time, us.
    pub qp_us: f32,
    /// Obstacles given to the filter.
    pub obstacles: u32,
    /// What the filter did.
    pub filter: FilterReport,
    /// Smallest barrier value h at the frame's pose, m^2; null when there was no obstacle.
    pub min_barrier: Option<f64>,
    /// The nominal command before the filter, base frame.
    pub nominal_base: Twist2,
    /// Sequence number of the goal the planner drove to (0: none yet).
    pub goal_seq: u64,
}

impl From<&VelocityCommand> for CommandRecord {
    fn from(c: &VelocityCommand) -> Self {
        let d = &c.diagnostics;
        Self {
            robot_id: c.robot_id.clone(),
            planner_session: c.planner_session,
            seq: c.seq,
            answers_stamp_robot_ns: c.answers_stamp_robot_ns,
            answers_lidar_seq: c.answers_lidar_seq,
            velocity_base: c.velocity_base,
            perception_us: d.perception_us,
            qp_us: d.qp_us,
            obstacles: d.obstacles,
            filter: d.filter,
            min_barrier: d.min_barrier.is_finite().then_some(d.min_barrier),
            nominal_base: d.nominal_base,
            goal_seq: d.goal_seq,
        }
    }
}

/// What a command's safety filter saw, on `/<robot>/barrier` (for time plots).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BarrierRecord {
    /// Robot-clock stamp of the frame, ns.
    pub stamp_robot_ns: u64,
    /// Smallest barrier value h over the obstacles, m^2; null without obstacles.
    pub min_barrier: Option<f64>,
    /// What the filter did.
    pub filter: FilterReport,
    /// Obstacles given to the filter.
    pub obstacles: u32,
}

/// The metadata of a lidar frame whose points are on `/<robot>/lidar`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LidarMetaRecord {
    /// Frame sequence number.
    pub seq: u64,
    /// Robot-clock stamp, ns.
    pub stamp_robot_ns: u64,
    /// Lidar mount pose in the base frame, exact.
    pub base_from_lidar: Pose3,
    /// Points in the frame.
    pub points: u64,
}

/// A planner's liveliness token appeared (a start) or vanished, on `/<robot>/planner_alive`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlannerAliveRecord {
    /// Whether the planner is alive from here on.
    pub alive: bool,
}

/// The planner configuration a run used, on `/config/planner` (one message per robot).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfigRecord {
    /// Robot.
    pub robot_id: String,
    /// The planner's configuration, as the planner crate serialises it.
    pub config: serde_json::Value,
}

/// A JSON Schema that accepts any object, titled: Foxglove needs a schema name to show JSON.
pub(crate) fn any_object_schema(title: &str) -> Vec<u8> {
    serde_json::json!({ "title": title, "type": "object" })
        .to_string()
        .into_bytes()
}
