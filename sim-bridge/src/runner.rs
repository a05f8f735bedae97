//! Runs a scenario: the simulator loop, and (in-process form) an onboard agent per robot and
//! the planner, each with its own Zenoh session over TCP on 127.0.0.1, multicast off.

use crate::clock::{ClockMode, RunClock};
use crate::lidar::LidarModel;
use crate::report::TruthRecord;
use crate::scenario::{LidarPreset, RobotSpec, Scenario};
use crate::summary::{LatencyMs, Percentiles, Rejections, RobotSummary, Summary};
use crate::world::{self, World};
use nalgebra::{DVector, Vector2};
use offboard::{Dynamics, PlannerConfig, PlannerNode, RobotModel};
use onboard::guard::{GuardConfig, GuardDynamics};
use onboard::link::{FaultKind, LinkFault};
use onboard::{Agent, AgentConfig, VelocityLimits, ZenohHwLink};
use protocol::{
    decode, encode, DecodeLimits, DriveMode, Goal, HwActuation, HwState, KeyScheme, Odometry,
    PlannerStats, Pose2, RobotStatus, Topic, Twist2,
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

/// The planner configuration for one robot of a scenario.
pub fn planner_config_for(scenario: &Scenario, robot: &RobotSpec) -> PlannerConfig {
    PlannerConfig {
        robot: RobotModel {
            dynamics: robot.dynamics,
            radius_m: robot.radius_m,
            max_speed_mps: robot.max_speed_mps,
            max_omega_radps: robot.max_omega_radps,
            lookahead_m: robot.lookahead_m,
            wheelbase_m: robot.wheelbase_m,
            max_steer_deg: robot.max_steer_deg,
        },
        controller: scenario.planner.controller.clone(),
        perception: scenario.planner.perception.clone(),
        fleet: scenario.planner.fleet.clone(),
    }
}

/// The agent configuration for one robot of a scenario: limits, budget, guard, faults.
pub fn agent_config_for(
    keys: &KeyScheme,
    scenario: &Scenario,
    robot: &RobotSpec,
    faults: &[LinkFault],
    seed: u64,
) -> AgentConfig {
    let mut c = AgentConfig::new(robot.id.clone());
    c.keys = keys.clone();
    c.limits = match robot.dynamics {
        Dynamics::SingleIntegrator => VelocityLimits {
            vx_mps: robot.max_speed_mps[0],
            vy_mps: robot.max_speed_mps[1],
            omega_radps: 0.0,
        },
        Dynamics::Unicycle | Dynamics::Bicycle => VelocityLimits {
            vx_mps: robot.max_speed_mps[0],
            vy_mps: 0.0,
            omega_radps: robot.max_omega_radps,
        },
    };
    let link = &scenario.link;
    c.latency_budget_ns = (link.budget_ms * 1e6).round() as u64;
    c.recovery_ns = (link.recovery_ms * 1e6).round() as u64;
    c.vet_nominal = link.vet_nominal;
    c.link_faults = faults
        .iter()
        .filter(|f| f.kind != FaultKind::PlannerCrash)
        .copied()
        .collect();
    c.fault_seed = seed;
    c.description = Some(protocol::RobotDescription {
        robot_id: robot.id.to_string(),
        kinematics: match robot.dynamics {
            Dynamics::SingleIntegrator => protocol::Kinematics::SingleIntegrator,
            Dynamics::Unicycle => protocol::Kinematics::Unicycle,
            Dynamics::Bicycle => protocol::Kinematics::Bicycle,
        },
        radius_m: robot.radius_m,
        max_speed_mps: robot.max_speed_mps,
        max_omega_radps: robot.max_omega_radps,
        wheelbase_m: robot.wheelbase_m,
        max_steer_deg: robot.max_steer_deg,
        lookahead_m: robot.lookahead_m,
        base_from_lidar: Some(match robot.lidar {
            LidarPreset::Humanoid => LidarModel::humanoid().base_from_lidar,
            LidarPreset::Car => LidarModel::car().base_from_lidar,
        }),
        latency_budget_ms: link.budget_ms,
    });
    c.guard = Some(GuardConfig {
        dynamics: match robot.dynamics {
            Dynamics::SingleIntegrator => GuardDynamics::SingleIntegrator,
            Dynamics::Unicycle => GuardDynamics::Unicycle,
            Dynamics::Bicycle => GuardDynamics::Bicycle {
                wheelbase_m: robot.wheelbase_m,
                max_steer_rad: robot.max_steer_deg.to_radians(),
            },
        },
        robot_radius_m: robot.radius_m,
        max_speed_mps: robot.max_speed_mps,
        max_omega_radps: robot.max_omega_radps,
        lookahead_m: robot.lookahead_m,
        alpha: scenario.planner.controller.alpha,
        nominal: link.fallback,
        // A car's lidar sits low: its floor is far below the band anyway, obstacles are low.
        z_min_m: if robot.lidar == LidarPreset::Car {
            0.05
        } else {
            0.15
        },
        ..GuardConfig::default()
    });
    c
}

fn open(args: &ZenohArgs) -> Result<zenoh::Session, RunError> {
    let config = args
        .to_config()
        .map_err(|e| RunError::Setup(e.to_string()))?;
    zenoh::open(config).wait().map_err(zerr)
}

/// One in-process onboard agent with its own session.
struct LocalAgent {
    id: protocol::RobotId,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    session: zenoh::Session,
}

impl LocalAgent {
    fn start(
        scenario: &Scenario,
        options: &RunOptions,
        index: usize,
        listen: &str,
        connect: &[String],
    ) -> Result<Self, RunError> {
        let robot = &scenario.robots[index];
        let seed = options.seed.unwrap_or(scenario.seed);
        let session = open(&ZenohArgs::endpoints(&[listen.to_owned()], connect))?;
        let config = agent_config_for(
            &options.keys,
            scenario,
            robot,
            &all_faults(scenario, options),
            robot_seed(seed, index) ^ 0x5eed,
        );
        let mut link = ZenohHwLink::new(&session, &options.keys, &robot.id)
            .map_err(|e| RunError::Setup(e.to_string()))?;
        let mut agent = Agent::new(&session, config).map_err(|e| RunError::Setup(e.to_string()))?;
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
        })
    }

    /// The robot powers off: the agent stops and its Zenoh entities vanish with its session.
    fn shut_down(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}

/// A discovering planner process: its own session and a [`offboard::Fleet`].
struct DiscoveringPlanner {
    spec: crate::scenario::PlannerSpec,
    endpoint: String,
    live: Option<(zenoh::Session, offboard::Fleet)>,
}

impl DiscoveringPlanner {
    fn serves(&self, robot: &str) -> bool {
        self.live
            .as_ref()
            .is_some_and(|(_, f)| f.state().served.iter().any(|r| r == robot))
    }
}

/// The planner side of the in-process roles.
enum LocalPlanners {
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
struct LocalRoles {
    agents: Vec<LocalAgent>,
    planners: LocalPlanners,
    keys: KeyScheme,
    /// What a robot joining mid-run dials: the simulator's endpoint (None if none joins).
    sim_endpoint: Option<String>,
}

/// All faults of a run: the scenario's, then the command line's.
fn all_faults(scenario: &Scenario, options: &RunOptions) -> Vec<LinkFault> {
    scenario
        .link
        .faults
        .iter()
        .chain(&options.faults)
        .copied()
        .collect()
}

fn robot_seed(seed: u64, index: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(index as u64)
}

/// Whether a planner's robot pattern (one key chunk) matches a robot id.
fn pattern_matches(keys: &KeyScheme, pattern: &str, robot: &str) -> bool {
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
fn discovering_planners(scenario: &Scenario) -> Vec<crate::scenario::PlannerSpec> {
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
    fn start(scenario: &Scenario, options: &RunOptions) -> Result<(Self, ZenohArgs), RunError> {
        let setup = |e: std::io::Error| RunError::Setup(e.to_string());
        let present: Vec<usize> = (0..scenario.robots.len())
            .filter(|&i| scenario.robots[i].join_s == 0.0)
            .collect();
        let mut agent_eps = options.agent_listen.clone();
        while agent_eps.len() < present.len() {
            agent_eps.push(zconfig::free_local_endpoint().map_err(setup)?);
        }
        agent_eps.truncate(present.len());
        let mut roles = LocalRoles {
            agents: Vec::new(),
            planners: LocalPlanners::Discovering(Vec::new()),
            keys: options.keys.clone(),
            sim_endpoint: None,
        };
        for (&i, ep) in present.iter().zip(&agent_eps) {
            roles
                .agents
                .push(LocalAgent::start(scenario, options, i, ep, &[])?);
        }
        let discovering = discovering_planners(scenario);
        let mut connect = agent_eps.clone();
        if discovering.is_empty() {
            let planner_ep = match &options.planner_listen {
                Some(ep) => ep.clone(),
                None => zconfig::free_local_endpoint().map_err(setup)?,
            };
            roles.planners = LocalPlanners::PerRobot {
                session: open(&ZenohArgs::endpoints(
                    std::slice::from_ref(&planner_ep),
                    &agent_eps,
                ))?,
                nodes: scenario.robots.iter().map(|_| None).collect(),
                configs: scenario
                    .robots
                    .iter()
                    .map(|r| (r.id.clone(), planner_config_for(scenario, r)))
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
                let endpoint = match (&options.planner_listen, k) {
                    (Some(ep), 0) => ep.clone(),
                    _ => zconfig::free_local_endpoint().map_err(setup)?,
                };
                let earlier: Vec<String> = planners.iter().map(|p| p.endpoint.clone()).collect();
                let dial: Vec<String> = agent_eps.iter().chain(&earlier).cloned().collect();
                let session = open(&ZenohArgs::endpoints(
                    std::slice::from_ref(&endpoint),
                    &dial,
                ))?;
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
                let base = planner_config_for(scenario, &scenario.robots[0]);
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
        // Only for robots that join later; picked last, as the simulator opens right after.
        if scenario.robots.iter().any(|r| r.join_s > 0.0) {
            roles.sim_endpoint = Some(zconfig::free_local_endpoint().map_err(setup)?);
        }
        let listen: Vec<String> = roles.sim_endpoint.iter().cloned().collect();
        let sim = ZenohArgs::endpoints(&listen, &connect);
        Ok((roles, sim))
    }

    /// The planner process dies: every node stops and its Zenoh entities vanish.
    fn crash_planners(&mut self) {
        if let LocalPlanners::PerRobot { nodes, peers, .. } = &mut self.planners {
            *peers = offboard::Peers::new();
            for p in nodes.iter_mut() {
                if let Some(node) = p.take() {
                    node.stop();
                }
            }
        }
    }

    /// A new planner (new session ids, fresh tracks) for every robot without one.
    fn restart_planners(&mut self) -> Result<(), RunError> {
        let LocalPlanners::PerRobot {
            session,
            nodes,
            configs,
            peers,
        } = &mut self.planners
        else {
            return Ok(());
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
        Ok(())
    }

    /// What an agent joining mid-run dials: the simulator and the live planners.
    fn join_endpoints(&self) -> Vec<String> {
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
    fn detach_agent(&mut self, robot: &str) -> Option<LocalAgent> {
        let k = self.agents.iter().position(|a| a.id.as_str() == robot)?;
        Some(self.agents.swap_remove(k))
    }

    /// Watches on the live discovering planners (None with the one-loop-per-robot planner).
    fn fleet_watches(&self) -> Option<Vec<offboard::FleetWatch>> {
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
    fn crash_due(&mut self, t_s: f64) -> (Vec<(zenoh::Session, offboard::Fleet)>, Vec<String>) {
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
    fn wait_taken_over(&self, robot: &str, wait: Duration) -> bool {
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
fn wait_for_claims(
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

/// Distance from a disc footprint to the nearest obstacle or other robot (negative: overlap).
fn clearance_among(world: &World, others: &[([f64; 2], f64)], p: [f64; 2], radius_m: f64) -> f64 {
    others
        .iter()
        .map(|(q, r)| (p[0] - q[0]).hypot(p[1] - q[1]) - r - radius_m)
        .fold(world.clearance(p, radius_m), f64::min)
}

/// A robot in contact that closes on the obstacle faster than this is at fault (passive
/// safety allows contact only by an obstacle coming at a robot at rest or moving away).
const APPROACH_MPS: f64 = 0.05;

/// Ticks over which a robot that moved less than 5 cm counts as stuck (3 s at 50 Hz).
const STUCK_WINDOW_TICKS: usize = 150;

/// One simulated robot.
struct SimRobot {
    spec: RobotSpec,
    lidar: LidarModel,
    rng: ChaCha8Rng,
    position: [f64; 2],
    yaw_rad: f64,
    /// What odometry reports, `[x, y, yaw]` in the odometry frame (the truth without drift).
    odom: [f64; 3],
    velocity_base: Twist2,
    last_actuation_ns: u64,
    lidar_seq: u64,
    min_clearance_m: f64,
    /// Clearance at this tick (set by `observe`; positions hold until `integrate`).
    clearance_m: f64,
    collision_ticks: u64,
    collision_ticks_approaching: u64,
    time_to_goal_s: Option<f64>,
    missing_actuations: u64,
    recent_positions: VecDeque<[f64; 2]>,
    mode: DriveMode,
    ever_nominal: bool,
    min_clearance_fallback_m: f64,
    /// (seq, stamp) of recent lidar frames, to age the commands that answer them.
    lidar_stamps: VecDeque<(u64, u64)>,
    command_age_ms: Option<f64>,
    /// The robot's hardware link while it is in the run (None before it joins, after it
    /// leaves).
    link: Option<SimLink>,
    joined_s: Option<f64>,
    left_s: Option<f64>,
    /// Agent and planner figures queried as the robot left.
    stats_at_leave: Option<RobotStats>,
    loop_stopped_on_leave: Option<bool>,
    join_started: bool,
}

/// What the simulator publishes to one robot.
struct SimLink {
    state_pub: zenoh::pubsub::Publisher<'static>,
    goal_pub: zenoh::pubsub::Publisher<'static>,
}

impl SimRobot {
    /// Distance to the goal as the robot knows it: the goal is in the odometry frame, so an
    /// odometry that drifts ends the robot off the true goal (see `odom_error_m`).
    fn distance_to_goal(&self) -> f64 {
        (self.odom[0] - self.spec.goal[0]).hypot(self.odom[1] - self.spec.goal[1])
    }

    /// How far odometry is from the truth, metres.
    fn odom_error_m(&self) -> f64 {
        (self.odom[0] - self.position[0]).hypot(self.odom[1] - self.position[1])
    }

    fn observe(&mut self, world: &World, others: &[([f64; 2], f64)], t_s: f64) {
        let c = clearance_among(world, others, self.position, self.spec.radius_m);
        self.clearance_m = c;
        self.min_clearance_m = self.min_clearance_m.min(c);
        // The mode of the tick that led here.
        if self.mode == DriveMode::Fallback && self.ever_nominal {
            self.min_clearance_fallback_m = self.min_clearance_fallback_m.min(c);
        }
        if c < 0.0 {
            self.collision_ticks += 1;
            // The robot's own motion over the next 20 ms, the world held still: does it
            // dig deeper into the obstacle?
            let v = self.velocity_base;
            let (s, co) = self.yaw_rad.sin_cos();
            let step = 0.02;
            let ahead = [
                self.position[0] + (co * v.vx_mps - s * v.vy_mps) * step,
                self.position[1] + (s * v.vx_mps + co * v.vy_mps) * step,
            ];
            let closing = clearance_among(world, others, ahead, self.spec.radius_m) - c;
            if closing < -APPROACH_MPS * step {
                self.collision_ticks_approaching += 1;
            }
        }
        if self.time_to_goal_s.is_none() && self.distance_to_goal() <= self.spec.goal_tolerance_m {
            self.time_to_goal_s = Some(t_s - self.joined_s.unwrap_or(0.0));
        }
    }

    /// The hardware clamps what it is told to its limits; non-finite means stop.
    fn set_velocity(&mut self, v: Twist2, now_ns: u64) {
        let ok = v.vx_mps.is_finite() && v.vy_mps.is_finite() && v.omega_radps.is_finite();
        let [lx, ly] = self.spec.max_speed_mps;
        let w = self.spec.max_omega_radps;
        self.velocity_base = match (ok, self.spec.dynamics) {
            (false, _) => Twist2::default(),
            (true, Dynamics::SingleIntegrator) => Twist2 {
                vx_mps: v.vx_mps.clamp(-lx, lx),
                vy_mps: v.vy_mps.clamp(-ly, ly),
                omega_radps: 0.0,
            },
            (true, Dynamics::Unicycle) => Twist2 {
                vx_mps: v.vx_mps.clamp(-lx, lx),
                vy_mps: 0.0,
                omega_radps: v.omega_radps.clamp(-w, w),
            },
            (true, Dynamics::Bicycle) => Twist2 {
                vx_mps: v.vx_mps.clamp(0.0, lx),
                vy_mps: 0.0,
                omega_radps: v.omega_radps.clamp(-w, w),
            },
        };
        self.last_actuation_ns = now_ns;
    }

    fn integrate(&mut self, dt_s: f64) {
        let v = self.velocity_base;
        match self.spec.dynamics {
            Dynamics::SingleIntegrator => {
                let (s, c) = self.yaw_rad.sin_cos();
                self.position[0] += (c * v.vx_mps - s * v.vy_mps) * dt_s;
                self.position[1] += (s * v.vx_mps + c * v.vy_mps) * dt_s;
            }
            Dynamics::Unicycle | Dynamics::Bicycle => {
                let x =
                    DVector::from_column_slice(&[self.yaw_rad, self.position[0], self.position[1]]);
                let u = Vector2::new(v.omega_radps, v.vx_mps);
                let next = if self.spec.dynamics == Dynamics::Bicycle {
                    KinematicBicycle {
                        wheelbase_m: self.spec.wheelbase_m,
                        max_steer_rad: self.spec.max_steer_deg.to_radians(),
                    }
                    .step(&x, &u, dt_s)
                } else {
                    Unicycle.step(&x, &u, dt_s)
                };
                self.yaw_rad = next[0];
                self.position = [next[1], next[2]];
            }
        }
        self.integrate_odometry(dt_s);
        if self.recent_positions.len() == STUCK_WINDOW_TICKS {
            self.recent_positions.pop_front();
        }
        self.recent_positions.push_back(self.position);
    }

    /// Odometry: the truth when there is no drift, else the applied velocity scaled by the
    /// scale error and turned by the heading bias, integrated.
    fn integrate_odometry(&mut self, dt_s: f64) {
        let (scale, bias) = (
            self.spec.odom_scale_error,
            self.spec.odom_yaw_drift_degps.to_radians(),
        );
        if scale == 0.0 && bias == 0.0 {
            self.odom = [self.position[0], self.position[1], self.yaw_rad];
            return;
        }
        let v = self.velocity_base;
        let k = 1.0 + scale;
        let [x, y, yaw] = self.odom;
        let (s, c) = yaw.sin_cos();
        self.odom = [
            x + k * (c * v.vx_mps - s * v.vy_mps) * dt_s,
            y + k * (s * v.vx_mps + c * v.vy_mps) * dt_s,
            yaw + (k * v.omega_radps + bias) * dt_s,
        ];
    }

    /// The reported odometry velocity (the applied one, scaled like the odometry).
    fn odom_velocity(&self) -> Twist2 {
        let k = 1.0 + self.spec.odom_scale_error;
        Twist2 {
            vx_mps: k * self.velocity_base.vx_mps,
            vy_mps: k * self.velocity_base.vy_mps,
            omega_radps: k * self.velocity_base.omega_radps,
        }
    }

    /// Short of the goal and (nearly) motionless over the last window.
    fn stuck(&self) -> bool {
        let (Some(a), Some(b)) = (self.recent_positions.front(), self.recent_positions.back())
        else {
            return false;
        };
        self.time_to_goal_s.is_none()
            && self.recent_positions.len() == STUCK_WINDOW_TICKS
            && (a[0] - b[0]).hypot(a[1] - b[1]) < 0.05
    }

    fn goal_message(&self, seq: u64) -> Goal {
        Goal {
            robot_id: self.spec.id.to_string(),
            seq,
            goal_odom_m: self.spec.goal,
            tolerance_m: self.spec.goal_tolerance_m,
        }
    }
}

/// Waits until every key in `needed` has a live token.
fn wait_for_tokens(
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

fn query_one<M: protocol::WireMessage>(session: &zenoh::Session, key: String) -> Option<M> {
    zconfig::query_first(session, &key, Duration::from_secs(3), |_| true)
}

/// A robot's agent and planner figures.
type RobotStats = (Option<RobotStatus>, Option<PlannerStats>);

fn query_stats(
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
fn tokens_of(keys: &KeyScheme, robot: &RobotSpec) -> [(String, String); 2] {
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
fn attach(
    session: &zenoh::Session,
    keys: &KeyScheme,
    spec: &RobotSpec,
    wait: Duration,
) -> Result<SimLink, RunError> {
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
    })
}

/// Hands the current goal to a robot's new planner before its next frame, so the run
/// repeats: the first query finds the planner (its subscriptions precede its queryable on
/// the link), the second returns only after the goal reached it.
fn sync_goal(
    session: &zenoh::Session,
    keys: &KeyScheme,
    r: &SimRobot,
    goal_seq: u64,
) -> Result<(), RunError> {
    let Some(link) = &r.link else {
        return Ok(());
    };
    let _: Option<PlannerStats> = query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
    link.goal_pub
        .put(encode(&r.goal_message(goal_seq)))
        .wait()
        .map_err(zerr)?;
    let _: Option<RobotStatus> = query_one(session, keys.key(&r.spec.id, Topic::AgentStats));
    let _: Option<PlannerStats> = query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
    Ok(())
}

/// A robot's join or leave, or a planner's death, carried out beside the simulator loop.
enum Pending {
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
type LeaveOutcome = (RobotStats, Option<bool>);

impl Pending {
    fn is_finished(&self) -> bool {
        match self {
            Pending::Join { work, .. } => work.is_finished(),
            Pending::Leave { work, .. } => work.is_finished(),
            Pending::Crash(work) => work.is_finished(),
        }
    }
}

/// Starts a joining robot's agent and attaches the simulator once agent and planner are up.
fn spawn_join(
    scenario: &Scenario,
    options: &RunOptions,
    session: &zenoh::Session,
    index: usize,
    dial: Vec<String>,
) -> JoinHandle<Result<(LocalAgent, SimLink), RunError>> {
    let (scenario, options, session) = (scenario.clone(), options.clone(), session.clone());
    std::thread::spawn(move || {
        let spec = &scenario.robots[index];
        let listen = zconfig::free_local_endpoint().map_err(|e| RunError::Setup(e.to_string()))?;
        let agent = LocalAgent::start(&scenario, &options, index, &listen, &dial)?;
        let keys = &options.keys;
        wait_for_tokens(&session, keys, &tokens_of(keys, spec), options.peer_wait)?;
        let link = attach(&session, keys, spec, options.peer_wait)?;
        Ok((agent, link))
    })
}

/// Queries a leaving robot's figures, powers its agent off and waits (3 s at most) for
/// the discovering planners to stop its loop.
fn spawn_leave(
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
fn settle(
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
                    link.goal_pub
                        .put(encode(&r.goal_message(goal_seq)))
                        .wait()
                        .map_err(zerr)?;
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
    let (mut local, sim_args) = match options.roles {
        Roles::InProcess => {
            let (roles, args) = LocalRoles::start(scenario, options)?;
            (Some(roles), args)
        }
        Roles::SimOnly => (None, options.zenoh.clone()),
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
    let session = open(&sim_args)?;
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

fn true_obstacles(world: &World) -> Vec<record::TrueObstacle> {
    world
        .obstacles
        .iter()
        .map(|o| match o.box_size_m() {
            Some(size_m) => record::TrueObstacle::Box {
                centre_m: o.centre,
                size_m,
                yaw_rad: o.yaw_rad(),
                height_m: o.height_m,
            },
            None => record::TrueObstacle::Circle {
                centre_m: o.centre,
                radius_m: o.bounding_radius_m,
                height_m: o.height_m,
            },
        })
        .collect()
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
    let planner_sessions: Arc<std::sync::Mutex<HashMap<String, HashSet<u64>>>> = Default::default();
    let sessions_c = planner_sessions.clone();
    let _commands = session
        .declare_subscriber(keys.key_all_robots(Topic::Cmd))
        .callback(move |sample| {
            if let Ok(c) = decode::<protocol::VelocityCommand>(
                &sample.payload().to_bytes(),
                &DecodeLimits::default(),
            ) {
                sessions_c
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .entry(c.robot_id)
                    .or_default()
                    .insert(c.planner_session);
            }
        })
        .wait()
        .map_err(zerr)?;
    let mut world = World::from_specs(&scenario.world.obstacles);
    let seed = options.seed.unwrap_or(scenario.seed);
    let actuations = session
        .declare_subscriber(keys.key_all_robots(Topic::HwActuation))
        .wait()
        .map_err(zerr)?;
    let mut robots = Vec::new();
    for (i, spec) in scenario.robots.iter().enumerate() {
        let link = if spec.join_s == 0.0 {
            Some(attach(session, keys, spec, options.peer_wait)?)
        } else {
            None
        };
        let mut lidar = match spec.lidar {
            LidarPreset::Humanoid => LidarModel::humanoid(),
            LidarPreset::Car => LidarModel::car(),
        };
        if let Some(noise) = spec.lidar_range_noise_m {
            lidar.range_noise_m = noise;
        }
        robots.push(SimRobot {
            spec: spec.clone(),
            lidar,
            rng: ChaCha8Rng::seed_from_u64(robot_seed(seed, i)),
            position: spec.start,
            yaw_rad: spec.start_yaw_deg.to_radians(),
            odom: [
                spec.start[0],
                spec.start[1],
                spec.start_yaw_deg.to_radians(),
            ],
            velocity_base: Twist2::default(),
            last_actuation_ns: 0,
            lidar_seq: 0,
            min_clearance_m: f64::INFINITY,
            clearance_m: f64::INFINITY,
            collision_ticks: 0,
            collision_ticks_approaching: 0,
            time_to_goal_s: None,
            missing_actuations: 0,
            recent_positions: VecDeque::with_capacity(STUCK_WINDOW_TICKS),
            mode: DriveMode::Fallback,
            ever_nominal: false,
            min_clearance_fallback_m: f64::INFINITY,
            lidar_stamps: VecDeque::new(),
            command_age_ms: None,
            joined_s: link.is_some().then_some(0.0),
            link,
            left_s: None,
            stats_at_leave: None,
            loop_stopped_on_leave: None,
            join_started: spec.join_s == 0.0,
        });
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
    let mut pending: Vec<Pending> = Vec::new();
    let mut modes: Vec<DriveMode> = vec![DriveMode::Fallback; robots.len()];
    let watchdog_ns = 100_000_000;
    let mut trace = match &options.trace {
        Some(path) => {
            let mut file = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| RunError::Setup(format!("{}: {e}", path.display())))?,
            );
            std::io::Write::write_all(
                &mut file,
                b"t_s,robot,x_m,y_m,yaw_rad,vx_mps,vy_mps,omega_radps,mode,clearance_m\n",
            )
            .map_err(|e| RunError::Setup(format!("{}: {e}", path.display())))?;
            Some(file)
        }
        None => None,
    };
    loop {
        let now_ns = clock.now_ns();
        let t_s = now_ns as f64 * 1e-9;
        world.set_time(t_s);
        if let Some(roles) = local.as_deref_mut() {
            let crashed = crashes.iter().any(|f| f.active(t_s));
            if crashed && !planner_down {
                tracing::info!(t_s, "planner crash");
                roles.crash_planners();
            } else if !crashed && planner_down {
                tracing::info!(t_s, "planner restart");
                roles.restart_planners()?;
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
                    link.goal_pub
                        .put(encode(&r.goal_message(goal_seq)))
                        .wait()
                        .map_err(zerr)?;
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
            let Some(link) = &r.link else {
                continue;
            };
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
            let odometry = Odometry {
                robot_id: r.spec.id.to_string(),
                seq: tick,
                stamp_robot_ns: now_ns,
                odom_from_base: Pose2 {
                    x_m: r.odom[0],
                    y_m: r.odom[1],
                    yaw_rad: r.odom[2],
                },
                velocity_base: r.odom_velocity(),
            };
            let lidar = lidar_due.then(|| {
                r.lidar_seq += 1;
                if r.lidar_stamps.len() == 64 {
                    r.lidar_stamps.pop_front();
                }
                r.lidar_stamps.push_back((r.lidar_seq, now_ns));
                protocol::LidarFrame {
                    robot_id: r.spec.id.to_string(),
                    seq: r.lidar_seq,
                    stamp_robot_ns: now_ns,
                    base_from_lidar: r.lidar.base_from_lidar,
                    points_lidar_m: r.lidar.scan(
                        scan_world,
                        [r.position[0], r.position[1], r.yaw_rad],
                        t_s,
                        &mut r.rng,
                    ),
                }
            });
            let state = HwState {
                robot_id: r.spec.id.to_string(),
                tick,
                stamp_robot_ns: now_ns,
                odometry,
                lidar,
                lockstep,
                final_tick,
            };
            link.state_pub.put(encode(&state)).wait().map_err(zerr)?;
        }
        // Collect this tick's actuations: simulated clock waits (the agent bounds its own
        // lock-step wait), real time waits until the next tick is due.
        let deadline = clock.wall_deadline(now_ns + dt_ns, Duration::from_secs(10));
        let mut answered: Vec<bool> = robots.iter().map(|r| r.link.is_none()).collect();
        while answered.iter().any(|a| !a) {
            let sample = match actuations.recv_deadline(deadline) {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => return Err(zerr(e)),
            };
            let Ok(act) =
                decode::<HwActuation>(&sample.payload().to_bytes(), &DecodeLimits::default())
            else {
                tracing::warn!("malformed actuation ignored");
                continue;
            };
            let Some(&i) = index.get(&act.robot_id) else {
                continue;
            };
            if robots[i].link.is_some() && (act.tick == tick || (!lockstep && act.tick + 1 == tick))
            {
                let r = &mut robots[i];
                r.set_velocity(act.velocity_base, now_ns);
                r.mode = act.mode;
                r.command_age_ms = act.answers_lidar_seq.and_then(|seq| {
                    let (_, stamp) = r.lidar_stamps.iter().find(|(s, _)| *s == seq)?;
                    Some(now_ns.saturating_sub(*stamp) as f64 * 1e-6)
                });
                robots[i].ever_nominal |= act.mode == DriveMode::Nominal;
                modes[i] = act.mode;
                answered[i] |= act.tick == tick;
            }
        }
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
            rec.log_world(now_ns, &true_obstacles(&world));
            for r in robots.iter().filter(|r| r.link.is_some()) {
                let clearance = r.clearance_m;
                rec.log_truth(
                    r.spec.id.as_str(),
                    now_ns,
                    &TruthRecord {
                        t_s,
                        x_m: r.position[0],
                        y_m: r.position[1],
                        yaw_rad: r.yaw_rad,
                        radius_m: r.spec.radius_m,
                        goal_m: r.spec.goal,
                        velocity_base: r.velocity_base,
                        mode: r.mode,
                        clearance_m: clearance.is_finite().then_some(clearance),
                        command_age_ms: r.command_age_ms,
                    },
                );
            }
        }
        if final_tick {
            break;
        }
        if let Some(out) = trace.as_mut() {
            for (r, mode) in robots.iter().zip(&modes).filter(|(r, _)| r.link.is_some()) {
                let v = r.velocity_base;
                let line = format!(
                    "{t_s:.3},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{mode:?},{:.4}\n",
                    r.spec.id,
                    r.position[0],
                    r.position[1],
                    r.yaw_rad,
                    v.vx_mps,
                    v.vy_mps,
                    v.omega_radps,
                    r.clearance_m
                );
                if let Err(e) = std::io::Write::write_all(out, line.as_bytes()) {
                    tracing::warn!(error = %e, "trace write failed; tracing stops");
                    trace = None;
                    break;
                }
            }
        }
        for r in robots.iter_mut().filter(|r| r.link.is_some()) {
            r.integrate(dt_s);
        }
        tick += 1;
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

    let mut summaries = Vec::new();
    let mut failures = Vec::new();
    let (mut perception, mut qp, mut infeasible) =
        (Percentiles::default(), Percentiles::default(), 0);
    for r in &robots {
        let (status, planner) = match &r.stats_at_leave {
            Some(stats) => stats.clone(),
            None => query_stats(session, keys, &r.spec.id),
        };
        if let (Some(rec), None) = (recorder, &r.left_s) {
            // Messages still in flight when the run ended belong in the recording.
            let id = r.spec.id.as_str();
            let wait = Duration::from_secs(3);
            let published = status.as_ref().map_or(0, |s| s.counters.lidar_published);
            let mut complete = rec.wait_for_count(&record::topics::lidar(id), published, wait);
            if let Some(p) = &planner {
                complete &= rec.wait_for_count(&record::topics::cmd(id), p.commands, wait);
            }
            if !complete {
                tracing::warn!(
                    robot = id,
                    "recording misses messages published during the run"
                );
            }
        }
        if status.is_none() {
            failures.push(format!(
                "robot {}: the onboard agent did not answer its stats query",
                r.spec.id
            ));
        }
        let c = status.as_ref().map(|s| s.counters).unwrap_or_default();
        let l = status.as_ref().map(|s| s.latency_ms).unwrap_or_default();
        if let Some(p) = &planner {
            perception.p50 = perception.p50.max(p.perception_us.p50);
            perception.p99 = perception.p99.max(p.perception_us.p99);
            qp.p50 = qp.p50.max(p.qp_us.p50);
            qp.p99 = qp.p99.max(p.qp_us.p99);
            infeasible += p.qp_infeasible;
        }
        summaries.push(RobotSummary {
            id: r.spec.id.to_string(),
            reached_goal: r.time_to_goal_s.is_some(),
            time_to_goal_s: r.time_to_goal_s,
            min_clearance_m: if r.min_clearance_m.is_finite() {
                r.min_clearance_m
            } else {
                1e9
            },
            collision_ticks: r.collision_ticks,
            collision_ticks_approaching: r.collision_ticks_approaching,
            commands_applied: c.commands_applied,
            fallback_engagements: c.fallback_engagements,
            fallback_time_s: c.fallback_ticks as f64 * dt_s,
            latency_ms: LatencyMs {
                p50: l.p50,
                p99: l.p99,
                max: l.max,
            },
            rejected_messages: c.rejected_total(),
            rejected: Rejections {
                decode: c.rejected_decode,
                wrong_robot: c.rejected_wrong_robot,
                out_of_order: c.rejected_out_of_order,
                out_of_limits: c.rejected_out_of_limits,
            },
            final_distance_to_goal_m: r.distance_to_goal(),
            odom_error_m: r.odom_error_m(),
            lidar_frames_published: c.lidar_published,
            ticks_driven_by_planner: c.ticks_driven_by_planner,
            ticks: tick + 1,
            lockstep_timeouts: c.lockstep_timeouts,
            missing_actuations: r.missing_actuations,
            stuck: r.stuck(),
            max_engage_delay_ms: c.max_engage_delay_ns as f64 / 1e6,
            min_clearance_in_fallback_m: if r.min_clearance_fallback_m.is_finite() {
                r.min_clearance_fallback_m
            } else {
                1e9
            },
            recoveries: c.recoveries,
            end_mode: r.mode,
            guard_vetoes: c.guard_vetoes,
            impairment_dropped: c.impairment_dropped,
            command_age_ms: status.as_ref().map_or(LatencyMs::default(), |s| LatencyMs {
                p50: s.command_age_ms.p50,
                p99: s.command_age_ms.p99,
                max: s.command_age_ms.max,
            }),
            joined_s: r.joined_s.unwrap_or(r.spec.join_s),
            left_s: r.left_s,
            planner_sessions: planner_sessions
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get(r.spec.id.as_str())
                .map_or(0, |s| s.len() as u64),
            loop_stopped_on_leave: r.loop_stopped_on_leave,
        });
    }
    for s in &summaries {
        if s.loop_stopped_on_leave == Some(false) {
            failures.push(format!(
                "robot {}: its planner still ran a control loop 3 s after the robot left",
                s.id
            ));
        }
        if let Some(n) = scenario.expect.min_planner_sessions {
            if s.planner_sessions < n {
                failures.push(format!(
                    "robot {}: commanded by {} planner session(s), expected at least {n}",
                    s.id, s.planner_sessions
                ));
            }
        }
        // A robot that left short of its goal is judged on what it did while there.
        let left_early = s.left_s.is_some() && s.time_to_goal_s.is_none();
        if let Some(limit) = scenario.expect.reach_goal_within_s.filter(|_| !left_early) {
            match s.time_to_goal_s {
                Some(t) if t <= limit => {}
                Some(t) => failures.push(format!(
                    "robot {}: reached its goal at {t:.2} s, later than {limit} s",
                    s.id
                )),
                None => failures.push(format!(
                    "robot {}: did not reach its goal within {limit} s (ended {:.2} m from it)",
                    s.id, s.final_distance_to_goal_m
                )),
            }
        }
        if s.min_clearance_m < scenario.expect.min_clearance_m {
            failures.push(format!(
                "robot {}: min clearance {:.3} m is below the expected {:.3} m",
                s.id, s.min_clearance_m, scenario.expect.min_clearance_m
            ));
        }
        // The invariant of the fallback: engagement within the budget plus one control tick.
        let engage_limit_ms = scenario.link.budget_ms + dt_s * 1e3 + 1e-6;
        if s.max_engage_delay_ms > engage_limit_ms {
            failures.push(format!(
                "robot {}: FALLBACK engaged {:.1} ms after the last fresh command's stamp, over budget + one tick ({engage_limit_ms:.1} ms)",
                s.id, s.max_engage_delay_ms
            ));
        }
        let e = &scenario.expect;
        if e.min_fallback_engagements
            .is_some_and(|n| s.fallback_engagements < n)
        {
            failures.push(format!(
                "robot {}: {} FALLBACK engagements, expected at least {}",
                s.id,
                s.fallback_engagements,
                e.min_fallback_engagements.unwrap_or(0)
            ));
        }
        if e.max_fallback_engagements
            .is_some_and(|n| s.fallback_engagements > n)
        {
            failures.push(format!(
                "robot {}: {} FALLBACK engagements (flapping), expected at most {}",
                s.id,
                s.fallback_engagements,
                e.max_fallback_engagements.unwrap_or(0)
            ));
        }
        if e.min_fallback_time_s.is_some_and(|t| s.fallback_time_s < t) {
            failures.push(format!(
                "robot {}: {:.2} s in FALLBACK, expected at least {:.2} s",
                s.id,
                s.fallback_time_s,
                e.min_fallback_time_s.unwrap_or(0.0)
            ));
        }
        if let Some(mode) = e.end_mode.filter(|_| s.left_s.is_none()) {
            if s.end_mode != mode {
                failures.push(format!(
                    "robot {}: ended in {:?}, expected {mode:?}",
                    s.id, s.end_mode
                ));
            }
        }
        if let Some(expected) = scenario.expect.stuck {
            if s.stuck != expected {
                failures.push(format!(
                    "robot {}: stuck is {}, expected {expected}",
                    s.id, s.stuck
                ));
            }
        }
        if s.collision_ticks > scenario.expect.max_collision_ticks {
            failures.push(format!(
                "robot {}: {} collision ticks (at most {} expected)",
                s.id, s.collision_ticks, scenario.expect.max_collision_ticks
            ));
        }
    }
    Ok(Summary {
        scenario: scenario.name.clone(),
        sim_time_s,
        passed: failures.is_empty(),
        failures,
        robots: summaries,
        perception_us: perception,
        qp_us: qp,
        qp_infeasible: infeasible,
        clock: match options.clock {
            ClockMode::Simulated => "simulated".into(),
            ClockMode::Realtime => "realtime".into(),
        },
        wall_time_s: wall_start.elapsed().as_secs_f64(),
    })
}
