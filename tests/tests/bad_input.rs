//! Contract: a scenario the simulator cannot run faithfully is refused before it starts, with
//! exit code 2 and a message naming the file, line and field; nothing runs for ever.
//! Each case changes one thing in a good scenario.

use std::process::Command;
use tests::binary;

const GOOD: &str = r#"
name = "bad_input_base"
duration_s = 5.0

[[world.obstacles]]
name = "pole"
shape = "circle"
centre = [2.0, 0.0]
radius = 0.3

[[robots]]
id = "r0"
dynamics = "single_integrator"
start = [0.0, 0.0]
goal = [4.0, 0.0]
"#;

/// Runs `sim-bridge run` on `text` written to a file; returns (exit code, stderr).
fn run_text(name: &str, text: &str) -> (Option<i32>, String) {
    let dir = std::env::temp_dir().join(format!("bad_input_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let out = tests::ChildGuard::spawn({
        let mut c = Command::new(binary("sim-bridge"));
        c.arg("run").arg(&path);
        c
    })
    .wait_output(std::time::Duration::from_secs(60));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `text` with `from` replaced (which must be there).
fn edit(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "{from}");
    GOOD.replacen(from, to, 1)
}

fn refused(name: &str, text: &str, field: &str, words: &str) {
    let (code, stderr) = run_text(name, text);
    assert_eq!(code, Some(2), "{name}: {stderr}");
    assert!(
        stderr.contains(&format!("field `{field}`")) && stderr.contains(words),
        "{name}: wanted field `{field}` and \"{words}\" in: {stderr}"
    );
    assert!(
        stderr.contains(&format!("{name}.toml:")),
        "{name}: {stderr}"
    );
}

#[test]
fn the_good_base_runs() {
    let (code, stderr) = run_text("good", GOOD);
    assert_eq!(code, Some(0), "{stderr}");
}

#[test]
fn run_lengths_and_rates_have_upper_bounds() {
    refused(
        "long",
        &edit("duration_s = 5.0", "duration_s = 1e9"),
        "duration_s",
        "3600 s at most",
    );
    refused(
        "fast_control",
        &edit(
            "duration_s = 5.0",
            "duration_s = 5.0\ncontrol_rate_hz = 1e9",
        ),
        "control_rate_hz",
        "1000 Hz at most",
    );
    refused(
        "fast_lidar",
        &edit(
            "duration_s = 5.0",
            "duration_s = 5.0\ncontrol_rate_hz = 500\nlidar_rate_hz = 400",
        ),
        "lidar_rate_hz",
        "100 Hz at most",
    );
    refused(
        "short",
        &edit(
            "duration_s = 5.0",
            "duration_s = 0.05\ncontrol_rate_hz = 10",
        ),
        "duration_s",
        "shorter than one control period",
    );
}

#[test]
fn non_finite_settings_are_refused_with_their_field() {
    refused(
        "alpha_nan",
        &format!("{GOOD}\n[planner.controller]\nalpha = nan\n"),
        "planner.controller.alpha",
        "finite number > 0",
    );
    refused(
        "carrot_inf",
        &format!("{GOOD}\n[planner.controller]\ncarrot_m = inf\n"),
        "planner.controller.carrot_m",
        "finite number > 0",
    );
    refused(
        "gains_nan",
        &format!("{GOOD}\n[planner.controller]\nclf_gains = [0.8, nan]\n"),
        "planner.controller.clf_gains",
        "finite numbers > 0",
    );
    refused(
        "floor_nan",
        &format!("{GOOD}\n[planner.perception]\nfloor_band = nan\n"),
        "planner.perception.floor_band",
        "finite",
    );
    refused(
        "fleet_nan",
        &format!("{GOOD}\n[planner.fleet]\npeer_mask_m = nan\n"),
        "planner.fleet.peer_mask_m",
        "finite number >= 0",
    );
    refused(
        "map_nan",
        &format!("{GOOD}\n[planner.map]\nresolution_m = nan\n"),
        "planner.map.resolution_m",
        "",
    );
}

#[test]
fn a_robot_that_starts_in_an_obstacle_or_on_another_robot_is_refused() {
    refused(
        "in_pole",
        &edit("start = [0.0, 0.0]", "start = [1.8, 0.1]"),
        "robots[0].start",
        "robot r0 starts inside pole",
    );
    // Touching counts: the footprint (0.25 m) reaches into the pole.
    refused(
        "touching_pole",
        &edit("start = [0.0, 0.0]", "start = [1.5, 0.0]"),
        "robots[0].start",
        "overlaps it by",
    );
    let two = format!(
        "{GOOD}\n[[robots]]\nid = \"r1\"\ndynamics = \"single_integrator\"\nstart = [0.3, 0.0]\ngoal = [4.0, 1.0]\n"
    );
    refused(
        "on_robot",
        &two,
        "robots[1].start",
        "robot r1 starts on robot r0",
    );
}

#[test]
fn a_batch_of_no_trials_is_an_error() {
    let out = Command::new(binary("sim-bridge"))
        .args(["batch", "--trials", "0"])
        .arg(tests::scenario_path("humanoid/single_obstacle.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--trials") && stderr.contains("0"),
        "{stderr}"
    );
}
