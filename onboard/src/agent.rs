//! The agent loop: for each control tick, publish the robot's sensors, watch the age of the
//! newest valid command against the latency budget, and let the planner (NOMINAL) or the
//! onboard guard (FALLBACK) drive; every transition is published with its reason.
//!
//! The mode rule itself (budget, hysteresis, transitions) is [`crate::mode`]'s pure state
//! machine; this object owns the Zenoh session's declarations and applies its transitions.
//! In NOMINAL the guard also vets each planner command against the newest local scan
//! (`vet_nominal`, on by default): the planner's view is up to a budget old, the robot's own
//! scan is at most one lidar period old, and the vetting costs microseconds.

use crate::guard::{Guard, GuardConfig};
use crate::io::{Actuation, RobotIo, RobotIoError, RobotTick};
use crate::latency::LatencyWindow;
use crate::link::{Impairment, LinkFault};
use crate::mode::{FallbackRule, ModeMachine, Transition};
pub use crate::validate::VelocityLimits;
use crate::validate::{CommandValidator, Rejection};
use protocol::{
    decode, encode, AgentCounters, DecodeLimits, DriveMode, Goal, KeyScheme, ModeTransition,
    Odometry, RobotDescription, RobotId, RobotStatus, Topic, Twist2, VelocityCommand,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Agent settings. Defaults: humanoid limits, a 250 ms latency budget (robot clock), 500 ms
/// of healthy link before NOMINAL returns, the guard on (also vetting NOMINAL commands), no
/// scripted faults, lock-step waits of at most 2 s (wall), status every 1 s.
#[derive(Clone, Debug)]
pub struct AgentConfig {
    /// The robot.
    pub robot_id: RobotId,
    /// Key scheme.
    pub keys: KeyScheme,
    /// Velocity limits; commands beyond them are refused.
    pub limits: VelocityLimits,
    /// Largest message accepted.
    pub decode_limits: DecodeLimits,
    /// A command older than this (now - echoed sensor stamp, robot clock) is stale, ns.
    pub latency_budget_ns: u64,
    /// Commands must stay fresh this long before FALLBACK hands back to NOMINAL, ns.
    pub recovery_ns: u64,
    /// The onboard guard (None: hold still in FALLBACK, no vetting).
    pub guard: Option<GuardConfig>,
    /// Vet NOMINAL commands with the guard.
    pub vet_nominal: bool,
    /// Scripted link faults in this agent's message path.
    pub link_faults: Vec<LinkFault>,
    /// Seed of the impairment's random draws.
    pub fault_seed: u64,
    /// Longest lock-step wait for the planner's answer, wall clock.
    pub lockstep_wait: Duration,
    /// Status publication period, robot clock, ns.
    pub status_period_ns: u64,
    /// The monotonic wall clock latency is measured on (frame published -> its command
    /// received); `Instant::now` outside tests.
    pub wall_clock: fn() -> Instant,
    /// What the agent answers on `<prefix>/<robot>/description` (planners discover robots
    /// by their liveliness token and read this); no queryable if None.
    pub description: Option<RobotDescription>,
    /// Signing keys (`--keys DIR`): the planner's checks commands, the operator's goals, the
    /// robot's signs odometry and lidar. Unsigned by default.
    pub keyring: auth::Keyring,
}

impl AgentConfig {
    /// Defaults for `robot_id`.
    pub fn new(robot_id: RobotId) -> Self {
        Self {
            robot_id,
            keys: KeyScheme::default(),
            limits: VelocityLimits::default(),
            decode_limits: DecodeLimits::default(),
            latency_budget_ns: 250_000_000,
            recovery_ns: 500_000_000,
            guard: Some(GuardConfig::default()),
            vet_nominal: true,
            link_faults: Vec::new(),
            fault_seed: 0,
            lockstep_wait: Duration::from_secs(2),
            status_period_ns: 1_000_000_000,
            wall_clock: Instant::now,
            description: None,
            keyring: auth::Keyring::unsigned(),
        }
    }
}

/// Agent failures.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A Zenoh declaration or publication failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The robot I/O failed.
    #[error(transparent)]
    Io(#[from] RobotIoError),
    /// A signing key this agent needs is missing or malformed.
    #[error(transparent)]
    Keys(#[from] auth::KeyError),
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Zenoh(e.to_string())
}

/// State shared between the command subscriber (Zenoh's thread) and the control loop.
struct Shared {
    /// This boot's id, stamped on every frame and sample published: drawn afresh when the
    /// robot's clock restarts, so nothing answering the old boot's frames is applied.
    boot_id: u64,
    /// Planner sessions whose commands were applied (for `planner_sessions_applied`).
    sessions_applied: std::collections::HashSet<u128>,
    validator: CommandValidator,
    impairment: Impairment,
    latest: Option<VelocityCommand>,
    counters: AgentCounters,
    latency: LatencyWindow,
    command_age: LatencyWindow,
    mode: DriveMode,
    last_tick: u64,
    stamp_robot_ns: u64,
    /// Log throttles of the refusals, by kind: decode, wrong robot, out of order, out of
    /// limits, unauthenticated.
    refusal_logs: [protocol::RefusalLog; 5],
    /// Newest frame whose answer has arrived (before the impairment); ends lock-step waits.
    arrived_answer_seq: Option<u64>,
    goal: Option<[f64; 2]>,
    last_transition: Option<ModeTransition>,
    decode_limits: DecodeLimits,
    wall_clock: fn() -> Instant,
    /// The robot's planner holds its liveliness token (a viewer or recorder subscribing to
    /// the sensors is not a planner and must not make lock-step wait).
    planner_alive: bool,
}

impl Shared {
    /// The state of an agent that has seen nothing of its robot's run.
    fn new(config: &AgentConfig) -> Self {
        let boot_id = rand::random();
        Shared {
            boot_id,
            sessions_applied: Default::default(),
            validator: CommandValidator::new(
                config.robot_id.as_str(),
                config.limits,
                config.decode_limits,
            )
            .for_boot(boot_id),
            impairment: Impairment::new(config.link_faults.clone(), config.fault_seed),
            latest: None,
            counters: AgentCounters::default(),
            latency: LatencyWindow::new(2048),
            command_age: LatencyWindow::new(2048),
            mode: DriveMode::Fallback,
            last_tick: 0,
            stamp_robot_ns: 0,
            refusal_logs: Default::default(),
            arrived_answer_seq: None,
            goal: None,
            last_transition: None,
            decode_limits: config.decode_limits,
            wall_clock: config.wall_clock,
            planner_alive: false,
        }
    }

    fn status(&self, robot_id: &str, seq: u64) -> RobotStatus {
        let mut counters = self.counters;
        counters.impairment_dropped = self.impairment.dropped;
        RobotStatus {
            robot_id: robot_id.to_owned(),
            seq,
            stamp_robot_ns: self.stamp_robot_ns,
            last_tick: self.last_tick,
            mode: self.mode,
            counters,
            latency_ms: self.latency.summary(),
            command_age_ms: self.command_age.summary(),
            last_transition: self.last_transition.clone(),
        }
    }

    /// A command's bytes reached the robot: note the answer for lock-step, pass it through
    /// the impairment, validate what is delivered.
    fn on_arrival(&mut self, bytes: Vec<u8>) {
        if let Ok(c) = decode::<VelocityCommand>(&bytes, &self.decode_limits) {
            // Only an answer to a frame this agent really published, in this boot, counts.
            if c.answers_boot_id == self.boot_id
                && self
                    .validator
                    .is_published(c.answers_lidar_seq, c.answers_stamp_robot_ns)
            {
                self.arrived_answer_seq = self.arrived_answer_seq.max(Some(c.answers_lidar_seq));
            }
        }
        let now = self.stamp_robot_ns;
        if let Some(delivered) = self.impairment.receive(now, bytes) {
            self.on_command_bytes(&delivered);
        }
    }

    /// A command or goal whose tag did not check: counted, logged once.
    fn on_unauthenticated(&mut self, what: &str, error: &auth::AuthError) {
        self.counters.rejected_unauthenticated += 1;
        if let Some(left_out) = self.refusal_logs[4].note(std::time::Instant::now()) {
            tracing::warn!(%error, left_out, "{what} not authenticated, ignored (logged once per 10 s)");
        } else {
            tracing::debug!(%error, "{what} not authenticated");
        }
    }

    fn on_command_bytes(&mut self, bytes: &[u8]) {
        match self.validator.check(bytes, (self.wall_clock)()) {
            Ok(accepted) => {
                if let Some(ms) = accepted.latency_ms {
                    self.latency.push(ms);
                }
                self.latest = Some(accepted.command);
            }
            Err(rejection) => {
                let (kind, counter) = match &rejection {
                    Rejection::Decode(_) => (0, &mut self.counters.rejected_decode),
                    Rejection::WrongRobot(_) => (1, &mut self.counters.rejected_wrong_robot),
                    Rejection::OutOfOrder(_) => (2, &mut self.counters.rejected_out_of_order),
                    Rejection::OutOfLimits { .. } => (3, &mut self.counters.rejected_out_of_limits),
                };
                *counter += 1;
                // A hostile sender must not flood the log: each kind at most once per 10 s.
                if let Some(left_out) = self.refusal_logs[kind].note(std::time::Instant::now()) {
                    tracing::warn!(%rejection, left_out, "command rejected (logged once per 10 s per kind)");
                } else {
                    tracing::debug!(%rejection, "command rejected");
                }
            }
        }
    }
}

type SharedCell = Arc<(Mutex<Shared>, Condvar)>;

fn lock(cell: &SharedCell) -> MutexGuard<'_, Shared> {
    // A panic elsewhere must not stop the robot's control loop: take the data as it is.
    cell.0
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The onboard agent of one robot.
pub struct Agent {
    config: AgentConfig,
    shared: SharedCell,
    lidar_pub: zenoh::pubsub::Publisher<'static>,
    odom_pub: zenoh::pubsub::Publisher<'static>,
    status_pub: zenoh::pubsub::Publisher<'static>,
    /// Tags the odometry and lidar the planner believes.
    sensor_seal: auth::Seal,
    _cmd_sub: zenoh::pubsub::Subscriber<()>,
    _goal_sub: zenoh::pubsub::Subscriber<()>,
    _stats: zenoh::query::Queryable<()>,
    _planner_token: zenoh::pubsub::Subscriber<()>,
    _description: Option<zenoh::query::Queryable<()>>,
    _token: zenoh::liveliness::LivelinessToken,
    guard: Option<Guard>,
    status_seq: u64,
    next_status_ns: u64,
    applied: Option<(u128, u64)>,
    mode: ModeMachine,
    planner_seen: bool,
    last_good: Option<(Twist2, u64)>,
}

impl Agent {
    /// Declares the agent's publishers, command and goal subscribers, stats queryable and
    /// liveliness token on `session`.
    pub fn new(session: &zenoh::Session, config: AgentConfig) -> Result<Self, AgentError> {
        let id = &config.robot_id;
        let keys = &config.keys;
        let shared: SharedCell = Arc::new((Mutex::new(Shared::new(&config)), Condvar::new()));
        let sensor_pub = |topic| {
            session
                .declare_publisher(keys.key(id, topic))
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::DataHigh)
                .wait()
                .map_err(zerr)
        };
        let lidar_pub = sensor_pub(Topic::Lidar)?;
        let odom_pub = sensor_pub(Topic::Odom)?;
        let status_pub = sensor_pub(Topic::Status)?;
        config.keyring.warn_if_unsigned("onboard agent");
        let sensor_seal = auth::Seal::of(&config.keyring, auth::Signer::Robot, id.as_str())?;
        let command_seal = auth::Seal::of(&config.keyring, auth::Signer::Planner, id.as_str())?;
        let goal_seal = auth::Seal::of(&config.keyring, auth::Signer::Operator, id.as_str())?;
        let cell = shared.clone();
        let cmd_sub = session
            .declare_subscriber(keys.key(id, Topic::Cmd))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes().into_owned();
                match command_seal.admit_sample(&sample, &bytes) {
                    Ok(()) => lock(&cell).on_arrival(bytes),
                    Err(e) => lock(&cell).on_unauthenticated("command", &e),
                }
                // Wake a lock-step wait even on a refusal: a refused answer is still an answer.
                cell.1.notify_all();
            })
            .wait()
            .map_err(zerr)?;
        let (cell, robot, limits) = (shared.clone(), id.to_string(), config.decode_limits);
        let goal_refusals = protocol::RefusalLog::default();
        let goal_sub = session
            .declare_subscriber(keys.key(id, Topic::Goal))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if let Err(e) = goal_seal.admit_sample(&sample, &bytes) {
                    return lock(&cell).on_unauthenticated("goal", &e);
                }
                match decode::<Goal>(&bytes, &limits) {
                    Ok(g) if g.robot_id == robot => lock(&cell).goal = Some(g.goal_odom_m),
                    Ok(_) => lock(&cell).counters.rejected_wrong_robot += 1,
                    Err(e) => {
                        lock(&cell).counters.rejected_decode += 1;
                        if let Some(left_out) = goal_refusals.note(std::time::Instant::now()) {
                            tracing::warn!(error = %e, left_out, "goal rejected (logged once per 10 s)");
                        }
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        let cell = shared.clone();
        let robot = id.to_string();
        let stats = session
            .declare_queryable(keys.key(id, Topic::AgentStats))
            .callback(move |query| {
                let status = lock(&cell).status(&robot, 0);
                if let Err(e) = query
                    .reply(query.key_expr().clone(), encode(&status))
                    .wait()
                {
                    tracing::warn!(error = %e, "stats reply failed");
                }
            })
            .wait()
            .map_err(zerr)?;
        let cell = shared.clone();
        let planner_token = session
            .liveliness()
            .declare_subscriber(keys.key(id, Topic::AlivePlanner))
            .history(true)
            .callback(move |sample| {
                lock(&cell).planner_alive = sample.kind() == zenoh::sample::SampleKind::Put;
                cell.1.notify_all();
            })
            .wait()
            .map_err(zerr)?;
        let description = match &config.description {
            Some(d) => {
                let bytes = encode(d);
                Some(
                    session
                        .declare_queryable(keys.key(id, Topic::Description))
                        .callback(move |query| {
                            if let Err(e) =
                                query.reply(query.key_expr().clone(), bytes.clone()).wait()
                            {
                                tracing::warn!(error = %e, "description reply failed");
                            }
                        })
                        .wait()
                        .map_err(zerr)?,
                )
            }
            None => None,
        };
        let token = session
            .liveliness()
            .declare_token(keys.key(id, Topic::AliveAgent))
            .wait()
            .map_err(zerr)?;
        let rule = FallbackRule {
            budget_ns: config.latency_budget_ns,
            recovery_ns: config.recovery_ns,
        };
        Ok(Self {
            guard: config.guard.map(Guard::new),
            config,
            shared,
            lidar_pub,
            odom_pub,
            status_pub,
            sensor_seal,
            _cmd_sub: cmd_sub,
            _goal_sub: goal_sub,
            _stats: stats,
            _planner_token: planner_token,
            _description: description,
            _token: token,
            status_seq: 0,
            next_status_ns: 0,
            applied: None,
            mode: ModeMachine::new(rule),
            planner_seen: false,
            last_good: None,
        })
    }

    /// Runs until `stop` is set or the robot I/O fails.
    pub fn run(&mut self, io: &mut dyn RobotIo, stop: &AtomicBool) -> Result<(), AgentError> {
        while !stop.load(Ordering::Relaxed) {
            if let Some(tick) = io.next_tick()? {
                let final_tick = tick.final_tick;
                let actuation = self.handle_tick(&tick)?;
                io.apply(tick.tick, &actuation)?;
                if final_tick {
                    tracing::info!(tick = tick.tick, "final tick handled");
                }
            }
        }
        Ok(())
    }

    /// The current status.
    pub fn status(&self) -> RobotStatus {
        lock(&self.shared).status(self.config.robot_id.as_str(), self.status_seq)
    }

    fn publish_lidar(&mut self, bytes: Vec<u8>, frame: (u64, u64)) -> Result<(), AgentError> {
        lock(&self.shared)
            .validator
            .note_published(frame.0, frame.1, (self.config.wall_clock)());
        self.sensor_seal.put(&self.lidar_pub, bytes).map_err(zerr)
    }

    /// One control tick: publish sensors (through the link impairment), wait in lock-step if
    /// asked, decide the mode and the actuation.
    pub fn handle_tick(&mut self, tick: &RobotTick) -> Result<Actuation, AgentError> {
        let now_ns = tick.stamp_robot_ns;
        let pose = tick.odometry.odom_from_base;
        if tick.lockstep && !self.planner_seen {
            // Before the first odometry leaves: a planner that misses it skips the first
            // frame (it cannot place it), which costs a timeout and changes the run.
            self.planner_listening()?;
        }
        if now_ns < lock(&self.shared).stamp_robot_ns {
            self.restart();
        }
        // Deliver held commands and collect held sensor data due now.
        let due_up = {
            let mut shared = lock(&self.shared);
            shared.stamp_robot_ns = now_ns;
            shared.last_tick = tick.tick;
            for bytes in shared.impairment.due_down(now_ns) {
                shared.on_command_bytes(&bytes);
            }
            shared.impairment.due_up(now_ns)
        };
        // In lock-step every frame is answered before the next leaves: the planner keeps only
        // the newest frame, so frames released together (a link delay ending) would otherwise
        // be answered or skipped depending on thread timing, and a seeded run would not repeat.
        for (bytes, frame) in due_up {
            match frame {
                Some(f) => {
                    self.publish_lidar(bytes, f)?;
                    self.lockstep_wait(tick, f.0)?;
                }
                None => self.sensor_seal.put(&self.odom_pub, bytes).map_err(zerr)?,
            }
        }
        let boot_id = lock(&self.shared).boot_id;
        let odom = encode(&Odometry {
            boot_id,
            ..tick.odometry.clone()
        });
        let odom_now = lock(&self.shared).impairment.send(now_ns, odom, None);
        if let Some(bytes) = odom_now {
            self.sensor_seal.put(&self.odom_pub, bytes).map_err(zerr)?;
        }
        if let Some(frame) = &tick.lidar {
            let tag = (frame.seq, frame.stamp_robot_ns);
            let bytes = protocol::encode_lidar_for_boot(frame, boot_id);
            let lidar_now = lock(&self.shared).impairment.send(now_ns, bytes, Some(tag));
            if let Some(bytes) = lidar_now {
                self.publish_lidar(bytes, tag)?;
                self.lockstep_wait(tick, frame.seq)?;
            }
            // After the frame left: the planner's copy must not wait for the guard's map;
            // the guard has the scan before it decides this tick either way.
            if let Some(guard) = self.guard.as_mut() {
                guard.update_scan(frame, &pose);
            }
        }
        let actuation = self.decide(tick, now_ns)?;
        Ok(actuation)
    }

    /// The robot's clock went backwards: the robot restarted (a reboot, a new simulator run).
    /// Nothing from before is applied: the commands, the frames they answer, the mode, the
    /// guard's map and the fault schedule all belong to the old clock; the counters start
    /// again, so a run's figures are its own.
    fn restart(&mut self) {
        tracing::warn!(
            "the robot's clock went backwards: the robot restarted; the agent starts afresh"
        );
        {
            let mut shared = lock(&self.shared);
            let planner_alive = shared.planner_alive;
            *shared = Shared::new(&self.config);
            shared.planner_alive = planner_alive;
        }
        self.guard = self.config.guard.map(Guard::new);
        self.next_status_ns = 0;
        self.applied = None;
        self.mode = ModeMachine::new(FallbackRule {
            budget_ns: self.config.latency_budget_ns,
            recovery_ns: self.config.recovery_ns,
        });
        self.planner_seen = false;
        self.last_good = None;
    }

    /// In lock-step with a live planner, waits (bounded) for the answer to frame `seq`.
    fn lockstep_wait(&mut self, tick: &RobotTick, seq: u64) -> Result<(), AgentError> {
        if tick.lockstep && self.planner_listening()? {
            self.wait_for_answer(seq);
        }
        Ok(())
    }

    /// Whether the robot's planner is alive. The first time, in lock-step, wait (bounded) for
    /// one and for its odometry and lidar subscriptions: a frame sent before it started would
    /// only cost a timeout. The token alone is not enough: when a planner connects, Zenoh
    /// hands over its declarations in no set order, so the token can come first.
    fn planner_listening(&mut self) -> Result<bool, AgentError> {
        let first = !self.planner_seen;
        self.planner_seen = true;
        let deadline = Instant::now() + self.config.lockstep_wait;
        if first {
            // Whatever the wait gives, do not wait again: a missing planner costs one wait.
            let mut shared = lock(&self.shared);
            while !shared.planner_alive {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                shared = match self.shared.1.wait_timeout(shared, deadline - now) {
                    Ok((guard, _)) => guard,
                    Err(poisoned) => poisoned.into_inner().0,
                };
            }
            if shared.planner_alive {
                drop(shared);
                for publisher in [&self.odom_pub, &self.lidar_pub] {
                    if !zconfig::wait_for_subscriber(publisher, deadline).map_err(zerr)? {
                        tracing::warn!(key = %publisher.key_expr(), "the planner is alive but does not subscribe");
                    }
                }
            }
        }
        Ok(lock(&self.shared).planner_alive)
    }

    fn transition_to(
        shared: &mut Shared,
        next_status_ns: &mut u64,
        now_ns: u64,
        to: DriveMode,
        reason: String,
    ) {
        tracing::info!(?to, %reason, "mode transition");
        shared.mode = to;
        shared.last_transition = Some(ModeTransition {
            stamp_robot_ns: now_ns,
            to,
            reason,
        });
        // Publish the transition right away with the status of this tick.
        *next_status_ns = now_ns;
    }

    fn decide(&mut self, tick: &RobotTick, now_ns: u64) -> Result<Actuation, AgentError> {
        let budget = self.config.latency_budget_ns;
        let pose = tick.odometry.odom_from_base;
        let cell = self.shared.clone();
        let mut shared = lock(&cell);
        shared.counters.odom_published += 1;
        shared.counters.lidar_published += u64::from(tick.lidar.is_some());
        let newest_stamp = shared.latest.as_ref().map(|c| c.answers_stamp_robot_ns);
        let step = self.mode.step(now_ns, newest_stamp);
        let fresh = if step.fresh {
            shared.latest.clone()
        } else {
            None
        };
        match step.transition {
            Some(Transition::Engaged { command_age_ns }) => {
                shared.counters.fallback_engagements += 1;
                shared.counters.max_engage_delay_ns =
                    shared.counters.max_engage_delay_ns.max(command_age_ns);
                let reason = format!(
                    "no command younger than the {} ms budget (newest is {:.0} ms old)",
                    budget / 1_000_000,
                    command_age_ns as f64 / 1e6
                );
                tracing::warn!(tick = tick.tick, %reason, "FALLBACK");
                Self::transition_to(
                    &mut shared,
                    &mut self.next_status_ns,
                    now_ns,
                    DriveMode::Fallback,
                    reason,
                );
            }
            Some(Transition::Recovered {
                fresh_for_ns,
                first,
            }) => {
                if !first {
                    shared.counters.recoveries += 1;
                }
                let reason = format!("commands fresh for {:.0} ms", fresh_for_ns as f64 / 1e6);
                Self::transition_to(
                    &mut shared,
                    &mut self.next_status_ns,
                    now_ns,
                    DriveMode::Nominal,
                    reason,
                );
            }
            None => {}
        }
        let goal = shared.goal;
        let actuation = match (shared.mode, fresh) {
            (DriveMode::Nominal, Some(command)) => {
                let id = (command.planner_session, command.seq);
                if self.applied != Some(id) {
                    self.applied = Some(id);
                    shared.counters.commands_applied += 1;
                    if shared.sessions_applied.insert(command.planner_session) {
                        shared.counters.planner_sessions_applied += 1;
                    }
                }
                shared.counters.ticks_driven_by_planner += 1;
                shared
                    .command_age
                    .push(now_ns.saturating_sub(command.answers_stamp_robot_ns) as f64 / 1e6);
                let mut velocity = command.velocity_base;
                if let (true, Some(guard)) = (self.config.vet_nominal, self.guard.as_mut()) {
                    let out = guard.filter(&pose, &velocity);
                    if out.changed {
                        shared.counters.guard_vetoes += 1;
                    }
                    velocity = out.velocity_base;
                }
                self.last_good = Some((velocity, now_ns));
                Actuation {
                    velocity_base: velocity,
                    mode: DriveMode::Nominal,
                    answers_lidar_seq: Some(command.answers_lidar_seq),
                }
            }
            _ => {
                shared.counters.ticks_without_command += 1;
                if self.mode.guard_in_charge(now_ns) {
                    shared.counters.fallback_ticks += 1;
                }
                let velocity = match self.guard.as_mut() {
                    Some(guard) => {
                        let last = self
                            .last_good
                            .map(|(v, t)| (v, now_ns.saturating_sub(t) as f64 * 1e-9));
                        let nominal = guard.nominal(&pose, goal, last);
                        guard.filter_in_charge(&pose, &nominal).velocity_base
                    }
                    None => Twist2::default(),
                };
                Actuation {
                    velocity_base: velocity,
                    mode: DriveMode::Fallback,
                    answers_lidar_seq: None,
                }
            }
        };
        if now_ns >= self.next_status_ns || tick.final_tick {
            self.next_status_ns = now_ns + self.config.status_period_ns;
            self.status_seq += 1;
            let status = shared.status(self.config.robot_id.as_str(), self.status_seq);
            drop(shared);
            self.status_pub.put(encode(&status)).wait().map_err(zerr)?;
        }
        Ok(actuation)
    }

    fn wait_for_answer(&self, lidar_seq: u64) {
        let deadline = Instant::now() + self.config.lockstep_wait;
        let mut shared = lock(&self.shared);
        loop {
            if shared.arrived_answer_seq.is_some_and(|s| s >= lidar_seq) {
                return;
            }
            let now = Instant::now();
            if now >= deadline {
                shared.counters.lockstep_timeouts += 1;
                tracing::warn!(lidar_seq, "lock-step: no answer from the planner in time");
                return;
            }
            shared = match self.shared.1.wait_timeout(shared, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
    }
}
