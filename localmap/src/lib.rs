//! The robot's local world model, one implementation for the offboard planner and the
//! onboard guard: a rolling grid of what was seen, freed only when seen to be gone.
//!
//! No I/O and no clock: frames go in with their pose and stamp, barriers come out.

pub mod angle;
pub mod config;
pub mod map;
pub mod path;
mod returns;
pub mod scene;

pub use config::{MapConfig, MapConfigError};
pub use map::{LocalMap, MapDisc, MapStats};
pub use path::PathFinder;
