//! What comes at the robot: a track's velocity counts as a run at the robot only for a whole
//! thing on free ground, and the robot steps out of the path such a thing sweeps.

use crate::obstacle::{PerceivedObstacle, PEER_TRACK_BIT};
use crate::perception::Circle;
use crate::tracking::Track;
use nalgebra::{Point2, Vector2};
use safety::{CircleBarrier, InputConstraint, SweptPath};
use std::collections::{HashMap, HashSet};

/// A track within this of the crop box's edge may be a cut piece of something larger: its
/// velocity is the cut's, not a mover's, metres.
pub(crate) const CUT_MARGIN_M: f64 = 0.1;

/// The share of the robot's top speed it is assumed to spend leaving a mover's path
/// sideways (the rest is left for the goal and the other barriers).
pub(crate) const SWEEP_ESCAPE_SHARE: f64 = 0.5;

/// The way a mover is checked free of the map's cells: up to this long ahead of it, metres
/// from any cell, sampled this often (metres).
const WAY_S: f64 = 1.5;
const WAY_FREE_M: f64 = 0.1;
const WAY_STEP_M: f64 = 0.1;

/// Whether the way ahead of a mover (odometry frame) is free of the map's cells: what comes
/// at the robot comes along free ground, and a piece of wall sliding along the wall (the
/// view of it changing as the robot moves) does not. The map's cells count grown for drift
/// since a return last fell in them: the wall ahead of the piece, seen edge on, is there.
/// The way runs from just beyond the mover's circle toward the robot, [`WAY_S`] of its
/// motion at most.
pub(crate) fn clear_way(
    map: &localmap::LocalMap,
    circle: &Circle,
    velocity: &Vector2<f64>,
    robot_at: &Point2<f64>,
    t_s: f64,
) -> bool {
    let speed = velocity.norm();
    if !speed.is_finite() || speed <= 0.0 {
        return true;
    }
    let c = Point2::new(circle.cx, circle.cy);
    let along = velocity / speed;
    let start = circle.r + WAY_FREE_M;
    let end = (robot_at - c).dot(&along).min(speed * WAY_S);
    let steps = ((end - start) / WAY_STEP_M).ceil().max(0.0) as usize;
    (0..=steps).all(|k| {
        let d = (start + k as f64 * WAY_STEP_M).min(end.max(start));
        map.unhit_clearance(&(c + along * d), t_s) >= WAY_FREE_M
    })
}

/// The ring beyond a track's circle that must be (nearly) free of map cells for the track
/// to stand for a thing of its own, metres; and how many cells in it are too many.
pub(crate) const FREE_RING_M: f64 = 0.3;
pub(crate) const FREE_RING_CELLS: usize = 1;
/// Largest circle believed free-standing where the window cannot check its ring, metres.
pub(crate) const SMALL_OUTSIDE_MAX_R_M: f64 = 0.5;

/// Map cells within this distance of a moving track's circle are that mover's body: its
/// tracked disc and velocity stand for it, metres.
pub(crate) const MOVER_MASK_M: f64 = 0.15;

/// Tracked speeds below this are treated as zero (cluster centroids jitter as views change).
pub(crate) const VELOCITY_DEADBAND_MPS: f64 = 0.1;

/// A cell whose last return is older than this is memory, not what is in view, seconds.
const IN_VIEW_S: f64 = 0.15;

/// Whether what a track's circle (odometry frame) holds in view now came into space the map
/// had seen free: at least half its cells became occupied where a view half a second
/// before saw through ([`localmap::MapDisc::into_free`]). A person walking beside a wall qualifies; a
/// piece of that wall coming into view does not.
pub(crate) fn walked_into_free_space(map: &localmap::LocalMap, circle: &Circle, t_s: f64) -> bool {
    let c = Point2::new(circle.cx, circle.cy);
    let (mut into_free, mut other) = (0usize, 0usize);
    for d in map.discs(t_s) {
        if d.age_s <= IN_VIEW_S && (d.centre_odom - c).norm() <= circle.r {
            if d.into_free {
                into_free += 1;
            } else {
                other += 1;
            }
        }
    }
    into_free > 0 && other <= into_free
}

/// How soon a mover may reach a car's footprint for the car to hold its line still, seconds:
/// a car cannot step aside, and in this time it cannot drive clear of a walker either.
const ARRIVES_WITHIN_S: f64 = 0.3;

/// A car's inputs `(omega, v)` with `v` zeroed where driving on would close on something
/// moving that touches the footprint at `p` or reaches it within [`ARRIVES_WITHIN_S`] (discs
/// inflated by the footprint and `margin_m`, odometry frame). A car cannot step aside, and
/// whichever way it drove then, an estimate a walker's width off could be closing on it.
pub(crate) fn car_held_for_movers(
    u: &Vector2<f64>,
    discs: &[(CircleBarrier, Vector2<f64>)],
    p: &Point2<f64>,
    theta: f64,
    margin_m: f64,
) -> Vector2<f64> {
    let driving = Vector2::new(theta.cos(), theta.sin()) * u.y;
    let closes = discs.iter().any(|(d, v_o)| {
        if v_o.norm() < VELOCITY_DEADBAND_MPS {
            return false;
        }
        let away = p - d.centre_odom;
        let distance = away.norm();
        let gap = distance - (d.radius_m - margin_m);
        let closing_mps = if distance > 0.0 {
            v_o.dot(&away) / distance
        } else {
            v_o.norm()
        };
        let arriving = gap <= 0.0 || closing_mps > 0.0 && gap < closing_mps * ARRIVES_WITHIN_S;
        arriving && driving.dot(&away) < 0.0
    });
    if closes {
        Vector2::new(u.x, 0.0)
    } else {
        *u
    }
}

/// A mover lost from view this near the footprint may be anywhere round it, metres.
const LOST_NEAR_M: f64 = 0.1;
/// The longest a mover lost against the body holds the robot, seconds.
const LOST_HOLD_MAX_S: f64 = 3.0;

/// Whether a trusted mover (`trusted`: seen whole on free ground) is lost from view against
/// the footprint of radius `radius_m` at `p`: unseen now, its circle (coasted on, or where it
/// was last seen) within [`LOST_NEAR_M`] of the footprint, and unseen for less than it takes
/// at its last speed to pass through. Inside the lidar's blind range, where it is is a guess
/// a few tenths of a metre off, and any motion may close on it: the robot stands until it is
/// seen again or has had the time to pass (run into where it stands, it is not at fault).
pub(crate) fn lost_against_body(
    tracks: &[Track],
    trusted: &HashSet<u64>,
    min_updates: u32,
    p: &Point2<f64>,
    radius_m: f64,
    t_s: f64,
) -> bool {
    tracks.iter().any(|t| {
        let speed = Vector2::new(t.state[2], t.state[3]).norm();
        let reach_m = t.circle.r + radius_m;
        t.remembered
            && t.updates >= min_updates
            && trusted.contains(&t.id)
            && speed >= VELOCITY_DEADBAND_MPS
            && t_s - t.last_seen_s <= (2.0 * reach_m / speed).min(LOST_HOLD_MAX_S)
            && (p - Point2::new(t.circle.cx, t.circle.cy)).norm() < reach_m + LOST_NEAR_M
    })
}

/// A mover this near the robot's footprint holds it up: waiting for it is no stall, metres.
const HELD_UP_M: f64 = 1.5;

/// Whether something moving (not a peer of the fleet) is within [`HELD_UP_M`] of the
/// footprint of radius `radius_m` at `p`: the robot waits, dodges or is pushed back. A
/// circle round the robot's own centre is the walls round it fitted as one (their estimate
/// sliding as the view changes), not a mover beside it: it holds nothing up.
pub(crate) fn holds_up(obstacles: &[PerceivedObstacle], p: &Point2<f64>, radius_m: f64) -> bool {
    obstacles.iter().any(|o| {
        let from_centre_m = (p - Point2::new(o.circle.cx, o.circle.cy)).norm();
        o.track_id & PEER_TRACK_BIT == 0
            && !o.is_map_cell()
            && o.velocity.norm() >= safety::sweep::SWEEP_MIN_MPS
            && from_centre_m >= o.circle.r
            && from_centre_m <= o.circle.r + radius_m + HELD_UP_M
    })
}

/// The swept paths of one robot's movers: which tracks have one this frame, and the side the
/// robot leaves each by (kept while the track sweeps).
#[derive(Clone, Debug, Default)]
pub(crate) struct Sweeps {
    /// This frame's tracks whose swept path is a barrier (whole movers, fast enough).
    pub(crate) ids: HashSet<u64>,
    /// The side (+1 left, -1 right of the mover) the robot leaves each path by.
    sides: HashMap<u64, f64>,
}

impl Sweeps {
    /// The CBF conditions of the swept paths for a single integrator at `p` whose nominal
    /// is `toward`: `discs` are the keep-outs (with velocities) of `obstacles`, `free` says
    /// whether the map leaves room at a point. The robot leaves by the side it is on unless
    /// only the other has room (another obstacle stands there), and keeps to that side.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn single_integrator_constraints(
        &mut self,
        discs: &[(CircleBarrier, Vector2<f64>)],
        obstacles: &[PerceivedObstacle],
        p: &Point2<f64>,
        toward: &Vector2<f64>,
        escape_mps: f64,
        alpha: f64,
        free: impl Fn(&Point2<f64>) -> bool,
        out: &mut Vec<InputConstraint>,
    ) {
        let ids = &self.ids;
        self.sides.retain(|id, _| ids.contains(id));
        for (k, ((disc, v_o), o)) in discs.iter().zip(obstacles).enumerate() {
            if o.is_map_cell() || !self.ids.contains(&o.track_id) {
                continue;
            }
            let path = SweptPath {
                centre_odom: disc.centre_odom,
                velocity_mps: *v_o,
                radius_m: disc.radius_m,
                escape_mps,
            };
            let room = |side: f64| {
                path.escape_point(p, side).is_some_and(|q| {
                    free(&q)
                        && discs
                            .iter()
                            .enumerate()
                            .all(|(j, (d, _))| j == k || d.h(&q) > 0.0)
                })
            };
            let side = match self.sides.get(&o.track_id) {
                Some(side) => *side,
                None => match path.choose_side(p, toward, room) {
                    Some(side) => *self.sides.entry(o.track_id).or_insert(side),
                    None => continue,
                },
            };
            out.extend(path.constraint_on_side(p, side, alpha));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walker(centre: [f64; 2], velocity: [f64; 2]) -> PerceivedObstacle {
        PerceivedObstacle {
            circle: Circle {
                cx: centre[0],
                cy: centre[1],
                r: 0.2,
            },
            velocity: Vector2::from(velocity),
            track_id: 7,
            velocity_cov: nalgebra::Matrix2::zeros(),
            remembered: false,
            updates: 20,
            hull: Vec::new(),
        }
    }

    fn disc(o: &PerceivedObstacle) -> (CircleBarrier, Vector2<f64>) {
        (
            CircleBarrier {
                centre_odom: Point2::new(o.circle.cx, o.circle.cy),
                radius_m: o.circle.r + 0.3,
            },
            o.velocity,
        )
    }

    #[test]
    fn a_mover_beside_the_robot_holds_it_up_and_the_walls_round_it_do_not() {
        let p = Point2::new(0.0, 0.0);
        let beside = walker([1.0, 0.0], [-0.8, 0.0]);
        assert!(holds_up(std::slice::from_ref(&beside), &p, 0.25));
        let standing = walker([1.0, 0.0], [0.0, 0.0]);
        assert!(!holds_up(&[standing], &p, 0.25));
        let far = walker([3.0, 0.0], [-0.8, 0.0]);
        assert!(!holds_up(&[far], &p, 0.25));
        // A passage's walls fitted as one circle round the robot, its estimate sliding.
        let walls = PerceivedObstacle {
            circle: Circle {
                cx: 0.4,
                cy: -0.2,
                r: 2.5,
            },
            ..beside
        };
        assert!(!holds_up(&[walls], &p, 0.25));
    }

    #[test]
    fn the_robot_leaves_by_the_side_with_room_and_keeps_to_it() {
        // A walker at 1 m/s along -x at a robot a little to its right (+y), with a person
        // standing just beside the robot on that side: it leaves by the left (-y), the walker
        // far enough off for it to cross in time.
        let w = walker([5.0, 0.0], [-1.0, 0.0]);
        let person = PerceivedObstacle {
            track_id: 8,
            velocity: Vector2::zeros(),
            ..walker([0.0, 0.9], [0.0, 0.0])
        };
        let obstacles = [w.clone(), person.clone()];
        let discs = [disc(&w), disc(&person)];
        let mut sweeps = Sweeps {
            ids: [7].into_iter().collect(),
            ..Sweeps::default()
        };
        let p = Point2::new(0.0, 0.05);
        let mut out = Vec::new();
        let free = |_: &Point2<f64>| true;
        sweeps.single_integrator_constraints(
            &discs,
            &obstacles,
            &p,
            &Vector2::zeros(),
            0.25,
            1.0,
            free,
            &mut out,
        );
        assert_eq!(out.len(), 1, "only the walker sweeps");
        assert!(out[0].normal.y < 0.0, "leaves by -y: {:?}", out[0]);
        // Kept: once it stands on the other side of the line, still -y.
        out.clear();
        let across = Point2::new(0.0, -0.1);
        sweeps.single_integrator_constraints(
            &discs,
            &obstacles,
            &across,
            &Vector2::zeros(),
            0.25,
            1.0,
            free,
            &mut out,
        );
        assert!(out[0].normal.y < 0.0, "{:?}", out[0]);
        // Without the person it would have left by its own side (+y).
        let mut alone = Sweeps {
            ids: [7].into_iter().collect(),
            ..Sweeps::default()
        };
        out.clear();
        alone.single_integrator_constraints(
            &discs[..1],
            &obstacles[..1],
            &p,
            &Vector2::zeros(),
            0.25,
            1.0,
            free,
            &mut out,
        );
        assert!(out[0].normal.y > 0.0, "{:?}", out[0]);
    }

    #[test]
    fn a_car_does_not_drive_toward_a_walker_about_to_reach_it() {
        // Car at the origin facing +x; a walker 0.1 m beyond contact at +x, 45 degrees to the
        // side, coming at 1 m/s: it arrives in ~0.1 s.
        let p = Point2::new(0.0, 0.0);
        let w = walker([0.45, 0.45], [-0.7, -0.7]);
        let (d, v) = disc(&w);
        let d = CircleBarrier {
            radius_m: (d.centre_odom - p).norm() - 0.1 + 0.05,
            ..d
        };
        let discs = [(d, v)];
        let forward = Vector2::new(0.3, 0.5);
        assert_eq!(car_held_for_movers(&forward, &discs, &p, 0.0, 0.05).y, 0.0);
        assert_eq!(car_held_for_movers(&forward, &discs, &p, 0.0, 0.05).x, 0.3);
        // Backing away from it is kept; so is driving on when it walks away or stands still.
        let back = Vector2::new(0.0, -0.5);
        assert_eq!(car_held_for_movers(&back, &discs, &p, 0.0, 0.05), back);
        let leaving = [(d, -v)];
        assert_eq!(
            car_held_for_movers(&forward, &leaving, &p, 0.0, 0.05),
            forward
        );
        let standing = [(d, Vector2::zeros())];
        assert_eq!(
            car_held_for_movers(&forward, &standing, &p, 0.0, 0.05),
            forward
        );
        // Still 1 m beyond contact it is not yet reaching the car.
        let far = [(
            CircleBarrier {
                radius_m: d.radius_m - 1.0,
                ..d
            },
            v,
        )];
        assert_eq!(car_held_for_movers(&forward, &far, &p, 0.0, 0.05), forward);
    }

    /// A walker at 0.5 m/s (too slow to coast) seen reaching a robot at the origin, then lost.
    fn walker_lost_at_the_body(trusted: bool) -> (crate::tracking::Tracker, HashSet<u64>) {
        use crate::tracking::{Detection, Tracker, TrackerConfig};
        let mut tracker = Tracker::new(TrackerConfig::default());
        for k in 0..30 {
            let x = -2.0 + 0.5 * k as f64 * 0.05;
            let d = Detection {
                centroid: Vector2::new(x, 0.0),
                circle: Circle {
                    cx: x,
                    cy: 0.0,
                    r: 0.2,
                },
            };
            tracker.update(k as f64 * 0.05, &[d], |_| true);
        }
        tracker.update(1.5, &[], |_| false);
        let ids: HashSet<u64> = tracker
            .tracks()
            .iter()
            .map(|t| t.id)
            .filter(|_| trusted)
            .collect();
        (tracker, ids)
    }

    #[test]
    fn a_mover_lost_against_the_body_holds_the_robot_while_it_can_pass() {
        let (tracker, trusted) = walker_lost_at_the_body(true);
        let t = &tracker.tracks()[0];
        assert!(t.remembered && !t.coasting, "{t:?}");
        let lost = |p: Point2<f64>, t_s: f64| {
            lost_against_body(tracker.tracks(), &trusted, 3, &p, 0.3, t_s)
        };
        // A footprint just beyond the circle it was last seen with, 0.05 m off.
        let near = Point2::new(t.circle.cx + t.circle.r + 0.3 + 0.05, 0.0);
        assert!(lost(near, 1.5));
        // Held while it can pass through the footprint at the speed estimated (about
        // 2 (0.2 + 0.3) m at 0.5 m/s), not after.
        let speed = Vector2::new(t.state[2], t.state[3]).norm();
        let pass_s = 2.0 * (t.circle.r + 0.3) / speed;
        assert!((1.5..=3.0).contains(&pass_s), "{pass_s} s at {speed} m/s");
        assert!(lost(near, t.last_seen_s + 0.95 * pass_s));
        assert!(!lost(near, t.last_seen_s + 1.05 * pass_s));
        // Not near the footprint.
        let beyond = Point2::new(t.circle.cx + t.circle.r + 0.3 + 0.2, 0.0);
        assert!(!lost(beyond, 1.5));
        // A track not trusted as a mover (a piece of wall sliding as the view changes).
        let (tracker, trusted) = walker_lost_at_the_body(false);
        assert!(!lost_against_body(
            tracker.tracks(),
            &trusted,
            3,
            &near,
            0.3,
            1.5
        ));
    }
}
