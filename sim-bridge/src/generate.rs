//! Generated worlds for campaigns (`[generate]`): fields of small posts between two walls,
//! drawn by a cellular automaton on a fine grid, with a way left for the robot's keep-out.
//!
//! Each world comes from its seed alone, written as a scenario file's TOML, so a trial
//! replays with `sim-bridge generate --campaign FILE --seed N`.

use crate::scenario::{Scenario, ScenarioError};
use crate::world::{reachable, shortest_way_m, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::fmt::Write;

/// What kind of world is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldKind {
    /// A field of small posts between two walls.
    Posts,
}

/// The robots a generated world may be drawn for (each as likely).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// The reference humanoid: holonomic, 0.25 m footprint, 0.5 m/s.
    Humanoid,
    /// A differential-drive base: 0.22 m footprint, 0.5 m/s, turns in place.
    Unicycle,
    /// The reference small car: 0.3 m footprint, 0.33 m wheelbase, 23 deg steering,
    /// backs up at 0.3 m/s.
    Car,
}

impl RobotKind {
    /// Footprint radius, metres.
    fn radius_m(self) -> f64 {
        match self {
            RobotKind::Humanoid => 0.25,
            RobotKind::Unicycle => 0.22,
            RobotKind::Car => 0.3,
        }
    }

    /// The robot's `[[robots]]` table, less its start and goal.
    fn table(self) -> &'static str {
        match self {
            RobotKind::Humanoid => "dynamics = \"single_integrator\"\nradius_m = 0.25\n",
            RobotKind::Unicycle => {
                "dynamics = \"unicycle\"\nradius_m = 0.22\nmax_speed_mps = [0.5, 0.5]\n\
                 max_omega_radps = 1.5\n"
            }
            RobotKind::Car => {
                "dynamics = \"bicycle\"\nradius_m = 0.3\nmax_speed_mps = [0.6, 0.6]\n\
                 max_omega_radps = 1.5\nwheelbase_m = 0.33\nmax_steer_deg = 23.0\n\
                 lookahead_m = 0.15\nreverse_mps = 0.3\nlidar = \"car\"\ngoal_tolerance_m = 0.25\n"
            }
        }
    }
}

/// A campaign's `[generate]` section: every trial draws its own world (documented in
/// `campaigns/README.md`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Generate {
    /// What kind of world.
    pub kind: WorldKind,
    /// The robots it may be drawn for, each as likely.
    pub robots: Vec<RobotKind>,
    /// The field's length along the way, metres.
    pub length_m: [f64; 2],
    /// The width between the walls, metres.
    pub width_m: [f64; 2],
    /// The automaton's grid, metres: a post may stand at each cell's centre.
    pub grid_m: f64,
    /// Post diameter, metres.
    pub post_m: f64,
    /// Share of the grid's cells seeded with a post, before smoothing.
    pub fill: [f64; 2],
    /// Smoothing steps: a cell holds a post when at least 5 of the 9 round it did.
    pub smoothing: u32,
    /// The way left is at least the keep-out (footprint and the planner's 0.05 m margin)
    /// plus this wide, metres.
    pub spare_m: f64,
}

impl Default for Generate {
    fn default() -> Self {
        Self {
            kind: WorldKind::Posts,
            robots: vec![RobotKind::Humanoid, RobotKind::Unicycle, RobotKind::Car],
            length_m: [4.0, 7.0],
            width_m: [2.4, 3.6],
            grid_m: 0.15,
            post_m: 0.075,
            fill: [0.25, 0.45],
            smoothing: 2,
            spare_m: 0.1,
        }
    }
}

/// The planner's default safety margin, metres (part of the keep-out a way is left for).
const MARGIN_M: f64 = 0.05;

/// How a generated world came out.
#[derive(Clone, Debug)]
pub struct Generated {
    /// The world as a scenario.
    pub scenario: Scenario,
    /// Its TOML, as `sim-bridge generate` writes it.
    pub toml: String,
    /// The shortest way for the keep-out over the straight line, start to goal.
    pub detour: f64,
}

impl Generate {
    /// Checks ranges; returns the offending field and what it must be.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let range = |r: [f64; 2], lo: f64, hi: f64| lo <= r[0] && r[0] <= r[1] && r[1] <= hi;
        let checks: [(&'static str, bool, &str); 7] = [
            (
                "robots",
                !self.robots.is_empty(),
                "a list of at least one robot kind",
            ),
            (
                "length_m",
                range(self.length_m, 1.0, 30.0),
                "[low, high] within [1, 30]",
            ),
            (
                "width_m",
                range(self.width_m, 1.0, 10.0),
                "[low, high] within [1, 10]",
            ),
            (
                "grid_m",
                (0.05..=1.0).contains(&self.grid_m),
                "in [0.05, 1]",
            ),
            (
                "post_m",
                self.post_m > 0.0 && self.post_m < self.grid_m,
                "in (0, grid_m)",
            ),
            (
                "fill",
                range(self.fill, 0.0, 0.9),
                "[low, high] within [0, 0.9]",
            ),
            ("spare_m", (0.0..=1.0).contains(&self.spare_m), "in [0, 1]"),
        ];
        match checks.into_iter().find(|c| !c.1) {
            Some((field, _, must)) => Err((field, format!("must be {must}"))),
            None => Ok(()),
        }
    }

    /// The world of trial `seed`.
    pub fn world(&self, seed: u64) -> Result<Generated, ScenarioError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let robot = self.robots[rng.random_range(0..self.robots.len())];
        let draw = |rng: &mut ChaCha8Rng, r: [f64; 2]| {
            if r[1] > r[0] {
                rng.random_range(r[0]..=r[1])
            } else {
                r[0]
            }
        };
        let length = draw(&mut rng, self.length_m);
        let width = draw(&mut rng, self.width_m);
        let keep_out = robot.radius_m() + MARGIN_M;
        let half = 0.5 * width;
        let start = [0.0, draw(&mut rng, [-0.3 * half, 0.3 * half])];
        let goal = [length + 2.0, draw(&mut rng, [-0.3 * half, 0.3 * half])];
        let mut posts = self.automaton(&mut rng, length, width, start, goal, keep_out);
        // A way for the keep-out plus the spare: where there is none, the posts near a
        // wandering line from start to goal go, until there is.
        let way_radius = keep_out + 0.5 * self.spare_m;
        let world_of =
            |posts: &[[f64; 2]]| self.scenario_toml(seed, robot, length, width, start, goal, posts);
        for attempt in 0..=12 {
            let toml = world_of(&posts);
            let scenario = Scenario::from_toml(&format!("generated/posts/{seed}"), &toml)?;
            let world = World::from_specs(&scenario.world.obstacles);
            if reachable(&world, start, goal, way_radius, 0.1) || attempt == 12 {
                let way = shortest_way_m(&world, start, goal, way_radius, 0.1);
                let straight = (goal[0] - start[0]).hypot(goal[1] - start[1]);
                return Ok(Generated {
                    scenario,
                    toml,
                    detour: way.map_or(f64::INFINITY, |w| w / straight),
                });
            }
            let bends: Vec<[f64; 2]> = (0..3)
                .map(|k| {
                    let x = 1.0 + length * (k as f64 + 0.5) / 3.0;
                    [x, draw(&mut rng, [-0.6 * half, 0.6 * half])]
                })
                .collect();
            let line: Vec<[f64; 2]> = std::iter::once(start)
                .chain(bends)
                .chain(std::iter::once(goal))
                .collect();
            let clear = way_radius + 0.5 * self.post_m + 0.05 * f64::from(attempt);
            posts.retain(|p| {
                line.windows(2)
                    .all(|s| distance_to_segment(*p, s[0], s[1]) > clear)
            });
        }
        unreachable!("the last attempt returns")
    }

    /// Post centres: a random fill of the grid over the field, smoothed, with room kept
    /// round the start and the goal.
    fn automaton(
        &self,
        rng: &mut ChaCha8Rng,
        length: f64,
        width: f64,
        start: [f64; 2],
        goal: [f64; 2],
        keep_out: f64,
    ) -> Vec<[f64; 2]> {
        let nx = (length / self.grid_m).floor().max(1.0) as usize;
        let ny = (width / self.grid_m).floor().max(1.0) as usize;
        let fill = if self.fill[1] > self.fill[0] {
            rng.random_range(self.fill[0]..=self.fill[1])
        } else {
            self.fill[0]
        };
        let mut cells: Vec<bool> = (0..nx * ny).map(|_| rng.random_bool(fill)).collect();
        for _ in 0..self.smoothing {
            let before = cells.clone();
            for j in 0..ny {
                for i in 0..nx {
                    let mut around = 0;
                    for dj in -1..=1i64 {
                        for di in -1..=1i64 {
                            let (a, b) = (i as i64 + di, j as i64 + dj);
                            // Beyond the grid counts as open: the walls stand apart from it.
                            if (0..nx as i64).contains(&a)
                                && (0..ny as i64).contains(&b)
                                && before[b as usize * nx + a as usize]
                            {
                                around += 1;
                            }
                        }
                    }
                    cells[j * nx + i] = around >= 5;
                }
            }
        }
        let x0 = 1.0 + 0.5 * (length - nx as f64 * self.grid_m);
        let y0 = -0.5 * ny as f64 * self.grid_m;
        let room = keep_out + 0.3;
        (0..nx * ny)
            .filter(|&k| cells[k])
            .map(|k| {
                [
                    x0 + ((k % nx) as f64 + 0.5) * self.grid_m,
                    y0 + ((k / nx) as f64 + 0.5) * self.grid_m,
                ]
            })
            .filter(|p| {
                (p[0] - start[0]).hypot(p[1] - start[1]) > room
                    && (p[0] - goal[0]).hypot(p[1] - goal[1]) > room
            })
            .collect()
    }

    /// The scenario file of a world.
    #[allow(clippy::too_many_arguments)]
    fn scenario_toml(
        &self,
        seed: u64,
        robot: RobotKind,
        length: f64,
        width: f64,
        start: [f64; 2],
        goal: [f64; 2],
        posts: &[[f64; 2]],
    ) -> String {
        let straight = (goal[0] - start[0]).hypot(goal[1] - start[1]);
        // Room for a slow way through: three times the straight line at 0.5 m/s, and 20 s.
        let duration = (3.0 * straight / 0.5 + 20.0).round();
        let mut t = String::new();
        let _ = writeln!(
            t,
            "# Generated by sim-bridge generate (kind posts, seed {seed}).\n\
             name = \"generated/posts/{seed}\"\n\
             description = \"{n} posts of {post} m in a field {length:.2} m long, {width:.2} m \
             wide, for a {robot:?}\"\n\
             duration_s = {duration}\nseed = {seed}\n",
            n = posts.len(),
            post = self.post_m,
        );
        let wall_y = 0.5 * width + 0.1;
        for (name, y) in [("wall-left", wall_y), ("wall-right", -wall_y)] {
            let _ = writeln!(
                t,
                "[[world.obstacles]]\nname = \"{name}\"\nshape = \"box\"\n\
                 centre = [{cx:.3}, {y:.3}]\nsize = [{len:.3}, 0.2]\nheight = 2.0\n",
                cx = 0.5 * (goal[0] + start[0]),
                len = goal[0] - start[0] + 3.0,
            );
        }
        // Closed at both ends: the only way is through the field.
        for (name, x) in [
            ("wall-behind", start[0] - 1.6),
            ("wall-beyond", goal[0] + 1.6),
        ] {
            let _ = writeln!(
                t,
                "[[world.obstacles]]\nname = \"{name}\"\nshape = \"box\"\n\
                 centre = [{x:.3}, 0.0]\nsize = [0.2, {w:.3}]\nheight = 2.0\n",
                w = 2.0 * wall_y + 0.2,
            );
        }
        for (k, p) in posts.iter().enumerate() {
            let _ = writeln!(
                t,
                "[[world.obstacles]]\nname = \"post{k}\"\nshape = \"circle\"\n\
                 centre = [{:.3}, {:.3}]\nradius = {}\nheight = 1.2\n",
                p[0],
                p[1],
                0.5 * self.post_m
            );
        }
        let _ = writeln!(
            t,
            "[[robots]]\nid = \"r1\"\nstart = [{:.3}, {:.3}]\ngoal = [{:.3}, {:.3}]\n{}",
            start[0],
            start[1],
            goal[0],
            goal[1],
            robot.table()
        );
        let _ = writeln!(
            t,
            "[expect]\nreach_goal_within_s = {duration}\nmin_clearance_m = 0.0\n\
             max_collision_ticks = 0"
        );
        t
    }
}

fn distance_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Contract: every world leaves a way for its robot's keep-out plus the spare, the same
    /// seed draws the same world, and the fields are not empty (the automaton leaves posts).
    #[test]
    fn every_world_leaves_a_way_and_replays_from_its_seed() {
        let g = Generate::default();
        let mut posts = 0;
        for seed in 0..12 {
            let w = g.world(seed).unwrap();
            // At least the straight line, less the goal's tolerance.
            assert!(
                w.detour.is_finite() && w.detour >= 0.95,
                "seed {seed}: {}",
                w.detour
            );
            assert_eq!(w.toml, g.world(seed).unwrap().toml);
            posts += w.scenario.world.obstacles.len() - 4;
        }
        assert!(posts > 12 * 20, "{posts} posts in 12 worlds");
    }

    #[test]
    fn bad_ranges_are_named() {
        let g = Generate {
            post_m: 0.2,
            ..Generate::default()
        };
        assert_eq!(g.validate().unwrap_err().0, "post_m");
        assert!(Generate::default().validate().is_ok());
    }
}
