//! Wire messages between a robot's onboard agent, its offboard planner and the simulator.
//! No I/O here: message types, the key-expression scheme and the versioned codec.
#![warn(missing_docs)]

pub mod codec;
pub mod keys;
pub mod messages;
pub mod monotonic;
pub mod refusals;
pub mod robot;

pub use codec::{
    decode, encode, encode_lidar_for_boot, DecodeError, DecodeLimits, WireMessage, WIRE_VERSION,
};
pub use keys::{KeyScheme, RobotId, RobotIdError, Topic};
pub use messages::*;
pub use monotonic::{Monotonic, Verdict};
pub use refusals::{RefusalLog, REFUSAL_LOG_INTERVAL};
pub use robot::SpeedLimits;
