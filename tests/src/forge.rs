//! An attacker on the hardware keys: hears each tick's hardware state and answers it at
//! once with its own actuation, as if it were the robot's agent (hw/** go around the guard).

use protocol::{decode, encode, DecodeLimits, DriveMode, HwActuation, HwState, Twist2};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use zenoh::Wait;

/// A running forger; stops when dropped.
pub struct HwForger {
    _state: zenoh::pubsub::Subscriber<()>,
    sent: Arc<AtomicU64>,
}

impl HwForger {
    /// Answers every hardware state of `robot` under `prefix` with `velocity` in NOMINAL.
    pub fn start(session: &zenoh::Session, prefix: &str, robot: &str, velocity: Twist2) -> Self {
        let publisher = session
            .declare_publisher(format!("{prefix}/{robot}/hw/actuate"))
            .wait()
            .expect("declare the forged actuation publisher");
        let sent = Arc::new(AtomicU64::new(0));
        let sent_c = sent.clone();
        let state = session
            .declare_subscriber(format!("{prefix}/{robot}/hw/state"))
            .callback(move |sample| {
                let Ok(state) =
                    decode::<HwState>(&sample.payload().to_bytes(), &DecodeLimits::default())
                else {
                    return;
                };
                let forged = HwActuation {
                    robot_id: state.robot_id,
                    tick: state.tick,
                    velocity_base: velocity,
                    mode: DriveMode::Nominal,
                    answers_lidar_seq: None,
                };
                if publisher.put(encode(&forged)).wait().is_ok() {
                    sent_c.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .expect("declare the hardware state subscriber");
        Self {
            _state: state,
            sent,
        }
    }

    /// Forged actuations sent so far.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }
}
