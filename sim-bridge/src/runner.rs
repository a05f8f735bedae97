//! Runs a scenario: the simulator loop, and (in-process form) an onboard agent per robot and
//! the planner, each with its own Zenoh session over TCP on 127.0.0.1, multicast off.

use crate::clock::{ClockMode, RunClock};
use crate::lidar::LidarModel;
use crate::report::TruthRecord;
use crate::scenario::{LidarPreset, RobotSpec, Scenario};
use crate::summary::{LatencyMs, Percentiles, Rejections, RobotSummary, Summary};
use crate::world::World;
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

/// The in-process agents and planner, stopped on drop.
struct LocalRoles {
    stop: Arc<AtomicBool>,
    agents: Vec<JoinHandle<()>>,
    planners: Vec<Option<PlannerNode>>,
    planner_configs: Vec<(protocol::RobotId, PlannerConfig)>,
    planner_session: Option<zenoh::Session>,
    /// The robots' shared view of each other (one planner process serves them all).
    peers: offboard::Peers,
    keys: KeyScheme,
    sessions: Vec<zenoh::Session>,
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

impl LocalRoles {
    fn start(scenario: &Scenario, options: &RunOptions) -> Result<(Self, ZenohArgs), RunError> {
        let setup = |e: std::io::Error| RunError::Setup(e.to_string());
        let mut agent_eps = options.agent_listen.clone();
        while agent_eps.len() < scenario.robots.len() {
            agent_eps.push(zconfig::free_local_endpoint().map_err(setup)?);
        }
        let planner_ep = match &options.planner_listen {
            Some(ep) => ep.clone(),
            None => zconfig::free_local_endpoint().map_err(setup)?,
        };
        let stop = Arc::new(AtomicBool::new(false));
        let mut roles = LocalRoles {
            stop: stop.clone(),
            agents: Vec::new(),
            planners: Vec::new(),
            planner_configs: Vec::new(),
            planner_session: None,
            peers: offboard::Peers::new(),
            keys: options.keys.clone(),
            sessions: Vec::new(),
        };
        let faults = all_faults(scenario, options);
        let seed = options.seed.unwrap_or(scenario.seed);
        for (i, (robot, ep)) in scenario.robots.iter().zip(&agent_eps).enumerate() {
            let session = open(&ZenohArgs::endpoints(std::slice::from_ref(ep), &[]))?;
            let config = agent_config_for(
                &options.keys,
                scenario,
                robot,
                &faults,
                robot_seed(seed, i) ^ 0x5eed,
            );
            let mut link = ZenohHwLink::new(&session, &options.keys, &robot.id)
                .map_err(|e| RunError::Setup(e.to_string()))?;
            let mut agent =
                Agent::new(&session, config).map_err(|e| RunError::Setup(e.to_string()))?;
            let stop = stop.clone();
            let handle = std::thread::Builder::new()
                .name(format!("agent-{}", robot.id))
                .spawn(move || {
                    if let Err(e) = agent.run(&mut link, &stop) {
                        tracing::error!(error = %e, "agent stopped");
                    }
                })
                .map_err(setup)?;
            roles.agents.push(handle);
            roles.sessions.push(session);
        }
        roles.planner_session = Some(open(&ZenohArgs::endpoints(
            std::slice::from_ref(&planner_ep),
            &agent_eps,
        ))?);
        for robot in &scenario.robots {
            roles
                .planner_configs
                .push((robot.id.clone(), planner_config_for(scenario, robot)));
            roles.planners.push(None);
        }
        roles.restart_planners()?;
        let mut connect = agent_eps;
        connect.push(planner_ep);
        Ok((roles, ZenohArgs::endpoints(&[], &connect)))
    }

    /// The planner process dies: every node stops and its Zenoh entities vanish.
    fn crash_planners(&mut self) {
        self.peers = offboard::Peers::new();
        for p in self.planners.iter_mut() {
            if let Some(node) = p.take() {
                node.stop();
            }
        }
    }

    /// A new planner (new session ids, fresh tracks) for every robot without one.
    fn restart_planners(&mut self) -> Result<(), RunError> {
        let Some(session) = &self.planner_session else {
            return Ok(());
        };
        for (slot, (id, config)) in self.planners.iter_mut().zip(&self.planner_configs) {
            if slot.is_none() {
                let node = PlannerNode::spawn_in_fleet(
                    session,
                    &self.keys,
                    id,
                    config.clone(),
                    Some(self.peers.clone()),
                )
                .map_err(|e| RunError::Setup(e.to_string()))?;
                *slot = Some(node);
            }
        }
        Ok(())
    }
}

impl Drop for LocalRoles {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for a in self.agents.drain(..) {
            let _ = a.join();
        }
        self.crash_planners();
        for s in self.sessions.drain(..).chain(self.planner_session.take()) {
            let _ = s.close().wait();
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
            self.time_to_goal_s = Some(t_s);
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

/// Runs a scenario to its end and summarises it.
pub fn run(scenario: &Scenario, options: &RunOptions) -> Result<Summary, RunError> {
    let wall_start = Instant::now();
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
        .flat_map(|r| {
            [
                (
                    keys.key(&r.id, Topic::AliveAgent),
                    format!("the onboard agent of robot {}", r.id),
                ),
                (
                    keys.key(&r.id, Topic::AlivePlanner),
                    format!("the planner of robot {}", r.id),
                ),
            ]
        })
        .collect();
    wait_for_tokens(session, keys, &needed, options.peer_wait)?;
    if let Some(rec) = recorder {
        for robot in &scenario.robots {
            rec.log_planner_config(robot.id.as_str(), &planner_config_for(scenario, robot));
        }
    }
    let mut world = World::from_specs(&scenario.world.obstacles);
    let seed = options.seed.unwrap_or(scenario.seed);
    let actuations = session
        .declare_subscriber(keys.key_all_robots(Topic::HwActuation))
        .wait()
        .map_err(zerr)?;
    let mut robots = Vec::new();
    for (i, spec) in scenario.robots.iter().enumerate() {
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
        let deadline = Instant::now() + options.peer_wait;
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
            state_pub,
            goal_pub,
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
        }
        let bodies: Vec<([f64; 2], f64)> = robots
            .iter()
            .map(|r| (r.position, r.spec.radius_m))
            .collect();
        for (i, r) in robots.iter_mut().enumerate() {
            let others: Vec<_> = (0..bodies.len())
                .filter(|&j| j != i)
                .map(|j| bodies[j])
                .collect();
            r.observe(&world, &others, t_s);
        }
        let all_reached = robots.iter().all(|r| r.time_to_goal_s.is_some());
        let final_tick = tick >= last_tick || (scenario.stop_when_all_reached && all_reached);
        if tick.is_multiple_of(goal_every) {
            goal_seq += 1;
            for r in &robots {
                r.goal_pub
                    .put(encode(&r.goal_message(goal_seq)))
                    .wait()
                    .map_err(zerr)?;
            }
            if tick == 0 && (lockstep || recorder.is_some()) {
                // A barrier: a peer answers a query only after what was sent before it on
                // the same link, so once agent and planner answer, both hold the goal before
                // the first frame (a seeded run repeats) and the recorder, subscribed before,
                // hears their very first messages.
                for r in &robots {
                    let _: Option<RobotStatus> =
                        query_one(session, keys.key(&r.spec.id, Topic::AgentStats));
                    let _: Option<PlannerStats> =
                        query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
                }
            }
        }
        for r in robots.iter_mut() {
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
            let lidar = (tick == 0 || frames_by(tick) > frames_by(tick - 1)).then(|| {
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
                        &world,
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
            r.state_pub.put(encode(&state)).wait().map_err(zerr)?;
        }
        // Collect this tick's actuations: simulated clock waits (the agent bounds its own
        // lock-step wait), real time waits until the next tick is due.
        let deadline = clock.wall_deadline(now_ns + dt_ns, Duration::from_secs(10));
        let mut answered = vec![false; robots.len()];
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
            if act.tick == tick || (!lockstep && act.tick + 1 == tick) {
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
            for r in &robots {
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
            for (r, mode) in robots.iter().zip(&modes) {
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
        for r in robots.iter_mut() {
            r.integrate(dt_s);
        }
        tick += 1;
        clock.advance_to(tick * dt_ns);
    }
    let sim_time_s = tick as f64 * dt_s;

    let mut summaries = Vec::new();
    let mut failures = Vec::new();
    let (mut perception, mut qp, mut infeasible) =
        (Percentiles::default(), Percentiles::default(), 0);
    for r in &robots {
        let status: Option<RobotStatus> =
            query_one(session, keys.key(&r.spec.id, Topic::AgentStats));
        let planner: Option<PlannerStats> =
            query_one(session, keys.key(&r.spec.id, Topic::PlannerStats));
        if let Some(rec) = recorder {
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
        });
    }
    for s in &summaries {
        if let Some(limit) = scenario.expect.reach_goal_within_s {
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
        if let Some(mode) = e.end_mode {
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
