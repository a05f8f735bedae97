//! Campaigns: many randomized trials of scenarios, run in parallel, with one aggregate.
//! A trial is a pure function of (scenario, seed), so `run SCENARIO --randomize --seed S`
//! replays any trial alone.
//!
//! What a trial randomizes, and within which bounds, is a [`Randomization`]: by default
//! (`sim-bridge batch FILES`) every obstacle moves by up to +-0.15 m and scales by
//! 0.85-1.15, starts and goals move by up to +-0.1 m (draws that put a start or goal inside
//! an obstacle are redrawn, up to 20 times), lidar noise is drawn from 0.005-0.02 m,
//! odometry drifts (+-1% scale, +-0.2 deg/s heading), and with probability 0.5 one extra
//! link fault is added; a campaign file (`--campaign`, see `campaigns/README.md`) sets its
//! own bounds, keeps walls in place, adds pedestrians and planner crashes. A trial whose
//! robots start overlapping an obstacle or each other is drawn again (from another stream
//! of the same seed), never counted as a collision. A trial with a fault or pedestrians of
//! its own is judged on safety and its goal (`min_planner_share`, `min_recoveries` and
//! `end_mode` are not checked).

pub use crate::campaign::{FaultChoice, Randomization};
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

fn jitter_obstacle(o: &ObstacleSpec, r: &Randomization, d: &mut Draws) -> ObstacleSpec {
    let mut o = o.clone();
    let shift = r.obstacle_shift_m;
    let (dx, dy) = (d.range(-shift, shift), d.range(-shift, shift));
    let scale = d.range(r.obstacle_scale[0], r.obstacle_scale[1]);
    // A wall keeps its place and size: moved, it could close the corridor or the gap
    // the scenario is about (the trial would test nothing but an unreachable goal).
    let wall = o.size.is_some_and(|[l, w]| l.max(w) >= r.wall_length_m);
    if r.walls_fixed && wall {
        return o;
    }
    o.centre = [o.centre[0] + dx, o.centre[1] + dy];
    for w in &mut o.waypoints {
        w[1] += dx;
        w[2] += dy;
    }
    o.radius = o.radius.map(|r| r * scale);
    o.size = o.size.map(|[l, w]| [l * scale, w * scale]);
    o
}

/// Pedestrians crossing a robot's straight way to its goal: each walks 3 m either side of a
/// point 30-80% of the way, across it (within 30 degrees of square), at a speed drawn up to
/// the bound, reaching the crossing point at a random time in the run's first half, on a path
/// clear of the scene's obstacles (drawn again up to 10 times, else left out: people walk
/// where there is room, not through walls).
fn pedestrians(s: &Scenario, r: &Randomization, d: &mut Draws) -> Vec<ObstacleSpec> {
    let n = d.range(
        f64::from(r.pedestrians[0]),
        f64::from(r.pedestrians[1]) + 1.0,
    ) as u32;
    let n = n.min(r.pedestrians[1]);
    let world = World::from_specs(&s.world.obstacles);
    let walkable = |w: &ObstacleSpec| {
        let (a, b) = (w.waypoints[0], w.waypoints[1]);
        (0..=30).all(|i| {
            let f = f64::from(i) / 30.0;
            let q = [a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])];
            world.clearance(q, 0.2) > 0.0
        })
    };
    (0..n)
        .filter_map(|k| {
            (0..10)
                .map(|_| pedestrian(s, r, d, k))
                .find(|w| walkable(w))
        })
        .collect()
}

/// One pedestrian's draw (see [`pedestrians`]).
fn pedestrian(s: &Scenario, r: &Randomization, d: &mut Draws, k: u32) -> ObstacleSpec {
    let robot = &s.robots[(d.unit() * s.robots.len() as f64) as usize % s.robots.len()];
    let (sx, sy) = (robot.start[0], robot.start[1]);
    let (gx, gy) = (robot.goal[0], robot.goal[1]);
    let f = d.range(0.3, 0.8);
    let p = [sx + f * (gx - sx), sy + f * (gy - sy)];
    let way = (gy - sy).atan2(gx - sx);
    let side = if d.unit() < 0.5 { 1.0 } else { -1.0 };
    let heading = way + side * std::f64::consts::FRAC_PI_2 + d.range(-0.52, 0.52);
    let speed = d.range(r.pedestrian_speed_mps[0], r.pedestrian_speed_mps[1]);
    let half = 3.0;
    let t_cross = d.range(1.0, (s.duration_s / 2.0).max(1.5));
    let (ux, uy) = (heading.cos(), heading.sin());
    let t0 = (t_cross - half / speed).max(0.0);
    let t1 = t_cross + half / speed;
    let from = [p[0] - ux * half, p[1] - uy * half];
    let to = [p[0] + ux * half, p[1] + uy * half];
    ObstacleSpec {
        name: format!("pedestrian{k}"),
        shape: crate::scenario::ShapeKind::Circle,
        centre: from,
        radius: Some(0.2),
        size: None,
        yaw_deg: 0.0,
        waypoints: vec![[t0, from[0], from[1]], [t1, to[0], to[1]]],
        height: 1.7,
    }
}

/// One extra link fault within the settings' bounds (`budget_ms`: the scenario's).
fn link_fault(r: &Randomization, budget_ms: f64, duration_s: f64, d: &mut Draws) -> LinkFault {
    let kinds = &r.fault_kinds;
    let pick = kinds[((d.unit() * kinds.len() as f64) as usize).min(kinds.len() - 1)];
    let max_delay = r.max_delay_budgets * budget_ms;
    let kind = match pick {
        FaultChoice::Outage => FaultKind::Outage,
        FaultChoice::Delay => FaultKind::Delay {
            delay_ms: d.range(r.min_delay_ms.min(max_delay), max_delay),
        },
        FaultChoice::Jitter => FaultKind::Jitter {
            min_ms: d.range(0.0, 0.25 * max_delay),
            max_ms: d.range(0.25 * max_delay, max_delay),
        },
        FaultChoice::Loss => FaultKind::Loss {
            probability: d.range(r.loss[0], r.loss[1]),
            min_ms: 0.0,
            max_ms: d.range(0.0, 0.25 * max_delay),
        },
        FaultChoice::Ramp => FaultKind::DelayRamp {
            from_ms: 0.0,
            to_ms: d.range(0.25 * max_delay, max_delay),
        },
        FaultChoice::Crash => FaultKind::PlannerCrash,
    };
    LinkFault {
        kind,
        start_s: d.range(0.0, duration_s / 2.0),
        duration_s: d.range(r.fault_s[0], r.fault_s[1]),
        direction: Direction::Both,
    }
}

/// Draws of a trial: attempts whose robots start overlapping an obstacle (a pedestrian
/// included) or each other are redrawn.
const DRAW_ATTEMPTS: u64 = 20;

/// The scenario of trial `seed` under the default randomization, and the extra link
/// faults it adds.
pub fn randomize(scenario: &Scenario, seed: u64) -> (Scenario, Vec<LinkFault>) {
    randomize_with(scenario, seed, &Randomization::default())
        .unwrap_or_else(|| (scenario.clone(), Vec::new()))
}

/// The scenario of trial `seed` under `r`, and the extra link faults it adds; `None` when
/// every attempt started a robot in an obstacle.
pub fn randomize_with(
    scenario: &Scenario,
    seed: u64,
    r: &Randomization,
) -> Option<(Scenario, Vec<LinkFault>)> {
    drawn_trial(scenario, seed, r).map(|(_, s, faults)| (s, faults))
}

/// [`randomize_with`], with the attempt that was kept (0: the first draw was good).
fn drawn_trial(
    scenario: &Scenario,
    seed: u64,
    r: &Randomization,
) -> Option<(u64, Scenario, Vec<LinkFault>)> {
    (0..DRAW_ATTEMPTS).find_map(|attempt| {
        let stream = seed ^ attempt.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let (s, faults) = draw(scenario, seed, stream, r);
        s.start_overlap().is_none().then_some((attempt, s, faults))
    })
}

fn draw(
    scenario: &Scenario,
    seed: u64,
    stream: u64,
    r: &Randomization,
) -> (Scenario, Vec<LinkFault>) {
    let mut d = Draws(ChaCha8Rng::seed_from_u64(stream));
    let mut s = scenario.clone();
    s.seed = seed;
    s.world.obstacles = scenario
        .world
        .obstacles
        .iter()
        .map(|o| jitter_obstacle(o, r, &mut d))
        .collect();
    let world = World::from_specs(&s.world.obstacles);
    let shift = r.start_goal_shift_m;
    for (robot, original) in s.robots.iter_mut().zip(&scenario.robots) {
        for _ in 0..20 {
            let start = [
                original.start[0] + d.range(-shift, shift),
                original.start[1] + d.range(-shift, shift),
            ];
            let goal = [
                original.goal[0] + d.range(-shift, shift),
                original.goal[1] + d.range(-shift, shift),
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
        robot.lidar_range_noise_m = Some(d.range(r.lidar_noise_m[0], r.lidar_noise_m[1]));
        robot.odom_scale_error = d.range(-r.odom_scale_error, r.odom_scale_error);
        robot.odom_yaw_drift_degps = d.range(-r.odom_yaw_drift_degps, r.odom_yaw_drift_degps);
    }
    let mut faults = Vec::new();
    if d.unit() < r.fault_probability && !r.fault_kinds.is_empty() {
        let crash_ok = s.planners.is_empty();
        let mut fault = link_fault(r, s.link.budget_ms, scenario.duration_s, &mut d);
        // A crash needs the in-process planner (the `[[planners]]` files script their own).
        if fault.kind == FaultKind::PlannerCrash && !crash_ok {
            fault.kind = FaultKind::Outage;
        }
        faults.push(fault);
        // A trial with a fault of its own judges safety and the goal, not who drove, how often
        // the robot came back, or the mode it ended in (a fault at the end may hold it in
        // FALLBACK on the goal).
        s.expect.min_planner_share = None;
        s.expect.min_recoveries = None;
        s.expect.end_mode = None;
    }
    if r.pedestrian_probability > 0.0 && d.unit() < r.pedestrian_probability {
        let walkers = pedestrians(&s, r, &mut d);
        if !walkers.is_empty() {
            // Someone walking across the way may hold the robot up, or run into it: the
            // trial is judged on safety and the goal.
            s.expect.min_planner_share = None;
            s.expect.min_recoveries = None;
            s.expect.end_mode = None;
            s.world.obstacles.extend(walkers);
        }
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
    /// The one command that replays it alone.
    pub command: String,
    /// Pedestrians the draw added.
    pub pedestrians: usize,
    /// The link fault the draw added, if any (`Debug` form).
    pub extra_fault: Option<String>,
    /// Its cause in short: `collision at fault`, `collision` (something ran into the robot),
    /// `goal`, `clearance`, `planner share`, `stuck`, `could not run` or `other`.
    pub cause: String,
    /// Why.
    pub failures: Vec<String>,
}

/// One trial's figures, for the campaign report's histograms.
#[derive(Clone, Debug)]
pub struct TrialFigures {
    /// Scenario file.
    pub scenario: String,
    /// Smallest clearance of its robots, metres (None: it could not run, or no obstacle).
    pub min_clearance_m: Option<f64>,
    /// Latest time to goal of its robots, seconds (None: some robot did not get there).
    pub time_to_goal_s: Option<f64>,
    /// That over the time the shortest feasible way (for the footprint and margin, among
    /// the static obstacles) takes at the speed limit, the slowest robot's (None: no goal
    /// reached, or no way).
    pub time_ratio: Option<f64>,
    /// Longest time a robot's guard drove, seconds.
    pub fallback_time_s: f64,
    /// Why it failed, in short (None: it passed).
    pub cause: Option<String>,
}

/// The short cause of a failure: the first failure's kind (a collision at fault is told by
/// the summary's `collisions_at_fault`, not by a failure's words).
fn cause_of(failures: &[String]) -> String {
    let first = failures.first().map_or("unknown", String::as_str);
    for (needle, cause) in [
        ("collision", "collision"),
        ("clearance", "clearance"),
        ("goal", "goal"),
        ("planner drove", "planner share"),
        ("stuck", "stuck"),
        ("could not", "could not run"),
    ] {
        if first.contains(needle) {
            return cause.into();
        }
    }
    "other".into()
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
    /// Trials in which some robot had a collision at fault (see the summary's
    /// `collisions_at_fault`): the campaign's safety figure.
    pub collisions_at_fault: usize,
    /// Trials whose scenario asks for the goal (`reach_goal_within_s`, not `stuck = true`)
    /// and whose drawn world leaves every robot a way to it among the static obstacles
    /// (footprint plus the planner's margin, a 5 cm grid).
    pub goal_expected: usize,
    /// Of those, trials in which every robot held to its goal reached it.
    pub goal_reached: usize,
    /// goal_reached / goal_expected (1 when none was expected).
    pub reach_rate: f64,
    /// Trials redrawn because a robot started in an obstacle, then drawn again.
    pub redrawn: usize,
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
    /// Median of the trials' `time_ratio` (time to goal over the shortest feasible way at
    /// the speed limit), over the trials that reached their goals (None: none did).
    pub time_ratio_median: Option<f64>,
    /// Its 90th percentile.
    pub time_ratio_p90: Option<f64>,
    /// Every trial's figures (for `--report`; not in the JSON).
    #[serde(skip)]
    pub trial_figures: Vec<TrialFigures>,
    /// Wall time, seconds.
    pub wall_time_s: f64,
}

impl BatchReport {
    /// A few lines for people.
    pub fn human(&self) -> String {
        let mut s = format!(
            "{} trials: {} passed, {} failed ({} with collisions, {} of them with the robot closing in, {} at fault; {} could not run); worst clearance {:.3} m\n\
             goal reached in {} of {} trials that ask for it ({:.1}%)\n\
             fallback: {} engagements in {} trials, latest engagement {:.0} ms, clearance in fallback >= {:.3} m\n\
             time to goal over the shortest way at the speed limit: median {}, p90 {}\n\
             {:.1} s wall\n",
            self.trials,
            self.passed,
            self.failed,
            self.collisions,
            self.collisions_approaching,
            self.collisions_at_fault,
            self.errors,
            self.worst_clearance_m,
            self.goal_reached,
            self.goal_expected,
            100.0 * self.reach_rate,
            self.fallback_engagements,
            self.trials_with_fallback,
            self.max_engage_delay_ms,
            self.min_clearance_in_fallback_m,
            self.time_ratio_median
                .map_or("-".to_owned(), |v| format!("{v:.2}")),
            self.time_ratio_p90.map_or("-".to_owned(), |v| format!("{v:.2}")),
            self.wall_time_s
        );
        for f in &self.failed_trials {
            s += &format!("  failed: {}   ({})\n", f.command, f.failures.join("; "));
        }
        s
    }
}

/// How a batch draws its trials.
#[derive(Clone, Debug, Default)]
pub struct BatchPlan {
    /// What each trial randomizes.
    pub randomize: Randomization,
    /// The campaign file it comes from (named in each failing trial's replay command).
    pub campaign: Option<String>,
}

impl BatchPlan {
    /// The command that replays trial `seed` of `scenario` alone.
    pub fn replay_command(&self, scenario: &str, seed: u64) -> String {
        if let (Some(c), true) = (&self.campaign, scenario.starts_with(GENERATED)) {
            return format!(
                "sim-bridge generate --campaign {c} --seed {seed} --out trial.toml && \
                 sim-bridge run trial.toml --randomize --seed {seed} --campaign {c}"
            );
        }
        match &self.campaign {
            Some(c) => {
                format!("sim-bridge run {scenario} --randomize --seed {seed} --campaign {c}")
            }
            None => format!("sim-bridge run {scenario} --randomize --seed {seed}"),
        }
    }
}

/// How a generated trial's scenario is named (then its kind and seed).
pub const GENERATED: &str = "generated/";

/// Runs `trials` randomized trials over `scenarios` (trial k uses scenario k mod n and seed
/// `seed + k`), `jobs` at a time; `tick` is called after each trial.
pub fn run_batch(
    scenarios: &[(String, Scenario)],
    trials: usize,
    seed: u64,
    jobs: usize,
    plan: &BatchPlan,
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
                let command = plan.replay_command(file, trial_seed);
                let mut drawn = (0, None);
                let outcome = match drawn_trial(base, trial_seed, &plan.randomize) {
                    Some((attempt, scenario, faults)) => {
                        drawn = (
                            scenario.world.obstacles.len() - base.world.obstacles.len(),
                            faults.first().map(|f| format!("{f:?}")),
                        );
                        let redrawn = attempt > 0;
                        let options = RunOptions {
                            faults,
                            ..RunOptions::default()
                        };
                        // Whose goal the drawn world leaves a way to, and room to stand
                        // within its tolerance, for the robot's keep-out: footprint and the
                        // planner's margin (a steered robot's barriers hold its centre so
                        // far off, its look-ahead point further only from what is ahead).
                        // The goal is where the robot's drifted odometry puts it at the end
                        // (a goal drift moves into a wall is one no safe robot reaches), and
                        // the keep-out grows by the map's cells, which the barriers hold off.
                        let world = World::from_specs(&scenario.world.obstacles);
                        let map = &scenario.planner.map;
                        let keep_out = scenario.planner.controller.safety_margin_m
                            + if map.enabled {
                                map.resolution_m * std::f64::consts::FRAC_1_SQRT_2
                            } else {
                                0.0
                            };
                        let outcome = run(&scenario, &options).map_err(|e| e.to_string());
                        let expects_goal = scenario.expect.reach_goal_within_s.is_some()
                            && scenario.expect.stuck != Some(true)
                            && scenario.robots.iter().all(|r| {
                                let goal = match &outcome {
                                    Ok(s) => s
                                        .robots
                                        .iter()
                                        .find(|x| x.id == r.id.to_string())
                                        .map_or(r.goal, |x| x.goal_in_world_m),
                                    Err(_) => r.goal,
                                };
                                crate::world::reachable(
                                    &world,
                                    r.start,
                                    goal,
                                    r.radius_m + keep_out,
                                    r.goal_tolerance_m,
                                )
                            });
                        // The shortest feasible way at the speed limit, for `time_ratio`:
                        // the slowest robot's.
                        let ideal_s = scenario
                            .robots
                            .iter()
                            .map(|r| {
                                crate::world::shortest_way_m(
                                    &world,
                                    r.start,
                                    r.goal,
                                    r.radius_m + keep_out,
                                    r.goal_tolerance_m,
                                )
                                .map(|m| m / r.max_speed_mps[0].max(1e-3))
                            })
                            .try_fold(0.0f64, |m, t| t.map(|t| m.max(t)));
                        (redrawn, expects_goal, (outcome, ideal_s))
                    }
                    None => (
                        true,
                        false,
                        (
                            Err(format!(
                                "every one of {DRAW_ATTEMPTS} draws started a robot in an obstacle"
                            )),
                            None,
                        ),
                    ),
                };
                let (redrawn, expects_goal, (outcome, ideal_s)) = outcome;
                let mut r = report.lock().unwrap_or_else(|p| p.into_inner());
                r.trials += 1;
                r.redrawn += usize::from(redrawn);
                match outcome {
                    Ok(summary) => {
                        let at_fault = summary.robots.iter().any(|x| x.collisions_at_fault > 0);
                        r.collisions_at_fault += usize::from(at_fault);
                        if expects_goal {
                            r.goal_expected += 1;
                            // A robot that leaves early is not held to its goal.
                            let reached = summary
                                .robots
                                .iter()
                                .all(|x| x.reached_goal || x.left_s.is_some());
                            r.goal_reached += usize::from(reached);
                        }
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
                        let cause = if at_fault {
                            "collision at fault".to_owned()
                        } else {
                            cause_of(&summary.failures)
                        };
                        let time_to_goal_s = summary
                            .robots
                            .iter()
                            .map(|x| x.time_to_goal_s)
                            .try_fold(0.0f64, |m, t| t.map(|t| m.max(t)));
                        r.trial_figures.push(TrialFigures {
                            scenario: file.clone(),
                            min_clearance_m: summary
                                .robots
                                .iter()
                                .map(|x| x.min_clearance_m)
                                .fold(None, |m: Option<f64>, c| Some(m.map_or(c, |m| m.min(c))))
                                .filter(|c| *c < 1e9),
                            time_to_goal_s,
                            time_ratio: time_to_goal_s
                                .zip(ideal_s)
                                .filter(|(_, ideal)| *ideal > 0.0)
                                .map(|(t, ideal)| t / ideal),
                            fallback_time_s: summary
                                .robots
                                .iter()
                                .map(|x| x.fallback_time_s)
                                .fold(0.0, f64::max),
                            cause: (!summary.passed).then(|| cause.clone()),
                        });
                        if summary.passed {
                            r.passed += 1;
                        } else {
                            r.failed += 1;
                            r.failed_trials.push(FailedTrial {
                                scenario: file.clone(),
                                seed: trial_seed,
                                command: command.clone(),
                                pedestrians: drawn.0,
                                extra_fault: drawn.1.clone(),
                                cause,
                                failures: summary.failures.clone(),
                            });
                        }
                    }
                    Err(e) => {
                        r.failed += 1;
                        r.errors += 1;
                        r.trial_figures.push(TrialFigures {
                            scenario: file.clone(),
                            min_clearance_m: None,
                            time_to_goal_s: None,
                            time_ratio: None,
                            fallback_time_s: 0.0,
                            cause: Some("could not run".into()),
                        });
                        r.failed_trials.push(FailedTrial {
                            scenario: file.clone(),
                            seed: trial_seed,
                            command: command.clone(),
                            pedestrians: drawn.0,
                            extra_fault: drawn.1.clone(),
                            cause: "could not run".into(),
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
    r.reach_rate = if r.goal_expected == 0 {
        1.0
    } else {
        r.goal_reached as f64 / r.goal_expected as f64
    };
    let mut ratios: Vec<f64> = r
        .trial_figures
        .iter()
        .filter_map(|f| f.time_ratio)
        .collect();
    ratios.sort_by(f64::total_cmp);
    let quantile = |q: f64| {
        (!ratios.is_empty()).then(|| {
            ratios[((q * (ratios.len() - 1) as f64).round() as usize).min(ratios.len() - 1)]
        })
    };
    (r.time_ratio_median, r.time_ratio_p90) = (quantile(0.5), quantile(0.9));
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
