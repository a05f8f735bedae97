//! `sim-bridge run SCENARIO`: runs a scenario end to end and prints its summary; the exit
//! code is 0 exactly when the scenario's `[expect]` holds.

use clap::{Parser, Subcommand};
use sim_bridge::{run, ClockMode, Roles, RunOptions, Scenario};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "sim-bridge",
    about = "Simulated robots for the CBF/CLF planner"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario file.
    Run {
        /// Scenario (TOML).
        scenario: PathBuf,
        /// Print one JSON object instead of the human summary.
        #[arg(long)]
        json: bool,
        /// Real-time clock instead of the simulated one.
        #[arg(long)]
        realtime: bool,
        /// Run only the simulator; agents and planner are separate processes reached with
        /// --listen / --connect / --zenoh-config.
        #[arg(long)]
        sim_only: bool,
        /// Replace the scenario's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Key prefix.
        #[arg(long, default_value = "cbf")]
        prefix: String,
        /// Write a per-tick CSV trace of every robot to this file.
        #[arg(long, value_name = "FILE.csv")]
        trace: Option<PathBuf>,
        /// Add a scripted link fault, e.g. outage@5+3, delay@0+30:400, jitter@2+10:150-350,
        /// loss@0+20:0.3:5-80, ramp@4+6:0-500, crash@6+2, optionally /up or /down (repeatable).
        #[arg(long, value_parser = onboard::link::LinkFault::parse)]
        fault: Vec<onboard::link::LinkFault>,
        /// Seconds to wait for the agents and the planner to appear.
        #[arg(long, default_value_t = 20.0)]
        peer_wait_s: f64,
        #[command(flatten)]
        zenoh: zconfig::ZenohArgs,
    },
}

fn main() -> ExitCode {
    zconfig::init_logging();
    let Command::Run {
        scenario,
        json,
        realtime,
        sim_only,
        seed,
        prefix,
        trace,
        fault,
        peer_wait_s,
        zenoh,
    } = Cli::parse().command;
    let scenario = match Scenario::from_file(&scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let keys = match protocol::KeyScheme::new(&prefix) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: --prefix: {e}");
            return ExitCode::from(2);
        }
    };
    let options = RunOptions {
        clock: if realtime {
            ClockMode::Realtime
        } else {
            ClockMode::Simulated
        },
        roles: if sim_only {
            Roles::SimOnly
        } else {
            Roles::InProcess
        },
        zenoh,
        keys,
        peer_wait: Duration::from_secs_f64(peer_wait_s.max(0.0)),
        seed,
        trace,
        faults: fault,
        ..RunOptions::default()
    };
    match run(&scenario, &options) {
        Ok(summary) => {
            if json {
                match serde_json::to_string_pretty(&summary) {
                    Ok(text) => println!("{text}"),
                    Err(e) => {
                        eprintln!("error: summary: {e}");
                        return ExitCode::from(3);
                    }
                }
            } else {
                print!("{}", summary.human());
            }
            if summary.passed {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(3)
        }
    }
}
