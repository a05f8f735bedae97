//! Recent odometry by robot-clock stamp, so that a lidar frame is placed in the odometry
//! frame with the pose at its own stamp (interpolated), not the newest pose.

use protocol::Pose2;
use std::collections::VecDeque;

/// A bounded history of (stamp, pose), stamps increasing.
#[derive(Clone, Debug, Default)]
pub struct OdomHistory {
    samples: VecDeque<(u64, Pose2)>,
}

const CAPACITY: usize = 512;

fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

impl OdomHistory {
    /// Adds a sample; an out-of-order stamp is ignored.
    pub fn push(&mut self, stamp_robot_ns: u64, pose: Pose2) {
        if self
            .samples
            .back()
            .is_some_and(|(s, _)| *s >= stamp_robot_ns)
        {
            return;
        }
        if self.samples.len() == CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((stamp_robot_ns, pose));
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
}
