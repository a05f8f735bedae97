//! Checks every command from the network before it can drive the robot: it must decode, be
//! for this robot, answer a frame this agent really published, be newer, and be in limits.

use protocol::{decode, DecodeError, DecodeLimits, RobotDescription, SpeedLimits, VelocityCommand};
use std::collections::VecDeque;
use std::time::Instant;

/// Per-axis limits of the robot, base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityLimits {
    /// |vx| limit, m/s.
    pub vx_mps: f64,
    /// |vy| limit, m/s.
    pub vy_mps: f64,
    /// |omega| limit, rad/s.
    pub omega_radps: f64,
}

impl Default for VelocityLimits {
    /// The humanoid preset: 0.6 m/s each way, 1 rad/s.
    fn default() -> Self {
        Self {
            vx_mps: 0.6,
            vy_mps: 0.6,
            omega_radps: 1.0,
        }
    }
}

impl VelocityLimits {
    /// The limits of the robot `d` describes: (vx, vy) for a holonomic robot, (v, omega)
    /// otherwise.
    pub fn for_robot(d: &RobotDescription) -> Self {
        match d.speed_limits() {
            SpeedLimits::Holonomic { vx_mps, vy_mps } => Self {
                vx_mps,
                vy_mps,
                omega_radps: 0.0,
            },
            SpeedLimits::Steered {
                v_mps, omega_radps, ..
            } => Self {
                vx_mps: v_mps,
                vy_mps: 0.0,
                omega_radps,
            },
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// Bytes did not decode (includes NaN and unknown versions).
    #[error("decode: {0}")]
    Decode(#[from] DecodeError),
    /// For another robot.
    #[error("command for robot {0:?}")]
    WrongRobot(String),
    /// Stale, replayed, or answering a frame this agent never published.
    #[error("out of order: {0}")]
    OutOfOrder(&'static str),
    /// Outside the velocity limits.
    #[error("velocity {vx:.3} m/s, {vy:.3} m/s, {omega:.3} rad/s is outside the robot's limits")]
    OutOfLimits {
        /// Commanded forward speed.
        vx: f64,
        /// Commanded sideways speed.
        vy: f64,
        /// Commanded yaw rate.
        omega: f64,
        /// The lidar frame the refused command answers.
        answers_lidar_seq: u64,
        /// The planner session that sent it.
        planner_session: u128,
    },
}

#[derive(Clone, Copy, Debug)]
struct PublishedFrame {
    seq: u64,
    stamp_robot_ns: u64,
    published_wall: Instant,
    answered: bool,
}

#[derive(Clone, Copy, Debug)]
struct Accepted {
    session: u128,
    seq: u64,
    answers_lidar_seq: u64,
}

/// An accepted command and, for the first answer to a frame, its wall-clock latency.
#[derive(Clone, Debug)]
pub struct AcceptedCommand {
    /// The command.
    pub command: VelocityCommand,
    /// Frame published -> this command received, milliseconds (first answer only).
    pub latency_ms: Option<f64>,
}

/// Stateful command validation for one robot.
#[derive(Debug)]
pub struct CommandValidator {
    robot_id: String,
    limits: VelocityLimits,
    decode_limits: DecodeLimits,
    published: VecDeque<PublishedFrame>,
    last_accepted: Option<Accepted>,
    /// The boot whose frames commands must answer (see `LidarFrame::boot_id`).
    boot_id: u64,
}

const REMEMBERED_FRAMES: usize = 128;

impl CommandValidator {
    /// A validator for `robot_id`.
    pub fn new(robot_id: &str, limits: VelocityLimits, decode_limits: DecodeLimits) -> Self {
        Self {
            robot_id: robot_id.to_owned(),
            limits,
            decode_limits,
            published: VecDeque::with_capacity(REMEMBERED_FRAMES),
            last_accepted: None,
            boot_id: 0,
        }
    }

    /// The validator for the boot `boot_id`: a command answering a frame of any other boot
    /// (captured before a restart, or in another run whose stamps repeat) is refused.
    pub fn for_boot(self, boot_id: u64) -> Self {
        Self { boot_id, ..self }
    }

    /// Records a lidar frame this agent published.
    pub fn note_published(&mut self, seq: u64, stamp_robot_ns: u64, published_wall: Instant) {
        if self.published.len() == REMEMBERED_FRAMES {
            self.published.pop_front();
        }
        self.published.push_back(PublishedFrame {
            seq,
            stamp_robot_ns,
            published_wall,
            answered: false,
        });
    }

    /// Whether `(seq, stamp)` names a lidar frame this agent published.
    pub fn is_published(&self, seq: u64, stamp_robot_ns: u64) -> bool {
        self.published
            .iter()
            .any(|f| f.seq == seq && f.stamp_robot_ns == stamp_robot_ns)
    }

    /// Validates raw bytes received on the command key.
    pub fn check(
        &mut self,
        bytes: &[u8],
        received_wall: Instant,
    ) -> Result<AcceptedCommand, Rejection> {
        let command: VelocityCommand = decode(bytes, &self.decode_limits)?;
        if command.robot_id != self.robot_id {
            return Err(Rejection::WrongRobot(command.robot_id));
        }
        let v = &command.velocity_base;
        let tol = 1e-6;
        if v.vx_mps.abs() > self.limits.vx_mps + tol
            || v.vy_mps.abs() > self.limits.vy_mps + tol
            || v.omega_radps.abs() > self.limits.omega_radps + tol
        {
            return Err(Rejection::OutOfLimits {
                vx: v.vx_mps,
                vy: v.vy_mps,
                omega: v.omega_radps,
                answers_lidar_seq: command.answers_lidar_seq,
                planner_session: command.planner_session,
            });
        }
        if command.answers_boot_id != self.boot_id {
            return Err(Rejection::OutOfOrder("answers a frame of another boot"));
        }
        let Some(frame) = self
            .published
            .iter_mut()
            .find(|f| f.seq == command.answers_lidar_seq)
        else {
            let newest = self.published.back().map(|f| f.seq);
            return Err(Rejection::OutOfOrder(match newest {
                Some(n) if command.answers_lidar_seq > n => "answers a frame never published",
                None => "answers a frame never published",
                _ => "answers a frame too old to remember",
            }));
        };
        if frame.stamp_robot_ns != command.answers_stamp_robot_ns {
            return Err(Rejection::OutOfOrder(
                "echoed stamp does not match the frame",
            ));
        }
        if let Some(last) = self.last_accepted {
            let newer = command.answers_lidar_seq > last.answers_lidar_seq
                || (command.answers_lidar_seq == last.answers_lidar_seq
                    && command.planner_session == last.session
                    && command.seq > last.seq);
            if !newer {
                return Err(Rejection::OutOfOrder(
                    "older than a command already accepted",
                ));
            }
        }
        let latency_ms = (!frame.answered).then(|| {
            frame.answered = true;
            received_wall
                .saturating_duration_since(frame.published_wall)
                .as_secs_f64()
                * 1e3
        });
        self.last_accepted = Some(Accepted {
            session: command.planner_session,
            seq: command.seq,
            answers_lidar_seq: command.answers_lidar_seq,
        });
        Ok(AcceptedCommand {
            command,
            latency_ms,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{encode, CommandDiagnostics, FilterReport, Twist2};

    fn cmd(session: u128, seq: u64, answers: u64, stamp: u64, vx: f64) -> Vec<u8> {
        encode(&VelocityCommand {
            robot_id: "g1".into(),
            planner_session: session,
            seq,
            answers_stamp_robot_ns: stamp,
            answers_lidar_seq: answers,
            answers_boot_id: 0,
            velocity_base: Twist2 {
                vx_mps: vx,
                vy_mps: 0.0,
                omega_radps: 0.0,
            },
            diagnostics: CommandDiagnostics {
                perception_us: 1.0,
                qp_us: 1.0,
                obstacles: 0,
                filter: FilterReport::Unconstrained,
                min_barrier: f64::INFINITY,
                nominal_base: Twist2::default(),
                goal_seq: 0,
            },
        })
    }

    #[test]
    fn accepts_fresh_commands_and_refuses_the_rest() {
        let now = Instant::now();
        let mut v = CommandValidator::new("g1", VelocityLimits::default(), DecodeLimits::default());
        assert!(matches!(
            v.check(&cmd(1, 1, 0, 100, 0.1), now),
            Err(Rejection::OutOfOrder(_))
        ));
        v.note_published(0, 100, now);
        v.note_published(1, 200, now);
        let a = v.check(&cmd(1, 1, 0, 100, 0.1), now).unwrap();
        assert!(a.latency_ms.is_some());
        // Same frame, newer seq of the same session: accepted, no second latency sample.
        assert!(v
            .check(&cmd(1, 2, 0, 100, 0.1), now)
            .unwrap()
            .latency_ms
            .is_none());
        // Replay of an older seq.
        assert!(matches!(
            v.check(&cmd(1, 1, 0, 100, 0.1), now),
            Err(Rejection::OutOfOrder(_))
        ));
        // Wrong echoed stamp.
        assert!(matches!(
            v.check(&cmd(1, 3, 1, 999, 0.1), now),
            Err(Rejection::OutOfOrder(_))
        ));
        // Answers a frame never published.
        assert!(matches!(
            v.check(&cmd(1, 3, 7, 100, 0.1), now),
            Err(Rejection::OutOfOrder(_))
        ));
        // Out of limits and NaN.
        assert!(matches!(
            v.check(&cmd(1, 3, 1, 200, 5.0), now),
            Err(Rejection::OutOfLimits { .. })
        ));
        assert!(matches!(
            v.check(&cmd(1, 3, 1, 200, f64::NAN), now),
            Err(Rejection::Decode(_))
        ));
        // A new planner session answering a newer frame is accepted.
        assert!(v.check(&cmd(9, 1, 1, 200, 0.1), now).is_ok());
        // The old session's delayed command for the older frame is not.
        assert!(matches!(
            v.check(&cmd(1, 4, 0, 100, 0.1), now),
            Err(Rejection::OutOfOrder(_))
        ));
        // Garbage.
        assert!(matches!(
            v.check(b"\x00\x01garbage", now),
            Err(Rejection::Decode(_))
        ));
    }

    #[test]
    fn other_robots_commands_are_refused() {
        let now = Instant::now();
        let mut v = CommandValidator::new("g2", VelocityLimits::default(), DecodeLimits::default());
        v.note_published(0, 100, now);
        assert_eq!(
            v.check(&cmd(1, 1, 0, 100, 0.1), now).unwrap_err(),
            Rejection::WrongRobot("g1".into())
        );
    }

    #[test]
    fn a_command_answering_another_boot_is_refused_though_seq_and_stamp_match() {
        let now = Instant::now();
        // The same frame (seq 0, stamp 100) in two boots, as a run that repeats would have.
        let boot = |id| {
            let mut v =
                CommandValidator::new("g1", VelocityLimits::default(), DecodeLimits::default())
                    .for_boot(id);
            v.note_published(0, 100, now);
            v
        };
        let answering = |boot_id| {
            let mut c: VelocityCommand =
                decode(&cmd(1, 1, 0, 100, 0.1), &DecodeLimits::default()).unwrap();
            c.answers_boot_id = boot_id;
            encode(&c)
        };
        assert!(boot(0xb007).check(&answering(0xb007), now).is_ok());
        assert_eq!(
            boot(0xb008).check(&answering(0xb007), now).unwrap_err(),
            Rejection::OutOfOrder("answers a frame of another boot")
        );
    }
}
