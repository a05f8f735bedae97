//! Recent odometry by robot-clock stamp, so that a lidar frame is placed in the odometry
//! frame with the pose at its own stamp (interpolated), not the newest pose.

use protocol::{Monotonic, Pose2, Verdict};
use std::collections::VecDeque;

/// A bounded history of (stamp, pose), stamps increasing.
#[derive(Clone, Debug)]
pub struct OdomHistory {
    samples: VecDeque<(u64, Pose2)>,
    /// Which stamps are believed: one stamp far ahead (forged, 2^63) cannot make every later
    /// real sample look old, and a robot clock that restarts is followed.
    stamps: Monotonic,
}

impl Default for OdomHistory {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
            stamps: Monotonic::new(MAX_STAMP_JUMP_NS),
        }
    }
}

const CAPACITY: usize = 512;
/// Largest gap between consecutive odometry stamps that continues the stream, ns (a link
/// outage longer than this is followed after a few samples).
const MAX_STAMP_JUMP_NS: u64 = 2_000_000_000;

fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

impl OdomHistory {
    /// Adds a sample; a stamp that is out of order, or far ahead without samples continuing
    /// it, is ignored (false). A stream restarted from below replaces the history once it
    /// has continued for [`protocol::monotonic::CONFIRMING_VALUES`] samples.
    pub fn push(&mut self, stamp_robot_ns: u64, pose: Pose2) -> bool {
        match self.stamps.offer(stamp_robot_ns) {
            Verdict::Refused => return false,
            Verdict::Rebased => self.samples.clear(),
            Verdict::Accepted => {}
        }
        if self.samples.len() == CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_robot_ns, pose));
        true
    }

    /// The pose at `stamp_robot_ns`: interpolated between neighbours, the oldest before the
    /// history, the newest after it. `None` if empty.
    pub fn at(&self, stamp_robot_ns: u64) -> Option<Pose2> {
        let idx = self.samples.partition_point(|(s, _)| *s < stamp_robot_ns);
        if idx == self.samples.len() {
            return self.samples.back().map(|(_, p)| *p);
        }
        let (s1, p1) = self.samples[idx];
        if s1 == stamp_robot_ns || idx == 0 {
            return Some(p1);
        }
        let (s0, p0) = self.samples[idx - 1];
        let w = (stamp_robot_ns - s0) as f64 / (s1 - s0) as f64;
        Some(Pose2 {
            x_m: p0.x_m + w * (p1.x_m - p0.x_m),
            y_m: p0.y_m + w * (p1.y_m - p0.y_m),
            yaw_rad: p0.yaw_rad + w * wrap_angle(p1.yaw_rad - p0.yaw_rad),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_samples() {
        let mut h = OdomHistory::default();
        assert!(h.at(5).is_none());
        h.push(
            10,
            Pose2 {
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 3.0,
            },
        );
        h.push(
            20,
            Pose2 {
                x_m: 1.0,
                y_m: 2.0,
                yaw_rad: -3.0,
            },
        );
        let p = h.at(15).unwrap();
        assert!((p.x_m - 0.5).abs() < 1e-12 && (p.y_m - 1.0).abs() < 1e-12);
        // Through +-pi, not through zero.
        assert!(p.yaw_rad.abs() > 3.0);
        assert_eq!(h.at(30).unwrap().x_m, 1.0);
        assert_eq!(h.at(1).unwrap().x_m, 0.0);
    }

    #[test]
    fn one_forged_stamp_does_not_blind_the_history() {
        let at = |x_m: f64| Pose2 {
            x_m,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let mut h = OdomHistory::default();
        let tick = 20_000_000;
        for k in 1..=10u64 {
            assert!(h.push(k * tick, at(k as f64)));
        }
        assert!(!h.push(1 << 63, at(-100.0)));
        assert!(h.push(11 * tick, at(11.0)));
        assert_eq!(h.at(11 * tick).unwrap().x_m, 11.0);
        // The robot reboots: its clock starts again near zero, and is followed.
        let pushed: Vec<bool> = (1..=4u64)
            .map(|k| h.push(k * tick, at(50.0 + k as f64)))
            .collect();
        assert_eq!(pushed, [false, false, true, true]);
        assert_eq!(h.at(4 * tick).unwrap().x_m, 54.0);
        // Only the new clock's samples are left.
        assert_eq!(h.at(0).unwrap().x_m, 53.0);
    }
}
