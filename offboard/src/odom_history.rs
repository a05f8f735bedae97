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
    /// Samples that do not continue the believed stream but continue each other (a robot
    /// clock that restarted, or a forger's): believed once confirmed.
    pending: VecDeque<(u64, Pose2)>,
    /// Times the robot's clock went backwards (a restart) and the history followed it.
    clock_restarts: u64,
}

impl Default for OdomHistory {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
            stamps: Monotonic::new(MAX_STAMP_JUMP_NS),
            pending: VecDeque::new(),
            clock_restarts: 0,
        }
    }
}

const CAPACITY: usize = 512;
/// Largest gap between consecutive odometry stamps that continues the stream, ns (a link
/// outage longer than this is followed after a few samples).
const MAX_STAMP_JUMP_NS: u64 = 2_000_000_000;
/// Furthest a lidar frame's stamp lies behind the newest odometry of the same clock, ns.
const FRAME_BEHIND_MAX_NS: u64 = 1_000_000_000;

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
            Verdict::Refused => {
                let continues = self.pending.back().is_some_and(|(s, _)| {
                    stamp_robot_ns > *s && stamp_robot_ns - s <= MAX_STAMP_JUMP_NS
                });
                if !continues {
                    self.pending.clear();
                }
                self.pending.push_back((stamp_robot_ns, pose));
                return false;
            }
            Verdict::Rebased => self.adopt_pending(),
            Verdict::Accepted => self.pending.clear(),
        }
        if self.samples.len() == CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_robot_ns, pose));
        true
    }

    /// The unconfirmed stream becomes the history.
    fn adopt_pending(&mut self) {
        let before = self.samples.back().map(|(s, _)| *s);
        let pending = std::mem::take(&mut self.pending);
        if let (Some(b), Some((first, _))) = (before, pending.front()) {
            self.clock_restarts += u64::from(*first < b);
        }
        self.samples = pending;
    }

    /// Times the robot's clock went backwards and the history followed it.
    pub fn clock_restarts(&self) -> u64 {
        self.clock_restarts
    }

    /// The pose for a lidar frame stamped `stamp_robot_ns`, as [`OdomHistory::at`]. A frame
    /// that only the unconfirmed stream's stamps can place confirms that stream (the robot
    /// restarted: its frames and odometry both come on the new clock), which becomes the
    /// history.
    pub fn place(&mut self, stamp_robot_ns: u64) -> Option<Pose2> {
        // A frame is at most a little behind the newest odometry (both come from the robot
        // on the same link), never seconds.
        let near = |samples: &VecDeque<(u64, Pose2)>| match (samples.front(), samples.back()) {
            (Some((first, _)), Some((last, _))) => {
                stamp_robot_ns.saturating_add(FRAME_BEHIND_MAX_NS) >= *last
                    && stamp_robot_ns.saturating_add(MAX_STAMP_JUMP_NS) >= *first
                    && stamp_robot_ns <= last.saturating_add(MAX_STAMP_JUMP_NS)
            }
            _ => false,
        };
        if !near(&self.samples) && near(&self.pending) {
            if let Some((last, _)) = self.pending.back() {
                self.stamps.rebase_to(*last);
            }
            self.adopt_pending();
        }
        self.at(stamp_robot_ns)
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
        // Only the new clock's samples are left, the two that waited for confirmation too.
        assert_eq!(h.at(0).unwrap().x_m, 51.0);
        assert_eq!(h.clock_restarts(), 1);
    }

    #[test]
    fn a_frame_on_the_restarted_clock_confirms_it_at_once() {
        let at = |x_m: f64| Pose2 {
            x_m,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let mut h = OdomHistory::default();
        for k in 100..200u64 {
            h.push(k * 20_000_000, at(k as f64));
        }
        // The robot restarts: its first odometry is not believed on its own...
        assert!(!h.push(0, at(-1.0)));
        // ...but its first frame, stamped on the same new clock, places it.
        assert_eq!(h.place(0).unwrap().x_m, -1.0);
        assert_eq!(h.clock_restarts(), 1);
        assert!(h.push(20_000_000, at(-2.0)));
        // A frame the believed history can place changes nothing.
        assert_eq!(h.place(20_000_000).unwrap().x_m, -2.0);
        assert_eq!(h.clock_restarts(), 1);
    }
}
