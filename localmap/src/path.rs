//! A way through the map for the nominal controller: the cheapest way over a fine grid fixed
//! in the odometry frame, through what the barriers leave open, and a carrot on it.
//!
//! A cell is blocked when its centre lies within an obstacle's keep-out, the disc the
//! barriers keep the robot's centre out of: a way found is one the filter lets through, and
//! a gap the lidar sees open is open on the grid. Steps near a keep-out cost more, so the way
//! runs down the middle of a gap, and steps on the way last taken cost less, so the way is
//! kept while it stays open instead of flipping with the lidar's noise. Space never seen
//! counts as free.

use crate::map::LocalMap;
use nalgebra::Point2;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

/// The guidance grid's cell, metres: half the margin a passage of keep-out + 0.1 m leaves
/// each side, so that such a passage always holds a row of free cell centres.
pub const PATH_CELL_M: f64 = 0.05;

/// Clearance beyond the keep-out within which a step costs more, metres.
pub const CENTRING_M: f64 = 0.2;

/// What a step at a keep-out's edge costs beyond one in the open, as a share of it: enough
/// to run down the middle of a gap, not so much that a narrow passage looks longer than
/// the way round it by more than the time it takes.
const CENTRING_SHARE: f64 = 0.5;

/// A step onto the way last taken costs this share less: the other way must be this share
/// shorter before the robot turns to it.
pub const KEPT_WAY_DISCOUNT: f64 = 0.25;

/// The way last taken stays open until something reaches this far into the keep-out over
/// it, metres: the lidar's noise and a track's breathing close a gap about as wide as the
/// keep-out for a frame and open it the next, and the way flipped with them.
pub const KEPT_WAY_TOLERANCE_M: f64 = 0.03;

/// A straight and a diagonal step's cost in the open.
const STRAIGHT: u32 = 100;
const DIAGONAL: u32 = 141;

/// Reusable buffers of the search, and the way last taken.
#[derive(Clone, Debug, Default)]
pub struct PathFinder {
    blocked: Vec<bool>,
    /// Cells (chessboard) to the nearest blocked cell, up to the centring band.
    near: Vec<u8>,
    cost: Vec<u32>,
    parent: Vec<u32>,
    on_kept_way: Vec<bool>,
    heap: BinaryHeap<Reverse<(u32, u32)>>,
    queue: VecDeque<u32>,
    /// The goal and the cells (odometry lattice) of the way last taken by
    /// [`PathFinder::steady_carrot`].
    kept: Option<(Point2<f64>, Vec<LatticeCell>)>,
    /// The goal and the way left to it from the robot as last found (see
    /// [`PathFinder::remaining_m`]).
    remaining: Option<(Point2<f64>, f64)>,
    /// Steps near a keep-out cost no more (see [`PathFinder::uncentred`]).
    uncentred: bool,
}

const UNREACHED: u32 = u32::MAX;

/// A way found through the grid.
#[derive(Clone, Debug)]
struct Way {
    /// The point `carrot_m` along it, odometry frame.
    carrot: Point2<f64>,
    /// Its length in the window (to the goal or to where the line to it leaves the
    /// window), and the rest of the line beyond the window, metres.
    remaining_m: f64,
    /// Its cells, odometry lattice, from the robot on.
    cells: Vec<(i64, i64)>,
}

/// A cell of the lattice fixed in the odometry frame (its index along x and y).
type LatticeCell = (i64, i64);

/// Where a search ends.
#[derive(Clone, Copy, Debug)]
enum Target {
    /// The goal's cell, in the window.
    Cell((i64, i64)),
    /// A goal beyond the window, odometry frame.
    Beyond(Point2<f64>),
}

/// The window of the grid this search runs on: `n` cells a side from lattice cell `origin`.
#[derive(Clone, Copy, Debug)]
struct Window {
    origin: (i64, i64),
    n: i64,
}

impl Window {
    fn around(p: &Point2<f64>, extent_m: f64) -> Self {
        let n = ((extent_m / PATH_CELL_M).floor() as i64).max(3);
        let lattice = |v: f64| ((v - 0.5 * extent_m) / PATH_CELL_M).floor() as i64;
        Self {
            origin: (lattice(p.x), lattice(p.y)),
            n,
        }
    }

    /// The window's cell holding `p` (perhaps outside it).
    fn cell(&self, p: &Point2<f64>) -> (i64, i64) {
        (
            (p.x / PATH_CELL_M).floor() as i64 - self.origin.0,
            (p.y / PATH_CELL_M).floor() as i64 - self.origin.1,
        )
    }

    fn centre(&self, (x, y): (i64, i64)) -> Point2<f64> {
        Point2::new(
            ((self.origin.0 + x) as f64 + 0.5) * PATH_CELL_M,
            ((self.origin.1 + y) as f64 + 0.5) * PATH_CELL_M,
        )
    }

    fn inside(&self, (x, y): (i64, i64)) -> bool {
        (0..self.n).contains(&x) && (0..self.n).contains(&y)
    }

    fn index(&self, (x, y): (i64, i64)) -> usize {
        (y * self.n + x) as usize
    }

    fn at(&self, i: usize) -> (i64, i64) {
        (i as i64 % self.n, i as i64 / self.n)
    }

    fn lattice_of(&self, (x, y): (i64, i64)) -> (i64, i64) {
        (x + self.origin.0, y + self.origin.1)
    }

    fn window_of(&self, (x, y): (i64, i64)) -> (i64, i64) {
        (x - self.origin.0, y - self.origin.1)
    }

    fn cells(&self) -> usize {
        (self.n * self.n) as usize
    }
}

impl PathFinder {
    /// A finder whose steps cost their length wherever they are: the shortest way, hugging
    /// what it passes. The onboard guard's: in charge it backs off and steps aside from what
    /// comes at it, and a way pulled off its line by a mover's trail took it across the
    /// mover's path (`link/runner_during_outage`).
    pub fn uncentred() -> Self {
        Self {
            uncentred: true,
            ..Self::default()
        }
    }

    /// The point `carrot_m` along the cheapest way from `robot` to `goal` (odometry frame)
    /// through cells whose centres lie at least `keep_out_m` from every kept cell's returns and
    /// outside every disc of `discs` (odometry frame centre and radius, already grown by the
    /// keep-out); None when no way is known (the goal walled off in the window, or occupied).
    #[allow(clippy::too_many_arguments)]
    pub fn carrot(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        keep_out_m: f64,
        carrot_m: f64,
        now_s: f64,
    ) -> Option<Point2<f64>> {
        let way = self.way(map, discs, robot, goal, keep_out_m, carrot_m, now_s, false);
        self.remaining = way.as_ref().map(|w| (*goal, w.remaining_m));
        way.map(|w| w.carrot)
    }

    /// The way left from the robot to `goal` as the last search found it, metres: along
    /// the way to the goal, or to where the line to it leaves the window and on along the
    /// line. None when that search was for another goal or found no way. A detour round a
    /// block shortens it while the straight-line distance stays.
    pub fn remaining_m(&self, goal: &Point2<f64>) -> Option<f64> {
        self.remaining.filter(|(g, _)| g == goal).map(|(_, m)| m)
    }

    /// As [`PathFinder::carrot`], committed from one call to the next: steps on the way
    /// last taken to the same goal cost [`KEPT_WAY_DISCOUNT`] less, so that way is kept
    /// while it stays open and no other is much shorter. The lattice is fixed in the
    /// odometry frame, so the way kept is the same cells as the robot moves.
    #[allow(clippy::too_many_arguments)]
    pub fn steady_carrot(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        keep_out_m: f64,
        carrot_m: f64,
        now_s: f64,
    ) -> Option<Point2<f64>> {
        let way = self.way(map, discs, robot, goal, keep_out_m, carrot_m, now_s, true);
        self.remaining = way.as_ref().map(|w| (*goal, w.remaining_m));
        let carrot = way.as_ref().map(|w| w.carrot);
        self.kept = way.map(|w| (*goal, w.cells));
        carrot
    }

    /// The carrot and the way from the robot.
    #[allow(clippy::too_many_arguments)]
    fn way(
        &mut self,
        map: &LocalMap,
        discs: &[(Point2<f64>, f64)],
        robot: &Point2<f64>,
        goal: &Point2<f64>,
        keep_out_m: f64,
        carrot_m: f64,
        now_s: f64,
        committed: bool,
    ) -> Option<Way> {
        let extent = map.config().extent_m;
        let window = Window::around(robot, extent);
        // Cells by the keep-out round where their returns lie, without their growth for
        // drift: that says where a surface out of sight may be by now, which the barriers
        // keep; counted here it closes a corridor seen down its length, whose far walls are
        // seen only at grazing angles, before the robot is near enough to see it open.
        let grown = map
            .discs(now_s)
            .map(|d| (d.centre_odom, keep_out_m))
            .chain(discs.iter().copied());
        self.mark_kept_way(&window, goal, committed);
        self.block(&window, grown);
        if !self.uncentred {
            self.measure_nearness(&window);
        }
        // The goal when it lies in the window; beyond it, the way leaves the window where
        // the way there and the straight line on to the goal are shortest together.
        let start = window.cell(robot);
        if !window.inside(start) {
            return None;
        }
        let goal_cell = window.cell(goal);
        let target = if window.inside(goal_cell) {
            // A goal that is occupied (something stands on it) has no way to it: the robot
            // waits facing it.
            (!self.blocked[window.index(goal_cell)]).then_some(Target::Cell(goal_cell))?
        } else {
            Target::Beyond(*goal)
        };
        // A robot pushed into a keep-out (the guard drove, a track grew) leaves it first.
        let rings = (keep_out_m / PATH_CELL_M).ceil() as i64 + 2;
        let start = self.nearest_free(&window, start, rings)?;
        let cells = self.search(&window, start, target)?;
        let beyond_m = match target {
            Target::Cell(_) => 0.0,
            Target::Beyond(g) => (window.centre(cells[cells.len() - 1]) - g).norm(),
        };
        let step_m = |a: (i64, i64), b: (i64, i64)| {
            PATH_CELL_M * (((a.0 - b.0).abs() + (a.1 - b.1).abs()) as f64).sqrt()
        };
        let length_m: f64 = cells.windows(2).map(|w| step_m(w[0], w[1])).sum();
        let mut walked = 0.0;
        let mut at = cells[0];
        for w in cells.windows(2) {
            if walked >= carrot_m {
                break;
            }
            walked += step_m(w[0], w[1]);
            at = w[1];
        }
        Some(Way {
            carrot: window.centre(at),
            remaining_m: length_m + beyond_m,
            cells: cells.into_iter().map(|c| window.lattice_of(c)).collect(),
        })
    }

    /// Blocks every cell whose centre lies inside one of `discs` (centre, radius).
    fn block(&mut self, window: &Window, discs: impl Iterator<Item = (Point2<f64>, f64)>) {
        self.blocked.clear();
        self.blocked.resize(window.cells(), false);
        for (c, r) in discs {
            let (cx, cy) = window.cell(&c);
            let k = (r / PATH_CELL_M).ceil() as i64 + 1;
            let r2 = r * r;
            let kept_r2 = (r - KEPT_WAY_TOLERANCE_M).max(0.0).powi(2);
            for y in (cy - k).max(0)..=(cy + k).min(window.n - 1) {
                for x in (cx - k).max(0)..=(cx + k).min(window.n - 1) {
                    let i = window.index((x, y));
                    let limit = if self.on_kept_way[i] { kept_r2 } else { r2 };
                    if (window.centre((x, y)) - c).norm_squared() < limit {
                        self.blocked[i] = true;
                    }
                }
            }
        }
    }

    /// How many cells each cell lies from the nearest blocked one, up to the centring band
    /// (a wave out from the blocked cells).
    fn measure_nearness(&mut self, window: &Window) {
        let band = (CENTRING_M / PATH_CELL_M).round() as u8;
        self.near.clear();
        self.near.resize(window.cells(), band);
        self.queue.clear();
        for (i, &b) in self.blocked.iter().enumerate() {
            if b {
                self.near[i] = 0;
                self.queue.push_back(i as u32);
            }
        }
        while let Some(i) = self.queue.pop_front() {
            let next = self.near[i as usize] + 1;
            if next >= band {
                continue;
            }
            let c = window.at(i as usize);
            for (dx, dy) in STEPS {
                let d = (c.0 + dx, c.1 + dy);
                if window.inside(d) && self.near[window.index(d)] > next {
                    self.near[window.index(d)] = next;
                    self.queue.push_back(window.index(d) as u32);
                }
            }
        }
    }

    fn mark_kept_way(&mut self, window: &Window, goal: &Point2<f64>, committed: bool) {
        self.on_kept_way.clear();
        self.on_kept_way.resize(window.cells(), false);
        let Some((_, cells)) = self.kept.as_ref().filter(|(g, _)| committed && g == goal) else {
            return;
        };
        for c in cells {
            let c = window.window_of(*c);
            if window.inside(c) {
                self.on_kept_way[window.index(c)] = true;
            }
        }
    }

    /// The cheapest way from `start` to `target` over free cells (A*, its heuristic the
    /// straight line at the kept way's discount, so it never overestimates).
    fn search(
        &mut self,
        window: &Window,
        start: (i64, i64),
        target: Target,
    ) -> Option<Vec<(i64, i64)>> {
        let band = u32::from((CENTRING_M / PATH_CELL_M).round() as u8).max(1);
        let centring = if self.uncentred { 0.0 } else { CENTRING_SHARE };
        let discount = 1.0 - KEPT_WAY_DISCOUNT;
        let aim = match target {
            Target::Cell(c) => window.centre(c),
            Target::Beyond(g) => g,
        };
        let per_m = f64::from(STRAIGHT) / PATH_CELL_M;
        let straight_on = |c: (i64, i64)| (window.centre(c) - aim).norm() * per_m;
        let heuristic = |c: (i64, i64)| (straight_on(c) * discount) as u32;
        let on_border =
            |(x, y): (i64, i64)| x == 0 || y == 0 || x == window.n - 1 || y == window.n - 1;
        self.cost.clear();
        self.cost.resize(window.cells(), UNREACHED);
        self.parent.clear();
        self.parent.resize(window.cells(), u32::MAX);
        self.heap.clear();
        let s = window.index(start);
        self.cost[s] = 0;
        self.heap.push(Reverse((heuristic(start), s as u32)));
        // The cell the way ends at, and its cost with the straight line on beyond the window.
        let mut end: Option<(u32, usize)> = None;
        while let Some(Reverse((f, i))) = self.heap.pop() {
            let i = i as usize;
            let here = self.cost[i];
            let c = window.at(i);
            if f > here.saturating_add(heuristic(c)) {
                continue;
            }
            if end.is_some_and(|(total, _)| f >= total) {
                break;
            }
            match target {
                Target::Cell(t) if t == c => {
                    end = Some((here, i));
                    break;
                }
                Target::Beyond(_) if on_border(c) => {
                    let total = here.saturating_add(straight_on(c) as u32);
                    if end.is_none_or(|(best, _)| total < best) {
                        end = Some((total, i));
                    }
                }
                _ => {}
            }
            for (k, (dx, dy)) in STEPS.iter().enumerate() {
                let d = (c.0 + dx, c.1 + dy);
                if !window.inside(d) {
                    continue;
                }
                let j = window.index(d);
                if self.blocked[j] {
                    continue;
                }
                let base = if k < 4 { STRAIGHT } else { DIAGONAL };
                let nearness = if self.uncentred {
                    0
                } else {
                    band.saturating_sub(u32::from(self.near[j]))
                };
                let mut step = base + (f64::from(base * nearness) * centring) as u32 / band;
                if self.on_kept_way[j] {
                    step = (f64::from(step) * discount) as u32;
                }
                let cost = here + step;
                if cost < self.cost[j] {
                    self.cost[j] = cost;
                    self.parent[j] = i as u32;
                    self.heap.push(Reverse((cost + heuristic(d), j as u32)));
                }
            }
        }
        let (_, t) = end?;
        let mut cells = vec![window.at(t)];
        let mut i = t;
        while i != s {
            i = self.parent[i] as usize;
            cells.push(window.at(i));
        }
        cells.reverse();
        Some(cells)
    }

    /// The nearest unblocked cell to `c`, searching rings outward.
    fn nearest_free(&self, window: &Window, c: (i64, i64), rings: i64) -> Option<(i64, i64)> {
        for ring in 0..window.n.min(rings) {
            for y in c.1 - ring..=c.1 + ring {
                for x in c.0 - ring..=c.0 + ring {
                    let on_ring = (x - c.0).abs() == ring || (y - c.1).abs() == ring;
                    if on_ring && window.inside((x, y)) && !self.blocked[window.index((x, y))] {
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

    /// Contract: a passage the lidar sees open by the keep-out and 0.1 m is open on the grid
    /// (the grid blocks what the barriers block, no more); one narrower than the keep-out
    /// is closed.
    #[test]
    fn a_gap_a_tenth_wider_than_the_keep_out_is_a_way_and_a_narrower_one_is_not() {
        let goal = Point2::new(3.0, 0.0);
        let keep_out = 0.3;
        let through = |map: &LocalMap| {
            let c = PathFinder::default()
                .carrot(map, &[], &Point2::origin(), &goal, keep_out, 1.0, 0.1)
                .unwrap();
            c.x > 0.9 && c.y.abs() < 0.15
        };
        assert!(through(&wall_with_gap(2.0 * keep_out + 0.1)));
        assert!(!through(&wall_with_gap(2.0 * keep_out - 0.05)));
    }

    /// A wall across the way at x = 1.5..1.7 with two gaps 0.9 m wide about y = +-0.6.
    fn wall_with_two_gaps(upper_open: bool) -> LocalMap {
        let mut walls = vec![
            BoxObstacle {
                x: [1.5, 1.7],
                y: [-2.5, -1.05],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [1.5, 1.7],
                y: [-0.15, 0.15],
                height_m: 2.0,
            },
            BoxObstacle {
                x: [1.5, 1.7],
                y: [1.05, 2.5],
                height_m: 2.0,
            },
        ];
        if !upper_open {
            walls.push(BoxObstacle {
                x: [1.5, 1.7],
                y: [0.15, 1.05],
                height_m: 2.0,
            });
        }
        mapped(&walls, Isometry2::new(Vector2::zeros(), 0.0))
    }

    /// Contract: the steady carrot keeps the way it took while it stays open, though the
    /// other comes out a little shorter as the robot moves; the plain carrot has no memory,
    /// and a way that closes is left for the other.
    #[test]
    fn the_steady_carrot_keeps_its_way_until_it_closes() {
        let goal = Point2::new(3.0, 0.0);
        let open = wall_with_two_gaps(true);
        let upper = |c: Point2<f64>| c.y > 0.2;
        let lower = |c: Point2<f64>| c.y < -0.2;
        let (above, below) = (Point2::new(0.0, 0.1), Point2::new(0.0, -0.1));
        let mut finder = PathFinder::default();
        let steady = |finder: &mut PathFinder, map: &LocalMap, at: &Point2<f64>| {
            finder
                .steady_carrot(map, &[], at, &goal, 0.3, 1.0, 0.1)
                .unwrap()
        };
        assert!(upper(steady(&mut finder, &open, &above)));
        for _ in 0..3 {
            assert!(upper(steady(&mut finder, &open, &below)));
        }
        let plain = finder
            .carrot(&open, &[], &below, &goal, 0.3, 1.0, 0.1)
            .unwrap();
        assert!(lower(plain), "{plain:?}");
        // The upper gap shuts: the way goes through the lower one.
        let shut = wall_with_two_gaps(false);
        assert!(lower(steady(&mut finder, &shut, &above)));
        // Another goal is a fresh search.
        let fresh = PathFinder::default()
            .steady_carrot(&open, &[], &below, &goal, 0.3, 1.0, 0.1)
            .unwrap();
        assert!(lower(fresh));
    }
}
