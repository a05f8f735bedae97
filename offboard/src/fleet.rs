//! Discovery: a planner that serves every robot whose agent appears (its liveliness token),
//! with a control loop built from the robot's own description, and stops when it goes.

use crate::config::{PlannerConfig, RobotModel};
use crate::node::{PlannerNode, PlannerNodeError};
use crate::peers::Peers;
use protocol::{KeyScheme, RobotDescription, RobotId, Topic};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// Robots served by a [`Fleet`], with why a robot is not.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FleetState {
    /// Robots with a running control loop.
    pub served: Vec<String>,
    /// Robots another planner serves, which this one takes over if that planner dies.
    pub standby: Vec<String>,
    /// Robots that appeared but gave no usable description (counted, retried on reappear).
    pub refused: u64,
}

/// What the fleet's manager hears.
enum Event {
    /// A robot's agent appeared or went.
    Agent(RobotId, bool),
    /// A planner's claim on a robot appeared or went.
    Claim(RobotId, String, bool),
}

/// One robot as this planner process sees it.
#[derive(Default)]
struct Claimed {
    agent_alive: bool,
    /// Other planners' live claims.
    others: std::collections::BTreeSet<String>,
    my_claim: Option<zenoh::liveliness::LivelinessToken>,
    standby: bool,
    node: Option<PlannerNode>,
}

/// The key of planner `planner`'s claim on `robots` (a key chunk; `*` in either for all).
pub fn claim_key(keys: &KeyScheme, robots: &str, planner: &str) -> String {
    format!("{}/{robots}/claim/{planner}", keys.prefix())
}

/// The robot and the planner id of a claim key.
pub fn parse_claim_key(keys: &KeyScheme, key: &str) -> Option<(RobotId, String)> {
    let rest = key.strip_prefix(keys.prefix())?.strip_prefix('/')?;
    let mut parts = rest.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(robot), Some("claim"), Some(id), None) => {
            Some((RobotId::new(robot).ok()?, id.to_owned()))
        }
        _ => None,
    }
}

fn claim(
    session: &zenoh::Session,
    keys: &KeyScheme,
    robot: &RobotId,
    me: &str,
) -> Option<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(claim_key(keys, robot.as_str(), me))
        .wait()
        .inspect_err(|e| tracing::warn!(%robot, error = %e, "claim not declared"))
        .ok()
}

/// A planner process's set of control loops, one per discovered robot.
pub struct Fleet {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    state: Arc<(Mutex<FleetState>, Condvar)>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn describe(
    session: &zenoh::Session,
    keys: &KeyScheme,
    robot: &RobotId,
) -> Option<RobotDescription> {
    let key = keys.key(robot, Topic::Description);
    zconfig::query_first(
        session,
        &key,
        Duration::from_secs(2),
        |d: &RobotDescription| d.robot_id == robot.as_str(),
    )
}

impl Fleet {
    /// Serves the robots whose id matches `robots` (one key-expression chunk: `*` for all,
    /// `car$*` for ids starting with "car"), each with `base` and the robot's description.
    ///
    /// Several planner processes may serve overlapping patterns: a planner claims a robot
    /// with a liveliness token `<prefix>/<robot>/claim/<planner id>` and serves it only while
    /// its claim is the oldest one it knows (a planner that finds a claim already there
    /// stands by; simultaneous claims go to the smallest id). When the serving planner dies
    /// its claim vanishes with its session, and a standby takes the robot over.
    pub fn spawn(
        session: &zenoh::Session,
        keys: &KeyScheme,
        robots: &str,
        base: PlannerConfig,
    ) -> Result<Self, PlannerNodeError> {
        let zerr = |e: zenoh::Error| PlannerNodeError::Zenoh(e.to_string());
        let me = format!("{:016x}", crate::node::new_session_id());
        let (tx, rx) = mpsc::channel::<Event>();
        // Claims first: their history arrives before any robot does, so a planner that
        // starts beside a serving one stands by instead of claiming too.
        let (claim_scheme, tx_claims) = (keys.clone(), tx.clone());
        let claims = session
            .liveliness()
            .declare_subscriber(claim_key(keys, robots, "*"))
            .history(true)
            .callback(move |sample| {
                if let Some((robot, id)) =
                    parse_claim_key(&claim_scheme, sample.key_expr().as_str())
                {
                    let _ =
                        tx_claims.send(Event::Claim(robot, id, sample.kind() == SampleKind::Put));
                }
            })
            .wait()
            .map_err(zerr)?;
        let (scheme, tx_agents) = (keys.clone(), tx.clone());
        let agents = session
            .liveliness()
            .declare_subscriber(format!(
                "{}/{robots}/{}",
                keys.prefix(),
                Topic::AliveAgent.suffix()
            ))
            .history(true)
            .callback(move |sample| {
                if let Some((robot, Topic::AliveAgent)) = scheme.parse(sample.key_expr().as_str()) {
                    let _ = tx_agents.send(Event::Agent(robot, sample.kind() == SampleKind::Put));
                }
            })
            .wait()
            .map_err(zerr)?;
        let stop = Arc::new(AtomicBool::new(false));
        let state = Arc::new((Mutex::new(FleetState::default()), Condvar::new()));
        let (stop_c, state_c, session, keys) =
            (stop.clone(), state.clone(), session.clone(), keys.clone());
        let thread = std::thread::Builder::new()
            .name("fleet".into())
            .spawn(move || {
                let _keep = (agents, claims);
                let mut robots: BTreeMap<String, Claimed> = BTreeMap::new();
                let peers = Peers::new();
                while !stop_c.load(Ordering::Relaxed) {
                    let Ok(event) = rx.recv_timeout(Duration::from_millis(100)) else {
                        continue;
                    };
                    let robot = match event {
                        Event::Agent(robot, alive) => {
                            let entry = robots.entry(robot.to_string()).or_default();
                            entry.agent_alive = alive;
                            if alive && entry.my_claim.is_none() {
                                // Stand by if someone already serves it; else claim it.
                                entry.standby = !entry.others.is_empty();
                                if !entry.standby {
                                    entry.my_claim = claim(&session, &keys, &robot, &me);
                                }
                            }
                            if !alive {
                                entry.my_claim = None;
                            }
                            robot
                        }
                        Event::Claim(robot, id, alive) if id != me => {
                            let entry = robots.entry(robot.to_string()).or_default();
                            if alive {
                                entry.others.insert(id);
                            } else {
                                entry.others.remove(&id);
                                // The server went: a standby claims now.
                                if entry.others.is_empty()
                                    && entry.agent_alive
                                    && entry.my_claim.is_none()
                                {
                                    entry.standby = false;
                                    entry.my_claim = claim(&session, &keys, &robot, &me);
                                }
                            }
                            robot
                        }
                        Event::Claim(..) => continue,
                    };
                    let id = robot.to_string();
                    let Some(entry) = robots.get_mut(&id) else {
                        continue;
                    };
                    // Serve while my claim is the smallest among the live ones.
                    let serve = entry.agent_alive
                        && entry.my_claim.is_some()
                        && entry
                            .others
                            .iter()
                            .all(|other| other.as_str() > me.as_str());
                    if !serve {
                        if let Some(node) = entry.node.take() {
                            tracing::info!(robot = id, "control loop stops");
                            node.stop();
                            // Its odometry is no longer heard here: the others stop avoiding
                            // where it was now, not a timeout later (the lidar still sees it).
                            peers.forget(&id);
                        }
                        if entry.my_claim.is_some() && !entry.others.is_empty() && entry.agent_alive
                        {
                            // Lost a simultaneous claim: withdraw and stand by.
                            entry.my_claim = None;
                            entry.standby = true;
                        }
                    } else if entry.node.is_none() {
                        let Some(description) = describe(&session, &keys, &robot) else {
                            lock(&state_c.0).refused += 1;
                            state_c.1.notify_all();
                            tracing::warn!(
                                robot = id,
                                "robot without a usable description: not served"
                            );
                            continue;
                        };
                        let config = base.for_robot(RobotModel::from(&description));
                        match PlannerNode::spawn_in_fleet(
                            &session,
                            &keys,
                            &robot,
                            config,
                            Some(peers.clone()),
                        ) {
                            Ok(node) => {
                                tracing::info!(robot = id, planner = me, "control loop started");
                                entry.node = Some(node);
                            }
                            Err(e) => {
                                tracing::warn!(robot = id, error = %e, "control loop not started")
                            }
                        }
                    }
                    let mut st = lock(&state_c.0);
                    st.served = robots
                        .iter()
                        .filter(|(_, c)| c.node.is_some())
                        .map(|(id, _)| id.clone())
                        .collect();
                    st.standby = robots
                        .iter()
                        .filter(|(_, c)| c.standby && c.node.is_none() && c.agent_alive)
                        .map(|(id, _)| id.clone())
                        .collect();
                    drop(st);
                    state_c.1.notify_all();
                }
                for (_, c) in robots {
                    if let Some(node) = c.node {
                        node.stop();
                    }
                }
            })
            .map_err(|e| PlannerNodeError::Zenoh(e.to_string()))?;
        Ok(Self {
            stop,
            thread: Some(thread),
            state,
        })
    }

    /// The robots served now.
    pub fn state(&self) -> FleetState {
        lock(&self.state.0).clone()
    }

    /// Waits until `done` holds for the served set, at most `timeout`; false if it never did.
    pub fn wait_until(&self, timeout: Duration, done: impl FnMut(&FleetState) -> bool) -> bool {
        self.watch().wait_until(timeout, done)
    }

    /// A handle that follows the served set from another thread.
    pub fn watch(&self) -> FleetWatch {
        FleetWatch(self.state.clone())
    }

    /// Stops every control loop.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Follows a [`Fleet`]'s served set (after the fleet stops, the last set stays).
#[derive(Clone)]
pub struct FleetWatch(Arc<(Mutex<FleetState>, Condvar)>);

impl FleetWatch {
    /// The robots served now.
    pub fn state(&self) -> FleetState {
        lock(&self.0 .0).clone()
    }

    /// Waits until `done` holds for the served set, at most `timeout`; false if it never did.
    pub fn wait_until(&self, timeout: Duration, mut done: impl FnMut(&FleetState) -> bool) -> bool {
        let (cell, changed) = &*self.0;
        let deadline = std::time::Instant::now() + timeout;
        let mut state = lock(cell);
        loop {
            if done(&state) {
                return true;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            state = changed
                .wait_timeout(state, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        self.shutdown();
    }
}
