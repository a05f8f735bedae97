//! The one place that knows the byte layout: a 5-byte header (magic `CB`, version u16 LE,
//! message kind u8) followed by a bincode 2 body. Swap bincode here and nowhere else.

use crate::messages::*;
use serde::{de::DeserializeOwned, Serialize};

/// Version written into every header; decoding refuses any other.
pub const WIRE_VERSION: u16 = 5;
const MAGIC: [u8; 2] = *b"CB";
const HEADER_LEN: usize = 5;
/// Hard ceiling for bincode's own allocation checks, whatever the configured maximum.
const BINCODE_LIMIT: usize = 64 * 1024 * 1024;

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_limit::<BINCODE_LIMIT>()
}

/// Limits applied before a message is decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest accepted message, bytes (header included).
    pub max_message_bytes: usize,
}

impl Default for DecodeLimits {
    /// 4 MiB: a 16-beam lidar frame of 120,000 points is about 1.5 MB.
    fn default() -> Self {
        Self {
            max_message_bytes: 4 * 1024 * 1024,
        }
    }
}

/// Why bytes did not decode into a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the header, or the body ends early.
    #[error("truncated message ({0})")]
    Truncated(String),
    /// Larger than the configured maximum.
    #[error("message of {len} bytes exceeds the maximum of {max} bytes")]
    Oversize {
        /// Received length.
        len: usize,
        /// Configured maximum.
        max: usize,
    },
    /// The first two bytes are not the magic.
    #[error("not a message of this protocol (bad magic)")]
    BadMagic,
    /// A version this build does not speak.
    #[error("unknown wire version {found} (this build speaks {WIRE_VERSION})")]
    UnknownVersion {
        /// Version in the header.
        found: u16,
    },
    /// A message of another kind on this key.
    #[error("expected a {expected} message, got kind {found}")]
    WrongKind {
        /// Expected message name.
        expected: &'static str,
        /// Kind byte found.
        found: u8,
    },
    /// The body does not parse.
    #[error("malformed body: {0}")]
    Malformed(String),
    /// Bytes left after the body.
    #[error("{0} trailing bytes after the body")]
    TrailingBytes(usize),
    /// A NaN or infinite number.
    #[error("non-finite number in field {0}")]
    NonFinite(&'static str),
}

/// A message that can go on the wire.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// Kind byte in the header.
    const KIND: u8;
    /// Name for errors and logs.
    const NAME: &'static str;
    /// Names the first field holding NaN or an infinity, if any.
    fn first_non_finite(&self) -> Option<&'static str>;
    /// About how many bytes the message encodes to (a lidar frame of 20,000 points is 240
    /// kB: growing a small buffer to that copies it a dozen times).
    fn encoded_size_hint(&self) -> usize {
        64
    }
}

/// Encodes a message with its header.
pub fn encode<M: WireMessage>(message: &M) -> Vec<u8> {
    encode_as(M::KIND, message.encoded_size_hint(), message)
}

/// The header for a message of `kind`, then `body` (which serializes as that message does).
fn encode_as(kind: u8, capacity: usize, body: &impl Serialize) -> Vec<u8> {
    let mut out = Vec::with_capacity(capacity);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.push(kind);
    // Writing to a Vec cannot fail and every message type serializes.
    bincode::serde::encode_into_std_write(body, &mut out, bincode_config())
        .expect("serializing a protocol message into a Vec cannot fail");
    out
}

/// Encodes `frame` as if its `boot_id` were `boot_id`, without copying its points (the
/// agent stamps its boot on every frame it publishes; a frame is hundreds of kilobytes).
pub fn encode_lidar_for_boot(frame: &LidarFrame, boot_id: u64) -> Vec<u8> {
    /// LidarFrame's fields in its order, borrowed: serde encodes `&str` as `String` and a
    /// slice as a `Vec`, so the bytes are LidarFrame's.
    #[derive(Serialize)]
    struct Borrowed<'a> {
        robot_id: &'a str,
        seq: u64,
        stamp_robot_ns: u64,
        boot_id: u64,
        base_from_lidar: &'a crate::Pose3,
        points_lidar_m: &'a [[f32; 3]],
    }
    let borrowed = Borrowed {
        robot_id: &frame.robot_id,
        seq: frame.seq,
        stamp_robot_ns: frame.stamp_robot_ns,
        boot_id,
        base_from_lidar: &frame.base_from_lidar,
        points_lidar_m: &frame.points_lidar_m,
    };
    encode_as(LidarFrame::KIND, frame.encoded_size_hint(), &borrowed)
}

/// Decodes bytes into a message, checking size, header, body and finiteness. Never panics.
pub fn decode<M: WireMessage>(bytes: &[u8], limits: &DecodeLimits) -> Result<M, DecodeError> {
    if bytes.len() > limits.max_message_bytes {
        return Err(DecodeError::Oversize {
            len: bytes.len(),
            max: limits.max_message_bytes,
        });
    }
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated(format!(
            "{} bytes, the header alone is {HEADER_LEN}",
            bytes.len()
        )));
    }
    if bytes[0..2] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[2], bytes[3]]);
    if version != WIRE_VERSION {
        return Err(DecodeError::UnknownVersion { found: version });
    }
    if bytes[4] != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::NAME,
            found: bytes[4],
        });
    }
    let body = &bytes[HEADER_LEN..];
    let (message, used): (M, usize) = bincode::serde::decode_from_slice(body, bincode_config())
        .map_err(|e| match e {
            bincode::error::DecodeError::UnexpectedEnd { additional } => {
                DecodeError::Truncated(format!("body needs {additional} more bytes"))
            }
            other => DecodeError::Malformed(other.to_string()),
        })?;
    if used != body.len() {
        return Err(DecodeError::TrailingBytes(body.len() - used));
    }
    if let Some(field) = message.first_non_finite() {
        return Err(DecodeError::NonFinite(field));
    }
    Ok(message)
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn pose2_ok(p: &Pose2) -> bool {
    finite(&[p.x_m, p.y_m, p.yaw_rad])
}

fn pose3_ok(p: &Pose3) -> bool {
    finite(&p.translation_m) && finite(&p.rpy_rad)
}

fn twist_ok(t: &Twist2) -> bool {
    finite(&[t.vx_mps, t.vy_mps, t.omega_radps])
}

fn odometry_non_finite(o: &Odometry) -> Option<&'static str> {
    if !pose2_ok(&o.odom_from_base) {
        return Some("odometry.odom_from_base");
    }
    if !twist_ok(&o.velocity_base) {
        return Some("odometry.velocity_base");
    }
    None
}

fn lidar_non_finite(l: &LidarFrame) -> Option<&'static str> {
    if !pose3_ok(&l.base_from_lidar) {
        return Some("lidar.base_from_lidar");
    }
    if !l
        .points_lidar_m
        .iter()
        .all(|p| p.iter().all(|c| c.is_finite()))
    {
        return Some("lidar.points_lidar_m");
    }
    None
}

fn latency_ok(l: &LatencySummaryMs) -> bool {
    finite(&[l.p50, l.p99, l.max])
}

fn timing_ok(t: &TimingSummaryUs) -> bool {
    finite(&[t.p50, t.p99])
}

impl WireMessage for LidarFrame {
    const KIND: u8 = 1;
    const NAME: &'static str = "LidarFrame";
    fn first_non_finite(&self) -> Option<&'static str> {
        lidar_non_finite(self)
    }
    fn encoded_size_hint(&self) -> usize {
        128 + self.robot_id.len() + 12 * self.points_lidar_m.len()
    }
}

impl WireMessage for Odometry {
    const KIND: u8 = 2;
    const NAME: &'static str = "Odometry";
    fn first_non_finite(&self) -> Option<&'static str> {
        odometry_non_finite(self)
    }
}

impl WireMessage for VelocityCommand {
    const KIND: u8 = 3;
    const NAME: &'static str = "VelocityCommand";
    fn first_non_finite(&self) -> Option<&'static str> {
        if !twist_ok(&self.velocity_base) {
            return Some("velocity_base");
        }
        let d = &self.diagnostics;
        // min_barrier is +inf when no obstacle is known; only NaN is malformed there.
        if !(d.perception_us.is_finite() && d.qp_us.is_finite()) || d.min_barrier.is_nan() {
            return Some("diagnostics");
        }
        if !twist_ok(&d.nominal_base) {
            return Some("diagnostics.nominal_base");
        }
        None
    }
}

impl WireMessage for RobotStatus {
    const KIND: u8 = 4;
    const NAME: &'static str = "RobotStatus";
    fn first_non_finite(&self) -> Option<&'static str> {
        if !latency_ok(&self.latency_ms) {
            return Some("latency_ms");
        }
        (!latency_ok(&self.command_age_ms)).then_some("command_age_ms")
    }
}

impl WireMessage for Goal {
    const KIND: u8 = 5;
    const NAME: &'static str = "Goal";
    fn first_non_finite(&self) -> Option<&'static str> {
        if !finite(&self.goal_odom_m) {
            return Some("goal_odom_m");
        }
        (!self.tolerance_m.is_finite()).then_some("tolerance_m")
    }
}

impl WireMessage for PlannerStats {
    const KIND: u8 = 6;
    const NAME: &'static str = "PlannerStats";
    fn first_non_finite(&self) -> Option<&'static str> {
        (!(timing_ok(&self.perception_us) && timing_ok(&self.qp_us))).then_some("timing")
    }
}

impl WireMessage for HwState {
    const KIND: u8 = 7;
    const NAME: &'static str = "HwState";
    fn first_non_finite(&self) -> Option<&'static str> {
        odometry_non_finite(&self.odometry)
            .or_else(|| self.lidar.as_ref().and_then(lidar_non_finite))
    }
    fn encoded_size_hint(&self) -> usize {
        256 + self.lidar.as_ref().map_or(0, |l| l.encoded_size_hint())
    }
}

impl WireMessage for HwActuation {
    const KIND: u8 = 8;
    const NAME: &'static str = "HwActuation";
    fn first_non_finite(&self) -> Option<&'static str> {
        (!twist_ok(&self.velocity_base)).then_some("velocity_base")
    }
}

impl WireMessage for ObstacleList {
    const KIND: u8 = 9;
    const NAME: &'static str = "ObstacleList";
    fn first_non_finite(&self) -> Option<&'static str> {
        self.obstacles
            .iter()
            .any(|o| {
                !(finite(&o.centre_odom_m)
                    && o.radius_m.is_finite()
                    && finite(&o.velocity_odom_mps)
                    && finite(&o.velocity_cov)
                    && o.hull_odom_m.iter().all(|p| finite(p)))
            })
            .then_some("obstacles")
    }
}

impl WireMessage for RobotDescription {
    const KIND: u8 = 10;
    const NAME: &'static str = "RobotDescription";
    fn first_non_finite(&self) -> Option<&'static str> {
        let mount_ok = self
            .base_from_lidar
            .is_none_or(|m| finite(&m.translation_m) && finite(&m.rpy_rad));
        let ok = self.radius_m.is_finite()
            && finite(&self.max_speed_mps)
            && self.max_omega_radps.is_finite()
            && self.wheelbase_m.is_finite()
            && self.max_steer_deg.is_finite()
            && self.lookahead_m.is_finite()
            && self.latency_budget_ms.is_finite()
            && mount_ok;
        (!ok).then_some("description")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_frame_stamped_for_a_boot_is_the_frame_with_that_boot_id() {
        let frame = LidarFrame {
            robot_id: "car-7".into(),
            seq: 11,
            stamp_robot_ns: 123_456,
            boot_id: 0,
            base_from_lidar: Pose3 {
                translation_m: [0.1, 0.0, 1.2],
                rpy_rad: [0.0, 0.05, 3.1],
            },
            points_lidar_m: (0..300).map(|i| [i as f32, -0.5, 0.25]).collect(),
        };
        let stamped = LidarFrame {
            boot_id: 0xfeed_beef,
            ..frame.clone()
        };
        let bytes = encode_lidar_for_boot(&frame, 0xfeed_beef);
        assert_eq!(bytes, encode(&stamped));
        assert_eq!(
            decode::<LidarFrame>(&bytes, &DecodeLimits::default()),
            Ok(stamped)
        );
    }

    fn command(vx: f64) -> VelocityCommand {
        VelocityCommand {
            robot_id: "g1".into(),
            planner_session: 42,
            seq: 7,
            answers_stamp_robot_ns: 1_000_000,
            answers_lidar_seq: 3,
            answers_boot_id: 0,
            velocity_base: Twist2 {
                vx_mps: vx,
                vy_mps: -0.1,
                omega_radps: 0.0,
            },
            diagnostics: CommandDiagnostics {
                perception_us: 12.5,
                qp_us: 0.4,
                obstacles: 2,
                filter: FilterReport::Filtered,
                min_barrier: f64::INFINITY,
                nominal_base: Twist2::default(),
                goal_seq: 0,
            },
        }
    }

    fn lidar() -> LidarFrame {
        LidarFrame {
            robot_id: "g1".into(),
            seq: 9,
            stamp_robot_ns: 5,
            boot_id: 0,
            base_from_lidar: Pose3 {
                translation_m: [0.0, 0.0, 1.2],
                rpy_rad: [0.0, 0.01, 0.0],
            },
            points_lidar_m: vec![[1.0, 2.0, -1.2], [0.5, -0.25, 0.0]],
        }
    }

    #[test]
    fn round_trips() {
        let c = command(0.3);
        assert_eq!(
            decode::<VelocityCommand>(&encode(&c), &DecodeLimits::default()),
            Ok(c)
        );
        let l = lidar();
        assert_eq!(
            decode::<LidarFrame>(&encode(&l), &DecodeLimits::default()),
            Ok(l.clone())
        );
        let hw = HwState {
            robot_id: "g1".into(),
            tick: 3,
            stamp_robot_ns: 60_000_000,
            odometry: Odometry {
                robot_id: "g1".into(),
                seq: 3,
                stamp_robot_ns: 60_000_000,
                boot_id: 0,
                odom_from_base: Pose2 {
                    x_m: 1.0,
                    y_m: 2.0,
                    yaw_rad: 0.5,
                },
                velocity_base: Twist2::default(),
            },
            lidar: Some(l),
            lockstep: true,
            final_tick: false,
        };
        assert_eq!(
            decode::<HwState>(&encode(&hw), &DecodeLimits::default()),
            Ok(hw)
        );
    }

    #[test]
    fn rejects_each_kind_of_bad_input() {
        let limits = DecodeLimits::default();
        let good = encode(&command(0.3));
        assert!(matches!(
            decode::<VelocityCommand>(&good[..3], &limits),
            Err(DecodeError::Truncated(_))
        ));
        assert!(matches!(
            decode::<VelocityCommand>(&good[..good.len() - 2], &limits),
            Err(DecodeError::Truncated(_))
        ));
        let small = DecodeLimits {
            max_message_bytes: 8,
        };
        assert_eq!(
            decode::<VelocityCommand>(&good, &small),
            Err(DecodeError::Oversize {
                len: good.len(),
                max: 8
            })
        );
        let mut bad_version = good.clone();
        bad_version[2] = 9;
        assert_eq!(
            decode::<VelocityCommand>(&bad_version, &limits),
            Err(DecodeError::UnknownVersion { found: 9 })
        );
        let mut bad_magic = good.clone();
        bad_magic[0] = b'X';
        assert_eq!(
            decode::<VelocityCommand>(&bad_magic, &limits),
            Err(DecodeError::BadMagic)
        );
        assert!(matches!(
            decode::<Odometry>(&good, &limits),
            Err(DecodeError::WrongKind {
                expected: "Odometry",
                found: 3
            })
        ));
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(
            decode::<VelocityCommand>(&trailing, &limits),
            Err(DecodeError::TrailingBytes(1))
        );
        assert_eq!(
            decode::<VelocityCommand>(&encode(&command(f64::NAN)), &limits),
            Err(DecodeError::NonFinite("velocity_base"))
        );
        assert_eq!(
            decode::<VelocityCommand>(&encode(&command(f64::INFINITY)), &limits),
            Err(DecodeError::NonFinite("velocity_base"))
        );
        let mut l = lidar();
        l.points_lidar_m[1][2] = f32::NAN;
        assert_eq!(
            decode::<LidarFrame>(&encode(&l), &limits),
            Err(DecodeError::NonFinite("lidar.points_lidar_m"))
        );
    }

    /// The header this build writes for a message of kind `kind`.
    fn header(kind: u8) -> Vec<u8> {
        let mut h = MAGIC.to_vec();
        h.extend_from_slice(&WIRE_VERSION.to_le_bytes());
        h.push(kind);
        h
    }

    /// Whether a decode error came from the body parser, past the header's checks.
    fn past_the_header(r: &Result<VelocityCommand, DecodeError>) -> bool {
        !matches!(
            r,
            Err(DecodeError::BadMagic
                | DecodeError::UnknownVersion { .. }
                | DecodeError::WrongKind { .. }
                | DecodeError::Oversize { .. })
        )
    }

    #[test]
    fn a_huge_length_prefix_is_refused_without_allocating_it() {
        // A valid header + robot_id length claiming ~2^62 bytes (bincode varint 0xFD + u64).
        let mut bytes = header(LidarFrame::KIND);
        bytes.push(0xFD);
        bytes.extend_from_slice(&(u64::MAX / 4).to_le_bytes());
        let r = decode::<LidarFrame>(&bytes, &DecodeLimits::default());
        // Refused by the body parser, not by the header: the length itself is what is tested.
        assert!(
            matches!(
                r,
                Err(DecodeError::Malformed(_) | DecodeError::Truncated(_))
            ),
            "{r:?}"
        );
    }

    /// The mutation fuzz below reaches the body parser: with the header this build writes,
    /// mutated messages decode, or fail in the body, not at the header.
    #[test]
    fn mutated_messages_get_past_the_header() {
        let limits = DecodeLimits::default();
        let valid = encode(&command(0.2));
        let (mut decoded, mut body_errors) = (0, 0);
        let mut state = 0x1234_5678_u64;
        for _ in 0..2000 {
            let mut bytes = valid.clone();
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let at = HEADER_LEN + (state >> 33) as usize % (bytes.len() - HEADER_LEN);
            bytes[at] = (state >> 17) as u8;
            let r = decode::<VelocityCommand>(&bytes, &limits);
            assert!(past_the_header(&r), "{r:?}");
            match r {
                Ok(_) => decoded += 1,
                Err(_) => body_errors += 1,
            }
        }
        assert!(
            decoded > 100 && body_errors > 100,
            "{decoded} decoded, {body_errors} refused"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let limits = DecodeLimits::default();
            let _ = decode::<VelocityCommand>(&bytes, &limits);
            let _ = decode::<LidarFrame>(&bytes, &limits);
            let _ = decode::<HwState>(&bytes, &limits);
            let _ = decode::<Goal>(&bytes, &limits);
        }

        #[test]
        fn mutated_valid_messages_never_panic(
            flips in proptest::collection::vec((0usize..200, any::<u8>()), 1..8),
            cut in 0usize..200,
        ) {
            let limits = DecodeLimits::default();
            let mut bytes = encode(&command(0.2));
            for (at, value) in flips {
                let i = at % bytes.len();
                bytes[i] = value;
            }
            bytes.truncate(cut.max(1).min(bytes.len()));
            // The header this build writes keeps the fuzzing inside the body parser.
            let h = header(VelocityCommand::KIND);
            if bytes.len() >= h.len() { bytes[..h.len()].copy_from_slice(&h); }
            let r = decode::<VelocityCommand>(&bytes, &limits);
            prop_assert!(past_the_header(&r), "{:?}", r);
            if let Ok(c) = r {
                prop_assert!(c.velocity_base.vx_mps.is_finite());
            }
        }

        #[test]
        fn commands_round_trip(vx in -10.0f64..10.0, seq in any::<u64>(), id in "[a-z0-9_-]{1,20}") {
            let mut c = command(vx);
            c.seq = seq;
            c.robot_id = id;
            prop_assert_eq!(decode::<VelocityCommand>(&encode(&c), &DecodeLimits::default()), Ok(c));
        }
    }
}
