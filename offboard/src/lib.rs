//! The offboard planner: turns a robot's lidar frames into obstacles, runs the CLF nominal
//! and the CBF-QP safety filter, and publishes velocity commands over Zenoh.
#![warn(missing_docs)]

mod car_approach;
mod coasting;
pub mod config;
pub mod fleet;
mod guidance;
pub mod head_on;
pub mod mailbox;
mod movers;
pub mod node;
pub mod obstacle;
pub mod odom_history;
pub mod peers;
pub mod perception;
pub mod planner;
mod progress;
pub mod stats;
pub mod tracking;
pub mod yield_way;

pub use config::{
    overlay, ControllerConfig, Dynamics, FleetConfig, Nominal, PlannerConfig, RobotModel,
    UnicycleBarrier,
};
pub use fleet::{Fleet, FleetState, FleetWatch};
pub use node::{PlannerNode, PlannerNodeError};
pub use odom_history::OdomHistory;
pub use peers::Peers;
pub use perception::{Circle, PerceptionConfig, PerceptionOutput};
pub use planner::{PlanOutput, RobotPlanner};
