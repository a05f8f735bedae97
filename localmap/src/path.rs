//! A way through the map for the nominal controller: a breadth-first wave from the goal over
//! a coarse grid of the window, obstacles grown by the footprint, and a carrot on it.
//!
//! The barriers keep the robot safe whatever the nominal asks; this only keeps the nominal
//! from pulling the robot into a corner a corridor bends round (an L, a doorway off its
//! line) where a filter alone stops. Space never seen counts as free.

use crate::map::LocalMap;
use nalgebra::Point2;
use std::collections::VecDeque;

/// The guidance grid's cell, metres.
pub const PATH_CELL_M: f64 = 0.1;

/// Reusable buffers of the search, and the way last taken.
#[derive(Clone, Debug, Default)]
pub struct PathFinder {
    blocked: Vec<bool>,
    distance: Vec<u32>,
    queue: VecDeque<u32>,
    /// The goal and the length of the way [`PathFinder::steady_carrot`] last took, metres.
    last_way: Option<(Point2<f64>, f64)>,
    /// The goal and the way left to it from the robot as last found (see
    /// [`PathFinder::remaining_m`]).
    remaining: Option<(Point2<f64>, f64)>,
}

const UNREACHED: u32 = u32::MAX;

/// A way found through the grid.
#[derive(Clone, Copy, Debug)]
struct Way {
    /// The point `carrot_m` along it, odometry frame.
    carrot: Point2<f64>,
    /// Its length in the window, to the goal or to where the line to it leaves the window,
    /// metres.
    length_m: f64,
    /// That, and the rest of the line beyond the window, metres.
    remaining_m: f64,
}

/// A way this much longer than the last one taken (to the same goal) is checked half a
/// guidance cell looser before it is taken, metres: a gap about as wide as the footprint
/// opens and closes on the grid with the lidar's noise, and the way flipped between through
/// it and round.
pub const WAY_GROWTH_M: f64 = 1.0;

impl PathFinder {
    /// The point `carrot_m` along the shortest way from `robot` to `goal` (odometry frame)
    /// through cells at least `footprint_m` from every kept obstacle and outside every disc
    /// of `discs` (odometry frame centre and radius, already grown by the footprint); None
    /// when no way is known (the goal walled off in the window, or occupied).
    #[allow(clippy::too_many_arguments)]
    pub fn carrot(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        footprint_m: f64,
        carrot_m: f64,
        now_s: f64,
    ) -> Option<Point2<f64>> {
        let way = self.way(map, discs, robot, goal, footprint_m, carrot_m, now_s);
        self.remaining = way.map(|w| (*goal, w.remaining_m));
        way.map(|w| w.carrot)
    }

    /// The way left from the robot to `goal` as the last search found it, metres: along
    /// the wave to the goal, or to where the line to it leaves the window and on along the
    /// line. None when that search was for another goal or found no way. A detour round a
    /// block shortens it while the straight-line distance stays.
    pub fn remaining_m(&self, goal: &Point2<f64>) -> Option<f64> {
        self.remaining.filter(|(g, _)| g == goal).map(|(_, m)| m)
    }

    /// As [`PathFinder::carrot`], steady from one call to the next: when the way to the
    /// same goal comes out more than [`WAY_GROWTH_M`] longer than the one taken last (or
    /// none is found), the search runs again with the footprint half a guidance cell
    /// smaller, and its way is taken if it is not that much longer. The barriers decide
    /// where the robot fits; this only keeps the nominal from turning back and forth.
    #[allow(clippy::too_many_arguments)]
    pub fn steady_carrot(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        footprint_m: f64,
        carrot_m: f64,
        now_s: f64,
    ) -> Option<Point2<f64>> {
        let tight = self.way(map, discs, robot, goal, footprint_m, carrot_m, now_s);
        let last = self.last_way.filter(|(g, _)| g == goal).map(|(_, l)| l);
        let grew =
            |way: &Option<Way>, last: f64| way.is_none_or(|w| w.length_m > last + WAY_GROWTH_M);
        let chosen = match last {
            Some(last) if grew(&tight, last) => {
                let loose_m = footprint_m - 0.5 * PATH_CELL_M;
                let loose = self.way(map, discs, robot, goal, loose_m, carrot_m, now_s);
                if grew(&loose, last) {
                    tight
                } else {
                    loose
                }
            }
            _ => tight,
        };
        self.last_way = chosen.map(|w| (*goal, w.length_m));
        self.remaining = chosen.map(|w| (*goal, w.remaining_m));
        chosen.map(|w| w.carrot)
    }

    /// The carrot and the way from the robot.
    #[allow(clippy::too_many_arguments)]
    fn way(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        footprint_m: f64,
        carrot_m: f64,
        now_s: f64,
    ) -> Option<Way> {
        let extent = map.config().extent_m;
        let n = ((extent / PATH_CELL_M).floor() as usize).max(3);
        let origin = Point2::new(robot.x - 0.5 * extent, robot.y - 0.5 * extent);
        let cell = |p: &Point2<f64>| -> (i64, i64) {
            (
                ((p.x - origin.x) / PATH_CELL_M).floor() as i64,
                ((p.y - origin.y) / PATH_CELL_M).floor() as i64,
            )
        };
        let ni = n as i64;
        let index = |(x, y): (i64, i64)| (y * ni + x) as usize;
        let inside = |(x, y): (i64, i64)| (0..ni).contains(&x) && (0..ni).contains(&y);
        let centre = |(x, y): (i64, i64)| {
            Point2::new(
                origin.x + (x as f64 + 0.5) * PATH_CELL_M,
                origin.y + (y as f64 + 0.5) * PATH_CELL_M,
            )
        };
        self.blocked.clear();
        self.blocked.resize(n * n, false);
        let grown = map
            .discs(now_s)
            .map(|d| (d.centre_odom, d.radius_m + footprint_m))
            .chain(discs.iter().copied());
        for (c, r) in grown {
            let (cx, cy) = cell(&c);
            let k = (r / PATH_CELL_M).ceil() as i64 + 1;
            for y in cy - k..=cy + k {
                for x in cx - k..=cx + k {
                    if inside((x, y)) && (centre((x, y)) - c).norm() < r {
                        self.blocked[index((x, y))] = true;
                    }
                }
            }
        }
        // The goal, or where the line to it leaves the window.
        let half = 0.5 * extent - PATH_CELL_M;
        let to_goal = goal - robot;
        let scale = (half / to_goal.x.abs().max(to_goal.y.abs()).max(1e-9)).min(1.0);
        let target = cell(&(robot + to_goal * scale));
        let start = cell(robot);
        if !inside(target) || !inside(start) {
            return None;
        }
        // A goal in the window that is occupied (something stands on it) has no way to it:
        // the robot waits facing it. Where the line leaves the window, the nearest free cell.
        let seed = if scale >= 1.0 {
            (!self.blocked[index(target)]).then_some(target)?
        } else {
            self.nearest_free(target, n, 20)?
        };
        self.distance.clear();
        self.distance.resize(n * n, UNREACHED);
        self.queue.clear();
        self.distance[index(seed)] = 0;
        self.queue.push_back(index(seed) as u32);
        while let Some(i) = self.queue.pop_front() {
            let (x, y) = ((i as usize % n) as i64, (i as usize / n) as i64);
            let next = self.distance[i as usize] + 1;
            for (dx, dy) in STEPS {
                let c = (x + dx, y + dy);
                if inside(c) {
                    let j = index(c);
                    if !self.blocked[j] && self.distance[j] == UNREACHED {
                        self.distance[j] = next;
                        self.queue.push_back(j as u32);
                    }
                }
            }
        }
        // From the robot (or the nearest reached cell: it may stand in its own margin), down
        // the wave for `carrot_m`.
        let margin_cells = (footprint_m / PATH_CELL_M).ceil() as i64 + 1;
        let mut at = self.nearest_reached(start, n, margin_cells)?;
        let length_m = f64::from(self.distance[index(at)]) * PATH_CELL_M;
        let mut walked = 0.0;
        while walked < carrot_m && self.distance[index(at)] > 0 {
            let here = self.distance[index(at)];
            let step = STEPS
                .iter()
                .map(|(dx, dy)| (at.0 + dx, at.1 + dy))
                .filter(|c| inside(*c) && self.distance[index(*c)] < here)
                .min_by_key(|c| {
                    (
                        self.distance[index(*c)],
                        (c.0 - at.0).abs() + (c.1 - at.1).abs(),
                    )
                })?;
            walked += PATH_CELL_M * (((step.0 - at.0).abs() + (step.1 - at.1).abs()) as f64).sqrt();
            at = step;
        }
        Some(Way {
            carrot: centre(at),
            length_m,
            remaining_m: length_m + (1.0 - scale) * to_goal.norm(),
        })
    }

    /// The nearest unblocked cell to `c`, searching rings outward.
    fn nearest_free(&self, c: (i64, i64), n: usize, rings: i64) -> Option<(i64, i64)> {
        self.nearest(c, n, rings, |i| !self.blocked[i])
    }

    /// The nearest cell the wave reached.
    fn nearest_reached(&self, c: (i64, i64), n: usize, rings: i64) -> Option<(i64, i64)> {
        self.nearest(c, n, rings, |i| self.distance[i] != UNREACHED)
    }

    fn nearest(
        &self,
        c: (i64, i64),
        n: usize,
        rings: i64,
        ok: impl Fn(usize) -> bool,
    ) -> Option<(i64, i64)> {
        let ni = n as i64;
        for ring in 0..ni.min(rings) {
            for y in c.1 - ring..=c.1 + ring {
                for x in c.0 - ring..=c.0 + ring {
                    let on_ring = (x - c.0).abs() == ring || (y - c.1).abs() == ring;
                    if on_ring
                        && (0..ni).contains(&x)
                        && (0..ni).contains(&y)
                        && ok((y * ni + x) as usize)
                    {
                        return Some((x, y));
                    }
                }
            }
        }
        None
    }
}

/// The eight neighbours, straight ones first.
const STEPS: [(i64, i64); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{BoxObstacle, SceneLidar};
    use crate::MapConfig;
    use nalgebra::{Isometry2, Vector2};

    fn mapped(boxes: &[BoxObstacle], at: Isometry2<f64>) -> LocalMap {
        let lidar = SceneLidar::humanoid();
        let mut map = LocalMap::new(MapConfig::default());
        let mut points = Vec::new();
        for i in 0..3 {
            points.clear();
            lidar.scan(boxes, &at, &mut points);
            map.update(&points, &at, [0.0, 0.0, 1.2], i as f64 * 0.05);
        }
        map
    }

    #[test]
    fn the_carrot_leads_round_a_wall_not_into_it() {
        // A wall across the way from y = -2 to 0.6: the goal straight behind it.
        let wall = BoxObstacle {
            x: [1.5, 1.7],
            y: [-2.0, 0.6],
            height_m: 2.0,
        };
        let map = mapped(&[wall], Isometry2::new(Vector2::zeros(), 0.0));
        let mut finder = PathFinder::default();
        let carrot = finder
            .carrot(
                &map,
                &[],
                &Point2::origin(),
                &Point2::new(3.0, 0.0),
                0.3,
                1.0,
                0.1,
            )
            .unwrap();
        // The way goes up round the wall's open end, not straight at it.
        assert!(carrot.y > 0.3, "{carrot:?}");
        // With nothing in the way it points at the goal.
        let empty = mapped(&[], Isometry2::new(Vector2::zeros(), 0.0));
        let carrot = finder
            .carrot(
                &empty,
                &[],
                &Point2::origin(),
                &Point2::new(3.0, 0.0),
                0.3,
                1.0,
                0.1,
            )
            .unwrap();
        assert!(carrot.y.abs() < 0.11 && carrot.x > 0.8, "{carrot:?}");
    }

    #[test]
    fn a_goal_outside_a_closed_room_has_no_way() {
        // The robot stands in a closed room; every wall is in view from inside.
        let room = [
            BoxObstacle {
                x: [-1.5, -1.3],
                y: [-1.5, 1.5],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [1.3, 1.5],
                y: [-1.5, 1.5],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [-1.5, 1.5],
                y: [1.3, 1.5],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [-1.5, 1.5],
                y: [-1.5, -1.3],
                height_m: 2.0,
            },
        ];
        let map = mapped(&room, Isometry2::new(Vector2::zeros(), 0.0));
        let mut finder = PathFinder::default();
        let way = finder.carrot(
            &map,
            &[],
            &Point2::origin(),
            &Point2::new(3.0, 0.0),
            0.3,
            1.0,
            0.1,
        );
        assert_eq!(way, None);
        // A goal in the room has one.
        let way = finder.carrot(
            &map,
            &[],
            &Point2::origin(),
            &Point2::new(0.8, 0.5),
            0.3,
            1.0,
            0.1,
        );
        assert!(way.is_some());
    }

    /// Contract: the way left is the wave's length round what stands, plus the line on past
    /// the window; it belongs to the goal it was found for, and none is given without a way.
    #[test]
    fn the_way_left_goes_round_the_wall_and_on_past_the_window() {
        let map = wall_with_gap(0.0);
        let mut finder = PathFinder::default();
        let goal = Point2::new(3.0, 0.0);
        finder.carrot(&map, &[], &Point2::origin(), &goal, 0.3, 1.0, 0.1);
        let round = finder.remaining_m(&goal).unwrap();
        // Round the wall's end (2.5 m off the line) is well over the straight 3 m.
        assert!(round > 5.0, "{round}");
        assert_eq!(finder.remaining_m(&Point2::new(3.0, 0.1)), None);
        // A goal 20 m off along an empty line: to the window's edge and on.
        let empty = mapped(&[], Isometry2::new(Vector2::zeros(), 0.0));
        let far = Point2::new(20.0, 0.0);
        finder.carrot(&empty, &[], &Point2::origin(), &far, 0.3, 1.0, 0.1);
        let left = finder.remaining_m(&far).unwrap();
        assert!((left - 20.0).abs() < 0.2, "{left}");
        // No way (something stands on the goal): none.
        let near = Point2::new(2.0, 0.0);
        assert!(finder
            .carrot(
                &empty,
                &[(near, 0.5)],
                &Point2::origin(),
                &near,
                0.3,
                1.0,
                0.1
            )
            .is_none());
        assert_eq!(finder.remaining_m(&near), None);
        assert_eq!(finder.remaining_m(&far), None);
    }

    /// A wall across the way at x = 1.5..1.7 with a gap `gap_m` wide about y = 0 (none at
    /// 0), the goal behind it at (3, 0).
    fn wall_with_gap(gap_m: f64) -> LocalMap {
        let half = 0.5 * gap_m;
        let walls = [
            BoxObstacle {
                x: [1.5, 1.7],
                y: [-2.5, -half],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [1.5, 1.7],
                y: [half, 2.5],
                height_m: 2.0,
            },
        ];
        mapped(&walls, Isometry2::new(Vector2::zeros(), 0.0))
    }

    /// Contract: the steady carrot keeps a way through a gap the grid closes at the
    /// footprint but not half a cell looser, once it was taken; a fresh search (or a gap
    /// that closes for good) goes round.
    #[test]
    fn the_steady_carrot_keeps_a_way_through_a_gap_the_grid_flickers_shut() {
        let goal = Point2::new(3.0, 0.0);
        let steady = |finder: &mut PathFinder, map: &LocalMap| {
            finder
                .steady_carrot(map, &[], &Point2::origin(), &goal, 0.3, 1.0, 0.1)
                .unwrap()
        };
        let through = |c: Point2<f64>| c.x > 0.9 && c.y.abs() < 0.15;
        let (open, flickered, shut) = (wall_with_gap(0.8), wall_with_gap(0.72), wall_with_gap(0.0));
        // Fresh, the flickered gap is closed at the footprint: the way goes round.
        let mut fresh = PathFinder::default();
        assert!(!through(steady(&mut fresh, &flickered)));
        // Taken through the open gap, the way stays through it when the gap flickers.
        let mut finder = PathFinder::default();
        assert!(through(steady(&mut finder, &open)));
        assert!(through(steady(&mut finder, &flickered)));
        assert!(through(steady(&mut finder, &flickered)));
        // Shut for good, it goes round, and then the flickered gap is a fresh search's.
        assert!(!through(steady(&mut finder, &shut)));
        assert!(!through(steady(&mut finder, &flickered)));
        // The plain carrot has no memory.
        let plain = finder
            .carrot(&open, &[], &Point2::origin(), &goal, 0.3, 1.0, 0.1)
            .unwrap();
        assert!(through(plain));
        let plain = finder
            .carrot(&flickered, &[], &Point2::origin(), &goal, 0.3, 1.0, 0.1)
            .unwrap();
        assert!(!through(plain));
    }
}
