//! `RobotIo` over Zenoh for a simulated robot: hardware state arrives on `hw/state`,
//! actuations leave on `hw/actuate`. This is what lets the agent run as its own process.

use crate::io::{Actuation, RobotIo, RobotIoError, RobotTick};
use protocol::{decode, encode, DecodeLimits, HwActuation, HwState, KeyScheme, RobotId, Topic};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

/// The simulator's end of the robot I/O, reached over Zenoh.
pub struct ZenohHwLink {
    robot_id: RobotId,
    state_sub: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    actuation_pub: zenoh::pubsub::Publisher<'static>,
    decode_limits: DecodeLimits,
    poll: Duration,
    /// The robot's seal on the hardware link (state believed, actuations tagged).
    seal: auth::Seal,
    /// Hardware messages that failed to decode, were for another robot or were not
    /// authenticated.
    pub rejected: u64,
    refusals: protocol::RefusalLog,
}

impl ZenohHwLink {
    /// Subscribes to the robot's hardware state and declares its actuation publisher; with
    /// a signed `seal` (the robot's key) it believes only tagged state and tags actuations.
    pub fn new(
        session: &zenoh::Session,
        keys: &KeyScheme,
        robot_id: &RobotId,
        seal: auth::Seal,
    ) -> Result<Self, RobotIoError> {
        let t = |e: zenoh::Error| RobotIoError::Transport(e.to_string());
        let state_sub = session
            .declare_subscriber(keys.key(robot_id, Topic::HwState))
            .wait()
            .map_err(t)?;
        let actuation_pub = session
            .declare_publisher(keys.key(robot_id, Topic::HwActuation))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(t)?;
        Ok(Self {
            robot_id: robot_id.clone(),
            state_sub,
            actuation_pub,
            decode_limits: DecodeLimits::default(),
            poll: Duration::from_millis(100),
            seal,
            rejected: 0,
            refusals: protocol::RefusalLog::default(),
        })
    }
}

impl RobotIo for ZenohHwLink {
    fn next_tick(&mut self) -> Result<Option<RobotTick>, RobotIoError> {
        let sample = match self.state_sub.recv_timeout(self.poll) {
            Ok(Some(sample)) => sample,
            Ok(None) => return Ok(None),
            Err(e) => return Err(RobotIoError::Transport(e.to_string())),
        };
        let bytes = sample.payload().to_bytes();
        if let Err(e) = self.seal.admit_sample(&sample, &bytes) {
            self.rejected += 1;
            if let Some(left_out) = self.refusals.note(std::time::Instant::now()) {
                tracing::warn!(error = %e, left_out, "hardware state not authenticated, ignored (logged once per 10 s)");
            }
            return Ok(None);
        }
        let state: HwState = match decode(&bytes, &self.decode_limits) {
            Ok(state) => state,
            Err(e) => {
                self.rejected += 1;
                if let Some(left_out) = self.refusals.note(std::time::Instant::now()) {
                    tracing::warn!(error = %e, left_out, "hardware state rejected (logged once per 10 s)");
                }
                return Ok(None);
            }
        };
        if state.robot_id != self.robot_id.as_str() {
            self.rejected += 1;
            return Ok(None);
        }
        Ok(Some(RobotTick {
            tick: state.tick,
            stamp_robot_ns: state.stamp_robot_ns,
            odometry: state.odometry,
            lidar: state.lidar,
            lockstep: state.lockstep,
            final_tick: state.final_tick,
        }))
    }

    fn apply(&mut self, tick: u64, actuation: &Actuation) -> Result<(), RobotIoError> {
        let message = HwActuation {
            robot_id: self.robot_id.to_string(),
            tick,
            velocity_base: actuation.velocity_base,
            mode: actuation.mode,
            answers_lidar_seq: actuation.answers_lidar_seq,
        };
        self.seal
            .put(&self.actuation_pub, encode(&message))
            .map_err(|e| RobotIoError::Transport(e.to_string()))
    }
}
