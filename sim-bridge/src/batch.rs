//! Campaigns: many randomized trials of scenarios, run in parallel, with one aggregate.
//! A trial is a pure function of (scenario, seed), so `run SCENARIO --randomize --seed S`
//! replays any trial alone.
//!
//! Randomization ranges (uniform; each trial draws from its own seed):
//! - every obstacle's centre (and every waypoint) moves by up to +-0.15 m in x and y, and its
//!   radius or box size scales by 0.85-1.15;
//! - every robot's start and goal move by up to +-0.1 m (draws that put a start or goal
//!   inside an obstacle are redrawn, up to 20 times, then the trial keeps the file's);
//! - the seed drives the lidar's range noise and the humanoid's sway (a new noise draw), and
//!   every robot's lidar range noise is drawn from 0.005-0.02 m (the presets have 0.01 m);
//! - every robot's odometry drifts: a scale error of -1% to +1% on distance and turning,
//!   and a heading bias of -0.2 to +0.2 deg/s (the goal stays in the odometry frame, which
//!   starts on the world frame, so the robot ends where its odometry says the goal is);
//! - with probability 0.5, one extra link fault (outage, delay, jitter, loss or delay ramp,
//!   0.5-3 s long, starting in the first half of the run) is added to the scenario's own; such
//!   a trial is judged on safety and its goal (`min_planner_share`, `min_recoveries` and
//!   `end_mode` are not checked).

use crate::scenario::{ObstacleSpec, Scenario};
use crate::world::World;
use crate::{run, RunOptions};
use onboard::link::{Direction, FaultKind, LinkFault};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// A trial's draws.
struct Draws(ChaCha8Rng);

impl Draws {
    fn unit(&mut self) -> f64 {
        self.0.random()
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

fn jitter_obstacle(o: &ObstacleSpec, d: &mut Draws) -> ObstacleSpec {
    let mut o = o.clone();
    let (dx, dy) = (d.range(-0.15, 0.15), d.range(-0.15, 0.15));
    o.centre = [o.centre[0] + dx, o.centre[1] + dy];
    for w in &mut o.waypoints {
        w[1] += dx;
        w[2] += dy;
    }
    let scale = d.range(0.85, 1.15);
    o.radius = o.radius.map(|r| r * scale);
    o.size = o.size.map(|[l, w]| [l * scale, w * scale]);
    o
}

/// The scenario of trial `seed`, and the extra link faults it adds.
pub fn randomize(scenario: &Scenario, seed: u64) -> (Scenario, Vec<LinkFault>) {
    let mut d = Draws(ChaCha8Rng::seed_from_u64(seed));
    let mut s = scenario.clone();
    s.seed = seed;
    s.world.obstacles = scenario
        .world
        .obstacles
        .iter()
        .map(|o| jitter_obstacle(o, &mut d))
        .collect();
    let world = World::from_specs(&s.world.obstacles);
    for (robot, original) in s.robots.iter_mut().zip(&scenario.robots) {
        for _ in 0..20 {
            let start = [
                original.start[0] + d.range(-0.1, 0.1),
                original.start[1] + d.range(-0.1, 0.1),
            ];
            let goal = [
                original.goal[0] + d.range(-0.1, 0.1),
                original.goal[1] + d.range(-0.1, 0.1),
            ];
            if world.clearance(start, robot.radius_m) > 0.05
                && world.clearance(goal, robot.radius_m) > 0.05
            {
                robot.start = start;
                robot.goal = goal;
                break;
            }
        }
    }
    for robot in &mut s.robots {
        robot.lidar_range_noise_m = Some(d.range(0.005, 0.02));
        robot.odom_scale_error = d.range(-0.01, 0.01);
        robot.odom_yaw_drift_degps = d.range(-0.2, 0.2);
    }
    let mut faults = Vec::new();
    if d.unit() < 0.5 {
        let kind = match (d.unit() * 5.0) as u32 {
            0 => FaultKind::Outage,
            1 => FaultKind::Delay {
                delay_ms: d.range(50.0, 600.0),
            },
            2 => FaultKind::Jitter {
                min_ms: d.range(0.0, 100.0),
                max_ms: d.range(100.0, 400.0),
            },
            3 => FaultKind::Loss {
                probability: d.range(0.1, 0.8),
                min_ms: 0.0,
                max_ms: d.range(0.0, 100.0),
            },
            _ => FaultKind::DelayRamp {
                from_ms: 0.0,
                to_ms: d.range(100.0, 800.0),
            },
        };
        faults.push(LinkFault {
            kind,
            start_s: d.range(0.0, scenario.duration_s / 2.0),
            duration_s: d.range(0.5, 3.0),
            direction: Direction::Both,
        });
        // A trial with a fault of its own judges safety and the goal, not who drove, how often
        // the robot came back, or the mode it ended in (a fault at the end may hold it in
        // FALLBACK on the goal).
        s.expect.min_planner_share = None;
        s.expect.min_recoveries = None;
        s.expect.end_mode = None;
    }
    (s, faults)
}

/// One trial that did not pass.
#[derive(Clone, Debug, Serialize)]
pub struct FailedTrial {
    /// Scenario file.
    pub scenario: String,
    /// Its seed: `sim-bridge run SCENARIO --randomize --seed SEED` replays it.
    pub seed: u64,
    /// Why.
    pub failures: Vec<String>,
}

/// The aggregate of a campaign.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BatchReport {
    /// Trials run.
    pub trials: usize,
    /// Trials whose `[expect]` held.
    pub passed: usize,
    /// Trials that did not pass (including those that could not run).
    pub failed: usize,
    /// Trials with at least one collision tick.
    pub collisions: usize,
    /// Trials with a collision tick in which the robot's own motion closed on the obstacle.
    pub collisions_approaching: usize,
    /// Trials that could not run (the error is in `failed_trials`).
    pub errors: usize,
    /// Smallest clearance of any robot in any trial, metres.
    pub worst_clearance_m: f64,
    /// Fallback engagements over all trials.
    pub fallback_engagements: u64,
    /// Trials in which some robot fell back.
    pub trials_with_fallback: usize,
    /// Latest engagement after the last fresh command, any trial, ms.
    pub max_engage_delay_ms: f64,
    /// Smallest clearance while the onboard guard drove, metres (1e9 if it never did).
    pub min_clearance_in_fallback_m: f64,
    /// The trials that did not pass, with their seeds.
    pub failed_trials: Vec<FailedTrial>,
    /// Wall time, seconds.
    pub wall_time_s: f64,
}

impl BatchReport {
    /// A few lines for people.
    pub fn human(&self) -> String {
        let mut s = format!(
            "{} trials: {} passed, {} failed ({} with collisions, {} of them with the robot closing in; {} could not run); worst clearance {:.3} m\n\
             fallback: {} engagements in {} trials, latest engagement {:.0} ms, clearance in fallback >= {:.3} m\n\
             {:.1} s wall\n",
            self.trials,
            self.passed,
            self.failed,
            self.collisions,
            self.collisions_approaching,
            self.errors,
            self.worst_clearance_m,
            self.fallback_engagements,
            self.trials_with_fallback,
            self.max_engage_delay_ms,
            self.min_clearance_in_fallback_m,
            self.wall_time_s
        );
        for f in &self.failed_trials {
            s += &format!(
                "  failed: sim-bridge run {} --randomize --seed {}   ({})\n",
                f.scenario,
                f.seed,
                f.failures.join("; ")
            );
        }
        s
    }
}

/// Runs `trials` randomized trials over `scenarios` (trial k uses scenario k mod n and seed
/// `seed + k`), `jobs` at a time; `tick` is called after each trial.
pub fn run_batch(
    scenarios: &[(String, Scenario)],
    trials: usize,
    seed: u64,
    jobs: usize,
    tick: &(dyn Fn() + Sync),
) -> BatchReport {
    let start = std::time::Instant::now();
    let next = AtomicUsize::new(0);
    let report = Mutex::new(BatchReport {
        worst_clearance_m: f64::INFINITY,
        min_clearance_in_fallback_m: 1e9,
        ..BatchReport::default()
    });
    if scenarios.is_empty() {
        return BatchReport::default();
    }
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= trials {
                    break;
                }
                let (file, base) = &scenarios[k % scenarios.len()];
                let trial_seed = seed.wrapping_add(k as u64);
                let (scenario, faults) = randomize(base, trial_seed);
                let options = RunOptions {
                    faults,
                    ..RunOptions::default()
                };
                let outcome = run(&scenario, &options);
                let mut r = report.lock().unwrap_or_else(|p| p.into_inner());
                r.trials += 1;
                match outcome {
                    Ok(summary) => {
                        let collided = summary.robots.iter().any(|x| x.collision_ticks > 0);
                        r.collisions += usize::from(collided);
                        r.collisions_approaching += usize::from(
                            summary
                                .robots
                                .iter()
                                .any(|x| x.collision_ticks_approaching > 0),
                        );
                        let mut fell_back = false;
                        for x in &summary.robots {
                            r.worst_clearance_m = r.worst_clearance_m.min(x.min_clearance_m);
                            r.fallback_engagements += x.fallback_engagements;
                            fell_back |= x.fallback_engagements > 0;
                            r.max_engage_delay_ms =
                                r.max_engage_delay_ms.max(x.max_engage_delay_ms);
                            r.min_clearance_in_fallback_m = r
                                .min_clearance_in_fallback_m
                                .min(x.min_clearance_in_fallback_m);
                        }
                        r.trials_with_fallback += usize::from(fell_back);
                        if summary.passed {
                            r.passed += 1;
                        } else {
                            r.failed += 1;
                            r.failed_trials.push(FailedTrial {
                                scenario: file.clone(),
                                seed: trial_seed,
                                failures: summary.failures.clone(),
                            });
                        }
                    }
                    Err(e) => {
                        r.failed += 1;
                        r.errors += 1;
                        r.failed_trials.push(FailedTrial {
                            scenario: file.clone(),
                            seed: trial_seed,
                            failures: vec![format!("could not run: {e}")],
                        });
                    }
                }
                drop(r);
                tick();
            });
        }
    });
    let mut r = report.into_inner().unwrap_or_else(|p| p.into_inner());
    r.failed_trials.sort_by_key(|t| t.seed);
    r.wall_time_s = start.elapsed().as_secs_f64();
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_is_a_function_of_its_seed() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/humanoid/single_obstacle.toml"
        ))
        .unwrap();
        let base = Scenario::from_toml("single_obstacle.toml", &text).unwrap();
        let (a, fa) = randomize(&base, 7);
        let (b, fb) = randomize(&base, 7);
        let (c, _) = randomize(&base, 8);
        assert_eq!(a.world.obstacles[0].centre, b.world.obstacles[0].centre);
        assert_eq!(fa, fb);
        assert_ne!(a.world.obstacles[0].centre, c.world.obstacles[0].centre);
        assert_eq!(a.seed, 7);
        // Within the documented ranges.
        let (o, p) = (&base.world.obstacles[0], &a.world.obstacles[0]);
        assert!((o.centre[0] - p.centre[0]).abs() <= 0.15);
        let scale = p.radius.unwrap() / o.radius.unwrap();
        assert!((0.85..=1.15).contains(&scale));
        assert!((a.robots[0].goal[0] - base.robots[0].goal[0]).abs() <= 0.1);
    }
}
