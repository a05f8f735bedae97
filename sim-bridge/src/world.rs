//! The 2-D world: obstacles as parry2d shapes extruded to a height, ground-truth clearance
//! from a robot footprint, and 3-D ray casting for the simulated lidar.

use crate::fields::*;
use parry2d::math::{Pose, Vector};
use parry2d::query::Ray;
use parry2d::shape::{Ball, Cuboid, SharedShape};
use serde::Deserialize;

/// An obstacle: a vertical prism over a circle or a rectangle.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Name for reports.
    #[serde(default)]
    pub name: String,
    /// Footprint.
    pub shape: ShapeKind,
    /// Centre in the world frame, metres.
    #[serde(deserialize_with = "finite_pair")]
    pub centre: [f64; 2],
    /// Circle radius, metres (circles).
    #[serde(default, deserialize_with = "positive_opt")]
    pub radius: Option<f64>,
    /// Box size along its own x and y, metres (boxes).
    #[serde(default, deserialize_with = "positive_pair_opt")]
    pub size: Option<[f64; 2]>,
    /// Box rotation, degrees.
    #[serde(default, deserialize_with = "finite")]
    pub yaw_deg: f64,
    /// A moving obstacle: `[[t_s, x, y], ...]`, times increasing; the centre moves linearly
    /// between them and holds the first and last positions before and after.
    #[serde(default, deserialize_with = "waypoints")]
    pub waypoints: Vec<[f64; 3]>,
    /// Height, metres.
    #[serde(default = "default_height", deserialize_with = "positive")]
    pub height: f64,
}

fn default_height() -> f64 {
    1.0
}

/// Obstacle footprint kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    /// A disc of `radius`.
    Circle,
    /// A rectangle of `size`, rotated by `yaw_deg`.
    Box,
}

/// One obstacle: a vertical prism over a parry2d shape, world frame.
#[derive(Clone)]
pub struct Obstacle {
    /// Name for reports.
    pub name: String,
    /// Footprint.
    pub shape: SharedShape,
    /// Footprint pose, world frame.
    pub pose: Pose,
    /// Height above the floor, metres.
    pub height_m: f64,
    /// Radius of a circle about `pose` containing the footprint (ray pre-filter).
    pub bounding_radius_m: f64,
    /// Centre, world frame (now).
    pub centre: [f64; 2],
    /// Scripted motion `[t_s, x, y]` (empty: static).
    pub waypoints: Vec<[f64; 3]>,
    /// Velocity now, world frame, m/s.
    pub velocity: [f64; 2],
    yaw_rad: f32,
}

impl Obstacle {
    /// Builds an obstacle from its scenario entry (already validated).
    pub fn from_spec(spec: &ObstacleSpec) -> Self {
        let pose = Pose::new(
            Vector::new(spec.centre[0] as f32, spec.centre[1] as f32),
            spec.yaw_deg.to_radians() as f32,
        );
        let (shape, bounding) = match spec.shape {
            ShapeKind::Circle => {
                let r = spec.radius.unwrap_or(0.1);
                (SharedShape::new(Ball::new(r as f32)), r)
            }
            ShapeKind::Box => {
                let [l, w] = spec.size.unwrap_or([0.1, 0.1]);
                let half = Vector::new((l / 2.0) as f32, (w / 2.0) as f32);
                (
                    SharedShape::new(Cuboid::new(half)),
                    (l * l + w * w).sqrt() / 2.0,
                )
            }
        };
        Self {
            name: spec.name.clone(),
            shape,
            pose,
            height_m: spec.height,
            bounding_radius_m: bounding,
            centre: spec.centre,
            waypoints: spec.waypoints.clone(),
            velocity: [0.0, 0.0],
            yaw_rad: spec.yaw_deg.to_radians() as f32,
        }
    }

    /// A robot's body as others' lidars see it: a disc prism where the robot is now.
    pub fn robot_body(name: &str, centre: [f64; 2], radius_m: f64, height_m: f64) -> Self {
        Self {
            name: name.to_owned(),
            shape: SharedShape::new(Ball::new(radius_m as f32)),
            pose: Pose::new(Vector::new(centre[0] as f32, centre[1] as f32), 0.0),
            height_m,
            bounding_radius_m: radius_m,
            centre,
            waypoints: Vec::new(),
            velocity: [0.0, 0.0],
            yaw_rad: 0.0,
        }
    }

    /// Moves a scripted obstacle to its place at `t_s`.
    pub fn set_time(&mut self, t_s: f64) {
        let w = &self.waypoints;
        let (Some(first), Some(last)) = (w.first(), w.last()) else {
            return;
        };
        let (centre, velocity) = if t_s <= first[0] {
            ([first[1], first[2]], [0.0, 0.0])
        } else if t_s >= last[0] {
            ([last[1], last[2]], [0.0, 0.0])
        } else {
            let i = w.partition_point(|p| p[0] <= t_s);
            let (a, b) = (w[i - 1], w[i]);
            let f = (t_s - a[0]) / (b[0] - a[0]);
            let span = b[0] - a[0];
            (
                [a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])],
                [(b[1] - a[1]) / span, (b[2] - a[2]) / span],
            )
        };
        self.centre = centre;
        self.velocity = velocity;
        self.pose = Pose::new(
            Vector::new(centre[0] as f32, centre[1] as f32),
            self.yaw_rad,
        );
    }

    /// Full size of a box footprint, metres (`None` for a circle).
    pub fn box_size_m(&self) -> Option<[f64; 2]> {
        self.shape.as_cuboid().map(|c| {
            [
                2.0 * f64::from(c.half_extents.x),
                2.0 * f64::from(c.half_extents.y),
            ]
        })
    }

    /// Footprint rotation about z, radians.
    pub fn yaw_rad(&self) -> f64 {
        f64::from(self.yaw_rad)
    }

    /// Signed distance from `p` to the footprint's boundary: negative inside.
    pub fn signed_distance(&self, p: [f64; 2]) -> f64 {
        let pt = Vector::new(p[0] as f32, p[1] as f32);
        let proj = self.shape.project_point(&self.pose, pt, false);
        let d = f64::from((pt - proj.point).length());
        if proj.is_inside {
            -d
        } else {
            d
        }
    }
}

/// All static obstacles.
#[derive(Clone, Default)]
pub struct World {
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
}

impl World {
    /// Builds the world from the scenario's obstacles, at time 0.
    pub fn from_specs(specs: &[ObstacleSpec]) -> Self {
        let mut world = Self {
            obstacles: specs.iter().map(Obstacle::from_spec).collect(),
        };
        world.set_time(0.0);
        world
    }

    /// Moves every scripted obstacle to `t_s`.
    pub fn set_time(&mut self, t_s: f64) {
        for o in &mut self.obstacles {
            o.set_time(t_s);
        }
    }

    /// Smallest distance from a disc footprint (centre `p`, `radius_m`) to any obstacle
    /// surface; negative means overlap. +inf without obstacles.
    pub fn clearance(&self, p: [f64; 2], radius_m: f64) -> f64 {
        self.obstacles
            .iter()
            .map(|o| o.signed_distance(p) - radius_m)
            .fold(f64::INFINITY, f64::min)
    }

    /// Distance along a 3-D ray (unit `dir`) from `origin` to the first surface (floor z = 0,
    /// obstacle sides or tops) within `max_range_m`.
    pub fn cast(&self, origin: [f64; 3], dir: [f64; 3], max_range_m: f64) -> Option<f64> {
        let mut best = max_range_m;
        let mut hit = false;
        if dir[2] < -1e-9 {
            let t = -origin[2] / dir[2];
            if t >= 0.0 && t < best {
                best = t;
                hit = true;
            }
        }
        let horiz = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt();
        for o in &self.obstacles {
            if let Some(t) = self.cast_prism(o, origin, dir, horiz, best) {
                if t < best {
                    best = t;
                    hit = true;
                }
            }
        }
        hit.then_some(best)
    }

    fn cast_prism(
        &self,
        o: &Obstacle,
        origin: [f64; 3],
        dir: [f64; 3],
        horiz: f64,
        max_t: f64,
    ) -> Option<f64> {
        // Side: a 2-D ray in the x-y plane, parametrised by horizontal distance.
        let mut best: Option<f64> = None;
        if horiz > 1e-9 {
            let (ux, uy) = (dir[0] / horiz, dir[1] / horiz);
            // Pre-filter: the ray's closest approach to the bounding circle.
            let (rx, ry) = (o.centre[0] - origin[0], o.centre[1] - origin[1]);
            let along = rx * ux + ry * uy;
            let perp2 = rx * rx + ry * ry - along * along;
            let br = o.bounding_radius_m + 1e-3;
            if perp2 <= br * br && along + br >= 0.0 && (along - br) / horiz <= max_t {
                let ray = Ray::new(
                    Vector::new(origin[0] as f32, origin[1] as f32),
                    Vector::new(ux as f32, uy as f32),
                );
                if let Some(s) = o
                    .shape
                    .cast_ray(&o.pose, &ray, (max_t * horiz) as f32 + 1.0, true)
                {
                    let t = f64::from(s) / horiz;
                    let z = origin[2] + t * dir[2];
                    if (0.0..=o.height_m).contains(&z) && t <= max_t {
                        best = Some(t);
                    }
                }
            }
        }
        // Top: a descending ray from above the obstacle.
        if best.is_none() && dir[2] < -1e-9 && origin[2] > o.height_m {
            let t = (o.height_m - origin[2]) / dir[2];
            if t <= max_t {
                let p = Vector::new(
                    (origin[0] + t * dir[0]) as f32,
                    (origin[1] + t * dir[1]) as f32,
                );
                if o.shape.contains_point(&o.pose, p) {
                    best = Some(t);
                }
            }
        }
        best
    }
}

/// The free space of a disc footprint among a world's static obstacles (moving ones are left
/// out: they pass), on a 5 cm grid spanning both points and every static obstacle with 2 m to
/// spare: a cell is free when the footprint at its centre, less half a cell, clears them all.
struct FootprintGrid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    free: Vec<bool>,
}

impl FootprintGrid {
    const CELL_M: f64 = 0.05;

    fn new(world: &World, start: [f64; 2], goal: [f64; 2], radius_m: f64) -> Self {
        let statics: Vec<&Obstacle> = world
            .obstacles
            .iter()
            .filter(|o| o.waypoints.is_empty())
            .collect();
        let (mut lo, mut hi) = (
            [start[0].min(goal[0]), start[1].min(goal[1])],
            [start[0].max(goal[0]), start[1].max(goal[1])],
        );
        for o in &statics {
            for k in 0..2 {
                lo[k] = lo[k].min(o.centre[k] - o.bounding_radius_m);
                hi[k] = hi[k].max(o.centre[k] + o.bounding_radius_m);
            }
        }
        let (x0, y0) = (lo[0] - 2.0, lo[1] - 2.0);
        let nx = (((hi[0] + 2.0 - x0) / Self::CELL_M).ceil() as usize).clamp(1, 2000);
        let ny = (((hi[1] + 2.0 - y0) / Self::CELL_M).ceil() as usize).clamp(1, 2000);
        let mut grid = Self {
            x0,
            y0,
            nx,
            ny,
            free: Vec::with_capacity(nx * ny),
        };
        for j in 0..ny {
            for i in 0..nx {
                let c = grid.centre(i, j);
                let clear = statics
                    .iter()
                    .all(|o| o.signed_distance(c) >= radius_m - 0.5 * Self::CELL_M);
                grid.free.push(clear);
            }
        }
        grid
    }

    fn centre(&self, i: usize, j: usize) -> [f64; 2] {
        [
            self.x0 + (i as f64 + 0.5) * Self::CELL_M,
            self.y0 + (j as f64 + 0.5) * Self::CELL_M,
        ]
    }

    fn cell_of(&self, p: [f64; 2]) -> (usize, usize) {
        (
            (((p[0] - self.x0) / Self::CELL_M).max(0.0) as usize).min(self.nx - 1),
            (((p[1] - self.y0) / Self::CELL_M).max(0.0) as usize).min(self.ny - 1),
        )
    }

    /// The shortest way over free cells from `start` to a free cell within `tolerance_m` of
    /// `goal` (Dijkstra over the eight neighbours, with `diagonals`; else the four straight
    /// ones), metres; None when there is none.
    fn shortest(
        &self,
        start: [f64; 2],
        goal: [f64; 2],
        tolerance_m: f64,
        diagonals: bool,
    ) -> Option<f64> {
        use std::cmp::Reverse;
        let at_goal = |i: usize, j: usize| {
            let c = self.centre(i, j);
            (c[0] - goal[0]).hypot(c[1] - goal[1]) <= tolerance_m
        };
        // Lengths in millimetres keep the heap's keys whole.
        let straight = (Self::CELL_M * 1000.0) as u64;
        let diagonal = (Self::CELL_M * 1000.0 * std::f64::consts::SQRT_2) as u64;
        let steps: &[(isize, isize, u64)] = if diagonals {
            &[
                (-1, 0, straight),
                (1, 0, straight),
                (0, -1, straight),
                (0, 1, straight),
                (-1, -1, diagonal),
                (1, -1, diagonal),
                (-1, 1, diagonal),
                (1, 1, diagonal),
            ]
        } else {
            &[
                (-1, 0, straight),
                (1, 0, straight),
                (0, -1, straight),
                (0, 1, straight),
            ]
        };
        let s = self.cell_of(start);
        let mut best = vec![u64::MAX; self.nx * self.ny];
        let mut heap = std::collections::BinaryHeap::from([Reverse((0u64, s.0, s.1))]);
        best[s.1 * self.nx + s.0] = 0;
        while let Some(Reverse((d, i, j))) = heap.pop() {
            if d > best[j * self.nx + i] {
                continue;
            }
            if at_goal(i, j) && self.free[j * self.nx + i] {
                return Some(d as f64 / 1000.0);
            }
            for &(di, dj, cost) in steps {
                let (a, b) = (i.wrapping_add_signed(di), j.wrapping_add_signed(dj));
                if a < self.nx && b < self.ny && self.free[b * self.nx + a] {
                    let k = b * self.nx + a;
                    if d + cost < best[k] {
                        best[k] = d + cost;
                        heap.push(Reverse((d + cost, a, b)));
                    }
                }
            }
        }
        None
    }
}

/// Whether a disc footprint of `radius_m` can get from `start` to within `tolerance_m` of
/// `goal` among the static obstacles of `world` (moving ones are left out: they pass), over
/// the four straight neighbours of a 5 cm grid (see `FootprintGrid`). A goal so near a wall
/// that the footprint cannot stand within its tolerance is not reachable.
pub fn reachable(
    world: &World,
    start: [f64; 2],
    goal: [f64; 2],
    radius_m: f64,
    tolerance_m: f64,
) -> bool {
    FootprintGrid::new(world, start, goal, radius_m)
        .shortest(start, goal, tolerance_m, false)
        .is_some()
}

/// The length of the shortest way a disc footprint of `radius_m` has from `start` to within
/// `tolerance_m` of `goal` among the static obstacles of `world`, metres (eight neighbours
/// of the same grid as [`reachable`]); None when there is none.
pub fn shortest_way_m(
    world: &World,
    start: [f64; 2],
    goal: [f64; 2],
    radius_m: f64,
    tolerance_m: f64,
) -> Option<f64> {
    FootprintGrid::new(world, start, goal, radius_m).shortest(start, goal, tolerance_m, true)
}

/// The first robot (of `robots`: id, start, footprint radius, join time) whose footprint,
/// where and when it starts, overlaps an obstacle or a robot starting at the same time: its
/// index and what it overlaps.
pub fn start_overlap(
    obstacles: &[ObstacleSpec],
    robots: &[(&str, [f64; 2], f64, f64)],
) -> Option<(usize, String)> {
    let mut world = World::from_specs(obstacles);
    for (i, &(id, start, radius_m, join_s)) in robots.iter().enumerate() {
        world.set_time(join_s);
        for o in &world.obstacles {
            let gap = o.signed_distance(start) - radius_m;
            if gap < 0.0 {
                let name = if o.name.is_empty() {
                    "an obstacle"
                } else {
                    &o.name
                };
                return Some((
                    i,
                    format!(
                        "robot {id} starts inside {name} (its footprint overlaps it by {:.3} m)",
                        -gap
                    ),
                ));
            }
        }
        let peer = robots[..i].iter().find(|q| {
            q.3 == join_s && (q.1[0] - start[0]).hypot(q.1[1] - start[1]) < q.2 + radius_m
        });
        if let Some(q) = peer {
            return Some((
                i,
                format!(
                    "robot {id} starts on robot {} (their footprints overlap)",
                    q.0
                ),
            ));
        }
    }
    None
}

#[cfg(test)]
mod reach_tests {
    use super::*;

    fn wall(cx: f64, cy: f64, lx: f64, ly: f64) -> ObstacleSpec {
        ObstacleSpec {
            name: String::new(),
            shape: ShapeKind::Box,
            centre: [cx, cy],
            radius: None,
            size: Some([lx, ly]),
            yaw_deg: 0.0,
            waypoints: Vec::new(),
            height: 1.0,
        }
    }

    #[test]
    fn a_way_exists_only_where_the_footprint_fits() {
        // Two boxes leave a 0.6 m gap at x = 2.
        let world = World::from_specs(&[wall(2.0, 1.3, 0.4, 2.0), wall(2.0, -1.3, 0.4, 2.0)]);
        assert!(reachable(&world, [0.0, 0.0], [4.0, 0.0], 0.25, 0.1));
        // A goal inside a closed room cannot be reached; with a door it can.
        let room = [
            wall(4.0, 1.0, 2.2, 0.2),
            wall(4.0, -1.0, 2.2, 0.2),
            wall(5.0, 0.0, 0.2, 2.2),
        ];
        let mut closed = room.to_vec();
        closed.push(wall(3.0, 0.0, 0.2, 2.2));
        assert!(!reachable(
            &World::from_specs(&closed),
            [0.0, 0.0],
            [4.0, 0.0],
            0.25,
            0.1
        ));
        let mut door = room.to_vec();
        door.push(wall(3.0, 0.7, 0.2, 0.6));
        door.push(wall(3.0, -0.7, 0.2, 0.6));
        assert!(reachable(
            &World::from_specs(&door),
            [0.0, 0.0],
            [4.0, 0.0],
            0.25,
            0.1
        ));
        // The 0.8 m door is too narrow for a 0.9 m footprint.
        assert!(!reachable(
            &World::from_specs(&door),
            [0.0, 0.0],
            [4.0, 0.0],
            0.45,
            0.1
        ));
        // A goal 0.3 m from a wall: a 0.25 m footprint with its margin (0.35 m) stands no
        // nearer than 0.05 m beyond it, outside a 0.1 m tolerance only when the wall is
        // nearer still.
        let beside = World::from_specs(&[wall(4.0, 0.4, 2.0, 0.2)]);
        assert!(reachable(&beside, [0.0, 0.0], [4.0, 0.0], 0.35, 0.1));
        assert!(!reachable(&beside, [0.0, 0.0], [4.0, 0.15], 0.35, 0.1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(shape: ShapeKind) -> ObstacleSpec {
        ObstacleSpec {
            name: "o".into(),
            shape,
            centre: [2.0, 0.0],
            radius: Some(0.5),
            size: Some([1.0, 0.5]),
            yaw_deg: 0.0,
            height: 1.0,
            waypoints: vec![],
        }
    }

    #[test]
    fn scripted_obstacles_move_between_waypoints() {
        let mut s = spec(ShapeKind::Circle);
        s.waypoints = vec![[1.0, 0.0, 0.0], [3.0, 2.0, 0.0]];
        let mut w = World::from_specs(&[s]);
        assert_eq!(w.obstacles[0].centre, [0.0, 0.0]);
        w.set_time(2.0);
        assert!((w.obstacles[0].centre[0] - 1.0).abs() < 1e-12);
        assert!((w.obstacles[0].velocity[0] - 1.0).abs() < 1e-12);
        assert!((w.clearance([1.0, 1.0], 0.0) - 0.5).abs() < 1e-5);
        w.set_time(9.0);
        assert_eq!(w.obstacles[0].velocity, [0.0, 0.0]);
    }

    #[test]
    fn clearance_is_signed() {
        let w = World::from_specs(&[spec(ShapeKind::Circle)]);
        assert!((w.clearance([0.0, 0.0], 0.25) - 1.25).abs() < 1e-5);
        assert!((w.clearance([2.0, 0.2], 0.1) - (-0.4)).abs() < 1e-5);
        let b = World::from_specs(&[spec(ShapeKind::Box)]);
        assert!((b.clearance([0.0, 0.0], 0.0) - 1.5).abs() < 1e-5);
        assert!((b.clearance([2.0, 1.0], 0.0) - 0.75).abs() < 1e-5);
    }

    #[test]
    fn rays_hit_sides_floor_and_tops() {
        let w = World::from_specs(&[spec(ShapeKind::Circle)]);
        // Level ray at 0.5 m height hits the side at x = 1.5.
        let t = w.cast([0.0, 0.0, 0.5], [1.0, 0.0, 0.0], 10.0).unwrap();
        assert!((t - 1.5).abs() < 1e-4);
        // Level ray above the top misses.
        assert!(w.cast([0.0, 0.0, 1.5], [1.0, 0.0, 0.0], 10.0).is_none());
        // Down-looking ray hits the floor at 1.2 / tan(31 deg) ~ 2.0 m horizontally, but the
        // obstacle first: at x = 1.5 it is at z = 1.2 - 1.5 tan(31) = 0.30 < 1.
        let e = (-31.0f64).to_radians();
        let t = w
            .cast([0.0, 0.0, 1.2], [e.cos(), 0.0, e.sin()], 10.0)
            .unwrap();
        assert!((t * e.cos() - 1.5).abs() < 1e-3);
        // Pointing away: floor.
        let t = w
            .cast([0.0, 0.0, 1.2], [-e.cos(), 0.0, e.sin()], 10.0)
            .unwrap();
        assert!((1.2 + t * e.sin()).abs() < 1e-9);
        // From above onto the top.
        let t = w.cast([2.0, 0.0, 3.0], [0.0, 0.0, -1.0], 10.0).unwrap();
        assert!((t - 2.0).abs() < 1e-9);
    }
}
