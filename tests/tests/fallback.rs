//! Link-loss fallback in closed loop over Zenoh: the link scenarios, the recovery hysteresis,
//! a seeded campaign of random worlds and fault schedules, and stale or misaddressed commands.
//! Invariants: no collision tick, and every FALLBACK engagement within budget + one tick.

use onboard::link::{Direction, FaultKind, LinkFault};
use protocol::{KeyScheme, RobotId, Topic};
use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::{scenario_path, within};
use zenoh::Wait;

fn run_with(scenario: Scenario, options: RunOptions) -> Summary {
    within(Duration::from_secs(180), move || {
        run(&scenario, &options).expect("run completes")
    })
}

fn assert_invariants(s: &Summary, budget_ms: f64, context: &str) {
    for r in &s.robots {
        assert_eq!(r.collision_ticks, 0, "{context}: {}", s.human());
        // By the simulator's clock, not the agent's counters: no stale command in NOMINAL.
        assert_eq!(r.stale_nominal_ticks, 0, "{context}: {}", s.human());
        assert!(r.min_clearance_m >= 0.0, "{context}: {}", s.human());
        assert!(
            r.max_engage_delay_ms <= budget_ms + 20.0 + 1e-6,
            "{context}: engaged after {} ms",
            r.max_engage_delay_ms
        );
    }
}

#[test]
fn every_link_scenario_passes() {
    for name in [
        "outage_during_approach",
        "delay_over_budget",
        "jitter_at_budget",
        "lossy_wifi",
        "planner_crash",
    ] {
        let scenario = Scenario::from_file(&scenario_path(&format!("link/{name}.toml"))).unwrap();
        let budget = scenario.link.budget_ms;
        let s = run_with(scenario, RunOptions::default());
        assert!(s.passed, "{name}: {}", s.human());
        assert_invariants(&s, budget, name);
        let r = &s.robots[0];
        match name {
            "outage_during_approach" | "planner_crash" => {
                assert!(
                    r.fallback_engagements >= 1 && r.recoveries >= 1,
                    "{name}: {}",
                    s.human()
                );
                assert!(
                    r.min_clearance_in_fallback_m >= 0.0 && r.min_clearance_in_fallback_m < 1e9,
                    "{name}"
                );
            }
            "delay_over_budget" => {
                assert_eq!(r.ticks_driven_by_planner, 0, "never NOMINAL: {}", s.human())
            }
            "jitter_at_budget" | "lossy_wifi" => {
                // The robot goes back to the planner when the link allows, and the planner
                // drives a real share of the run.
                assert!(r.recoveries >= 1, "{name}: {}", s.human());
                assert!(r.planner_share >= 0.05, "{name}: {}", s.human());
            }
            other => panic!("no expectations written for {other}"),
        }
    }
}

/// Contract: near the budget, the recovery hysteresis is what keeps the mode from flapping.
#[test]
fn hysteresis_stops_flapping() {
    let text = std::fs::read_to_string(scenario_path("link/jitter_at_budget.toml")).unwrap();
    let with = run_with(
        Scenario::from_toml("with.toml", &text).unwrap(),
        RunOptions::default(),
    );
    let without = run_with(
        Scenario::from_toml(
            "without.toml",
            &text.replace("recovery_ms = 500", "recovery_ms = 0"),
        )
        .unwrap(),
        RunOptions::default(),
    );
    let (a, b) = (&with.robots[0], &without.robots[0]);
    assert!(a.fallback_engagements <= 2, "{}", with.human());
    // Not flapping because it never comes back would be no success: it recovers, ends
    // NOMINAL, and the planner drives a good part of the run (the clean stretches before
    // and after the jitter; the guard, on its own map and way, drives the rest).
    assert!(a.recoveries >= 1, "{}", with.human());
    assert_eq!(a.end_mode, protocol::DriveMode::Nominal, "{}", with.human());
    assert!(a.planner_share >= 0.4, "{}", with.human());
    assert!(
        b.fallback_engagements >= 2 * a.fallback_engagements.max(3),
        "no flapping to prevent? {}",
        without.human()
    );
    assert_invariants(&with, 250.0, "with hysteresis");
    assert_invariants(&without, 250.0, "without hysteresis");
}

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

fn random_fault(rng: &mut Lcg) -> LinkFault {
    let start_s = rng.range(0.0, 6.0);
    let duration_s = rng.range(0.5, 4.0);
    let direction = match (rng.next() * 3.0) as u32 {
        0 => Direction::Up,
        1 => Direction::Down,
        _ => Direction::Both,
    };
    let kind = match (rng.next() * 6.0) as u32 {
        0 => FaultKind::Outage,
        1 => FaultKind::Delay {
            delay_ms: rng.range(50.0, 600.0),
        },
        2 => FaultKind::Jitter {
            min_ms: rng.range(0.0, 100.0),
            max_ms: rng.range(100.0, 400.0),
        },
        3 => FaultKind::Loss {
            probability: rng.range(0.1, 0.8),
            min_ms: 0.0,
            max_ms: rng.range(0.0, 100.0),
        },
        4 => FaultKind::DelayRamp {
            from_ms: 0.0,
            to_ms: rng.range(100.0, 800.0),
        },
        _ => FaultKind::PlannerCrash,
    };
    LinkFault {
        kind,
        start_s,
        duration_s,
        direction,
    }
}

/// Contract: over seeded random worlds of poles and boxes and random fault schedules, planner
/// crashes among them (200 by default, set CBF_FALLBACK_TRIALS), no run has a collision tick,
/// every engagement comes within the budget plus one control tick, no NOMINAL tick applies a
/// stale command by the simulator's clock, and at least half the runs reach their goal.
/// Runs go four at a time: they mostly wait on sessions.
#[test]
fn random_worlds_and_faults_stay_safe() {
    let trials: u64 = std::env::var("CBF_FALLBACK_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let next = std::sync::atomic::AtomicU64::new(0);
    let engaged = std::sync::atomic::AtomicU64::new(0);
    let reached = std::sync::atomic::AtomicU64::new(0);
    std::thread::scope(|scope| {
        for _ in 0..4 {
            scope.spawn(|| loop {
                let trial = next.fetch_add(1, Ordering::Relaxed);
                if trial >= trials {
                    break;
                }
                let mut rng = Lcg(0xfa11_bac4 ^ trial.wrapping_mul(0x9e37_79b9_7f4a_7c15));
                let mut obstacles = String::new();
                // Poles and yawed boxes, as tall as the guard's scan band reaches (lower
                // obstacles need the local map: a guard of nearest returns drives through them).
                for _ in 0..1 + (rng.next() * 3.0) as usize {
                    let (x, y) = (rng.range(1.0, 3.0), rng.range(-0.6, 0.6));
                    obstacles += &if rng.next() < 0.5 {
                        let r = rng.range(0.1, 0.3);
                        format!("[[world.obstacles]]\nshape = \"circle\"\ncentre = [{x}, {y}]\nradius = {r}\nheight = 1.2\n\n")
                    } else {
                        let (l, w, yaw) = (rng.range(0.2, 0.5), rng.range(0.2, 0.5), rng.range(0.0, 90.0));
                        format!("[[world.obstacles]]\nshape = \"box\"\ncentre = [{x}, {y}]\nsize = [{l}, {w}]\nyaw_deg = {yaw}\nheight = 1.2\n\n")
                    };
                }
                let fallback = ["stop", "decay_last", "goal"][(rng.next() * 3.0) as usize];
                let text = format!(
                    "name = \"fault-{trial}\"\nduration_s = 20.0\nseed = {trial}\n\n{obstacles}\
                     [[robots]]\nid = \"g1\"\ndynamics = \"single_integrator\"\nstart = [0.0, 0.0]\ngoal = [4.0, 0.0]\n\n\
                     [link]\nbudget_ms = 250\nfallback = \"{fallback}\"\n"
                );
                let faults: Vec<LinkFault> = (0..1 + (rng.next() * 2.0) as usize).map(|_| random_fault(&mut rng)).collect();
                let scenario = Scenario::from_toml("random.toml", &text).unwrap();
                let options = RunOptions { faults: faults.clone(), ..RunOptions::default() };
                let s = run_with(scenario, options);
                assert_invariants(&s, 250.0, &format!("trial {trial}, faults {faults:?}\n{text}"));
                if s.robots[0].fallback_engagements > 0 {
                    engaged.fetch_add(1, Ordering::Relaxed);
                }
                if s.robots[0].reached_goal {
                    reached.fetch_add(1, Ordering::Relaxed);
                }
            });
        }
    });
    let engaged = engaged.load(Ordering::Relaxed);
    let reached = reached.load(Ordering::Relaxed);
    println!("fault campaign: {engaged} of {trials} runs engaged the guard, {reached} reached their goal");
    // The campaign must really exercise the fallback.
    assert!(
        engaged >= trials / 3,
        "only {engaged} of {trials} runs engaged the guard"
    );
    // Every fault is over by 10 s, with 10 s left to reach the goal: a robot that only brakes would
    // be safe and reach nothing.
    assert!(
        reached * 2 >= trials,
        "only {reached} of {trials} runs reached their goal"
    );
}

/// Contract: commands replayed from a dead planner session, and commands published on
/// another robot's key, never drive the robot.
#[test]
fn stale_sessions_and_other_robots_keys_never_drive() {
    let scenario = Scenario::from_file(&scenario_path("link/planner_crash.toml")).unwrap();
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let options = RunOptions {
        agent_listen: vec![agent_ep.clone()],
        planner_listen: Some(planner_ep.clone()),
        ..RunOptions::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let rogue_stop = stop.clone();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let rogue = std::thread::spawn(move || {
        // Connected to both: it hears the planner and reaches the robot.
        let session = tests::session_connecting_early(&[agent_ep, planner_ep]);
        let keys = KeyScheme::default();
        let g1 = RobotId::new("g1").unwrap();
        let g2 = RobotId::new("g2").unwrap();
        // Record what the first planner sends.
        // A ring handler never blocks: the rogue hears its own replays too and must not
        // stall on them.
        let recorder = session
            .declare_subscriber(keys.key(&g1, Topic::Cmd))
            .with(zenoh::handlers::RingChannel::new(64))
            .wait()
            .unwrap();
        let replay = session
            .declare_publisher(keys.key(&g1, Topic::Cmd))
            .wait()
            .unwrap();
        let other = session
            .declare_publisher(keys.key(&g2, Topic::Cmd))
            .wait()
            .unwrap();
        let _ = ready_tx.send(());
        let mut recorded = Vec::new();
        while !rogue_stop.load(Ordering::Relaxed) {
            match recorder.recv_timeout(Duration::from_millis(20)) {
                Ok(Some(sample)) if recorded.len() < 1000 => {
                    recorded.push(sample.payload().to_bytes().into_owned())
                }
                Ok(Some(_)) => {}
                Ok(None) => {}
                Err(_) => break,
            }
            // Replay the oldest recorded commands (stale: older frames, maybe a dead session)
            // and push fresh copies at another robot's key.
            if recorded.len() > 20 {
                for old in recorded.iter().take(5) {
                    let _ = replay.put(old.clone()).wait();
                    let _ = other.put(old.clone()).wait();
                }
            }
        }
        recorded.len()
    });
    // The run lasts a fraction of a second: the rogue must be in place (dialling every
    // 20 ms) before it starts, not still opening its session under a loaded machine.
    ready
        .recv_timeout(Duration::from_secs(30))
        .expect("the rogue session opens");
    let summary = run_with(scenario, options);
    stop.store(true, Ordering::Relaxed);
    let recorded = rogue.join().unwrap();
    let r = &summary.robots[0];
    assert!(summary.passed, "{}", summary.human());
    assert!(recorded > 20, "the rogue saw only {recorded} commands");
    assert!(
        r.rejected.out_of_order > 0,
        "replays not refused: {:?}",
        r.rejected
    );
    assert_eq!(r.rejected.wrong_robot, 0, "g2's key reached g1");
    assert_invariants(&summary, 250.0, "replay");
}
