//! Robots joining and leaving mid-run: waiting for their liveliness tokens, attaching their
//! agents to the run, and settling what is pending at the end.

use super::*;

/// Waits until every key in `needed` has a live token.
pub(super) fn wait_for_tokens(
    session: &zenoh::Session,
    keys: &KeyScheme,
    needed: &[(String, String)],
    wait: Duration,
) -> Result<(), RunError> {
    let sub = session
        .liveliness()
        .declare_subscriber(format!("{}/**", keys.prefix()))
        .history(true)
        .wait()
        .map_err(zerr)?;
    let deadline = Instant::now() + wait;
    let mut alive: HashSet<String> = HashSet::new();
    loop {
        if let Some((_, what)) = needed.iter().find(|(k, _)| !alive.contains(k)) {
            match sub.recv_deadline(deadline) {
                Ok(Some(sample)) => {
                    let key = sample.key_expr().as_str().to_owned();
                    if sample.kind() == SampleKind::Put {
                        alive.insert(key);
                    } else {
                        alive.remove(&key);
                    }
                }
                Ok(None) => {
                    return Err(RunError::MissingPeer(format!(
                        "{what} did not appear within {:.0} s",
                        wait.as_secs_f64()
                    )))
                }
                Err(e) => return Err(zerr(e)),
            }
        } else {
            return Ok(());
        }
    }
}

pub(super) fn query_one<M: protocol::WireMessage>(
    session: &zenoh::Session,
    key: String,
) -> Option<M> {
    zconfig::query_first(session, &key, Duration::from_secs(3), |_| true)
}

/// A robot's agent and planner figures.
pub(super) type RobotStats = (Option<RobotStatus>, Option<PlannerStats>);

pub(super) fn query_stats(
    session: &zenoh::Session,
    keys: &KeyScheme,
    robot: &protocol::RobotId,
) -> RobotStats {
    (
        query_one(session, keys.key(robot, Topic::AgentStats)),
        query_one(session, keys.key(robot, Topic::PlannerStats)),
    )
}

/// The liveliness tokens that show a robot's agent and planner are up.
pub(super) fn tokens_of(keys: &KeyScheme, robot: &RobotSpec) -> [(String, String); 2] {
    [
        (
            keys.key(&robot.id, Topic::AliveAgent),
            format!("the onboard agent of robot {}", robot.id),
        ),
        (
            keys.key(&robot.id, Topic::AlivePlanner),
            format!("the planner of robot {}", robot.id),
        ),
    ]
}

/// Declares the simulator's publishers to a robot once its agent and planner listen.
pub(super) fn attach(
    session: &zenoh::Session,
    keys: &KeyScheme,
    keyring: &auth::Keyring,
    spec: &RobotSpec,
    wait: Duration,
) -> Result<SimLink, RunError> {
    let goal_seal = auth::Seal::of(keyring, auth::Signer::Operator, spec.id.as_str())
        .map_err(|e| RunError::Setup(e.to_string()))?;
    let hw_seal = auth::Seal::of(keyring, auth::Signer::Robot, spec.id.as_str())
        .map_err(|e| RunError::Setup(e.to_string()))?;
    let state_pub = session
        .declare_publisher(keys.key(&spec.id, Topic::HwState))
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .express(true)
        .wait()
        .map_err(zerr)?;
    let goal_pub = session
        .declare_publisher(keys.key(&spec.id, Topic::Goal))
        .wait()
        .map_err(zerr)?;
    let deadline = Instant::now() + wait;
    if !zconfig::wait_for_subscriber(&state_pub, deadline).map_err(zerr)? {
        return Err(RunError::MissingPeer(format!(
            "no agent subscribes to {}",
            keys.key(&spec.id, Topic::HwState)
        )));
    }
    if !zconfig::wait_for_subscriber(&goal_pub, deadline).map_err(zerr)? {
        return Err(RunError::MissingPeer(format!(
            "no planner subscribes to {}",
            keys.key(&spec.id, Topic::Goal)
        )));
    }
    Ok(SimLink {
        state_pub,
        goal_pub,
        goal_seal,
        hw_seal,
    })
}

/// Hands the current goal to a robot's new planner before its next frame, so the run
/// repeats: the first query finds the planner (its subscriptions precede its queryable on
/// the link), the second returns only after the goal reached it.
pub(super) fn sync_goal(
    session: &zenoh::Session,
    keys: &KeyScheme,
    r: &SimRobot,
    goal_seq: u64,
) -> Result<(), RunError> {
    let Some(link) = &r.link else {
        return Ok(());
    };
    let _: Option<PlannerStats> = query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
    link.send_goal(&r.goal_message(goal_seq))?;
    let _: Option<RobotStatus> = query_one(session, keys.key(&r.spec.id, Topic::AgentStats));
    let _: Option<PlannerStats> = query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
    Ok(())
}

/// A robot's join or leave, or a planner's death, carried out beside the simulator loop.
pub(super) enum Pending {
    Join {
        index: usize,
        work: JoinHandle<Result<(LocalAgent, SimLink), RunError>>,
    },
    Leave {
        index: usize,
        work: JoinHandle<LeaveOutcome>,
    },
    Crash(JoinHandle<()>),
}

/// The robot's figures as it left, and whether the planners stopped its loop.
pub(super) type LeaveOutcome = (RobotStats, Option<bool>);

impl Pending {
    pub(super) fn is_finished(&self) -> bool {
        match self {
            Pending::Join { work, .. } => work.is_finished(),
            Pending::Leave { work, .. } => work.is_finished(),
            Pending::Crash(work) => work.is_finished(),
        }
    }
}

/// Starts a joining robot's agent and attaches the simulator once agent and planner are up.
pub(super) fn spawn_join(
    scenario: &Scenario,
    options: &RunOptions,
    session: &zenoh::Session,
    index: usize,
    dial: Vec<String>,
) -> JoinHandle<Result<(LocalAgent, SimLink), RunError>> {
    let (scenario, options, session) = (scenario.clone(), options.clone(), session.clone());
    std::thread::spawn(move || {
        let spec = &scenario.robots[index];
        let agent = LocalAgent::start(&scenario, &options, index, None, &dial)?;
        let keys = &options.keys;
        wait_for_tokens(&session, keys, &tokens_of(keys, spec), options.peer_wait)?;
        let link = attach(&session, keys, &options.keyring, spec, options.peer_wait)?;
        Ok((agent, link))
    })
}

/// Queries a leaving robot's figures, powers its agent off and waits (3 s at most) for
/// the discovering planners to stop its loop.
pub(super) fn spawn_leave(
    session: &zenoh::Session,
    keys: &KeyScheme,
    robot: &protocol::RobotId,
    agent: Option<LocalAgent>,
    watches: Option<Vec<offboard::FleetWatch>>,
) -> JoinHandle<LeaveOutcome> {
    let (session, keys, robot) = (session.clone(), keys.clone(), robot.clone());
    std::thread::spawn(move || {
        let stats = query_stats(&session, &keys, &robot);
        if let Some(agent) = agent {
            agent.shut_down();
        }
        let stopped = watches.map(|ws| {
            ws.iter().all(|w| {
                w.wait_until(Duration::from_secs(3), |st| {
                    !st.served.iter().any(|r| r == robot.as_str())
                })
            })
        });
        (stats, stopped)
    })
}

/// Applies a finished join or leave to the simulated robots; the index of a robot that
/// joined.
#[allow(clippy::too_many_arguments)]
pub(super) fn settle(
    pending: Pending,
    robots: &mut [SimRobot],
    roles: &mut LocalRoles,
    session: &zenoh::Session,
    keys: &KeyScheme,
    goal_seq: u64,
    lockstep: bool,
    t_s: f64,
) -> Result<Option<usize>, RunError> {
    let failed = |what: &str| RunError::Setup(format!("{what} thread panicked"));
    match pending {
        Pending::Join { index, work } => {
            let (agent, link) = work.join().map_err(|_| failed("join"))??;
            roles.agents.push(agent);
            let r = &mut robots[index];
            r.link = Some(link);
            r.joined_s = Some(t_s);
            if goal_seq > 0 {
                if lockstep {
                    sync_goal(session, keys, r, goal_seq)?;
                } else if let Some(link) = &r.link {
                    link.send_goal(&r.goal_message(goal_seq))?;
                }
            }
            return Ok(Some(index));
        }
        Pending::Leave { index, work } => {
            let (stats, stopped) = work.join().map_err(|_| failed("leave"))?;
            robots[index].stats_at_leave = Some(stats);
            robots[index].loop_stopped_on_leave = stopped;
        }
        Pending::Crash(work) => work.join().map_err(|_| failed("planner crash"))?,
    }
    Ok(None)
}
