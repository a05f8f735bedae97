//! What the robots served by one planner process know of each other: each one's recent
//! odometry placed in the shared world frame, handed to the others as moving obstacles.

use crate::config::FleetConfig;
use crate::obstacle::{PerceivedObstacle, PEER_TRACK_BIT};
use crate::perception::Circle;
use nalgebra::{Isometry2, Point2, UnitComplex, Vector2};
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// One odometry sample of a robot as the others of its planner process see it, world frame.
#[derive(Clone, Copy, Debug)]
struct Sample {
    /// The robot's own stamp.
    stamp_ns: u64,
    position_world_m: [f64; 2],
    velocity_world_mps: [f64; 2],
}

/// One robot as the others see it: its recent odometry, oldest first, and the stamps of
/// its frames this process planned last.
#[derive(Clone, Debug)]
struct Peer {
    samples: VecDeque<Sample>,
    planned_ns: VecDeque<u64>,
    radius_m: f64,
    heard: std::time::Instant,
}

/// Planned frames' stamps kept per robot.
const PLANNED_KEPT: usize = 8;

/// A peer's frame planned longer ago than this before another's does not bound what is
/// taken of it (its lidar fell silent): its odometry up to the frame's stamp is, ns.
const PLANNED_RECENT_NS: u64 = 500_000_000;

/// Samples kept per robot at most (a peer timeout's worth at any usual odometry rate).
const MAX_SAMPLES: usize = 256;

/// What the robots served by one planner process know of each other: their recent
/// odometry in the shared world frame, so each avoids the others as moving obstacles.
///
/// A frame is planned among the peers as their odometry had them up to their own frame
/// this process answered last before it, carried on at their velocity to the frame's
/// stamp; not as whichever of their messages happened to arrive first: robots' messages
/// travel on separate links, so "newest heard" would make a fleet's run depend on the
/// machine's load. Robots whose clocks are not comparable (stamps further apart than the
/// peer timeout) are taken at their newest odometry.
#[derive(Clone, Debug, Default)]
pub struct Peers(Arc<Mutex<HashMap<String, Peer>>>);

/// `[fleet] world_from_odom = [x, y, yaw]` as the isometry it is.
fn world_from_odom(fleet: &FleetConfig) -> Isometry2<f64> {
    let [x, y, yaw] = fleet.world_from_odom;
    Isometry2::new(Vector2::new(x, y), yaw)
}

fn timeout_ns(fleet: &FleetConfig) -> u64 {
    (fleet.peer_timeout_s.max(0.0) * 1e9).min(u64::MAX as f64) as u64
}

impl Peer {
    fn new(radius_m: f64) -> Self {
        Self {
            samples: VecDeque::new(),
            planned_ns: VecDeque::new(),
            radius_m,
            heard: std::time::Instant::now(),
        }
    }

    /// Where the peer was just before `at_ns` (world frame, position and velocity), or
    /// `None` when nothing was heard of it from before then.
    fn before(&self, at_ns: u64, timeout_ns: u64) -> Option<([f64; 2], [f64; 2])> {
        let newest = self.samples.back()?;
        if newest.stamp_ns.abs_diff(at_ns) > timeout_ns {
            return Some((newest.position_world_m, newest.velocity_world_mps));
        }
        // Up to the peer's own frame planned last before this one: in lock-step the planner
        // has surely heard that far (its odometry comes before its frame on the same link,
        // and the frame was answered before the simulator's clock went on). Without one,
        // up to this frame's stamp.
        let planned = self
            .planned_ns
            .iter()
            .rev()
            .find(|&&p| p < at_ns && at_ns - p <= PLANNED_RECENT_NS.min(timeout_ns));
        let newest_before =
            |cutoff_ns: u64| self.samples.iter().rev().find(|s| s.stamp_ns <= cutoff_ns);
        let s = match planned {
            Some(&p) => newest_before(p).or_else(|| newest_before(at_ns - 1)),
            None => newest_before(at_ns.checked_sub(1)?),
        }?;
        let ahead_s = (at_ns - s.stamp_ns) as f64 * 1e-9;
        let [x, y] = s.position_world_m;
        let [vx, vy] = s.velocity_world_mps;
        Some(([x + vx * ahead_s, y + vy * ahead_s], s.velocity_world_mps))
    }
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
        let sample = Sample {
            stamp_ns: odom.stamp_robot_ns,
            position_world_m: [position.x, position.y],
            velocity_world_mps: [velocity.x, velocity.y],
        };
        let mut peers = lock(&self.0);
        let peer = peers
            .entry(robot.to_owned())
            .or_insert_with(|| Peer::new(radius_m));
        peer.radius_m = radius_m;
        peer.heard = std::time::Instant::now();
        let timeout_ns = timeout_ns(fleet);
        match peer.samples.back() {
            // A clock that went back a long way is a restarted robot: its old history no
            // longer applies.
            Some(b) if b.stamp_ns > sample.stamp_ns.saturating_add(timeout_ns) => {
                peer.samples.clear();
                peer.planned_ns.clear();
            }
            // Out of order or repeated: the newest stands.
            Some(b) if b.stamp_ns >= sample.stamp_ns => return,
            _ => {}
        }
        peer.samples.push_back(sample);
        // Keep one sample at least a timeout old, so any frame within the timeout finds
        // the peer as it was before it.
        let horizon = sample.stamp_ns.saturating_sub(timeout_ns);
        while peer.samples.len() > MAX_SAMPLES
            || peer.samples.get(1).is_some_and(|s| s.stamp_ns <= horizon)
        {
            peer.samples.pop_front();
        }
    }

    /// Notes that `robot`'s frame stamped `stamp_ns` was planned (call it before its
    /// command goes out): the others' frames after it are planned among what was heard of
    /// `robot` up to then.
    pub fn planned(&self, robot: &str, stamp_ns: u64) {
        let mut peers = lock(&self.0);
        let peer = peers
            .entry(robot.to_owned())
            .or_insert_with(|| Peer::new(0.0));
        if peer.planned_ns.back().is_some_and(|&b| b >= stamp_ns) {
            peer.planned_ns.clear();
        }
        peer.planned_ns.push_back(stamp_ns);
        if peer.planned_ns.len() > PLANNED_KEPT {
            peer.planned_ns.pop_front();
        }
    }

    /// Forgets `robot` (its control loop here stopped).
    pub fn forget(&self, robot: &str) {
        lock(&self.0).remove(robot);
    }

    /// Every other robot heard from within the timeout, as an obstacle in `robot`'s
    /// odometry frame, where it was at `at_stamp_ns` (the stamp of the frame being
    /// planned) by its odometry from before then.
    pub fn obstacles_for(
        &self,
        robot: &str,
        fleet: &FleetConfig,
        at_stamp_ns: u64,
    ) -> Vec<PerceivedObstacle> {
        use std::hash::{Hash, Hasher};
        let world_from_odom = world_from_odom(fleet);
        let timeout = Duration::from_secs_f64(fleet.peer_timeout_s.max(0.0));
        let timeout_ns = timeout_ns(fleet);
        let peers = lock(&self.0);
        let mut out: Vec<_> = peers
            .iter()
            .filter(|(id, p)| id.as_str() != robot && p.heard.elapsed() <= timeout)
            .filter_map(|(id, p)| {
                let (position, velocity) = p.before(at_stamp_ns, timeout_ns)?;
                let centre = world_from_odom.inverse_transform_point(&Point2::from(position));
                let velocity = world_from_odom.inverse_transform_vector(&Vector2::from(velocity));
                let (cx, cy, vx, vy) = (centre.x, centre.y, velocity.x, velocity.y);
                // Track ids of peers: a fixed hash of the robot id with the top bit set, apart
                // from the perception's counters.
                let mut h = std::collections::hash_map::DefaultHasher::new();
                id.hash(&mut h);
                Some(PerceivedObstacle {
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
                })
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

    /// Robot `id` at (x, 0) facing +x at `vx`, stamped `stamp_ns`.
    fn odom(id: &str, stamp_ns: u64, x: f64, vx: f64) -> Odometry {
        Odometry {
            robot_id: id.into(),
            seq: 1,
            stamp_robot_ns: stamp_ns,
            boot_id: 0,
            odom_from_base: Pose2 {
                x_m: x,
                y_m: 0.0,
                yaw_rad: 0.0,
            },
            velocity_base: Twist2 {
                vx_mps: vx,
                vy_mps: 0.0,
                omega_radps: 0.0,
            },
        }
    }

    /// 50 Hz odometry.
    const TICK: u64 = 20_000_000;

    /// Robot a heard at `ticks`, 0.01 m further along x each, reporting `vx`.
    fn hear_a(peers: &Peers, ticks: impl IntoIterator<Item = u64>, vx: f64) {
        for k in ticks {
            let o = odom("a", k * TICK, 0.01 * k as f64, vx);
            peers.update("a", &FleetConfig::default(), 0.25, &o);
        }
    }

    #[test]
    fn a_peer_appears_where_it_is_in_the_other_robots_odometry_frame() {
        let fleet = FleetConfig {
            world_from_odom: [2.0, 3.0, std::f64::consts::FRAC_PI_2],
            ..FleetConfig::default()
        };
        let peers = Peers::new();
        // Robot a at (1, 0) in the odometry frame, facing +y there, driving forward at 0.5.
        let mut o = odom("a", 0, 1.0, 0.5);
        o.odom_from_base.yaw_rad = std::f64::consts::FRAC_PI_2;
        peers.update("a", &fleet, 0.3, &o);
        // In the world it is at (2, 4), moving along -x.
        let world = lock(&peers.0)["a"].samples[0];
        assert!((world.position_world_m[0] - 2.0).abs() < 1e-12);
        assert!((world.position_world_m[1] - 4.0).abs() < 1e-12);
        assert!((world.velocity_world_mps[0] + 0.5).abs() < 1e-12);
        // Robot b shares the odometry frame: it sees a where a's odometry says, moving +y
        // (its frame 1 ns later: a has moved 0.5 nm).
        let seen = peers.obstacles_for("b", &fleet, 1);
        assert_eq!(seen.len(), 1);
        let o = &seen[0];
        assert!(
            (o.circle.cx - 1.0).abs() < 1e-12 && o.circle.cy.abs() < 1e-9,
            "{o:?}"
        );
        assert!(o.velocity.x.abs() < 1e-12 && (o.velocity.y - 0.5).abs() < 1e-12);
        assert_eq!(o.circle.r, 0.3);
        // A robot does not see itself.
        assert!(peers.obstacles_for("a", &fleet, 1).is_empty());
    }

    #[test]
    fn a_frame_sees_its_peers_as_they_were_before_its_stamp_whatever_arrived_since() {
        let fleet = FleetConfig::default();
        let tick = TICK;
        let peers = Peers::new();
        hear_a(&peers, 0..100u64, 0.5);
        let centre_at = |at_ns: u64| peers.obstacles_for("b", &fleet, at_ns)[0].circle.cx;
        // A frame stamped with tick 50 is planned with a's tick 49 carried on by a tick
        // (0.49 + 0.5 * 0.02), not with a's tick 50, which may or may not have arrived first.
        let before = centre_at(50 * tick);
        assert!((before - 0.50).abs() < 1e-12, "{before}");
        // Hence the answer does not change when a's own tick 50 is the newest heard.
        let peers_then = Peers::new();
        hear_a(&peers_then, 0..=50u64, 0.5);
        assert_eq!(
            peers_then.obstacles_for("b", &fleet, 50 * tick)[0]
                .circle
                .cx,
            before
        );
        // Between ticks: carried on from the tick before.
        assert!((centre_at(50 * tick + tick / 2) - 0.505).abs() < 1e-12);
        // A frame from before anything was heard of a does not see it (it is then seen by
        // the lidar as any obstacle is).
        let fresh = Peers::new();
        fresh.update("a", &fleet, 0.25, &odom("a", 0, 0.0, 0.5));
        assert!(fresh.obstacles_for("b", &fleet, 0).is_empty());
        assert_eq!(fresh.obstacles_for("b", &fleet, tick).len(), 1);
    }

    #[test]
    fn a_peer_is_taken_up_to_its_own_frame_answered_last_whatever_arrived_since() {
        let fleet = FleetConfig::default();
        let tick = TICK;
        let upto = |last_odom_tick: u64| {
            let peers = Peers::new();
            hear_a(&peers, 0..=last_odom_tick, 0.5);
            // a's frames at ticks 0, 3 and 5 were answered; b's frame at tick 8 is planned.
            for k in [0, 3, 5] {
                peers.planned("a", k * tick);
            }
            peers.obstacles_for("b", &fleet, 8 * tick)[0].circle.cx
        };
        // a's tick 5 carried on by three ticks: 0.05 + 0.5 * 0.06, whether a's ticks 6 and 7
        // have arrived or not.
        let seen = upto(5);
        assert!((seen - 0.08).abs() < 1e-12, "{seen}");
        assert_eq!(upto(7), seen);
        assert_eq!(upto(8), seen);
        // A peer whose frames stopped being answered long ago is taken up to the frame's
        // stamp.
        let peers = Peers::new();
        hear_a(&peers, 0..=60u64, 0.0);
        peers.planned("a", 0);
        assert!((peers.obstacles_for("b", &fleet, 60 * tick)[0].circle.cx - 0.59).abs() < 1e-12);
        // A loop that stopped here is forgotten at once.
        peers.forget("a");
        assert!(peers.obstacles_for("b", &fleet, 60 * tick).is_empty());
    }

    #[test]
    fn the_history_is_a_timeout_long_and_a_restart_or_another_clock_is_taken_as_newest() {
        let fleet = FleetConfig::default(); // peer_timeout_s = 1
        let tick = TICK;
        let peers = Peers::new();
        hear_a(&peers, 0..500u64, 0.0);
        let kept = lock(&peers.0)["a"].samples.len();
        assert!((50..=60).contains(&kept), "{kept}");
        // A frame a whole timeout older than a's newest is still placed by what a did then.
        let at = 499 * tick - 1_000_000_000 + 1;
        let seen = peers.obstacles_for("b", &fleet, at)[0].circle.cx;
        assert!((seen - 4.49).abs() < 1e-9, "{seen}");
        // Stamps further apart than the timeout are clocks that are not comparable: the
        // peer is taken at its newest.
        assert!((peers.obstacles_for("b", &fleet, 0)[0].circle.cx - 4.99).abs() < 1e-9);
        // Out of order: dropped. Far back: the robot restarted, its history starts again.
        peers.update("a", &fleet, 0.25, &odom("a", 498 * tick, 9.0, 0.0));
        assert_eq!(
            lock(&peers.0)["a"].samples.back().unwrap().position_world_m[0],
            4.99
        );
        peers.update("a", &fleet, 0.25, &odom("a", 0, 7.0, 0.0));
        assert_eq!(lock(&peers.0)["a"].samples.len(), 1);
        assert_eq!(peers.obstacles_for("b", &fleet, tick)[0].circle.cx, 7.0);
    }
}
