//! `offboard run`: the planner as its own process, serving one robot over Zenoh.

use anyhow::Context;
use clap::{Parser, Subcommand};
use offboard::{PlannerConfig, PlannerNode};
use protocol::{KeyScheme, RobotId};
use std::path::PathBuf;
use zenoh::Wait;

#[derive(Parser)]
#[command(name = "offboard", about = "The offboard CBF/CLF planner")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan for one robot until killed (or for --duration-s).
    Run {
        /// Robot id.
        #[arg(long)]
        robot: RobotId,
        /// Key prefix.
        #[arg(long, default_value = "cbf")]
        prefix: String,
        /// Planner configuration (TOML: [robot], [controller], [perception]).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
        #[command(flatten)]
        zenoh: zconfig::ZenohArgs,
    },
}

fn main() -> anyhow::Result<()> {
    zconfig::init_logging();
    let Command::Run {
        robot,
        prefix,
        config,
        duration_s,
        zenoh,
    } = Cli::parse().command;
    let planner_config = match &config {
        Some(path) => PlannerConfig::from_file(path)?,
        None => PlannerConfig::default(),
    };
    let keys = KeyScheme::new(&prefix).context("--prefix")?;
    let session = zenoh::open(zenoh.to_config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let node = PlannerNode::spawn(&session, &keys, &robot, planner_config)?;
    eprintln!("offboard: planning for robot {robot}");
    match duration_s {
        Some(s) => std::thread::sleep(std::time::Duration::from_secs_f64(s.max(0.0))),
        None => loop {
            std::thread::park();
        },
    }
    node.stop();
    Ok(())
}
