//! What the robots served by one planner process know of each other: each one's latest
//! odometry placed in the shared world frame, handed to the others as moving obstacles.

use crate::config::FleetConfig;
use crate::obstacle::{PerceivedObstacle, PEER_TRACK_BIT};
use crate::perception::Circle;
use nalgebra::{Isometry2, Point2, UnitComplex, Vector2};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// One robot as the others of its planner process see it, world frame.
#[derive(Clone, Copy, Debug)]
struct Peer {
    position_world_m: [f64; 2],
    velocity_world_mps: [f64; 2],
    radius_m: f64,
    heard: std::time::Instant,
}

/// What the robots served by one planner process know of each other: their latest
/// odometry in the shared world frame, so each avoids the others as moving obstacles.
#[derive(Clone, Debug, Default)]
pub struct Peers(Arc<Mutex<std::collections::HashMap<String, Peer>>>);

/// `[fleet] world_from_odom = [x, y, yaw]` as the isometry it is.
fn world_from_odom(fleet: &FleetConfig) -> Isometry2<f64> {
    let [x, y, yaw] = fleet.world_from_odom;
    Isometry2::new(Vector2::new(x, y), yaw)
}

impl Peers {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Notes `robot`'s odometry (its odometry frame placed in the world by `fleet`).
    pub fn update(
        &self,
        robot: &str,
        fleet: &FleetConfig,
        radius_m: f64,
        odom: &protocol::Odometry,
    ) {
        let world_from_odom = world_from_odom(fleet);
        let p = odom.odom_from_base;
        let v = odom.velocity_base;
        let position = world_from_odom * Point2::new(p.x_m, p.y_m);
        let velocity = world_from_odom.rotation
            * (UnitComplex::new(p.yaw_rad) * Vector2::new(v.vx_mps, v.vy_mps));
        lock(&self.0).insert(
            robot.to_owned(),
            Peer {
                position_world_m: [position.x, position.y],
                velocity_world_mps: [velocity.x, velocity.y],
                radius_m,
                heard: std::time::Instant::now(),
            },
        );
    }

    /// Every other robot heard from within the timeout, as an obstacle in `robot`'s
    /// odometry frame.
    pub fn obstacles_for(&self, robot: &str, fleet: &FleetConfig) -> Vec<PerceivedObstacle> {
        use std::hash::{Hash, Hasher};
        let world_from_odom = world_from_odom(fleet);
        let timeout = Duration::from_secs_f64(fleet.peer_timeout_s.max(0.0));
        let peers = lock(&self.0);
        let mut out: Vec<_> = peers
            .iter()
            .filter(|(id, p)| id.as_str() != robot && p.heard.elapsed() <= timeout)
            .map(|(id, p)| {
                let centre =
                    world_from_odom.inverse_transform_point(&Point2::from(p.position_world_m));
                let velocity =
                    world_from_odom.inverse_transform_vector(&Vector2::from(p.velocity_world_mps));
                let (cx, cy, vx, vy) = (centre.x, centre.y, velocity.x, velocity.y);
                // Track ids of peers: a fixed hash of the robot id with the top bit set, apart
                // from the perception's counters.
                let mut h = std::collections::hash_map::DefaultHasher::new();
                id.hash(&mut h);
                PerceivedObstacle {
                    circle: Circle {
                        cx,
                        cy,
                        r: p.radius_m,
                    },
                    velocity: Vector2::new(vx, vy),
                    track_id: h.finish() | PEER_TRACK_BIT,
                    velocity_cov: nalgebra::Matrix2::zeros(),
                    remembered: false,
                    updates: u32::MAX,
                    hull: Vec::new(),
                }
            })
            .collect();
        out.sort_by_key(|o| o.track_id);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Odometry, Pose2, Twist2};

    #[test]
    fn a_peer_appears_where_it_is_in_the_other_robots_odometry_frame() {
        let fleet = FleetConfig {
            world_from_odom: [2.0, 3.0, std::f64::consts::FRAC_PI_2],
            ..FleetConfig::default()
        };
        let peers = Peers::new();
        // Robot a at (1, 0) in the odometry frame, facing +y there, driving forward at 0.5.
        let odom = Odometry {
            robot_id: "a".into(),
            seq: 1,
            stamp_robot_ns: 0,
            boot_id: 0,
            odom_from_base: Pose2 {
                x_m: 1.0,
                y_m: 0.0,
                yaw_rad: std::f64::consts::FRAC_PI_2,
            },
            velocity_base: Twist2 {
                vx_mps: 0.5,
                vy_mps: 0.0,
                omega_radps: 0.0,
            },
        };
        peers.update("a", &fleet, 0.3, &odom);
        // In the world it is at (2, 4), moving along -x.
        let world = lock(&peers.0)["a"];
        assert!((world.position_world_m[0] - 2.0).abs() < 1e-12);
        assert!((world.position_world_m[1] - 4.0).abs() < 1e-12);
        assert!((world.velocity_world_mps[0] + 0.5).abs() < 1e-12);
        // Robot b shares the odometry frame: it sees a where a's odometry says, moving +y.
        let seen = peers.obstacles_for("b", &fleet);
        assert_eq!(seen.len(), 1);
        let o = &seen[0];
        assert!(
            (o.circle.cx - 1.0).abs() < 1e-12 && o.circle.cy.abs() < 1e-12,
            "{o:?}"
        );
        assert!(o.velocity.x.abs() < 1e-12 && (o.velocity.y - 0.5).abs() < 1e-12);
        assert_eq!(o.circle.r, 0.3);
        // A robot does not see itself.
        assert!(peers.obstacles_for("a", &fleet).is_empty());
    }
}
