//! `onboard run`: the robot agent as its own process, driving a simulated robot reached
//! over Zenoh (`hw/state`, `hw/actuate`) or a ROS 2 robot's topics (`--io ros2`), and
//! talking to the planner over Zenoh.

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use onboard::guard::{GuardConfig, GuardNominal};
use onboard::link::LinkFault;
use onboard::{Agent, AgentConfig, RobotIo, Ros2Io, VelocityLimits, ZenohHwLink};
use protocol::{KeyScheme, Kinematics, RobotId};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use zenoh::Wait;

#[derive(Parser)]
#[command(name = "onboard", about = "The thin robot agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum FallbackNominal {
    Stop,
    DecayLast,
    Goal,
}

/// Which robot the agent drives.
#[derive(Clone, Copy, ValueEnum)]
enum Io {
    /// The simulator's hardware link over Zenoh (`hw/state`, `hw/actuate`).
    Hw,
    /// A ROS 2 robot: PointCloud2 and Odometry in, Twist out (`--ros2-config`).
    Ros2,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Robot id ([A-Za-z0-9_-]).
    #[arg(long)]
    robot: RobotId,
    /// Key prefix.
    #[arg(long, default_value = "cbf")]
    prefix: String,
    /// Kinematics: single-integrator, unicycle or bicycle (for the guard and the limits).
    #[arg(long, default_value = "single-integrator")]
    dynamics: Kinematics,
    /// |vx| (or |v|) limit, m/s.
    #[arg(long, default_value_t = 0.5)]
    max_vx: f64,
    /// |vy| limit, m/s (single integrator).
    #[arg(long, default_value_t = 0.5)]
    max_vy: f64,
    /// |omega| limit, rad/s.
    #[arg(long, default_value_t = 1.0)]
    max_omega: f64,
    /// Footprint radius, m.
    #[arg(long, default_value_t = 0.25)]
    radius_m: f64,
    /// Look-ahead distance of the guard (unicycle, bicycle), m.
    #[arg(long, default_value_t = 0.15)]
    lookahead_m: f64,
    /// Wheelbase (bicycle), m.
    #[arg(long, default_value_t = 0.33)]
    wheelbase_m: f64,
    /// Steering limit (bicycle), degrees.
    #[arg(long, default_value_t = 23.0)]
    max_steer_deg: f64,
    /// Latency budget: a command older than this (robot clock) hands over to the guard, ms.
    #[arg(long, default_value_t = 250)]
    budget_ms: u64,
    /// Healthy time before NOMINAL returns, ms.
    #[arg(long, default_value_t = 500)]
    recovery_ms: u64,
    /// The guard's nominal in FALLBACK.
    #[arg(long, value_enum, default_value = "goal")]
    fallback: FallbackNominal,
    /// Backward speed limit, m/s (unicycle, bicycle); default: a unicycle as fast as
    /// forward, a car (bicycle) none.
    #[arg(long, value_parser = non_negative_mps)]
    reverse_mps: Option<f64>,
    /// Do not vet NOMINAL commands with the guard.
    #[arg(long)]
    no_vet: bool,
    /// Passive safety in FALLBACK: what appears in space seen free is taken to come at the
    /// robot this fast, m/s (0: everything static).
    #[arg(long, default_value_t = 1.5, value_parser = non_negative_mps)]
    guard_mover_speed_mps: f64,
    /// Scripted link fault, e.g. outage@5+3, delay@0+30:400, loss@0+20:0.3:5-80 (repeatable).
    #[arg(long, value_parser = LinkFault::parse)]
    fault: Vec<LinkFault>,
    /// Seed of the fault draws.
    #[arg(long, default_value_t = 0)]
    fault_seed: u64,
    /// Record this robot's topics (lidar, odometry, commands, obstacles, status, goal) to
    /// an MCAP file, closed cleanly on SIGINT or SIGTERM.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<std::path::PathBuf>,
    /// Signing keys (scripts/make-credentials.sh writes config/secrets/keys/): commands are
    /// believed only with the planner's tag, goals with the operator's, and odometry and
    /// lidar go out with the robot's. Without it nothing is signed or checked.
    #[arg(long, value_name = "DIR")]
    keys: Option<std::path::PathBuf>,
    /// The robot's I/O: the simulator's hardware link, or a ROS 2 robot's topics.
    #[arg(long, value_enum, default_value = "hw")]
    io: Io,
    /// Topics, form (rmw_zenoh or bridge) and lidar mount of a ROS 2 robot (`--io ros2`);
    /// without it, the defaults (rmw_zenoh, domain 0, /points, /odom, /cmd_vel, /goal_pose).
    #[arg(long, value_name = "FILE.toml")]
    ros2_config: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: zconfig::ZenohArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run the agent for one robot.
    Run(Box<RunArgs>),
}

/// A speed flag: a finite number >= 0.
fn non_negative_mps(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a speed >= 0 (m/s)")),
    }
}

fn main() -> anyhow::Result<()> {
    onboard::heap::keep_large_buffers();
    zconfig::init_logging();
    let Command::Run(a) = Cli::parse().command;
    let session = zenoh::open(a.zenoh.to_config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let mut config = AgentConfig::new(a.robot.clone());
    config.keys = KeyScheme::new(&a.prefix).context("--prefix")?;
    config.keyring = auth::Keyring::from_option(a.keys.as_deref()).context("--keys")?;
    // The robot's one description; the limits and the guard are derived from it.
    let description = protocol::RobotDescription {
        robot_id: a.robot.to_string(),
        kinematics: a.dynamics,
        radius_m: a.radius_m,
        max_speed_mps: [a.max_vx, a.max_vy],
        max_omega_radps: a.max_omega,
        wheelbase_m: a.wheelbase_m,
        max_steer_deg: a.max_steer_deg,
        lookahead_m: a.lookahead_m,
        reverse_mps: a.reverse_mps.unwrap_or_else(|| {
            protocol::SpeedLimits::default_reverse_mps(a.dynamics, [a.max_vx, a.max_vy])
        }),
        base_from_lidar: None,
        latency_budget_ms: a.budget_ms as f64,
    };
    config.limits = VelocityLimits::for_robot(&description);
    config.latency_budget_ns = a.budget_ms * 1_000_000;
    config.recovery_ns = a.recovery_ms * 1_000_000;
    config.vet_nominal = !a.no_vet;
    config.link_faults = a.fault.clone();
    config.fault_seed = a.fault_seed;
    config.guard = Some(GuardConfig {
        nominal: match a.fallback {
            FallbackNominal::Stop => GuardNominal::Stop,
            FallbackNominal::DecayLast => GuardNominal::DecayLast,
            FallbackNominal::Goal => GuardNominal::Goal,
        },
        mover_speed_mps: a.guard_mover_speed_mps,
        ..GuardConfig::for_robot(&description)
    });
    config.description = Some(description);
    let recording = start_recording(&session, &config.keys, &a)?;
    let mut ros2_counters = None;
    let mut link: Box<dyn RobotIo> = match a.io {
        Io::Hw => {
            let hw_seal = auth::Seal::of(&config.keyring, auth::Signer::Robot, a.robot.as_str())
                .context("--keys")?;
            Box::new(ZenohHwLink::new(&session, &config.keys, &a.robot, hw_seal)?)
        }
        Io::Ros2 => {
            let ros2_config = match &a.ros2_config {
                Some(path) => ros2::Ros2Config::from_file(path)?,
                None => ros2::Ros2Config::default(),
            };
            // Goals from the robot's goal topic reach the planner as the operator's.
            let goal_seal =
                auth::Seal::of(&config.keyring, auth::Signer::Operator, a.robot.as_str())
                    .context("--keys")?;
            let io = Ros2Io::new(&session, &config.keys, &a.robot, ros2_config, goal_seal)?;
            ros2_counters = Some(io.counters());
            Box::new(io)
        }
    };
    let mut agent = Agent::new(&session, config)?;
    let stop = Arc::new(AtomicBool::new(false));
    let on_signal = stop.clone();
    ctrlc::set_handler(move || on_signal.store(true, Ordering::Relaxed))
        .context("installing the signal handler")?;
    eprintln!("onboard: robot {} ready", a.robot);
    agent.run(link.as_mut(), &stop)?;
    drop(link);
    if let Some(c) = ros2_counters {
        let n = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
        eprintln!(
            "onboard: ros2: {} clouds, {} odometry, {} goals in, {} commands out; refused: {} malformed, {} oversized, {} bad layout, {} bad values; {} invalid points skipped, {} clouds replaced unread, {} sensor stalls",
            n(&c.clouds), n(&c.odometry), n(&c.goals), n(&c.commands), n(&c.malformed),
            n(&c.oversized), n(&c.bad_layout), n(&c.refused_values), n(&c.invalid_points),
            n(&c.clouds_replaced),
            n(&c.sensor_stalls)
        );
    }
    if let Some(recording) = recording {
        recording.finish()?;
    }
    Ok(())
}

/// A recording of this robot's topics in progress.
#[cfg(feature = "record")]
struct Recording {
    recorder: Arc<record::Recorder>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    path: std::path::PathBuf,
}

#[cfg(feature = "record")]
impl Recording {
    fn finish(self) -> anyhow::Result<()> {
        drop(self.subscribers);
        let stats = self.recorder.finish()?;
        eprintln!(
            "onboard: recorded {} messages to {} ({} undecodable)",
            stats.messages.values().sum::<u64>(),
            self.path.display(),
            stats.rejected
        );
        Ok(())
    }
}

#[cfg(feature = "record")]
fn start_recording(
    session: &zenoh::Session,
    keys: &KeyScheme,
    a: &RunArgs,
) -> anyhow::Result<Option<Recording>> {
    let Some(path) = &a.record else {
        return Ok(None);
    };
    let options = record::RecorderOptions {
        mcap: Some(path.clone()),
        live_port: None,
    };
    let recorder = Arc::new(record::Recorder::start(&options)?);
    let subscribers = recorder.subscribe_robot(session, keys, &a.robot)?;
    Ok(Some(Recording {
        recorder,
        subscribers,
        path: path.clone(),
    }))
}

/// Without the `record` feature there is nothing to record with: say so rather than run
/// without the recording that was asked for.
#[cfg(not(feature = "record"))]
enum Recording {}

#[cfg(not(feature = "record"))]
impl Recording {
    fn finish(self) -> anyhow::Result<()> {
        match self {}
    }
}

#[cfg(not(feature = "record"))]
fn start_recording(
    _session: &zenoh::Session,
    _keys: &KeyScheme,
    a: &RunArgs,
) -> anyhow::Result<Option<Recording>> {
    match &a.record {
        Some(_) => anyhow::bail!(
            "--record: this onboard was built without the `record` feature (rebuild with default features)"
        ),
        None => Ok(None),
    }
}
