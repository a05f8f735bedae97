//! `sim-bridge run SCENARIO`: runs a scenario end to end and prints its summary; the exit
//! code is 0 exactly when the scenario's `[expect]` holds. `sim-bridge batch`: campaigns.

use clap::{Parser, Subcommand};
use sim_bridge::batch::BatchPlan;
use sim_bridge::campaign::Campaign;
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
    Run(Box<RunArgs>),
    /// Run randomized trials of scenarios in parallel and print the aggregate.
    Batch(BatchArgs),
    /// Feed a recording's sensor data through the planner and compare the commands.
    Replay(ReplayArgs),
    /// Write the world a campaign's `[generate]` draws for a trial's seed, as a scenario file.
    Generate(GenerateArgs),
}

#[derive(clap::Args)]
struct GenerateArgs {
    /// The campaign file whose `[generate]` section draws the world.
    #[arg(long)]
    campaign: PathBuf,
    /// The trial's seed.
    #[arg(long)]
    seed: u64,
    /// Write the scenario here instead of to standard output.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `sim-bridge generate`.
fn generate(args: GenerateArgs) -> ExitCode {
    let campaign = match Campaign::from_file(&args.campaign) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(g) = campaign.generate else {
        eprintln!("error: {}: no [generate] section", args.campaign.display());
        return ExitCode::from(2);
    };
    let world = match g.world(args.seed) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match &args.out {
        Some(path) => {
            if let Err(e) = std::fs::write(path, &world.toml) {
                eprintln!("error: {}: {e}", path.display());
                return ExitCode::from(3);
            }
        }
        None => print!("{}", world.toml),
    }
    ExitCode::SUCCESS
}

#[derive(clap::Args)]
struct RunArgs {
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
    /// With --randomize: draw as this campaign file does (replays a campaign trial).
    #[arg(long, value_name = "FILE.toml", requires = "randomize")]
    campaign: Option<PathBuf>,
    /// Record every topic and the ground truth to an MCAP file (opens in Foxglove).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Serve the topics live to Foxglove over WebSocket on 127.0.0.1 (default port 8765);
    /// add --realtime to watch at the robot's pace.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    live: Option<u16>,
    /// Write SVG figures and summary.json of the run to this directory (and the recording
    /// to DIR/run.mcap unless --record names another file).
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Signing keys (scripts/make-credentials.sh writes config/secrets/keys/): the simulator
    /// signs its goals as the operator, and in-process agents and planners sign and check
    /// with them. Without it nothing is signed or checked (the JSON says `"signed": false`).
    #[arg(long = "keys", value_name = "DIR")]
    signing_keys: Option<PathBuf>,
    #[command(flatten)]
    zenoh: zconfig::ZenohArgs,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// A recording made with `run --record`, or a ROS 2 recording (rosbag2 MCAP with CDR
    /// PointCloud2, Odometry and PoseStamped goals) of a robot of your own.
    recording: PathBuf,
    /// For a ROS 2 recording: its topics and lidar mount, the `[ros2]` table the agent
    /// takes (default: /points, /odom, /goal_pose, the lidar 1.2 m above the base).
    #[arg(long, value_name = "FILE.toml")]
    ros2_config: Option<PathBuf>,
    /// For a ROS 2 recording: plan for this goal (odometry frame, m) instead of the
    /// recorded ones.
    #[arg(long, num_args = 2, value_names = ["X", "Y"], allow_negative_numbers = true)]
    goal: Option<Vec<f64>>,
    /// Replay with this planner configuration (TOML `[planner]` section of a scenario)
    /// instead of the recorded one.
    #[arg(long, value_name = "SCENARIO.toml")]
    config: Option<PathBuf>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct BatchArgs {
    /// Scenario files (trial k uses file k mod n); with --campaign, the campaign's.
    #[arg(required_unless_present = "campaign")]
    scenarios: Vec<PathBuf>,
    /// A campaign file (TOML): scenario files, trials, seed and what each trial
    /// randomizes (see campaigns/README.md).
    #[arg(long, value_name = "FILE.toml")]
    campaign: Option<PathBuf>,
    /// Number of trials, at least 1 (default: the campaign's, or 100).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    trials: Option<u64>,
    /// Seed of trial 0; trial k uses seed + k (default: the campaign's, or 1).
    #[arg(long)]
    seed: Option<u64>,
    /// Write SVG figures of the campaign and its JSON aggregate to this directory.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
    /// Trials at a time (default: two per core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

/// Prints `value` as pretty JSON; on failure, the exit code to return.
/// Prints `report` as JSON or as `human`; exit 0 when `ok`, else 1.
fn print_report(json: bool, report: &impl serde::Serialize, human: String, ok: bool) -> ExitCode {
    if json {
        if let Err(code) = print_json(report) {
            return code;
        }
    } else {
        print!("{human}");
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn print_json(value: &impl serde::Serialize) -> Result<(), ExitCode> {
    match serde_json::to_string_pretty(value) {
        Ok(text) => {
            println!("{text}");
            Ok(())
        }
        Err(e) => {
            eprintln!("error: JSON output: {e}");
            Err(ExitCode::from(3))
        }
    }
}

/// `sim-bridge batch`: exit code 0 exactly when every trial passed.
fn batch(args: BatchArgs) -> ExitCode {
    use std::io::IsTerminal;
    let (mut files, mut plan, mut trials, mut seed) =
        (args.scenarios.clone(), BatchPlan::default(), 100, 1);
    let mut generate = None;
    if let Some(path) = &args.campaign {
        let campaign = match Campaign::from_file(path) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        };
        match campaign.scenario_files(path) {
            Ok(listed) => files.extend(listed),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        }
        (trials, seed) = (campaign.trials, campaign.seed);
        generate = campaign.generate.clone();
        plan = BatchPlan {
            randomize: campaign.randomize,
            campaign: Some(path.display().to_string()),
        };
    }
    let trials = args.trials.unwrap_or(trials);
    let seed = args.seed.unwrap_or(seed);
    let mut loaded = Vec::new();
    // A campaign that draws its worlds: one per trial, from the trial's seed (trial k runs
    // scenario k when every one is drawn).
    if let Some(g) = generate {
        if !files.is_empty() {
            eprintln!("error: a campaign with [generate] lists no scenario files");
            return ExitCode::from(2);
        }
        for k in 0..trials {
            match g.world(seed.wrapping_add(k)) {
                Ok(w) => loaded.push((w.scenario.name.clone(), w.scenario)),
                Err(e) => {
                    eprintln!("error: generating trial {k}: {e}");
                    return ExitCode::from(2);
                }
            }
        }
    }
    for path in &files {
        match Scenario::from_file(path) {
            Ok(s) => loaded.push((path.display().to_string(), s)),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        }
    }
    // Runs mostly wait on their sessions: two per core keeps the cores busy.
    let jobs = args
        .jobs
        .unwrap_or_else(|| 2 * std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = std::io::stdout().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new(trials);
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
    let report = sim_bridge::batch::run_batch(&loaded, trials as usize, seed, jobs, &plan, &tick);
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    if args.json {
        if let Err(code) = print_json(&report) {
            return code;
        }
    } else {
        print!("{}", report.human());
    }
    if let Some(dir) = &args.report {
        match sim_bridge::campaign_report::write_campaign_report(&report, dir) {
            Ok(files) => eprintln!("report: {} files in {}", files.len(), dir.display()),
            Err(e) => {
                eprintln!("error: --report: {e}");
                return ExitCode::from(3);
            }
        }
    }
    if report.failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Batch(args) => {
            // Per-run warnings would drown the aggregate.
            zconfig::init_logging_at("error");
            batch(args)
        }
        Command::Generate(args) => generate(args),
        Command::Run(args) => {
            zconfig::init_logging();
            run_one(args)
        }
        Command::Replay(args) => {
            zconfig::init_logging();
            replay(args)
        }
    }
}

/// `sim-bridge replay` of a ROS 2 recording: every cloud planned, exit 0 when all were.
fn replay_ros2(args: &ReplayArgs, bytes: &[u8]) -> ExitCode {
    let ros2 = match &args.ros2_config {
        Some(path) => match ros2::Ros2Config::from_file(path) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => ros2::Ros2Config::default(),
    };
    // The robot model and controller: the given scenario's first robot, else the defaults.
    let planner = match &args.config {
        Some(path) => match Scenario::from_file(path) {
            Ok(s) => match s.robots.first() {
                Some(r) => sim_bridge::runner::planner_config_for(&s, r),
                None => {
                    eprintln!("error: {}: no robot", path.display());
                    return ExitCode::from(2);
                }
            },
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => offboard::PlannerConfig::default(),
    };
    let goal = match args.goal.as_deref() {
        Some([x, y]) if x.is_finite() && y.is_finite() => Some([*x, *y]),
        Some(g) => {
            eprintln!("error: --goal needs two finite numbers, got {g:?}");
            return ExitCode::from(2);
        }
        None => None,
    };
    let name = args.recording.display().to_string();
    match sim_bridge::ros2_replay::replay_ros2(&name, bytes, &ros2, planner, goal) {
        Ok(report) => print_report(args.json, &report, report.human(), report.complete()),
        Err(e) => {
            eprintln!("error: {name}: {e}");
            ExitCode::from(2)
        }
    }
}

/// `sim-bridge run`.
fn run_one(args: Box<RunArgs>) -> ExitCode {
    let mut scenario = match Scenario::from_file(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut faults = args.fault;
    if let (true, Some(seed)) = (args.randomize, args.seed) {
        let randomization = match &args.campaign {
            Some(path) => match Campaign::from_file(path) {
                Ok(c) => c.randomize,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            },
            None => sim_bridge::batch::Randomization::default(),
        };
        match sim_bridge::batch::randomize_with(&scenario, seed, &randomization) {
            Some((randomized, extra)) => {
                scenario = randomized;
                faults.extend(extra);
            }
            None => {
                eprintln!("error: every draw of trial {seed} starts a robot in an obstacle");
                return ExitCode::from(2);
            }
        }
    }
    let keys = match protocol::KeyScheme::new(&args.prefix) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: --prefix: {e}");
            return ExitCode::from(2);
        }
    };
    let keyring = match auth::Keyring::from_option(args.signing_keys.as_deref()) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("error: --keys: {e}");
            return ExitCode::from(2);
        }
    };
    keyring.warn_if_unsigned("sim-bridge");
    let options = RunOptions {
        keyring,
        clock: if args.realtime {
            ClockMode::Realtime
        } else {
            ClockMode::Simulated
        },
        roles: if args.sim_only {
            Roles::SimOnly
        } else {
            Roles::InProcess
        },
        zenoh: args.zenoh,
        keys,
        peer_wait: Duration::from_secs_f64(args.peer_wait_s.max(0.0)),
        seed: args.seed,
        trace: args.trace,
        faults,
        record: args
            .record
            .or_else(|| args.report.as_ref().map(|dir| dir.join("run.mcap"))),
        live_port: args.live,
        ..RunOptions::default()
    };
    if let Some(dir) = &args.report {
        if let Err(e) = std::fs::create_dir_all(dir) {
            eprintln!("error: --report {}: {e}", dir.display());
            return ExitCode::from(2);
        }
    }
    if let Some(port) = options.live_port {
        eprintln!("live view: in Foxglove, Open connection -> ws://127.0.0.1:{port}");
    }
    match run(&scenario, &options) {
        Ok(summary) => {
            if let (Some(dir), Some(recording)) = (&args.report, &options.record) {
                match sim_bridge::report::write_report(
                    recording,
                    dir,
                    &summary,
                    Some(scenario.link.budget_ms),
                ) {
                    Ok(files) => {
                        for f in files {
                            eprintln!("report: {}", f.display());
                        }
                    }
                    Err(e) => {
                        eprintln!("error: report: {e}");
                        return ExitCode::from(3);
                    }
                }
            }
            if args.json {
                if let Err(code) = print_json(&summary) {
                    return code;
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

/// `sim-bridge replay`: exit code 0 exactly when every compared command is identical.
fn replay(args: ReplayArgs) -> ExitCode {
    match std::fs::read(&args.recording) {
        Ok(bytes) if sim_bridge::ros2_replay::is_ros2_recording(&bytes) => {
            return replay_ros2(&args, &bytes)
        }
        Ok(_) => {}
        Err(e) => {
            eprintln!("error: {}: {e}", args.recording.display());
            return ExitCode::from(2);
        }
    }
    let config = match &args.config {
        Some(path) => match Scenario::from_file(path) {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => None,
    };
    match sim_bridge::replay::replay_file(&args.recording, config.as_ref()) {
        Ok(report) => print_report(args.json, &report, report.human(), report.identical()),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
