//! `sim-bridge run SCENARIO`: runs a scenario end to end and prints its summary; the exit
//! code is 0 exactly when the scenario's `[expect]` holds. `sim-bridge batch`: campaigns.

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
        /// Randomize the scenario from --seed as `batch` does (replays a batch trial).
        #[arg(long, requires = "seed")]
        randomize: bool,
        #[command(flatten)]
        zenoh: zconfig::ZenohArgs,
    },
    /// Run randomized trials of scenarios in parallel and print the aggregate.
    Batch {
        /// Scenario files (trial k uses file k mod n).
        #[arg(required = true)]
        scenarios: Vec<PathBuf>,
        /// Number of trials.
        #[arg(long, default_value_t = 100)]
        trials: usize,
        /// Seed of trial 0 (trial k uses seed + k).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Trials at a time (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Print one JSON object instead of the human summary.
        #[arg(long)]
        json: bool,
    },
}

/// `sim-bridge batch`: exit code 0 exactly when every trial passed.
fn batch(
    scenarios: &[PathBuf],
    trials: usize,
    seed: u64,
    jobs: Option<usize>,
    json: bool,
) -> ExitCode {
    use std::io::IsTerminal;
    let mut loaded = Vec::new();
    for path in scenarios {
        match Scenario::from_file(path) {
            Ok(s) => loaded.push((path.display().to_string(), s)),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        }
    }
    // Runs mostly wait on their sessions: two per core keeps the cores busy.
    let jobs =
        jobs.unwrap_or_else(|| 2 * std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = std::io::stdout().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new(trials as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} trials, {elapsed} elapsed, {eta} left",
        ) {
            bar.set_style(style);
        }
        bar
    });
    let tick = || {
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    let report = sim_bridge::batch::run_batch(&loaded, trials, seed, jobs, &tick);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    if json {
        match serde_json::to_string_pretty(&report) {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("error: report: {e}");
                return ExitCode::from(3);
            }
        }
    } else {
        print!("{}", report.human());
    }
    if report.failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn main() -> ExitCode {
    let command = Cli::parse().command;
    zconfig::init_logging_at(if matches!(command, Command::Batch { .. }) {
        "error"
    } else {
        "warn"
    });
    let (
        scenario,
        json,
        realtime,
        sim_only,
        seed,
        prefix,
        trace,
        mut fault,
        peer_wait_s,
        randomize,
        zenoh,
    ) = match command {
        Command::Batch {
            scenarios,
            trials,
            seed,
            jobs,
            json,
        } => return batch(&scenarios, trials, seed, jobs, json),
        Command::Run {
            scenario,
            json,
            realtime,
            sim_only,
            seed,
            prefix,
            trace,
            fault,
            peer_wait_s,
            randomize,
            zenoh,
        } => (
            scenario,
            json,
            realtime,
            sim_only,
            seed,
            prefix,
            trace,
            fault,
            peer_wait_s,
            randomize,
            zenoh,
        ),
    };
    let mut scenario = match Scenario::from_file(&scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let (true, Some(seed)) = (randomize, seed) {
        let (randomized, extra) = sim_bridge::batch::randomize(&scenario, seed);
        scenario = randomized;
        fault.extend(extra);
    }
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
