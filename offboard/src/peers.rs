//! What the robots served by one planner process know of each other: each one's latest
//! odometry placed in the shared world frame, handed to the others as moving obstacles.

use crate::config::FleetConfig;
use crate::perception::Circle;
use crate::planner::{PerceivedObstacle, PEER_TRACK_BIT};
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

fn rotate([x, y]: [f64; 2], angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [c * x - s * y, s * x + c * y]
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
        let [x0, y0, yaw0] = fleet.world_from_odom;
        let p = odom.odom_from_base;
        let v = odom.velocity_base;
        let position = rotate([p.x_m, p.y_m], yaw0);
        let velocity = rotate(rotate([v.vx_mps, v.vy_mps], p.yaw_rad), yaw0);
        lock(&self.0).insert(
            robot.to_owned(),
            Peer {
                position_world_m: [position[0] + x0, position[1] + y0],
                velocity_world_mps: velocity,
                radius_m,
                heard: std::time::Instant::now(),
            },
        );
    }

    /// Every other robot heard from within the timeout, as an obstacle in `robot`'s
    /// odometry frame.
    pub fn obstacles_for(&self, robot: &str, fleet: &FleetConfig) -> Vec<PerceivedObstacle> {
        use std::hash::{Hash, Hasher};
        let [x0, y0, yaw0] = fleet.world_from_odom;
        let timeout = Duration::from_secs_f64(fleet.peer_timeout_s.max(0.0));
        let peers = lock(&self.0);
        let mut out: Vec<_> = peers
            .iter()
            .filter(|(id, p)| id.as_str() != robot && p.heard.elapsed() <= timeout)
            .map(|(id, p)| {
                let rel = [p.position_world_m[0] - x0, p.position_world_m[1] - y0];
                let [cx, cy] = rotate(rel, -yaw0);
                let [vx, vy] = rotate(p.velocity_world_mps, -yaw0);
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
                    velocity: nalgebra::Vector2::new(vx, vy),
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
