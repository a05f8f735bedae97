//! `offboard run`: the planner as its own process, serving one robot over Zenoh, or every
//! robot it discovers (`--discover`).

use anyhow::Context;
use clap::{Parser, Subcommand};
use offboard::{Fleet, PlannerConfig, PlannerNode};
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
    /// Run the perception pipeline on one frame (CSV `x,y,z` or PCD, base frame) and print what it found.
    Perceive {
        /// The frame.
        #[arg(long, value_name = "FILE")]
        frame: PathBuf,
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
                config,
                repeat,
                json,
            } => return perceive(&frame, config.as_deref(), repeat, json),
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

/// `offboard perceive`: the pipeline on one frame, as text or as fixture-shaped JSON.
fn perceive(
    frame: &std::path::Path,
    config: Option<&std::path::Path>,
    repeat: usize,
    json: bool,
) -> anyhow::Result<()> {
    use offboard::perception::{read_frame, Pipeline};
    let perception = match config {
        Some(path) => PlannerConfig::from_file(path)?.perception,
        None => PlannerConfig::default().perception,
    };
    let points = read_frame(frame)?;
    let mut pipeline = Pipeline::new(perception);
    // The frame is in the base frame with the lidar above its origin (the fixture's
    // convention).
    let sensor_xy = [0.0, 0.0];
    let runs = repeat.max(1);
    let mut times_us = Vec::with_capacity(runs);
    let mut stage_ns: [Vec<u64>; 4] = Default::default();
    let mut out = pipeline.process(&points, sensor_xy);
    for _ in 0..runs {
        let t0 = std::time::Instant::now();
        out = pipeline.process(std::hint::black_box(&points), sensor_xy);
        times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t = out.times_ns;
        for (v, x) in stage_ns
            .iter_mut()
            .zip([t.voxel_crop, t.floor, t.cluster, t.wrap])
        {
            v.push(x);
        }
    }
    times_us.sort_by(f64::total_cmp);
    let pick = |pct: f64| {
        times_us
            [((pct / 100.0 * times_us.len() as f64).ceil() as usize).clamp(1, times_us.len()) - 1]
    };
    let stage_p50_us: Vec<f64> = stage_ns
        .iter_mut()
        .map(|v| {
            v.sort_unstable();
            v[v.len() / 2] as f64 / 1e3
        })
        .collect();
    let circle = |c: &offboard::Circle| [c.cx, c.cy, c.r];
    if json {
        let clusters: Vec<serde_json::Value> = out
            .clusters
            .iter()
            .map(|c| {
                serde_json::json!({
                    "n": c.n,
                    "outliers": c.outliers,
                    "centroid": c.centroid,
                    "box_circle": circle(&c.box_circle),
                    "mec": circle(&c.mec),
                    "obstacle": circle(&c.obstacle),
                    "hull": c.hull,
                })
            })
            .collect();
        let value = serde_json::json!({
            "counts": out.counts,
            "floor_plane": out.floor_plane.map(|p| serde_json::json!({"normal": p.normal, "d": p.d})),
            "clusters": clusters,
            "time_us": {
                "p50": pick(50.0),
                "p99": pick(99.0),
                "runs": runs,
                "stages_p50": {
                    "voxel_crop": stage_p50_us[0],
                    "floor": stage_p50_us[1],
                    "cluster": stage_p50_us[2],
                    "wrap": stage_p50_us[3],
                },
            },
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        let c = out.counts;
        println!(
            "{}: {} points ({} invalid) -> voxel {} -> crop {} -> non-floor {} -> {} clusters",
            frame.display(),
            c.input,
            c.invalid,
            c.voxel,
            c.crop,
            c.nonfloor,
            c.clusters
        );
        match out.floor_plane {
            Some(p) => println!(
                "floor plane: normal [{:.5}, {:.5}, {:.5}], d {:.5}",
                p.normal[0], p.normal[1], p.normal[2], p.d
            ),
            None => println!("floor plane: none found (z = 0 assumed)"),
        }
        for k in &out.clusters {
            println!(
                "  cluster n {:3}  centroid ({:.3}, {:.3}, {:.3})  box ({:.3}, {:.3}) r {:.3}  mec ({:.3}, {:.3}) r {:.3}  obstacle ({:.3}, {:.3}) r {:.3}",
                k.n, k.centroid[0], k.centroid[1], k.centroid[2], k.box_circle.cx, k.box_circle.cy, k.box_circle.r, k.mec.cx, k.mec.cy, k.mec.r, k.obstacle.cx, k.obstacle.cy, k.obstacle.r
            );
        }
        if repeat > 1 {
            println!(
                "time per frame over {repeat} runs: p50 {:.1} us, p99 {:.1} us (stages p50: voxel+crop {:.1}, floor {:.1}, cluster {:.1}, wrap {:.1} us)",
                pick(50.0),
                pick(99.0),
                stage_p50_us[0],
                stage_p50_us[1],
                stage_p50_us[2],
                stage_p50_us[3]
            );
        }
    }
    Ok(())
}
