//! `offboard run`: the planner as its own process, serving one robot over Zenoh, or every
//! robot it discovers (`--discover`).

use anyhow::Context;
use clap::{Parser, Subcommand};
use offboard::{Fleet, PlannerConfig, PlannerNode};
use protocol::{KeyScheme, RobotId};
use std::path::PathBuf;
use zenoh::Wait;

mod perceive_cli;

#[derive(Parser)]
#[command(name = "offboard", about = "The offboard CBF/CLF planner")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the perception pipeline on one frame (CSV `x,y,z` or PCD, base frame) and print what it found.
    Perceive {
        /// The frame.
        #[arg(
            long,
            value_name = "FILE",
            required_unless_present = "mcap",
            conflicts_with = "mcap"
        )]
        frame: Option<PathBuf>,
        /// A ROS 2 recording (rosbag2 MCAP): every PointCloud2 on --topic, one result per
        /// frame (one JSON object per line with --json).
        #[arg(long, value_name = "FILE.mcap")]
        mcap: Option<PathBuf>,
        /// The recording's PointCloud2 topic.
        #[arg(long, default_value = "/points", requires = "mcap")]
        topic: String,
        /// Where the recording's lidar sits in the base frame: x y z (m) roll pitch yaw
        /// (rad); default: the clouds are in the base frame already.
        #[arg(long, num_args = 6, value_names = ["X", "Y", "Z", "ROLL", "PITCH", "YAW"], allow_negative_numbers = true, requires = "mcap")]
        lidar_mount: Option<Vec<f64>>,
        /// Planner configuration whose `[perception]` section is used.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Run the pipeline this many times and report the time per frame.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// Print one JSON object laid out like the perception fixture's expected file.
        #[arg(long)]
        json: bool,
    },
    /// Plan for one robot, or for every robot that appears (--discover), until killed (or
    /// for --duration-s).
    Run {
        /// Robot id.
        #[arg(long, required_unless_present = "discover")]
        robot: Option<RobotId>,
        /// Serve every robot whose agent appears (liveliness) and matches PATTERN, a key
        /// expression chunk (`*`: all; `car$*`: ids starting with "car"), each with the
        /// robot model of its description and the rest of --config.
        #[arg(long, value_name = "PATTERN", num_args = 0..=1, default_missing_value = "*", conflicts_with = "robot")]
        discover: Option<String>,
        /// Key prefix.
        #[arg(long, default_value = "cbf")]
        prefix: String,
        /// Planner configuration (TOML: [robot], [controller], [perception]).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Signing keys (scripts/make-credentials.sh writes config/secrets/keys/): commands
        /// go out with the planner's tag; odometry and lidar are believed only with the
        /// robot's, goals with the operator's. Without it nothing is signed or checked.
        #[arg(long = "keys", value_name = "DIR")]
        signing_keys: Option<PathBuf>,
        #[command(flatten)]
        zenoh: zconfig::ZenohArgs,
    },
}

fn main() -> anyhow::Result<()> {
    zconfig::init_logging();
    let (robot, discover, prefix, config, duration_s, signing_keys, zenoh) =
        match Cli::parse().command {
            Command::Perceive {
                frame,
                mcap,
                topic,
                lidar_mount,
                config,
                repeat,
                json,
            } => {
                let options = perceive_cli::Options {
                    config,
                    repeat,
                    json,
                };
                return match (frame, mcap) {
                    (Some(frame), _) => perceive_cli::frame_file(&frame, &options),
                    (None, Some(mcap)) => {
                        perceive_cli::recording(&mcap, &topic, lidar_mount.as_deref(), &options)
                    }
                    (None, None) => Err(anyhow::anyhow!("give --frame FILE or --mcap FILE.mcap")),
                };
            }
            Command::Run {
                robot,
                discover,
                prefix,
                config,
                duration_s,
                signing_keys,
                zenoh,
            } => (
                robot,
                discover,
                prefix,
                config,
                duration_s,
                signing_keys,
                zenoh,
            ),
        };
    let mut planner_config = match &config {
        Some(path) => PlannerConfig::from_file(path)?,
        None => PlannerConfig::default(),
    };
    planner_config.keyring =
        auth::Keyring::from_option(signing_keys.as_deref()).context("--keys")?;
    planner_config.keyring.warn_if_unsigned("offboard planner");
    let keys = KeyScheme::new(&prefix).context("--prefix")?;
    let session = zenoh::open(zenoh.to_config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    enum Serving {
        One(PlannerNode),
        Fleet(Fleet),
    }
    let serving = match (robot, discover) {
        (Some(robot), _) => {
            eprintln!("offboard: planning for robot {robot}");
            Serving::One(PlannerNode::spawn(&session, &keys, &robot, planner_config)?)
        }
        (None, pattern) => {
            let pattern = pattern.unwrap_or_else(|| "*".to_owned());
            eprintln!("offboard: planning for every robot matching {pattern}");
            Serving::Fleet(Fleet::spawn(&session, &keys, &pattern, planner_config)?)
        }
    };
    match duration_s {
        Some(s) => std::thread::sleep(std::time::Duration::from_secs_f64(s.max(0.0))),
        None => loop {
            std::thread::park();
        },
    }
    match serving {
        Serving::One(node) => node.stop(),
        Serving::Fleet(fleet) => fleet.stop(),
    }
    Ok(())
}
