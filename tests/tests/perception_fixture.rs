//! Contract: `offboard perceive` with `config/perception/reference.toml` reproduces the
//! reference frame of `tests/fixtures/perception` exactly (stage counts) and its floor
//! plane (1e-3) and circles (box method and minimum enclosing circle, 1e-4 m).

use std::process::Command;
use tests::{binary, repo_root};

/// `offboard perceive --json` on `frame` with the reference configuration.
fn perceive_json(frame: &std::path::Path) -> serde_json::Value {
    let out = Command::new(binary("offboard"))
        .args(["perceive", "--json", "--frame"])
        .arg(frame)
        .arg("--config")
        .arg(repo_root().join("config/perception/reference.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn reference_frame_is_reproduced() {
    let fixtures = repo_root().join("tests/fixtures/perception");
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures.join("expected_0000.json")).unwrap(),
    )
    .unwrap();
    let got = perceive_json(&fixtures.join("frame_0000.csv"));
    for key in ["input", "voxel", "crop", "nonfloor", "clusters"] {
        assert_eq!(got["counts"][key], expected["counts"][key], "count {key}");
    }
    let close = |a: &serde_json::Value, b: &serde_json::Value, tol: f64, what: &str| {
        let (a, b) = (a.as_array().unwrap(), b.as_array().unwrap());
        assert_eq!(a.len(), b.len(), "{what}");
        for (x, y) in a.iter().zip(b) {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= tol, "{what}: {x} vs {y}");
        }
    };
    close(
        &got["floor_plane"]["normal"],
        &expected["floor_plane"]["normal"],
        1e-3,
        "floor normal",
    );
    let d = (got["floor_plane"]["d"].as_f64().unwrap()
        - expected["floor_plane"]["d"].as_f64().unwrap())
    .abs();
    assert!(d <= 1e-3, "floor d off by {d}");
    let (gc, ec) = (
        got["clusters"].as_array().unwrap(),
        expected["clusters"].as_array().unwrap(),
    );
    assert_eq!(gc.len(), ec.len());
    for (i, (g, e)) in gc.iter().zip(ec).enumerate() {
        assert_eq!(g["n"], e["n"], "cluster {i} size");
        close(
            &g["centroid"],
            &e["centroid"],
            1e-6,
            &format!("cluster {i} centroid"),
        );
        close(
            &g["box_circle"],
            &e["box_circle"],
            1e-4,
            &format!("cluster {i} box circle"),
        );
        close(
            &g["mec"],
            &e["mec"],
            1e-4,
            &format!("cluster {i} enclosing circle"),
        );
    }
}

#[test]
fn a_bad_frame_file_names_the_line() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.csv");
    std::fs::write(&path, "0.1,0.2,0.3\n0.4,0.5\n").unwrap();
    let out = Command::new(binary("offboard"))
        .args(["perceive", "--frame"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad.csv") && stderr.contains("line 2"),
        "{stderr}"
    );
}

/// The same frame as binary and ASCII PCD gives the same result as the CSV.
#[test]
fn pcd_frames_match_the_csv() {
    let fixtures = repo_root().join("tests/fixtures/perception");
    let csv = std::fs::read_to_string(fixtures.join("frame_0000.csv")).unwrap();
    let points = offboard::perception::read_csv_frame(&csv).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let header = |data: &str| {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\n\
             TYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
            n = points.len()
        )
    };
    let mut ascii = header("ascii");
    for p in &points {
        ascii.push_str(&format!("{:?} {:?} {:?}\n", p[0], p[1], p[2]));
    }
    let mut binary_pcd = header("binary").into_bytes();
    for p in &points {
        for v in p {
            binary_pcd.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(dir.join("frame.pcd"), ascii).unwrap();
    std::fs::write(dir.join("frame_bin.pcd"), binary_pcd).unwrap();
    let run = |frame: &std::path::Path| {
        let mut v = perceive_json(frame);
        v.as_object_mut().unwrap().remove("time_us");
        v
    };
    let reference = run(&fixtures.join("frame_0000.csv"));
    assert_eq!(reference["counts"]["clusters"], 4);
    assert_eq!(run(&dir.join("frame.pcd")), reference);
    assert_eq!(run(&dir.join("frame_bin.pcd")), reference);
}

/// Contract: `offboard perceive --mcap` on a rosbag2 MCAP recording (written by `rosbags`:
/// the reference frame as PointCloud2, x y z float64, once little and once big endian)
/// gives for each cloud the JSON the CSV frame gives (timings aside), one object per line.
#[test]
fn a_ros2_recording_gives_the_json_of_the_same_frames_as_csv() {
    let fixtures = repo_root().join("tests/fixtures");
    let mut csv = perceive_json(&fixtures.join("perception/frame_0000.csv"));
    let out = Command::new(binary("offboard"))
        .args(["perceive", "--json", "--topic", "/points", "--mcap"])
        .arg(fixtures.join("ros2_bag.mcap"))
        .arg("--config")
        .arg(repo_root().join("config/perception/reference.toml"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("2 clouds of /points"), "{stderr}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    csv.as_object_mut().unwrap().remove("time_us");
    for (i, mut frame) in lines.into_iter().enumerate() {
        assert_eq!(frame["frame"], i);
        assert!(frame["time_us"]["p50"].as_f64().unwrap() > 0.0);
        let frame = frame.as_object_mut().unwrap();
        for extra in ["time_us", "frame", "log_time_ns", "skipped_invalid"] {
            frame.remove(extra);
        }
        assert_eq!(serde_json::Value::Object(frame.clone()), csv, "frame {i}");
    }
    // A topic of another type, or none, is a clear error.
    for (topic, says) in [("/odom", "nav_msgs/msg/Odometry"), ("/nope", "no topic")] {
        let out = Command::new(binary("offboard"))
            .args(["perceive", "--topic", topic, "--mcap"])
            .arg(fixtures.join("ros2_bag.mcap"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(says), "{stderr}");
    }
}

/// Contract: `sim-bridge replay` on a ROS 2 recording (rosbags-written rosbag2 MCAP) plans
/// every cloud with the recorded odometry and goal: the same cloud in either byte order
/// gives the same obstacles, the command heads for the recorded goal (ahead and to the
/// left of the robot), and a goal given on the command line replaces it.
#[test]
fn sim_bridge_replays_a_ros2_recording_through_the_planner() {
    let bag = repo_root().join("tests/fixtures/ros2_bag.mcap");
    let tmp = tempfile::tempdir().unwrap();
    let ros2 = tmp.path().join("ros2.toml");
    // The fixture's clouds are in the base frame.
    std::fs::write(
        &ros2,
        "[ros2]\nlidar_mount = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let replay = |extra: &[&str]| -> serde_json::Value {
        let out = Command::new(binary("sim-bridge"))
            .args(["replay", "--json", "--ros2-config"])
            .arg(&ros2)
            .arg(&bag)
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let r = replay(&[]);
    assert_eq!(
        (r["clouds"].as_u64(), r["planned"].as_u64()),
        (Some(2), Some(2)),
        "{r}"
    );
    assert_eq!(r["goals"], 1);
    let frames = r["frames"].as_array().unwrap();
    assert_eq!(frames[0]["points"], 1501);
    assert!(frames[0]["obstacles"].as_u64().unwrap() > 0);
    assert_eq!(frames[0]["obstacles"], frames[1]["obstacles"]);
    let listed = frames[0]["obstacles_odom"].as_array().unwrap();
    assert_eq!(
        listed.len() as u64,
        frames[0]["obstacles"].as_u64().unwrap()
    );
    assert!(
        listed
            .iter()
            .all(|o| o["circle"][2].as_f64().unwrap() >= 0.0),
        "{r}"
    );
    assert!((frames[0]["pose"]["yaw_rad"].as_f64().unwrap() - 0.75).abs() < 1e-9);
    // The goal (3, 0.5) from (1.5, -0.5) heading 0.75 rad lies ahead of the robot.
    assert!(
        frames[0]["velocity_base"]["vx_mps"].as_f64().unwrap() > 0.0,
        "{r}"
    );
    assert!(frames[0]["perception_us"].as_f64().unwrap() > 0.0);
    // A goal given behind the robot replaces the recorded one.
    let back = replay(&["--goal", "0.0", "-1.5"]);
    assert!(
        back["frames"][0]["velocity_base"]["vx_mps"]
            .as_f64()
            .unwrap()
            < 0.0,
        "{back}"
    );
}
