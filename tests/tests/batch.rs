//! Contract: `sim-bridge batch SCENARIO... --trials N --seed S --json` runs N randomized
//! trials (trial k: scenario k mod n, seed S + k) and prints one aggregate object; any
//! trial replays alone with `sim-bridge run SCENARIO --randomize --seed S+k`.

use std::process::Command;
use tests::{binary, scenario_path};

#[test]
fn a_campaign_aggregates_trials_that_replay_alone() {
    let files = [
        scenario_path("humanoid/single_obstacle.toml"),
        scenario_path("link/outage_during_approach.toml"),
    ];
    let out = Command::new(binary("sim-bridge"))
        .arg("batch")
        .args(&files)
        .args(["--trials", "6", "--seed", "40", "--json"])
        .output()
        .unwrap();
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    assert_eq!(report["trials"], 6);
    let (passed, failed) = (
        report["passed"].as_u64().unwrap(),
        report["failed"].as_u64().unwrap(),
    );
    assert_eq!(passed + failed, 6);
    assert_eq!(out.status.success(), failed == 0);
    assert_eq!(
        report["failed_trials"].as_array().unwrap().len() as u64,
        failed
    );
    // Replaying every trial alone gives the campaign's worst clearance.
    let mut worst = f64::INFINITY;
    for k in 0..6u64 {
        let out = Command::new(binary("sim-bridge"))
            .arg("run")
            .arg(&files[(k % 2) as usize])
            .args(["--randomize", "--seed", &(40 + k).to_string(), "--json"])
            .output()
            .unwrap();
        let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        worst = worst.min(s["robots"][0]["min_clearance_m"].as_f64().unwrap());
    }
    let reported = report["worst_clearance_m"].as_f64().unwrap();
    assert!((worst - reported).abs() < 1e-9, "{worst} vs {reported}");
    // Bad input: a missing scenario is a clear error, exit code 2.
    let out = Command::new(binary("sim-bridge"))
        .args(["batch", "no/such.toml", "--trials", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such.toml"));
}
