//! The offboard planner: turns a robot's lidar frames into obstacles, runs the CLF nominal
//! and the CBF-QP safety filter, and publishes velocity commands over Zenoh.
#![warn(missing_docs)]

pub mod config;
pub mod node;
pub mod odom_history;
pub mod perception;
pub mod planner;
pub mod stats;

pub use config::{ControllerConfig, PlannerConfig, RobotModel};
pub use node::{PlannerNode, PlannerNodeError};
pub use perception::{Circle, PerceptionConfig, PerceptionOutput};
pub use planner::{PlanOutput, RobotPlanner};
