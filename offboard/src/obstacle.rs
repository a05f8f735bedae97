//! What the planner believes is out there (perceived obstacles, odometry frame), and the
//! fleet's rules about the other robots among them.

use crate::perception::{point_to_base, Circle};
use nalgebra::{Point2, Vector2};
use protocol::Pose2;

/// A perceived obstacle, odometry frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PerceivedObstacle {
    /// Wrapping circle (not inflated).
    pub circle: Circle,
    /// Tracked velocity, m/s (zero until trusted).
    pub velocity: Vector2<f64>,
    /// Track id.
    pub track_id: u64,
    /// Velocity covariance, m^2/s^2.
    pub velocity_cov: nalgebra::Matrix2<f64>,
    /// Kept from memory (not seen in this frame).
    pub remembered: bool,
    /// Kalman updates the track has had.
    pub updates: u32,
    /// Convex outline, odometry frame (with the hull wrapping only).
    pub hull: Vec<[f64; 2]>,
}

impl PerceivedObstacle {
    /// Whether it is a cell of the local map (a piece of a surface), not a whole tracked
    /// thing or a peer (a peer's id is a hash that may set any other bit).
    pub fn is_map_cell(&self) -> bool {
        self.track_id & PEER_TRACK_BIT == 0 && self.track_id & MAP_CELL_BIT != 0
    }
}

/// Obstacles that are other robots of the fleet carry this bit in their track id.
pub const PEER_TRACK_BIT: u64 = 1 << 63;

/// Obstacles that are cells of the local map carry this bit in their track id (the rest
/// of the id is the cell's rank among this frame's barriers).
pub const MAP_CELL_BIT: u64 = 1 << 62;

/// The fleet's traffic rule: with another robot ahead and near, turn the nominal to the
/// right by `right_hand_deg`, more the nearer it is. Every robot following it turns a
/// symmetric jam (which barrier filters alone hold still forever) into a roundabout.
pub fn keep_right_of_peers(
    u_nom: &Vector2<f64>,
    p: &Point2<f64>,
    obstacles: &[PerceivedObstacle],
    fleet: &crate::config::FleetConfig,
) -> Vector2<f64> {
    let speed = u_nom.norm();
    if speed < 1e-9 || fleet.right_hand_deg <= 0.0 {
        return *u_nom;
    }
    let heading = u_nom / speed;
    let urgency = obstacles
        .iter()
        .filter(|o| o.track_id & PEER_TRACK_BIT != 0)
        .filter_map(|o| {
            let to = Vector2::new(o.circle.cx - p.x, o.circle.cy - p.y);
            let gap = to.norm() - o.circle.r;
            let ahead = to.dot(&heading) > 0.5 * to.norm();
            (ahead && gap < fleet.right_hand_range_m)
                .then(|| 1.0 - (gap / fleet.right_hand_range_m).max(0.0))
        })
        .fold(0.0, f64::max);
    let angle = -fleet.right_hand_deg.to_radians() * urgency;
    nalgebra::Rotation2::new(angle) * u_nom
}

/// Removes the points (base frame) that fall on a peer's footprint grown by `margin_m`:
/// they are that robot's body, which its odometry already describes.
pub fn mask_peers(
    points_base: &mut Vec<[f64; 3]>,
    odom_from_base: &Pose2,
    peers: &[PerceivedObstacle],
    margin_m: f64,
) {
    if peers.is_empty() {
        return;
    }
    let discs: Vec<([f64; 2], f64)> = peers
        .iter()
        .map(|p| {
            let r = p.circle.r + margin_m.max(0.0);
            (
                point_to_base([p.circle.cx, p.circle.cy], odom_from_base),
                r * r,
            )
        })
        .collect();
    points_base.retain(|q| {
        discs.iter().all(|([x, y], r2)| {
            let (dx, dy) = (q[0] - x, q[1] - y);
            dx * dx + dy * dy > *r2
        })
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::Circle;

    fn peer_at(cx: f64, cy: f64, r: f64) -> PerceivedObstacle {
        PerceivedObstacle {
            circle: Circle { cx, cy, r },
            velocity: Vector2::zeros(),
            track_id: PEER_TRACK_BIT,
            velocity_cov: nalgebra::Matrix2::zeros(),
            remembered: false,
            updates: u32::MAX,
            hull: Vec::new(),
        }
    }

    #[test]
    fn points_on_a_peer_body_are_masked_and_nothing_else() {
        // The robot stands at (1, 1) facing +y; the peer is 2 m ahead of it, at (1, 3).
        let pose = Pose2 {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let mut points = vec![
            [2.0, 0.0, 1.0],  // on the peer's body (base frame: 2 m ahead)
            [1.8, 0.2, 0.5],  // on its edge, inside the 0.1 m margin
            [2.0, 0.45, 1.0], // an obstacle beside the peer, outside the margin
            [2.0, -2.0, 0.5], // elsewhere
        ];
        mask_peers(&mut points, &pose, &[peer_at(1.0, 3.0, 0.25)], 0.1);
        assert_eq!(points, vec![[2.0, 0.45, 1.0], [2.0, -2.0, 0.5]]);
    }
}
