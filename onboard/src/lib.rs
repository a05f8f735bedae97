//! The thin robot agent: publishes the robot's lidar and odometry on Zenoh, validates the
//! planner's commands and applies them at the control rate, behind the `RobotIo` trait.
#![warn(missing_docs)]

pub mod agent;
pub mod guard;
pub mod guard_config;
pub mod heap;
pub mod hw_link;
pub mod io;
pub mod latency;
pub mod link;
pub mod mode;
pub mod ros2_io;
pub mod validate;

pub use agent::{Agent, AgentConfig, AgentError, VelocityLimits};
pub use hw_link::ZenohHwLink;
pub use io::{Actuation, RobotIo, RobotIoError, RobotTick};
pub use latency::LatencyWindow;
pub use ros2_io::{Ros2Counters, Ros2Io};
