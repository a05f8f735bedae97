//! The in-process roles: an onboard agent per robot and the planner (or discovering
//! planners), each with its own Zenoh session, started, crashed, restarted and shut down.

use super::*;
use std::sync::{Condvar, Mutex};

pub(super) fn open(args: &ZenohArgs) -> Result<zenoh::Session, RunError> {
    let config = args
        .to_config()
        .map_err(|e| RunError::Setup(e.to_string()))?;
    zenoh::open(config).wait().map_err(zerr)
}

/// `config` with the run's signing keys.
fn signed(config: PlannerConfig, options: &RunOptions) -> PlannerConfig {
    PlannerConfig {
        keyring: options.keyring.clone(),
        ..config
    }
}

/// How many free ports a role tries before its session's setup fails.
const LISTEN_DRAWS: usize = 8;

/// Opens a session listening on `listen`, or on a free port of 127.0.0.1 if None, and
/// dialling `connect`; returns the session and the endpoint it listens on.
///
/// A drawn port can be taken by another process between the draw and the listen (a port
/// free a moment ago is all any test can be given); then another is drawn. A port the
/// caller chose is tried once.
pub(super) fn open_listening(
    listen: Option<&str>,
    connect: &[String],
) -> Result<(zenoh::Session, String), RunError> {
    open_listening_drawn(listen, connect, zconfig::free_local_endpoint)
}

fn open_listening_drawn(
    listen: Option<&str>,
    connect: &[String],
    mut draw: impl FnMut() -> std::io::Result<String>,
) -> Result<(zenoh::Session, String), RunError> {
    if let Some(ep) = listen {
        let session = open(&ZenohArgs::endpoints(&[ep.to_owned()], connect))?;
        return Ok((session, ep.to_owned()));
    }
    let mut last = None;
    for _ in 0..LISTEN_DRAWS {
        let ep = draw().map_err(|e| RunError::Setup(e.to_string()))?;
        match open(&ZenohArgs::endpoints(std::slice::from_ref(&ep), connect)) {
            Ok(session) => return Ok((session, ep)),
            Err(RunError::Zenoh(e)) if zconfig::is_address_in_use(&e) => {
                tracing::debug!(
                    endpoint = ep,
                    "port taken before the listen; drawing another"
                );
                last = Some(RunError::Zenoh(e));
            }
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| RunError::Setup("no free port".into())))
}

/// One in-process onboard agent with its own session.
pub(super) struct LocalAgent {
    pub(super) id: protocol::RobotId,
    pub(super) stop: Arc<AtomicBool>,
    pub(super) thread: Option<JoinHandle<()>>,
    pub(super) session: zenoh::Session,
    /// Where the agent listens: what the planner and the simulator dial.
    pub(super) endpoint: String,
    /// Whether the agent's own session holds its planner's liveliness token.
    planner_seen: Arc<(Mutex<bool>, Condvar)>,
    _planner_watch: zenoh::pubsub::Subscriber<()>,
}

impl LocalAgent {
    pub(super) fn start(
        scenario: &Scenario,
        options: &RunOptions,
        index: usize,
        listen: Option<&str>,
        connect: &[String],
    ) -> Result<Self, RunError> {
        let robot = &scenario.robots[index];
        let seed = options.seed.unwrap_or(scenario.seed);
        let (session, endpoint) = open_listening(listen, connect)?;
        let mut config = agent_config_for(
            &options.keys,
            scenario,
            robot,
            &all_faults(scenario, options),
            robot_seed(seed, index) ^ 0x5eed,
        );
        config.keyring = options.keyring.clone();
        let hw_seal = auth::Seal::of(&options.keyring, auth::Signer::Robot, robot.id.as_str())
            .map_err(|e| RunError::Setup(e.to_string()))?;
        let mut link = ZenohHwLink::new(&session, &options.keys, &robot.id, hw_seal)
            .map_err(|e| RunError::Setup(e.to_string()))?;
        let mut agent = Agent::new(&session, config).map_err(|e| RunError::Setup(e.to_string()))?;
        let planner_seen = Arc::new((Mutex::new(false), Condvar::new()));
        let seen = planner_seen.clone();
        let planner_watch = session
            .liveliness()
            .declare_subscriber(options.keys.key(&robot.id, Topic::AlivePlanner))
            .history(true)
            .callback(move |sample| {
                *seen.0.lock().unwrap_or_else(|e| e.into_inner()) =
                    sample.kind() == zenoh::sample::SampleKind::Put;
                seen.1.notify_all();
            })
            .wait()
            .map_err(zerr)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stop_c = stop.clone();
        let thread = std::thread::Builder::new()
            .name(format!("agent-{}", robot.id))
            .spawn(move || {
                if let Err(e) = agent.run(&mut link, &stop_c) {
                    tracing::error!(error = %e, "agent stopped");
                }
            })
            .map_err(|e| RunError::Setup(e.to_string()))?;
        Ok(Self {
            id: robot.id.clone(),
            stop,
            thread: Some(thread),
            session,
            endpoint,
            planner_seen,
            _planner_watch: planner_watch,
        })
    }

    /// Waits until the agent's own session holds its planner's token (`alive`) or no longer
    /// does, until `deadline`; whether it came to that.
    fn wait_planner_seen(&self, alive: bool, deadline: Instant) -> bool {
        let (cell, changed) = &*self.planner_seen;
        let mut seen = cell.lock().unwrap_or_else(|e| e.into_inner());
        while *seen != alive {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            seen = match changed.wait_timeout(seen, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
        true
    }

    /// The robot powers off: the agent stops and its Zenoh entities vanish with its session.
    pub(super) fn shut_down(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}

/// A discovering planner process: its own session and a [`offboard::Fleet`].
pub(super) struct DiscoveringPlanner {
    pub(super) spec: crate::scenario::PlannerSpec,
    pub(super) endpoint: String,
    pub(super) live: Option<(zenoh::Session, offboard::Fleet)>,
}

impl DiscoveringPlanner {
    pub(super) fn serves(&self, robot: &str) -> bool {
        self.live
            .as_ref()
            .is_some_and(|(_, f)| f.state().served.iter().any(|r| r == robot))
    }
}

/// The planner side of the in-process roles.
pub(super) enum LocalPlanners {
    /// One planner process with a control loop per robot of the file.
    PerRobot {
        session: zenoh::Session,
        nodes: Vec<Option<PlannerNode>>,
        configs: Vec<(protocol::RobotId, PlannerConfig)>,
        /// The robots' shared view of each other (one planner process serves them all).
        peers: offboard::Peers,
    },
    /// Planner processes that discover robots as they appear and claim them.
    Discovering(Vec<DiscoveringPlanner>),
}

/// The in-process agents and planners, stopped on drop.
pub(super) struct LocalRoles {
    pub(super) agents: Vec<LocalAgent>,
    pub(super) planners: LocalPlanners,
    pub(super) keys: KeyScheme,
    /// What a robot joining mid-run dials: the simulator's endpoint (None if none joins).
    pub(super) sim_endpoint: Option<String>,
}

/// All faults of a run: the scenario's, then the command line's.
pub(super) fn all_faults(scenario: &Scenario, options: &RunOptions) -> Vec<LinkFault> {
    scenario
        .link
        .faults
        .iter()
        .chain(&options.faults)
        .copied()
        .collect()
}

pub(super) fn robot_seed(seed: u64, index: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(index as u64)
}

/// Whether a planner's robot pattern (one key chunk) matches a robot id.
pub(super) fn pattern_matches(keys: &KeyScheme, pattern: &str, robot: &str) -> bool {
    let (Ok(p), Ok(r)) = (
        zenoh::key_expr::KeyExpr::try_from(format!("{}/{pattern}", keys.prefix())),
        zenoh::key_expr::KeyExpr::try_from(format!("{}/{robot}", keys.prefix())),
    ) else {
        return false;
    };
    p.intersects(&r)
}

/// The discovering planners a scenario runs: its `[[planners]]`, or one serving every robot
/// when robots join or leave; none for the classic one-loop-per-robot process.
pub(super) fn discovering_planners(scenario: &Scenario) -> Vec<crate::scenario::PlannerSpec> {
    if scenario.planners.is_empty() && scenario.robots.iter().any(RobotSpec::joins_or_leaves) {
        vec![crate::scenario::PlannerSpec {
            id: "planner".into(),
            robots: "*".into(),
            crash_s: None,
        }]
    } else {
        scenario.planners.clone()
    }
}

impl LocalRoles {
    /// Starts the agents and planners, then opens the simulator's session dialling them all.
    pub(super) fn start(
        scenario: &Scenario,
        options: &RunOptions,
    ) -> Result<(Self, zenoh::Session), RunError> {
        let present: Vec<usize> = (0..scenario.robots.len())
            .filter(|&i| scenario.robots[i].join_s == 0.0)
            .collect();
        let mut roles = LocalRoles {
            agents: Vec::new(),
            planners: LocalPlanners::Discovering(Vec::new()),
            keys: options.keys.clone(),
            sim_endpoint: None,
        };
        for (k, &i) in present.iter().enumerate() {
            let listen = options.agent_listen.get(k).map(String::as_str);
            roles
                .agents
                .push(LocalAgent::start(scenario, options, i, listen, &[])?);
        }
        let agent_eps: Vec<String> = roles.agents.iter().map(|a| a.endpoint.clone()).collect();
        let discovering = discovering_planners(scenario);
        let mut connect = agent_eps.clone();
        if discovering.is_empty() {
            let (session, planner_ep) =
                open_listening(options.planner_listen.as_deref(), &agent_eps)?;
            roles.planners = LocalPlanners::PerRobot {
                session,
                nodes: scenario.robots.iter().map(|_| None).collect(),
                configs: scenario
                    .robots
                    .iter()
                    .map(|r| {
                        (
                            r.id.clone(),
                            signed(planner_config_for(scenario, r), options),
                        )
                    })
                    .collect(),
                peers: offboard::Peers::new(),
            };
            roles.restart_planners()?;
            connect.push(planner_ep);
        } else {
            if all_faults(scenario, options)
                .iter()
                .any(|f| f.kind == FaultKind::PlannerCrash)
            {
                return Err(RunError::Setup(
                    "planner_crash faults need the one-loop-per-robot planner; discovering planners die by their crash_s".into(),
                ));
            }
            let mut planners: Vec<DiscoveringPlanner> = Vec::new();
            for (k, spec) in discovering.into_iter().enumerate() {
                let listen = options.planner_listen.as_deref().filter(|_| k == 0);
                let earlier: Vec<String> = planners.iter().map(|p| p.endpoint.clone()).collect();
                let dial: Vec<String> = agent_eps.iter().chain(&earlier).cloned().collect();
                let (session, endpoint) = open_listening(listen, &dial)?;
                let mine: Vec<String> = present
                    .iter()
                    .map(|&i| scenario.robots[i].id.to_string())
                    .filter(|id| pattern_matches(&roles.keys, &spec.robots, id))
                    .collect();
                // A later planner must know the earlier ones' claims before it hears the
                // robots, or it would claim too (the smallest id would win, not the oldest).
                let claimed: Vec<String> = mine
                    .iter()
                    .filter(|id| planners.iter().any(|p| p.serves(id)))
                    .cloned()
                    .collect();
                wait_for_claims(&session, &roles.keys, &claimed, options.peer_wait)?;
                let base = signed(planner_config_for(scenario, &scenario.robots[0]), options);
                let fleet = offboard::Fleet::spawn(&session, &roles.keys, &spec.robots, base)
                    .map_err(|e| RunError::Setup(e.to_string()))?;
                let settled = fleet.wait_until(options.peer_wait, |st| {
                    mine.iter()
                        .all(|id| st.served.contains(id) || st.standby.contains(id))
                });
                if !settled {
                    return Err(RunError::MissingPeer(format!(
                        "planner {} did not take up its robots within {:.0} s",
                        spec.id,
                        options.peer_wait.as_secs_f64()
                    )));
                }
                tracing::info!(planner = spec.id, state = ?fleet.state(), "planner up");
                connect.push(endpoint.clone());
                planners.push(DiscoveringPlanner {
                    spec,
                    endpoint,
                    live: Some((session, fleet)),
                });
            }
            roles.planners = LocalPlanners::Discovering(planners);
        }
        // The simulator listens only for robots that join later.
        let sim = if scenario.robots.iter().any(|r| r.join_s > 0.0) {
            let (session, endpoint) = open_listening(None, &connect)?;
            roles.sim_endpoint = Some(endpoint);
            session
        } else {
            open(&ZenohArgs::endpoints(&[], &connect))?
        };
        Ok((roles, sim))
    }

    /// The planner process dies: every node stops and its Zenoh entities vanish.
    /// Whether there were any to crash (discovering planners die by their own `crash_s`).
    pub(super) fn crash_planners(&mut self) -> bool {
        let LocalPlanners::PerRobot { nodes, peers, .. } = &mut self.planners else {
            return false;
        };
        *peers = offboard::Peers::new();
        for p in nodes.iter_mut() {
            if let Some(node) = p.take() {
                node.stop();
            }
        }
        true
    }

    /// A new planner (new session ids, fresh tracks) for every robot without one.
    /// Whether there were any to restart.
    pub(super) fn restart_planners(&mut self) -> Result<bool, RunError> {
        let LocalPlanners::PerRobot {
            session,
            nodes,
            configs,
            peers,
        } = &mut self.planners
        else {
            return Ok(false);
        };
        for (slot, (id, config)) in nodes.iter_mut().zip(configs.iter()) {
            if slot.is_none() {
                let node = PlannerNode::spawn_in_fleet(
                    session,
                    &self.keys,
                    id,
                    config.clone(),
                    Some(peers.clone()),
                )
                .map_err(|e| RunError::Setup(e.to_string()))?;
                *slot = Some(node);
            }
        }
        Ok(true)
    }

    /// Waits until every agent sees its planner alive, or gone (`alive` false), at most
    /// `wait`: in lock-step the clock holds for a planner's crash and restart, so the first
    /// frame a restarted planner answers, and the last a crashed one did, do not depend on
    /// the machine's load. A planner's token follows its subscriptions on the same link, so
    /// an agent that holds it reaches them. Names the agents that did not come to it.
    pub(super) fn wait_agents_see_planners(&self, alive: bool, wait: Duration) -> Vec<String> {
        let deadline = Instant::now() + wait;
        self.agents
            .iter()
            .filter(|a| !a.wait_planner_seen(alive, deadline))
            .map(|a| a.id.to_string())
            .collect()
    }

    /// What an agent joining mid-run dials: the simulator and the live planners.
    pub(super) fn join_endpoints(&self) -> Vec<String> {
        let mut dial: Vec<String> = self.sim_endpoint.iter().cloned().collect();
        if let LocalPlanners::Discovering(planners) = &self.planners {
            dial.extend(
                planners
                    .iter()
                    .filter(|p| p.live.is_some())
                    .map(|p| p.endpoint.clone()),
            );
        }
        dial
    }

    /// Takes a robot's agent out of the roles (the caller shuts it down).
    pub(super) fn detach_agent(&mut self, robot: &str) -> Option<LocalAgent> {
        let k = self.agents.iter().position(|a| a.id.as_str() == robot)?;
        Some(self.agents.swap_remove(k))
    }

    /// Watches on the live discovering planners (None with the one-loop-per-robot planner).
    pub(super) fn fleet_watches(&self) -> Option<Vec<offboard::FleetWatch>> {
        match &self.planners {
            LocalPlanners::Discovering(planners) => Some(
                planners
                    .iter()
                    .filter_map(|p| p.live.as_ref().map(|(_, f)| f.watch()))
                    .collect(),
            ),
            LocalPlanners::PerRobot { .. } => None,
        }
    }

    /// Takes out the discovering planners whose `crash_s` has come (the caller kills them);
    /// also the robots they served that a surviving planner stands by for.
    pub(super) fn crash_due(
        &mut self,
        t_s: f64,
    ) -> (Vec<(zenoh::Session, offboard::Fleet)>, Vec<String>) {
        let LocalPlanners::Discovering(planners) = &mut self.planners else {
            return (Vec::new(), Vec::new());
        };
        let mut dying = Vec::new();
        let mut orphans = Vec::new();
        for p in planners.iter_mut() {
            if p.live.is_some() && p.spec.crash_s.is_some_and(|c| t_s + 1e-9 >= c) {
                if let Some((session, fleet)) = p.live.take() {
                    let served = fleet.state().served;
                    tracing::info!(t_s, planner = p.spec.id, ?served, "planner crash");
                    orphans.extend(served);
                    dying.push((session, fleet));
                }
            }
        }
        orphans.retain(|robot| {
            planners.iter().any(|p| {
                p.live
                    .as_ref()
                    .is_some_and(|(_, f)| f.state().standby.contains(robot))
            })
        });
        (dying, orphans)
    }

    /// Waits until a surviving discovering planner serves `robot`.
    pub(super) fn wait_taken_over(&self, robot: &str, wait: Duration) -> bool {
        let LocalPlanners::Discovering(planners) = &self.planners else {
            return false;
        };
        let deadline = Instant::now() + wait;
        planners
            .iter()
            .filter_map(|p| p.live.as_ref())
            .any(|(_, f)| {
                f.wait_until(deadline.saturating_duration_since(Instant::now()), |st| {
                    st.served.iter().any(|r| r == robot)
                })
            })
    }
}

/// Waits until `session` sees a live claim token on each robot in `robots`.
pub(super) fn wait_for_claims(
    session: &zenoh::Session,
    keys: &KeyScheme,
    robots: &[String],
    wait: Duration,
) -> Result<(), RunError> {
    let deadline = Instant::now() + wait;
    let mut seen: HashSet<String> = HashSet::new();
    while robots.iter().any(|r| !seen.contains(r)) {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(RunError::MissingPeer(format!(
                "a new planner did not see the claims on {robots:?} within {:.0} s",
                wait.as_secs_f64()
            )));
        }
        let replies = session
            .liveliness()
            .get(offboard::fleet::claim_key(keys, "*", "*"))
            .timeout(left.min(Duration::from_millis(500)))
            .wait()
            .map_err(zerr)?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                if let Some((robot, _)) =
                    offboard::fleet::parse_claim_key(keys, sample.key_expr().as_str())
                {
                    seen.insert(robot.to_string());
                }
            }
        }
    }
    Ok(())
}

impl Drop for LocalRoles {
    fn drop(&mut self) {
        for a in &self.agents {
            a.stop.store(true, Ordering::Relaxed);
        }
        for a in self.agents.drain(..) {
            a.shut_down();
        }
        self.crash_planners();
        match std::mem::replace(&mut self.planners, LocalPlanners::Discovering(Vec::new())) {
            LocalPlanners::PerRobot { session, .. } => {
                let _ = session.close().wait();
            }
            LocalPlanners::Discovering(planners) => {
                for (session, fleet) in planners.into_iter().filter_map(|p| p.live) {
                    fleet.stop();
                    let _ = session.close().wait();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drawn_port_taken_before_the_listen_is_drawn_again() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let taken_ep = format!("tcp/127.0.0.1:{}", taken.local_addr().unwrap().port());
        let mut draws = vec![taken_ep.clone(), taken_ep.clone()];
        let (session, ep) = open_listening_drawn(None, &[], || {
            Ok(draws
                .pop()
                .unwrap_or_else(|| zconfig::free_local_endpoint().unwrap()))
        })
        .unwrap();
        assert_ne!(ep, taken_ep);
        assert!(draws.is_empty(), "both taken draws were tried");
        let _ = session.close().wait();
        // A port the caller chose is not replaced by another.
        let err = open_listening(Some(&taken_ep), &[])
            .map(|_| ())
            .expect_err("taken");
        assert!(
            matches!(err, RunError::Zenoh(ref e) if zconfig::is_address_in_use(e)),
            "{err}"
        );
    }
}
