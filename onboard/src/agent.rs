//! The agent loop: for each control tick from the robot, publish its sensors, take the
//! newest valid command and apply it if it is fresh, else hold still; count everything.

use crate::io::{Actuation, RobotIo, RobotIoError, RobotTick};
use crate::latency::LatencyWindow;
pub use crate::validate::VelocityLimits;
use crate::validate::{CommandValidator, Rejection};
use protocol::{
    encode, AgentCounters, DecodeLimits, DriveMode, KeyScheme, RobotId, RobotStatus, Topic, Twist2,
    VelocityCommand,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Agent settings. Defaults: humanoid limits, commands older than 500 ms (robot clock) are
/// not applied, lock-step waits at most 2 s (wall), status every 1 s (robot clock).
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
    /// A command older than this (now - echoed stamp, robot clock) is not applied, ns.
    pub command_timeout_ns: u64,
    /// Longest lock-step wait for the planner's answer, wall clock.
    pub lockstep_wait: Duration,
    /// Status publication period, robot clock, ns.
    pub status_period_ns: u64,
}

impl AgentConfig {
    /// Defaults for `robot_id`.
    pub fn new(robot_id: RobotId) -> Self {
        Self {
            robot_id,
            keys: KeyScheme::default(),
            limits: VelocityLimits::default(),
            decode_limits: DecodeLimits::default(),
            command_timeout_ns: 500_000_000,
            lockstep_wait: Duration::from_secs(2),
            status_period_ns: 1_000_000_000,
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
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Zenoh(e.to_string())
}

/// State shared between the command subscriber (Zenoh's thread) and the control loop.
struct Shared {
    validator: CommandValidator,
    latest: Option<VelocityCommand>,
    counters: AgentCounters,
    latency: LatencyWindow,
    mode: DriveMode,
    last_tick: u64,
    stamp_robot_ns: u64,
    logged_kinds: u8,
    /// Newest frame answered by a known planner, even by a refused command (ends lock-step
    /// waits, so that a planner bug costs one refusal, not a timeout per frame).
    answered_lidar_seq: Option<u64>,
    /// Planner sessions that have had a command accepted.
    known_sessions: Vec<u64>,
}

impl Shared {
    fn status(&self, robot_id: &str, seq: u64) -> RobotStatus {
        RobotStatus {
            robot_id: robot_id.to_owned(),
            seq,
            stamp_robot_ns: self.stamp_robot_ns,
            last_tick: self.last_tick,
            mode: self.mode,
            counters: self.counters,
            latency_ms: self.latency.summary(),
        }
    }

    fn on_command_bytes(&mut self, bytes: &[u8]) -> bool {
        match self.validator.check(bytes, Instant::now()) {
            Ok(accepted) => {
                if let Some(ms) = accepted.latency_ms {
                    self.latency.push(ms);
                }
                self.answered_lidar_seq = self
                    .answered_lidar_seq
                    .max(Some(accepted.command.answers_lidar_seq));
                if !self
                    .known_sessions
                    .contains(&accepted.command.planner_session)
                {
                    if self.known_sessions.len() == 8 {
                        self.known_sessions.remove(0);
                    }
                    self.known_sessions.push(accepted.command.planner_session);
                }
                self.latest = Some(accepted.command);
                true
            }
            Err(rejection) => {
                if let Rejection::OutOfLimits {
                    answers_lidar_seq,
                    planner_session,
                    ..
                } = &rejection
                {
                    // Only a planner already trusted can end a wait; a stranger cannot.
                    if self.known_sessions.contains(planner_session) {
                        self.answered_lidar_seq =
                            self.answered_lidar_seq.max(Some(*answers_lidar_seq));
                    }
                }
                let (bit, counter) = match &rejection {
                    Rejection::Decode(_) => (1, &mut self.counters.rejected_decode),
                    Rejection::WrongRobot(_) => (2, &mut self.counters.rejected_wrong_robot),
                    Rejection::OutOfOrder(_) => (4, &mut self.counters.rejected_out_of_order),
                    Rejection::OutOfLimits { .. } => (8, &mut self.counters.rejected_out_of_limits),
                };
                *counter += 1;
                // Log each kind once at warn level; a hostile sender must not flood the log.
                if self.logged_kinds & bit == 0 {
                    self.logged_kinds |= bit;
                    tracing::warn!(%rejection, "command rejected (further ones of this kind are counted only)");
                } else {
                    tracing::debug!(%rejection, "command rejected");
                }
                false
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
    _cmd_sub: zenoh::pubsub::Subscriber<()>,
    _stats: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
    status_seq: u64,
    next_status_ns: u64,
    applied: Option<(u64, u64)>,
    ever_commanded: bool,
    planner_matched: bool,
}

impl Agent {
    /// Declares the agent's publishers, command subscriber, stats queryable and
    /// liveliness token on `session`.
    pub fn new(session: &zenoh::Session, config: AgentConfig) -> Result<Self, AgentError> {
        let id = &config.robot_id;
        let keys = &config.keys;
        let shared: SharedCell = Arc::new((
            Mutex::new(Shared {
                validator: CommandValidator::new(id.as_str(), config.limits, config.decode_limits),
                latest: None,
                counters: AgentCounters::default(),
                latency: LatencyWindow::new(2048),
                mode: DriveMode::Fallback,
                last_tick: 0,
                stamp_robot_ns: 0,
                logged_kinds: 0,
                answered_lidar_seq: None,
                known_sessions: Vec::new(),
            }),
            Condvar::new(),
        ));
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
        let cell = shared.clone();
        let cmd_sub = session
            .declare_subscriber(keys.key(id, Topic::Cmd))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                // Wake a lock-step wait even on a refusal: a refused answer is still an answer.
                let _accepted = lock(&cell).on_command_bytes(&bytes);
                cell.1.notify_all();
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
        let token = session
            .liveliness()
            .declare_token(keys.key(id, Topic::AliveAgent))
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            config,
            shared,
            lidar_pub,
            odom_pub,
            status_pub,
            _cmd_sub: cmd_sub,
            _stats: stats,
            _token: token,
            status_seq: 0,
            next_status_ns: 0,
            applied: None,
            ever_commanded: false,
            planner_matched: false,
        })
    }

    /// Runs until `stop` is set or the robot I/O fails; returns after the final tick.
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

    /// One control tick: publish sensors, wait in lock-step if asked, choose the actuation.
    pub fn handle_tick(&mut self, tick: &RobotTick) -> Result<Actuation, AgentError> {
        let now_ns = tick.stamp_robot_ns;
        self.odom_pub
            .put(encode(&tick.odometry))
            .wait()
            .map_err(zerr)?;
        if let Some(frame) = &tick.lidar {
            if tick.lockstep && !self.planner_matched {
                // In lock-step a frame sent before the planner subscribed would only cost a
                // timeout; wait (bounded) for the planner's subscription once.
                self.planner_matched = self.wait_for_planner()?;
            }
            lock(&self.shared).validator.note_published(
                frame.seq,
                frame.stamp_robot_ns,
                Instant::now(),
            );
            self.lidar_pub.put(encode(frame)).wait().map_err(zerr)?;
            if tick.lockstep {
                self.wait_for_answer(frame.seq);
            }
        }
        let mut shared = lock(&self.shared);
        shared.counters.odom_published += 1;
        shared.counters.lidar_published += u64::from(tick.lidar.is_some());
        shared.last_tick = tick.tick;
        shared.stamp_robot_ns = now_ns;
        let fresh = shared.latest.as_ref().filter(|c| {
            now_ns.saturating_sub(c.answers_stamp_robot_ns) <= self.config.command_timeout_ns
        });
        let actuation = match fresh {
            Some(command) => {
                let id = (command.planner_session, command.seq);
                let actuation = Actuation {
                    velocity_base: command.velocity_base,
                    mode: DriveMode::Nominal,
                    answers_lidar_seq: Some(command.answers_lidar_seq),
                };
                if self.applied != Some(id) {
                    self.applied = Some(id);
                    shared.counters.commands_applied += 1;
                }
                shared.counters.ticks_driven_by_planner += 1;
                self.ever_commanded = true;
                actuation
            }
            None => {
                shared.counters.ticks_without_command += 1;
                if self.ever_commanded {
                    if shared.mode == DriveMode::Nominal {
                        shared.counters.fallback_engagements += 1;
                        tracing::warn!(tick = tick.tick, "no fresh command: holding still");
                    }
                    shared.counters.fallback_ticks += 1;
                }
                Actuation {
                    velocity_base: Twist2::default(),
                    mode: DriveMode::Fallback,
                    answers_lidar_seq: None,
                }
            }
        };
        shared.mode = actuation.mode;
        if now_ns >= self.next_status_ns || tick.final_tick {
            self.next_status_ns = now_ns + self.config.status_period_ns;
            self.status_seq += 1;
            let status = shared.status(self.config.robot_id.as_str(), self.status_seq);
            drop(shared);
            self.status_pub.put(encode(&status)).wait().map_err(zerr)?;
        }
        Ok(actuation)
    }

    fn wait_for_planner(&self) -> Result<bool, AgentError> {
        let deadline = Instant::now() + self.config.lockstep_wait;
        let listener = self.lidar_pub.matching_listener().wait().map_err(zerr)?;
        if self
            .lidar_pub
            .matching_status()
            .wait()
            .map_err(zerr)?
            .matching()
        {
            return Ok(true);
        }
        loop {
            match listener.recv_deadline(deadline) {
                Ok(Some(status)) if status.matching() => return Ok(true),
                Ok(Some(_)) => continue,
                Ok(None) => return Ok(false),
                Err(e) => return Err(zerr(e)),
            }
        }
    }

    fn wait_for_answer(&self, lidar_seq: u64) {
        let deadline = Instant::now() + self.config.lockstep_wait;
        let mut shared = lock(&self.shared);
        loop {
            if shared.answered_lidar_seq.is_some_and(|s| s >= lidar_seq) {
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
