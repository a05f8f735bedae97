//! The ROS 2 messages the agent reads and writes, as serde types laid out field for field
//! like their `.msg` definitions, so that the `cdr` crate encodes them as rmw does.

use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch of the sender's
/// clock (ROS time; the system clock on a real robot).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointField {
    pub name: String,
    /// Byte offset of the field in a point.
    pub offset: u32,
    /// One of the `DATATYPE_*` constants.
    pub datatype: u8,
    /// Elements in the field.
    pub count: u32,
}

impl PointField {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2 {
    pub header: Header,
    /// Rows (1 for an unorganized cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    pub data: serde_bytes::ByteBuf,
    /// True when no point is invalid (NaN).
    pub is_dense: bool,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
pub type Point = Vector3;

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// Rotation about z by `yaw_rad`.
    pub fn from_yaw(yaw_rad: f64) -> Self {
        let h = 0.5 * yaw_rad;
        Self {
            x: 0.0,
            y: 0.0,
            z: h.sin(),
            w: h.cos(),
        }
    }

    /// The heading of the rotated x axis in the parent's x-y plane, radians.
    pub fn yaw_rad(&self) -> f64 {
        let (x, y, z, w) = (self.x, self.y, self.z, self.w);
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `geometry_msgs/msg/Twist`: linear m/s, angular rad/s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` in `header.frame_id`, the twist in
/// `child_frame_id`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `geometry_msgs/msg/PoseStamped` (what RViz's 2D Goal Pose sends).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// A ROS 2 message type as rmw_zenoh names it in keys and tokens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RosType {
    /// `<package>/msg/<Name>`.
    pub name: &'static str,
    /// The DDS type name, `<package>::msg::dds_::<Name>_`.
    pub dds_name: &'static str,
    /// The REP-2011 type hash (`RIHS01_` + SHA-256 of the type description), identical for
    /// Jazzy and Kilted.
    pub hash: &'static str,
}

pub const POINT_CLOUD2: RosType = RosType {
    name: "sensor_msgs/msg/PointCloud2",
    dds_name: "sensor_msgs::msg::dds_::PointCloud2_",
    hash: "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
};
pub const ODOMETRY: RosType = RosType {
    name: "nav_msgs/msg/Odometry",
    dds_name: "nav_msgs::msg::dds_::Odometry_",
    hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};
pub const TWIST: RosType = RosType {
    name: "geometry_msgs/msg/Twist",
    dds_name: "geometry_msgs::msg::dds_::Twist_",
    hash: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
};
pub const TWIST_STAMPED: RosType = RosType {
    name: "geometry_msgs/msg/TwistStamped",
    dds_name: "geometry_msgs::msg::dds_::TwistStamped_",
    hash: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
};
pub const POSE_STAMPED: RosType = RosType {
    name: "geometry_msgs/msg/PoseStamped",
    dds_name: "geometry_msgs::msg::dds_::PoseStamped_",
    hash: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
};

/// Why bytes did not decode as a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// More bytes than the limit for this topic.
    #[error("{bytes} bytes, over the limit of {limit}")]
    TooLarge { bytes: usize, limit: usize },
    /// Not a plain CDR encapsulation (XCDR2 and parameter lists are not read).
    #[error("encapsulation {0:02x?} is not plain CDR")]
    Encapsulation([u8; 2]),
    /// The body does not parse as the type.
    #[error("malformed CDR: {0}")]
    Malformed(String),
}

/// Decodes a CDR sample (with its 4-byte encapsulation header, either endianness) of at most
/// `limit` bytes.
pub fn decode<'de, T: Deserialize<'de>>(bytes: &[u8], limit: usize) -> Result<T, CdrError> {
    encapsulation(bytes, limit)?;
    cdr::deserialize_from(bytes, cdr::Bounded(limit as u64))
        .map_err(|e| CdrError::Malformed(e.to_string()))
}

/// What the points are read from: a cloud's layout and its data, borrowed from a decoded
/// [`PointCloud2`] or straight from the sample's bytes ([`decode_cloud`]).
#[derive(Clone, Copy, Debug)]
pub struct CloudView<'a> {
    pub fields: &'a [PointField],
    pub height: u32,
    pub width: u32,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
}

impl PointCloud2 {
    /// The cloud as points are read from it.
    pub fn view(&self) -> CloudView<'_> {
        CloudView {
            fields: &self.fields,
            height: self.height,
            width: self.width,
            is_bigendian: self.is_bigendian,
            point_step: self.point_step,
            row_step: self.row_step,
            data: &self.data,
        }
    }
}

/// A PointCloud2 sample decoded without copying its point data: the layout owned, the data
/// borrowed from the sample (a 20,000-point cloud is 320 kB; copying it twice is most of
/// the decode time).
#[derive(Clone, Debug, PartialEq)]
pub struct BorrowedCloud<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
}

impl BorrowedCloud<'_> {
    /// The cloud as points are read from it.
    pub fn view(&self) -> CloudView<'_> {
        CloudView {
            fields: &self.fields,
            height: self.height,
            width: self.width,
            is_bigendian: self.is_bigendian,
            point_step: self.point_step,
            row_step: self.row_step,
            data: self.data,
        }
    }
}

/// Checks a sample's size and its plain-CDR encapsulation; true when little endian.
fn encapsulation(bytes: &[u8], limit: usize) -> Result<bool, CdrError> {
    if bytes.len() > limit {
        return Err(CdrError::TooLarge {
            bytes: bytes.len(),
            limit,
        });
    }
    match bytes.get(..2) {
        Some([0, 0]) => Ok(false),
        Some([0, 1]) => Ok(true),
        Some(&[a, b]) => Err(CdrError::Encapsulation([a, b])),
        _ => Err(CdrError::Malformed("shorter than its header".into())),
    }
}

/// The fields of PointCloud2 before `data`.
#[derive(Deserialize)]
struct CloudHead {
    header: Header,
    height: u32,
    width: u32,
    fields: Vec<PointField>,
    is_bigendian: bool,
    point_step: u32,
    row_step: u32,
}

/// Decodes a PointCloud2 sample of at most `limit` bytes, borrowing its data.
pub fn decode_cloud(bytes: &[u8], limit: usize) -> Result<BorrowedCloud<'_>, CdrError> {
    let little = encapsulation(bytes, limit)?;
    let body = &bytes[4.min(bytes.len())..];
    let mut rest = body;
    let bounded = cdr::Bounded(limit as u64);
    let head: Result<CloudHead, _> = if little {
        CloudHead::deserialize(&mut cdr::Deserializer::<_, _, cdr::LittleEndian>::new(
            &mut rest, bounded,
        ))
    } else {
        CloudHead::deserialize(&mut cdr::Deserializer::<_, _, cdr::BigEndian>::new(
            &mut rest, bounded,
        ))
    };
    let head = head.map_err(|e| CdrError::Malformed(e.to_string()))?;
    // `data` is a sequence<uint8>: a u32 count aligned to 4 from the body's start, then
    // the bytes, then `is_dense`.
    let at = (body.len() - rest.len()).next_multiple_of(4);
    let count = body
        .get(at..at + 4)
        .and_then(|b| <[u8; 4]>::try_from(b).ok())
        .map(|b| {
            if little {
                u32::from_le_bytes(b)
            } else {
                u32::from_be_bytes(b)
            }
        })
        .ok_or_else(|| CdrError::Malformed("ends before the point data".into()))?;
    let data = body
        .get(at + 4..(at + 4).saturating_add(count as usize))
        .ok_or_else(|| {
            CdrError::Malformed(format!(
                "{count} bytes of point data announced, fewer given"
            ))
        })?;
    Ok(BorrowedCloud {
        header: head.header,
        height: head.height,
        width: head.width,
        fields: head.fields,
        is_bigendian: head.is_bigendian,
        point_step: head.point_step,
        row_step: head.row_step,
        data,
    })
}

/// Encodes `message` as little-endian plain CDR with its encapsulation header, as rmw does
/// on x86 and ARM.
pub fn encode<T: Serialize>(message: &T) -> Vec<u8> {
    // Serializing these plain structs into a Vec cannot fail.
    cdr::serialize::<_, _, cdr::CdrLe>(message, cdr::Infinite).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_twist_is_the_52_bytes_rmw_writes() {
        let t = Twist {
            linear: Vector3 {
                x: 0.5,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: -0.25,
            },
        };
        let bytes = encode(&t);
        assert_eq!(bytes.len(), 52);
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..12], &0.5f64.to_le_bytes());
        assert_eq!(decode::<Twist>(&bytes, 1024), Ok(t));
    }

    #[test]
    fn a_twist_stamped_for_base_link_is_76_bytes() {
        let t = TwistStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "base_link".into(),
            },
            twist: Twist::default(),
        };
        assert_eq!(encode(&t).len(), 76);
    }

    #[test]
    fn big_endian_decodes_and_other_encapsulations_are_named() {
        let t = Twist {
            linear: Vector3 {
                x: 1.5,
                y: -2.0,
                z: 0.0,
            },
            angular: Vector3::default(),
        };
        let be = cdr::serialize::<_, _, cdr::CdrBe>(&t, cdr::Infinite).unwrap();
        assert_eq!(&be[..2], &[0, 0]);
        assert_eq!(decode::<Twist>(&be, 1024), Ok(t));
        let mut xcdr2 = be.clone();
        xcdr2[1] = 7;
        assert_eq!(
            decode::<Twist>(&xcdr2, 1024),
            Err(CdrError::Encapsulation([0, 7]))
        );
        assert!(matches!(
            decode::<Twist>(&be[..20], 1024),
            Err(CdrError::Malformed(_))
        ));
        assert!(matches!(
            decode::<Twist>(&be, 10),
            Err(CdrError::TooLarge {
                bytes: 52,
                limit: 10
            })
        ));
    }

    #[test]
    fn yaw_round_trips_through_a_quaternion() {
        for yaw in [-3.0, -1.0, 0.0, 0.7, 3.1] {
            assert!((Quaternion::from_yaw(yaw).yaw_rad() - yaw).abs() < 1e-12);
        }
    }
}
