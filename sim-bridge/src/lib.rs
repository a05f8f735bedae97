//! The simulator that stands in for the robots: a 2-D world with a 3-D lidar, scenario
//! files, and the runner that drives agents and planner over Zenoh and summarises the run.
#![warn(missing_docs)]

pub mod batch;
pub mod campaign;
pub mod campaign_report;
pub mod clock;
pub mod expect;
mod fields;
pub mod generate;
pub mod lidar;
pub mod replay;
pub mod report;
pub mod reversals;
pub mod ros2_replay;
pub mod runner;
pub mod scenario;
pub mod summary;
pub mod world;

pub use clock::ClockMode;
pub use runner::{run, Roles, RunError, RunOptions};
pub use scenario::{Scenario, ScenarioError};
pub use summary::Summary;
