//! `onboard run`: the robot agent as its own process, driving a simulated robot reached
//! over Zenoh (`hw/state`, `hw/actuate`) and talking to the planner over Zenoh.

use anyhow::Context;
use clap::{Parser, Subcommand};
use onboard::{Agent, AgentConfig, VelocityLimits, ZenohHwLink};
use protocol::{KeyScheme, RobotId};
use std::sync::atomic::AtomicBool;
use zenoh::Wait;

#[derive(Parser)]
#[command(name = "onboard", about = "The thin robot agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the agent for one robot.
    Run {
        /// Robot id ([A-Za-z0-9_-]).
        #[arg(long)]
        robot: RobotId,
        /// Key prefix.
        #[arg(long, default_value = "cbf")]
        prefix: String,
        /// |vx| limit, m/s.
        #[arg(long, default_value_t = 0.6)]
        max_vx: f64,
        /// |vy| limit, m/s.
        #[arg(long, default_value_t = 0.6)]
        max_vy: f64,
        /// |omega| limit, rad/s.
        #[arg(long, default_value_t = 1.0)]
        max_omega: f64,
        /// A command older than this (robot clock) is not applied, ms.
        #[arg(long, default_value_t = 500)]
        command_timeout_ms: u64,
        #[command(flatten)]
        zenoh: zconfig::ZenohArgs,
    },
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh::net::runtime::orchestrator=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let Command::Run {
        robot,
        prefix,
        max_vx,
        max_vy,
        max_omega,
        command_timeout_ms,
        zenoh,
    } = Cli::parse().command;
    let session = zenoh::open(zenoh.to_config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let mut config = AgentConfig::new(robot.clone());
    config.keys = KeyScheme::new(&prefix).context("--prefix")?;
    config.limits = VelocityLimits {
        vx_mps: max_vx,
        vy_mps: max_vy,
        omega_radps: max_omega,
    };
    config.command_timeout_ns = command_timeout_ms * 1_000_000;
    let mut link = ZenohHwLink::new(&session, &config.keys, &robot)?;
    let mut agent = Agent::new(&session, config)?;
    eprintln!("onboard: robot {robot} ready");
    let stop = AtomicBool::new(false);
    agent.run(&mut link, &stop)?;
    Ok(())
}
