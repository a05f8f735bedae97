//! Contract: `run --record FILE.mcap` writes every topic with Foxglove schemas; the file reads
//! back with an MCAP reader (channels, schemas, counts); `replay FILE.mcap` feeds its sensor
//! data through the planner and reproduces the recorded commands exactly; `run --report DIR`
//! draws the run.

use record::topics;
use sim_bridge::{run, RunOptions, Scenario};
use std::path::PathBuf;
use std::process::Command;
use tests::{binary, scenario_path};

/// A fresh directory, removed when the guard drops.
fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("recording-")
        .tempdir()
        .unwrap()
}

/// Runs `scenario` recording to `file` in a fresh directory (kept while the guard lives).
fn record(scenario: &str, file: &str) -> (sim_bridge::Summary, PathBuf, tempfile::TempDir) {
    let dir = temp_dir();
    let path = dir.path().join(file);
    let scenario = Scenario::from_file(&scenario_path(scenario)).unwrap();
    let options = RunOptions {
        record: Some(path.clone()),
        ..RunOptions::default()
    };
    let summary = run(&scenario, &options).unwrap();
    assert!(summary.passed, "{:?}", summary.failures);
    (summary, path, dir)
}

#[test]
fn a_recording_has_every_topic_with_foxglove_schemas_and_replays_exactly() {
    let (summary, path, _dir) = record("humanoid/single_obstacle.toml", "single.mcap");
    let bytes = std::fs::read(&path).unwrap();
    let channels = record::read_channels(&bytes).unwrap();
    let robot = &summary.robots[0];
    let id = robot.id.as_str();
    let expect = |topic: &str, schema: &str, encoding: &str| {
        let c = channels
            .get(topic)
            .unwrap_or_else(|| panic!("no channel {topic} in {:?}", channels.keys()));
        assert_eq!(c.schema_name, schema, "{topic}");
        assert_eq!(c.message_encoding, encoding, "{topic}");
        assert!(c.messages > 0, "{topic}");
        c.messages
    };
    let lidar = expect(&topics::lidar(id), "foxglove.PointCloud", "protobuf");
    expect(&topics::pose(id), "foxglove.PoseInFrame", "protobuf");
    expect(&topics::obstacles(id), "foxglove.SceneUpdate", "protobuf");
    expect(topics::WORLD_OBSTACLES, "foxglove.SceneUpdate", "protobuf");
    expect(topics::TF, "foxglove.FrameTransforms", "protobuf");
    let cmd = expect(&topics::cmd(id), "CommandRecord", "json");
    let barrier = expect(&topics::barrier(id), "BarrierRecord", "json");
    let odom = expect(&topics::odom(id), "Odometry", "json");
    let truth = expect(&topics::truth(id), "SimTruth", "json");
    expect(&topics::goal(id), "Goal", "json");
    expect(&topics::tracks(id), "ObstacleList", "json");
    expect(&topics::lidar_meta(id), "LidarMetaRecord", "json");
    expect(topics::PLANNER_CONFIG, "PlannerConfigRecord", "json");
    assert_eq!(channels[&topics::lidar(id)].schema_encoding, "protobuf");
    assert_eq!(channels[&topics::cmd(id)].schema_encoding, "jsonschema");
    // Counts: every frame the agent published, every command, one truth per tick.
    assert_eq!(lidar, robot.lidar_frames_published);
    assert_eq!(channels[&topics::lidar_meta(id)].messages, lidar);
    assert_eq!(barrier, cmd);
    assert!(cmd >= robot.commands_applied && cmd <= lidar, "{cmd}");
    assert_eq!(truth, robot.ticks);
    assert_eq!(channels[topics::WORLD_OBSTACLES].messages, robot.ticks);
    assert!(
        odom >= robot.ticks - 1,
        "{odom} odometry for {} ticks",
        robot.ticks
    );
    assert_eq!(channels[&topics::pose(id)].messages, odom);

    // The points read back are the points the lidar sent.
    let events = record::read_replay_events(&bytes).unwrap();
    let frames: Vec<_> = events[id]
        .iter()
        .filter_map(|(_, e)| match e {
            record::ReplayEvent::Lidar(f) => Some(f),
            _ => None,
        })
        .collect();
    assert_eq!(frames.len() as u64, lidar);
    assert!(frames.iter().all(|f| f.points_lidar_m.len() > 100));
    assert!(frames.windows(2).all(|w| w[0].seq + 1 == w[1].seq));

    // Replay with the recorded configuration: identical commands, every one compared.
    let report = sim_bridge::replay::replay_file(&path, None).unwrap();
    assert!(report.identical(), "{}", report.human());
    assert_eq!(report.robots[0].commands_compared, cmd);
    assert_eq!(report.robots[0].commands_missing, 0);

    // Replay with another controller: the comparison sees it.
    let mut other = Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    other.planner.controller.alpha *= 3.0;
    let report = sim_bridge::replay::replay_file(&path, Some(&other)).unwrap();
    assert!(!report.identical(), "{}", report.human());
    assert!(report.robots[0].first_mismatch.is_some());
    assert!(report.robots[0].max_abs_diff.iter().any(|d| *d > 1e-3));
}

#[test]
fn a_planner_restart_replays_exactly_with_a_fresh_planner() {
    let (summary, path, _dir) = record("link/planner_crash.toml", "crash.mcap");
    assert!(summary.robots[0].fallback_engagements >= 1);
    let report = sim_bridge::replay::replay_file(&path, None).unwrap();
    let r = &report.robots[0];
    assert!(report.identical(), "{}", report.human());
    assert_eq!(r.planner_sessions, 2, "{}", report.human());
    assert_eq!(r.commands_missing, 0, "{}", report.human());
    // While the planner was down its frames had no command.
    assert!(r.frames_without_command > 20, "{}", report.human());
}

#[test]
fn replay_of_a_bad_file_is_a_clear_error() {
    let tmp = temp_dir();
    let path = tmp.path().join("garbage.mcap");
    std::fs::write(&path, b"not an mcap file at all").unwrap();
    let out = Command::new(binary("sim-bridge"))
        .arg("replay")
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not a readable MCAP file"), "{err}");
    let out = Command::new(binary("sim-bridge"))
        .args(["replay", "no/such.mcap"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such.mcap"));
}

#[test]
fn a_report_draws_the_run_from_its_recording() {
    let tmp = temp_dir();
    let dir = tmp.path().join("report");
    let out = Command::new(binary("sim-bridge"))
        .arg("run")
        .arg(scenario_path("link/outage_during_approach.toml"))
        .arg("--report")
        .arg(&dir)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(printed["robots"], saved["robots"]);
    for figure in ["map", "barrier", "commands", "modes", "latency"] {
        let svg = std::fs::read_to_string(dir.join(format!("{figure}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{figure}"
        );
    }
    // The guard drove during the outage: both mode colours are on the map and the timeline.
    let nominal = "#1F77B4";
    let fallback = "#FF7F0E";
    for figure in ["map", "modes"] {
        let svg = std::fs::read_to_string(dir.join(format!("{figure}.svg"))).unwrap();
        assert!(svg.contains(nominal) && svg.contains(fallback), "{figure}");
    }
    let latency = std::fs::read_to_string(dir.join("latency.svg")).unwrap();
    assert!(latency.contains("latency budget"));
    assert!(dir.join("run.mcap").exists());
    // The recording behind the report replays exactly.
    let out = Command::new(binary("sim-bridge"))
        .arg("replay")
        .arg(dir.join("run.mcap"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}
