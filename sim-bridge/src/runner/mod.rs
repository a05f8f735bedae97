//! Runs a scenario: the simulator loop, and (in-process form) an onboard agent per robot and
//! the planner, each with its own Zenoh session over TCP on 127.0.0.1, multicast off.

use crate::clock::{ClockMode, RunClock};
use crate::lidar::LidarModel;
use crate::scenario::{LidarPreset, RobotSpec, Scenario};
use crate::summary::{LatencyMs, Rejections, RobotSummary, Summary};
use crate::world::{self, World};
use nalgebra::{DVector, Vector2};
use offboard::{Dynamics, PlannerConfig, PlannerNode, RobotModel};
use onboard::guard::GuardConfig;
use onboard::link::{FaultKind, LinkFault};
use onboard::{Agent, AgentConfig, VelocityLimits, ZenohHwLink};
use protocol::{
    decode, DecodeLimits, DriveMode, Goal, HwActuation, HwState, KeyScheme, Odometry, PlannerStats,
    Pose2, RobotStatus, Topic, Twist2,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use record::{Recorder, RecorderOptions};
use safety::{ControlAffine, KinematicBicycle, Unicycle};
use std::collections::VecDeque;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zconfig::ZenohArgs;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::Wait;

mod configs;
mod membership;
mod outcome;
mod recording;
mod roles;
mod sim_robot;
mod trace;

pub use configs::{agent_config_for, description_for, planner_config_for};
use membership::*;
use outcome::RunEnd;
use recording::record_tick;
use roles::*;
use sim_robot::*;
use trace::Trace;

/// Which roles this process runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Roles {
    /// Simulator, one agent per robot and the planner, each with its own session.
    InProcess,
    /// Only the simulator; agents and planner run elsewhere (reached with `zenoh`).
    SimOnly,
}

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Clock.
    pub clock: ClockMode,
    /// Roles in this process.
    pub roles: Roles,
    /// The simulator session's endpoints (SimOnly), ignored in-process.
    pub zenoh: ZenohArgs,
    /// In-process: endpoints the agents listen on, one per robot (free ports if empty).
    pub agent_listen: Vec<String>,
    /// Key scheme.
    pub keys: KeyScheme,
    /// Signing keys (`--keys DIR`): the in-process agents and planners sign and check with
    /// them, and the simulator signs its goals as the operator. Unsigned by default.
    pub keyring: auth::Keyring,
    /// How long to wait for the agents and planner to appear.
    pub peer_wait: Duration,
    /// Replaces the scenario's seed.
    pub seed: Option<u64>,
    /// Writes one CSV line per robot and tick (time, pose, applied velocity, mode, clearance).
    pub trace: Option<std::path::PathBuf>,
    /// Link faults added to the scenario's `[[link.faults]]`.
    pub faults: Vec<LinkFault>,
    /// In-process: the endpoint the planner listens on (a free port if None).
    pub planner_listen: Option<String>,
    /// Record every topic and the simulator's ground truth to this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// Serve the same topics live to Foxglove on 127.0.0.1 at this port.
    pub live_port: Option<u16>,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            clock: ClockMode::Simulated,
            roles: Roles::InProcess,
            zenoh: ZenohArgs::default(),
            keyring: auth::Keyring::unsigned(),
            agent_listen: Vec::new(),
            keys: KeyScheme::default(),
            peer_wait: Duration::from_secs(20),
            seed: None,
            trace: None,
            faults: Vec::new(),
            planner_listen: None,
            record: None,
            live_port: None,
        }
    }
}

/// Why a run could not be carried out (as opposed to a run whose expectations failed).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A peer never appeared.
    #[error("{0}")]
    MissingPeer(String),
    /// Setting up a role failed.
    #[error("{0}")]
    Setup(String),
}

fn zerr(e: impl std::fmt::Display) -> RunError {
    RunError::Zenoh(e.to_string())
}

/// Runs a scenario to its end and summarises it.
pub fn run(scenario: &Scenario, options: &RunOptions) -> Result<Summary, RunError> {
    let wall_start = Instant::now();
    if options.roles == Roles::SimOnly {
        if let Some(r) = scenario.robots.iter().find(|r| r.joins_or_leaves()) {
            return Err(RunError::Setup(format!(
                "robot {} joins or leaves mid-run: that needs the in-process roles (not --sim-only)",
                r.id
            )));
        }
        if !scenario.planners.is_empty() {
            tracing::warn!(
                "[[planners]] run in-process only; with --sim-only the planners are elsewhere"
            );
        }
    }
    let (mut local, session) = match options.roles {
        Roles::InProcess => {
            let (roles, session) = LocalRoles::start(scenario, options)?;
            (Some(roles), session)
        }
        Roles::SimOnly => (None, open(&options.zenoh)?),
    };
    let recorder = if options.record.is_some() || options.live_port.is_some() {
        let sinks = RecorderOptions {
            mcap: options.record.clone(),
            live_port: options.live_port,
        };
        Some(Arc::new(
            Recorder::start(&sinks).map_err(|e| RunError::Setup(e.to_string()))?,
        ))
    } else {
        None
    };
    let subscribers = match &recorder {
        Some(r) => r
            .subscribe(&session, &options.keys)
            .map_err(|e| RunError::Setup(e.to_string()))?,
        None => Vec::new(),
    };
    let result = simulate(
        &session,
        scenario,
        options,
        wall_start,
        local.as_mut(),
        recorder.as_deref(),
    );
    drop(subscribers);
    drop(local);
    let _ = session.close().wait();
    if let Some(r) = recorder {
        let stats = r.finish().map_err(|e| RunError::Setup(e.to_string()))?;
        tracing::info!(
            messages = stats.messages.values().sum::<u64>(),
            rejected = stats.rejected,
            "recording closed"
        );
    }
    result
}

fn simulate(
    session: &zenoh::Session,
    scenario: &Scenario,
    options: &RunOptions,
    wall_start: Instant,
    mut local: Option<&mut LocalRoles>,
    recorder: Option<&Recorder>,
) -> Result<Summary, RunError> {
    let crashes: Vec<LinkFault> = all_faults(scenario, options)
        .into_iter()
        .filter(|f| f.kind == FaultKind::PlannerCrash)
        .collect();
    if !crashes.is_empty() && local.is_none() {
        tracing::warn!("planner_crash faults need the in-process roles; ignored with --sim-only");
    }
    let mut planner_down = false;
    let keys = &options.keys;
    let needed: Vec<(String, String)> = scenario
        .robots
        .iter()
        .filter(|r| r.join_s == 0.0)
        .flat_map(|r| tokens_of(keys, r))
        .collect();
    wait_for_tokens(session, keys, &needed, options.peer_wait)?;
    if let Some(rec) = recorder {
        for robot in scenario.robots.iter().filter(|r| r.join_s == 0.0) {
            rec.log_planner_config(robot.id.as_str(), &planner_config_for(scenario, robot));
        }
    }
    // Which planner sessions command each robot (a takeover or restart adds one).
    let (planner_sessions, _commands) = watch_planner_sessions(session, keys)?;
    let mut world = World::from_specs(&scenario.world.obstacles);
    let seed = options.seed.unwrap_or(scenario.seed);
    let actuations = session
        .declare_subscriber(keys.key_all_robots(Topic::HwActuation))
        .wait()
        .map_err(zerr)?;
    let mut robots = Vec::new();
    for (i, spec) in scenario.robots.iter().enumerate() {
        let link = if spec.join_s == 0.0 {
            Some(attach(
                session,
                keys,
                &options.keyring,
                spec,
                options.peer_wait,
            )?)
        } else {
            None
        };
        let mut robot = SimRobot::new(spec, robot_seed(seed, i), link);
        robot.budget_s = scenario.link.budget_ms * 1e-3;
        robots.push(robot);
    }

    let dt_ns = (1e9 / scenario.control_rate_hz).round() as u64;
    let dt_s = dt_ns as f64 * 1e-9;
    // A frame is due at the first tick at or after each lidar period (20 Hz on 50 Hz ticks:
    // ticks 0, 3, 5, 8, 10...), so the average rate is exact.
    let frames_by = |tick: u64| {
        (tick as f64 * scenario.lidar_rate_hz / scenario.control_rate_hz + 1e-9).floor() as u64
    };
    let goal_every = (scenario.control_rate_hz).round().max(1.0) as u64;
    let last_tick = (scenario.duration_s / dt_s).ceil() as u64;
    let lockstep = options.clock == ClockMode::Simulated;
    let mut clock = RunClock::new(options.clock);
    let index: HashMap<String, usize> = robots
        .iter()
        .enumerate()
        .map(|(i, r)| (r.spec.id.to_string(), i))
        .collect();
    let mut goal_seq = 0;
    let mut tick = 0;
    // The stamp of the tick before (a late actuation in real time answers that one).
    let mut prev_now_ns = 0;
    let mut pending: Vec<Pending> = Vec::new();
    let mut modes: Vec<DriveMode> = vec![DriveMode::Fallback; robots.len()];
    let watchdog_ns = 100_000_000;
    let mut trace = Trace::create(options.trace.as_deref())?;
    loop {
        let now_ns = clock.now_ns();
        let t_s = now_ns as f64 * 1e-9;
        world.set_time(t_s);
        if let Some(roles) = local.as_deref_mut() {
            let crashed = crashes.iter().any(|f| f.active(t_s));
            if crashed && !planner_down {
                tracing::info!(t_s, "planner crash");
                if roles.crash_planners() && lockstep {
                    for robot in roles.wait_agents_see_planners(false, options.peer_wait) {
                        tracing::warn!(robot, "the agent still sees the crashed planner");
                    }
                }
            } else if !crashed && planner_down {
                tracing::info!(t_s, "planner restart");
                // In simulated time the clock holds until every agent reaches the restarted
                // planner and it holds the goal, as at the start: the run repeats.
                if roles.restart_planners()? && lockstep {
                    for robot in roles.wait_agents_see_planners(true, options.peer_wait) {
                        tracing::warn!(robot, "no agent reaches the restarted planner");
                    }
                    for r in &robots {
                        sync_goal(session, keys, r, goal_seq)?;
                    }
                }
            }
            planner_down = crashed;
            for (i, r) in robots.iter_mut().enumerate() {
                if r.joined_s.is_none() && !r.join_started && t_s + 1e-9 >= r.spec.join_s {
                    tracing::info!(t_s, robot = %r.spec.id, "robot joins");
                    r.join_started = true;
                    let work = spawn_join(scenario, options, session, i, roles.join_endpoints());
                    pending.push(Pending::Join { index: i, work });
                } else if r.link.is_some() && r.spec.leave_s.is_some_and(|l| t_s + 1e-9 >= l) {
                    tracing::info!(t_s, robot = %r.spec.id, "robot leaves");
                    r.link = None;
                    r.left_s = Some(t_s);
                    r.velocity_base = Twist2::default();
                    let agent = roles.detach_agent(r.spec.id.as_str());
                    let work = spawn_leave(session, keys, &r.spec.id, agent, roles.fleet_watches());
                    pending.push(Pending::Leave { index: i, work });
                }
            }
            let (dying, orphans) = roles.crash_due(t_s);
            if !dying.is_empty() {
                // The dead process's own teardown must not stall the robots' clock.
                pending.push(Pending::Crash(std::thread::spawn(move || {
                    for (session, fleet) in dying {
                        fleet.stop();
                        let _ = session.close().wait();
                    }
                })));
            }
            // In simulated time the clock holds for joins, leaves and takeovers, as it does
            // while the processes start: the run repeats. In real time it runs on.
            let mut k = 0;
            while k < pending.len() {
                if lockstep || pending[k].is_finished() {
                    let p = pending.swap_remove(k);
                    let joined = settle(
                        p,
                        &mut robots,
                        roles,
                        session,
                        keys,
                        goal_seq,
                        lockstep,
                        t_s,
                    )?;
                    if let (Some(rec), Some(i)) = (recorder, joined) {
                        let spec = &robots[i].spec;
                        rec.log_planner_config(
                            spec.id.as_str(),
                            &planner_config_for(scenario, spec),
                        );
                    }
                } else {
                    k += 1;
                }
            }
            let orphans = if lockstep { orphans } else { Vec::new() };
            for robot in &orphans {
                let Some(&i) = index.get(robot) else {
                    continue;
                };
                if roles.wait_taken_over(robot, options.peer_wait) {
                    wait_for_tokens(
                        session,
                        keys,
                        &tokens_of(keys, &robots[i].spec),
                        options.peer_wait,
                    )?;
                    sync_goal(session, keys, &robots[i], goal_seq)?;
                } else {
                    tracing::warn!(robot, "no planner took the robot over");
                }
            }
        }
        let bodies: Vec<Option<([f64; 2], f64)>> = robots
            .iter()
            .map(|r| r.link.is_some().then_some((r.position, r.spec.radius_m)))
            .collect();
        for (i, r) in robots.iter_mut().enumerate() {
            if r.link.is_none() {
                continue;
            }
            let others: Vec<_> = (0..bodies.len())
                .filter(|&j| j != i)
                .filter_map(|j| bodies[j])
                .collect();
            r.observe(&world, &others, t_s);
        }
        let all_reached = robots
            .iter()
            .all(|r| r.time_to_goal_s.is_some() || r.left_s.is_some());
        let final_tick = tick >= last_tick || (scenario.stop_when_all_reached && all_reached);
        if tick.is_multiple_of(goal_every) {
            goal_seq += 1;
            for r in &robots {
                if let Some(link) = &r.link {
                    link.send_goal(&r.goal_message(goal_seq))?;
                }
            }
            if tick == 0 && (lockstep || recorder.is_some()) {
                // A barrier: a peer answers a query only after what was sent before it on
                // the same link, so once agent and planner answer, both hold the goal before
                // the first frame (a seeded run repeats) and the recorder, subscribed before,
                // hears their very first messages.
                for r in robots.iter().filter(|r| r.link.is_some()) {
                    let _: Option<RobotStatus> =
                        query_one(session, keys.key(&r.spec.id, Topic::AgentStats));
                    let _: Option<PlannerStats> =
                        query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
                }
            }
        }
        let lidar_due = tick == 0 || frames_by(tick) > frames_by(tick - 1);
        // What the lidars see this tick: the world, and the other robots' bodies.
        let bodies_world: Vec<(usize, world::Obstacle)> =
            if lidar_due && scenario.world.robots_visible {
                robots
                    .iter()
                    .enumerate()
                    .filter(|(_, r)| r.link.is_some())
                    .map(|(i, r)| {
                        let body = world::Obstacle::robot_body(
                            r.spec.id.as_str(),
                            r.position,
                            r.spec.radius_m,
                            r.spec.body_height(),
                        );
                        (i, body)
                    })
                    .collect()
            } else {
                Vec::new()
            };
        for (i, r) in robots.iter_mut().enumerate() {
            if r.link.is_none() {
                continue;
            }
            let seen;
            let scan_world = if bodies_world.len() > 1 {
                let mut w = world.clone();
                w.obstacles.extend(
                    bodies_world
                        .iter()
                        .filter(|(j, _)| *j != i)
                        .map(|(_, b)| b.clone()),
                );
                seen = w;
                &seen
            } else {
                &world
            };
            let state = r.hw_state(scan_world, tick, now_ns, lidar_due, lockstep, final_tick);
            if let Some(link) = &r.link {
                link.send_state(&state)?;
            }
        }
        // Collect this tick's actuations: simulated clock waits (the agent bounds its own
        // lock-step wait), real time waits until the next tick is due.
        let deadline = clock.wall_deadline(now_ns + dt_ns, Duration::from_secs(10));
        let answered = collect_actuations(
            &actuations,
            deadline,
            &mut robots,
            &index,
            &mut modes,
            Tick {
                tick,
                now_ns,
                lockstep,
                prev_now_ns,
                budget_ms: scenario.link.budget_ms,
            },
        )?;
        for (i, r) in robots.iter_mut().enumerate() {
            if !answered[i] {
                r.missing_actuations += 1;
                if now_ns.saturating_sub(r.last_actuation_ns) > watchdog_ns {
                    // The motor controller's own watchdog: no word from the agent, stop.
                    r.velocity_base = Twist2::default();
                }
            }
        }
        if let Some(rec) = recorder {
            record_tick(rec, now_ns, t_s, &world, &robots);
        }
        if final_tick {
            break;
        }
        trace.write_tick(t_s, &robots, &modes);
        for r in robots.iter_mut().filter(|r| r.link.is_some()) {
            r.integrate(dt_s);
        }
        tick += 1;
        prev_now_ns = now_ns;
        clock.advance_to(tick * dt_ns);
    }
    let sim_time_s = tick as f64 * dt_s;
    if let Some(roles) = local {
        let t_s = clock.now_ns() as f64 * 1e-9;
        for p in pending.drain(..) {
            settle(
                p,
                &mut robots,
                roles,
                session,
                keys,
                goal_seq,
                lockstep,
                t_s,
            )?;
        }
    }

    let sessions = planner_sessions
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone();
    Ok(RunEnd {
        scenario,
        options,
        session,
        keys,
        recorder,
        ticks: tick + 1,
        dt_s,
        sim_time_s,
        planner_sessions: &sessions,
        wall_start,
    }
    .summarise(&robots))
}

/// Log throttle of malformed actuations (a flood on `hw/**` must not flood the log).
static MALFORMED_ACTUATIONS: protocol::RefusalLog = protocol::RefusalLog::new();
/// Log throttle of actuations whose tag did not check.
static FORGED_ACTUATIONS: protocol::RefusalLog = protocol::RefusalLog::new();

/// Per robot, the filter report of the newest command published for it.
#[derive(Clone, Debug, Default)]
pub(super) struct PlannerWatch {
    pub(super) last_report: HashMap<String, protocol::FilterReport>,
}

/// The watch, kept up to date by the subscriber returned with it.
type PlannerSessions = Arc<std::sync::Mutex<PlannerWatch>>;

fn watch_planner_sessions(
    session: &zenoh::Session,
    keys: &KeyScheme,
) -> Result<(PlannerSessions, zenoh::pubsub::Subscriber<()>), RunError> {
    let planner_sessions: PlannerSessions = Default::default();
    let sessions_c = planner_sessions.clone();
    let subscriber = session
        .declare_subscriber(keys.key_all_robots(Topic::Cmd))
        .callback(move |sample| {
            if let Ok(c) = decode::<protocol::VelocityCommand>(
                &sample.payload().to_bytes(),
                &DecodeLimits::default(),
            ) {
                let mut watch = sessions_c.lock().unwrap_or_else(|e| e.into_inner());
                watch
                    .last_report
                    .insert(c.robot_id.clone(), c.diagnostics.filter);
            }
        })
        .wait()
        .map_err(zerr)?;
    Ok((planner_sessions, subscriber))
}

/// The tick actuations are collected for.
#[derive(Clone, Copy)]
struct Tick {
    tick: u64,
    now_ns: u64,
    lockstep: bool,
    /// The stamp of the tick before, ns.
    prev_now_ns: u64,
    /// The latency budget the agents are held to, ms.
    budget_ms: f64,
}

/// Applies the agents' actuations for tick `at` as they arrive, until every robot present
/// has answered or `deadline` passes; returns which robots answered.
fn collect_actuations(
    actuations: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    deadline: Instant,
    robots: &mut [SimRobot],
    index: &HashMap<String, usize>,
    modes: &mut [DriveMode],
    at: Tick,
) -> Result<Vec<bool>, RunError> {
    let (tick, now_ns, lockstep) = (at.tick, at.now_ns, at.lockstep);
    let mut answered: Vec<bool> = robots.iter().map(|r| r.link.is_none()).collect();
    while answered.iter().any(|a| !a) {
        let sample = match actuations.recv_deadline(deadline) {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => return Err(zerr(e)),
        };
        let bytes = sample.payload().to_bytes();
        let Ok(act) = decode::<HwActuation>(&bytes, &DecodeLimits::default()) else {
            if let Some(left_out) = MALFORMED_ACTUATIONS.note(std::time::Instant::now()) {
                tracing::warn!(
                    left_out,
                    "malformed actuation ignored (logged once per 10 s)"
                );
            }
            continue;
        };
        let Some(&i) = index.get(&act.robot_id) else {
            continue;
        };
        // hw/** goes around the agent and its guard: in a signed run only the robot's own
        // agent (its key) may actuate it, whoever else can reach the key.
        if let Some(link) = &robots[i].link {
            if let Err(e) = link.hw_seal.admit_sample(&sample, &bytes) {
                robots[i].refused_actuations += 1;
                if let Some(left_out) = FORGED_ACTUATIONS.note(std::time::Instant::now()) {
                    tracing::warn!(error = %e, left_out, "actuation not authenticated, ignored (logged once per 10 s)");
                }
                continue;
            }
        }
        if robots[i].link.is_some() && (act.tick == tick || (!lockstep && act.tick + 1 == tick)) {
            let r = &mut robots[i];
            r.set_velocity(act.velocity_base, now_ns);
            r.mode = act.mode;
            // The stamp of the frame the applied command answers (None: none, or one too old
            // to be remembered).
            let answered_stamp = act.answers_lidar_seq.and_then(|seq| {
                r.lidar_stamps
                    .iter()
                    .find(|(s, _)| *s == seq)
                    .map(|&(_, stamp)| stamp)
            });
            r.command_age_ms =
                answered_stamp.map(|stamp| now_ns.saturating_sub(stamp) as f64 * 1e-6);
            // The simulator's own check of the fallback rule: a command applied in NOMINAL is
            // younger than the budget by this clock, not only by the agent's, at the stamp of
            // the tick the agent judged it on (in real time a late actuation answers the tick
            // before).
            let judged_ns = if act.tick == tick {
                now_ns
            } else {
                at.prev_now_ns
            };
            let stale = answered_stamp.is_none_or(|stamp| {
                judged_ns.saturating_sub(stamp) as f64 * 1e-6 > at.budget_ms + 1e-6
            });
            if act.mode == DriveMode::Nominal && stale {
                r.stale_nominal_ticks += 1;
            }
            robots[i].ever_nominal |= act.mode == DriveMode::Nominal;
            modes[i] = act.mode;
            answered[i] |= act.tick == tick;
        }
    }
    Ok(answered)
}
