//! ROS 2 on Zenoh without ROS: the messages a robot's base and lidar speak (CDR), their
//! PointCloud2 points, and where rmw_zenoh and zenoh-bridge-ros2dds put them.
//!
//! Pure and synchronous: the agent's ROS 2 robot I/O (`onboard`) does the Zenoh side.

pub mod bag;
pub mod cloud;
pub mod config;
pub mod msgs;
pub mod wire;

pub use bag::{read_topic, BagError, BagMessage};
pub use cloud::{points, points_f64, points_of, CloudError, CloudPoints};
pub use config::{CmdType, Ros2Config, Ros2ConfigError};
pub use msgs::{decode, decode_cloud, encode, BorrowedCloud, CdrError, CloudView};
pub use wire::{Attachment, AttachmentForm, Format};
