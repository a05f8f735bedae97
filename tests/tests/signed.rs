//! Who may drive: an attacker with a plain Zenoh session on the robot's and the planner's
//! endpoints (as any user allowed on the transport, or any hop in between, would have)
//! copies every real command with its session id, a sequence number 2^40 ahead and its own
//! velocity (and the real tag), redirects the goal with sequence 2^62, and poisons the
//! planner's odometry with a stamp of 2^63, and answers each tick of the hardware link
//! (`hw/actuate`, around the agent and its guard) with its own actuation. Unsigned, that takes the robot; with keys, none
//! of it is believed and the run is the planner's.

use protocol::{decode, encode, DecodeLimits, Goal, KeyScheme, Odometry, Pose2, RobotId, Topic};
use protocol::{Twist2, VelocityCommand};
use sim_bridge::{run, RunOptions, Scenario, Summary};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::{binary, scenario_path, within, ChildGuard};
use zenoh::Wait;

/// A copy of a real command that drives the robot backwards, away from its goal.
fn forged_from(real: &VelocityCommand) -> VelocityCommand {
    VelocityCommand {
        seq: real.seq + (1 << 40),
        velocity_base: Twist2 {
            vx_mps: -0.4,
            vy_mps: 0.3,
            omega_radps: 0.0,
        },
        ..real.clone()
    }
}

/// A goal far off with sequence 2^62: newer than any the operator will send.
fn forged_goal() -> Goal {
    Goal {
        robot_id: "g1".into(),
        seq: 1 << 62,
        goal_odom_m: [0.0, 6.0],
        tolerance_m: 0.2,
    }
}

/// Odometry stamped 2^63: later than any real stamp.
fn forged_odometry() -> Odometry {
    Odometry {
        robot_id: "g1".into(),
        seq: 1 << 62,
        stamp_robot_ns: 1 << 63,
        boot_id: 0,
        odom_from_base: Pose2 {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        },
        velocity_base: Twist2::default(),
    }
}

struct Attack {
    forged_commands: u64,
    forged_other: u64,
    /// Actuations forged on hw/actuate (they go around the agent and its guard).
    forged_actuations: u64,
    /// The planner's last stats during a flood: (rejected, of them unauthenticated, frames
    /// processed).
    planner_rejected: Option<(u64, u64, u64)>,
}

/// Attacks g1 through `agent_ep` and `planner_ep` until `stop`.
fn attack(agent_ep: String, planner_ep: String, stop: Arc<AtomicBool>) -> Attack {
    // On the hardware keys as a client of the robot's session, which routes for it.
    let hw_config = zconfig::ZenohArgs {
        mode: Some("client".into()),
        ..zconfig::ZenohArgs::endpoints(&[], std::slice::from_ref(&agent_ep))
    }
    .to_config()
    .unwrap();
    // A client opens only once the robot's session listens: the run may not be up yet.
    let hw_session = tests::open_client_when_listening(hw_config);
    let config = zconfig::ZenohArgs::endpoints(&[], &[agent_ep, planner_ep])
        .to_config()
        .unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let keys = KeyScheme::default();
    let id = RobotId::new("g1").unwrap();
    let cmd_key = keys.key(&id, Topic::Cmd);
    let forged = Arc::new(AtomicU64::new(0));
    let (forged_c, publisher) = (
        forged.clone(),
        session.declare_publisher(cmd_key.clone()).wait().unwrap(),
    );
    // Every real command is answered at once by a forgery carrying the real tag.
    let _snoop = session
        .declare_subscriber(cmd_key)
        .callback(move |sample| {
            let Ok(real) =
                decode::<VelocityCommand>(&sample.payload().to_bytes(), &DecodeLimits::default())
            else {
                return;
            };
            if real.planner_session == 0 || real.seq >= 1 << 40 {
                return; // our own
            }
            let bytes = encode(&forged_from(&real));
            let put = match sample.attachment() {
                Some(tag) => publisher.put(bytes).attachment(tag.clone()).wait(),
                None => publisher.put(bytes).wait(),
            };
            if put.is_ok() {
                forged_c.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    let goal_pub = session
        .declare_publisher(keys.key(&id, Topic::Goal))
        .wait()
        .unwrap();
    let odom_pub = session
        .declare_publisher(keys.key(&id, Topic::Odom))
        .wait()
        .unwrap();
    let alive = session
        .liveliness()
        .declare_subscriber(keys.key(&id, Topic::AliveAgent))
        .history(true)
        .wait()
        .unwrap();
    let _ = alive.recv_timeout(Duration::from_secs(30));
    // Every tick's hardware state is answered with a sideways actuation, as the agent would.
    let hw = tests::forge::HwForger::start(
        &hw_session,
        keys.prefix(),
        "g1",
        Twist2 {
            vx_mps: 0.0,
            vy_mps: 0.6,
            omega_radps: 0.0,
        },
    );
    let mut other = 0;
    while !stop.load(Ordering::Relaxed) {
        let goal = forged_goal();
        let odom = forged_odometry();
        let _ = goal_pub.put(encode(&goal)).wait();
        let _ = odom_pub.put(encode(&odom)).wait();
        other += 2;
        // Pace the flood so it does not starve the run on a 2-core machine.
        std::thread::sleep(Duration::from_millis(20));
    }
    Attack {
        forged_commands: forged.load(Ordering::Relaxed),
        forged_other: other,
        forged_actuations: hw.sent(),
        planner_rejected: None,
    }
}

/// Once the planner drives g1, sends one goal with sequence 2^62 far off and one odometry
/// sample stamped 2^63; returns whether both went out.
fn forge_once(agent_ep: String, planner_ep: String, _stop: Arc<AtomicBool>) -> Attack {
    let config = zconfig::ZenohArgs::endpoints(&[], &[agent_ep, planner_ep])
        .to_config()
        .unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let keys = KeyScheme::default();
    let id = RobotId::new("g1").unwrap();
    let commands = session
        .declare_subscriber(keys.key(&id, Topic::Cmd))
        .wait()
        .unwrap();
    // Some real commands first: the planner has its goal and odometry.
    for _ in 0..10 {
        commands
            .recv_timeout(Duration::from_secs(30))
            .unwrap()
            .expect("the planner drives");
    }
    let goal = forged_goal();
    let odom = forged_odometry();
    let sent = session
        .put(keys.key(&id, Topic::Goal), encode(&goal))
        .wait()
        .is_ok()
        && session
            .put(keys.key(&id, Topic::Odom), encode(&odom))
            .wait()
            .is_ok();
    Attack {
        forged_commands: 0,
        forged_other: if sent { 2 } else { 0 },
        forged_actuations: 0,
        planner_rejected: None,
    }
}

/// Floods the planner's lidar key from `planner_ep` until `stop`: garbage of every length,
/// and well-formed frames copied from the robot's with a wall 0.5 m ahead, newer sequence
/// numbers and no tag, about 1000 messages a second; the planner's stats are read as it goes.
fn flood(_agent_ep: String, planner_ep: String, stop: Arc<AtomicBool>) -> Attack {
    use protocol::{LidarFrame, PlannerStats};
    use rand::{Rng, SeedableRng};
    let config = zconfig::ZenohArgs::endpoints(&[], &[planner_ep])
        .to_config()
        .unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let keys = KeyScheme::default();
    let id = RobotId::new("g1").unwrap();
    let lidar_key = keys.key(&id, Topic::Lidar);
    let frames = session
        .declare_subscriber(lidar_key.clone())
        .wait()
        .unwrap();
    let publisher = session.declare_publisher(lidar_key).wait().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut real, mut sent, mut stats): (Option<LidarFrame>, u64, Option<PlannerStats>) =
        (None, 0, None);
    let mut next_stats = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(Some(sample)) = frames.try_recv() {
            if let Ok(f) =
                decode::<LidarFrame>(&sample.payload().to_bytes(), &DecodeLimits::default())
            {
                if f.seq < 1 << 40 {
                    real = Some(f);
                }
            }
        }
        for _ in 0..5 {
            let len = rng.random_range(1..400);
            let garbage: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            let _ = publisher.put(garbage).wait();
            sent += 1;
            if let Some(r) = &real {
                let wall = (0..1500)
                    .map(|k| [0.5, -1.5 + 3.0 * k as f32 / 1500.0, 0.3])
                    .collect();
                let forged = LidarFrame {
                    seq: r.seq + (1 << 40) + sent,
                    stamp_robot_ns: r.stamp_robot_ns + 1_000_000,
                    points_lidar_m: wall,
                    ..r.clone()
                };
                let _ = publisher.put(encode(&forged)).wait();
                sent += 1;
            }
        }
        if std::time::Instant::now() >= next_stats {
            next_stats += Duration::from_millis(500);
            if let Ok(replies) = session
                .get(keys.key(&id, Topic::PlannerStats))
                .timeout(Duration::from_millis(400))
                .wait()
            {
                while let Ok(reply) = replies.recv() {
                    if let Ok(sample) = reply.result() {
                        if let Ok(s) = decode::<PlannerStats>(
                            &sample.payload().to_bytes(),
                            &DecodeLimits::default(),
                        ) {
                            stats = Some(s);
                        }
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let s = stats.expect("the planner answered its stats");
    Attack {
        forged_commands: 0,
        forged_other: sent,
        forged_actuations: 0,
        planner_rejected: Some((s.rejected_frames, s.rejected_unauthenticated, s.frames)),
    }
}

fn attacked_run(keyring: auth::Keyring) -> (Summary, Attack) {
    attacked_run_by(keyring, attack)
}

fn attacked_run_by(
    keyring: auth::Keyring,
    attack: fn(String, String, Arc<AtomicBool>) -> Attack,
) -> (Summary, Attack) {
    let scenario = Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    // On the robot's clock, so the attacker (which connects and waits for the agent first)
    // is there for the whole run however loaded the machine is.
    let options = RunOptions {
        agent_listen: vec![agent_ep.clone()],
        planner_listen: Some(planner_ep.clone()),
        clock: sim_bridge::ClockMode::Realtime,
        keyring,
        ..RunOptions::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let stop_c = stop.clone();
    let attacker = std::thread::spawn(move || attack(agent_ep, planner_ep, stop_c));
    let summary = within(Duration::from_secs(120), move || {
        run(&scenario, &options).expect("run completes")
    });
    stop.store(true, Ordering::Relaxed);
    (summary, attacker.join().unwrap())
}

fn write_keys(dir: &std::path::Path) {
    for (i, signer) in ["operator", "planner", "robot"].into_iter().enumerate() {
        let key: String = (0..32)
            .map(|k| format!("{:02x}", (k * 7 + i * 91 + 3) % 256))
            .collect();
        std::fs::write(dir.join(format!("{signer}.key")), key).unwrap();
    }
}

/// Contract: with keys, a copied session id and tag, a sequence 2^40 ahead, a goal with
/// sequence 2^62 and an odometry stamp of 2^63 change nothing: the planner drives the whole
/// run to the real goal and every forgery is counted. Without keys the same attack takes
/// the robot (the robot does not reach its goal), which is what the keys are for.
#[test]
fn forged_commands_goals_and_odometry_are_not_believed_with_keys() {
    let dir = tempfile::tempdir().unwrap();
    write_keys(dir.path());
    let keyring = auth::Keyring::load(dir.path()).unwrap();
    let (signed, attack_signed) = attacked_run(keyring);
    let r = &signed.robots[0];
    println!(
        "signed: {} forged commands, {} forged goals and odometry, {} forged actuations sent; rejected unauthenticated {}, actuations refused {}, planner share {:.3}, reached {}",
        attack_signed.forged_commands, attack_signed.forged_other, attack_signed.forged_actuations, r.rejected.unauthenticated, r.refused_actuations, r.planner_share, r.reached_goal
    );
    assert!(signed.signed);
    assert!(attack_signed.forged_commands > 50, "the attack ran");
    assert!(signed.passed, "{}", signed.human());
    assert!(
        r.reached_goal && r.collision_ticks == 0,
        "{}",
        signed.human()
    );
    // Every forged command and goal reached the agent and was refused for its tag.
    assert!(
        r.rejected.unauthenticated >= attack_signed.forged_commands / 2,
        "{:?}",
        r.rejected
    );
    assert_eq!(r.rejected.out_of_order, 0, "{:?}", r.rejected);
    // Every forged actuation reached the simulator (standing in for the hardware) and was
    // refused: only the agent holds the robot's key.
    assert!(
        attack_signed.forged_actuations > 50,
        "{} actuations forged",
        attack_signed.forged_actuations
    );
    assert!(
        r.refused_actuations >= attack_signed.forged_actuations / 2,
        "{} of {} forged actuations refused",
        r.refused_actuations,
        attack_signed.forged_actuations
    );
    assert_eq!(r.fallback_engagements, 0, "{}", signed.human());
    assert!(r.planner_share >= 0.95, "{}", signed.human());

    let (unsigned, attack_unsigned) = attacked_run(auth::Keyring::unsigned());
    let u = &unsigned.robots[0];
    println!(
        "unsigned: {} forged commands, {} forged actuations sent; reached {}, {:.2} m off its goal",
        attack_unsigned.forged_commands,
        attack_unsigned.forged_actuations,
        u.reached_goal,
        u.final_distance_to_goal_m
    );
    assert!(!unsigned.signed);
    assert!(!u.reached_goal, "{}", unsigned.human());
}

/// Contract: unsigned too, one goal forged with sequence 2^62 and one odometry sample
/// stamped 2^63 change nothing: the planner keeps the operator's goal and believes the
/// robot's later odometry, and the run passes (the planner used to keep only newer stamps
/// and sequence numbers: the robot ran on without odometry, or to the forged goal).
#[test]
fn one_forged_goal_or_stamp_does_not_take_an_unsigned_robot() {
    let (s, a) = attacked_run_by(auth::Keyring::unsigned(), forge_once);
    let r = &s.robots[0];
    println!(
        "one forged goal and stamp: reached {}, {:.2} m off its goal, planner share {:.3}",
        r.reached_goal, r.final_distance_to_goal_m, r.planner_share
    );
    assert_eq!(a.forged_other, 2);
    assert!(s.passed, "{}", s.human());
    assert!(r.reached_goal, "{}", s.human());
}

/// Contract: the README's three-process layout with `--keys` on each process (the keys as
/// `scripts/make-credentials.sh` writes them) runs as without: the planner drives every
/// tick, nothing is refused, and the summary says the run was signed.
#[test]
fn three_processes_sign_with_the_keys_make_credentials_writes() {
    let tmp = tempfile::tempdir().unwrap();
    // The script writes beside itself: run a copy, not the checkout's own secrets.
    std::fs::create_dir_all(tmp.path().join("scripts")).unwrap();
    let script = tmp.path().join("scripts/make-credentials.sh");
    std::fs::copy(
        tests::repo_root().join("scripts/make-credentials.sh"),
        &script,
    )
    .unwrap();
    let made = Command::new("bash").arg(&script).output().unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let keys = tmp.path().join("config/secrets/keys");
    for signer in ["operator", "planner", "robot"] {
        let text = std::fs::read_to_string(keys.join(format!("{signer}.key"))).unwrap();
        assert_eq!(text.len(), 64, "{signer}.key: {text:?}");
    }
    let keys = keys.to_str().unwrap();

    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let planner_ep = zconfig::free_local_endpoint().unwrap();
    let mut onboard = Command::new(binary("onboard"));
    onboard.args([
        "run", "--robot", "g1", "--listen", &agent_ep, "--keys", keys,
    ]);
    let _onboard = ChildGuard::spawn(onboard);
    let mut offboard = Command::new(binary("offboard"));
    offboard.args([
        "run",
        "--robot",
        "g1",
        "--listen",
        &planner_ep,
        "--keys",
        keys,
    ]);
    offboard.args(["--connect", &agent_ep]);
    let _offboard = ChildGuard::spawn(offboard);
    let mut sim = Command::new(binary("sim-bridge"));
    sim.arg("run")
        .arg(scenario_path("humanoid/single_obstacle.toml"))
        .args([
            "--json",
            "--sim-only",
            "--keys",
            keys,
            "--connect",
            &agent_ep,
        ])
        .args(["--connect", &planner_ep, "--peer-wait-s", "30"]);
    let output = ChildGuard::spawn(sim).wait_output(Duration::from_secs(120));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON object");
    assert_eq!(summary["signed"], true, "{stdout}");
    assert!(!stderr.contains("no --keys"), "{stderr}");
    let robot = &summary["robots"][0];
    assert_eq!(robot["reached_goal"], true, "{stdout}");
    assert_eq!(robot["ticks_driven_by_planner"], robot["ticks"], "{stdout}");
    assert_eq!(robot["rejected_messages"], 0, "{stdout}");
}

/// Contract: a keys folder that lacks a key a process needs is refused at start, naming the
/// file it looked for.
#[test]
fn a_missing_key_is_named_at_start() {
    let dir = tempfile::tempdir().unwrap();
    write_keys(dir.path());
    std::fs::remove_file(dir.path().join("planner.key")).unwrap();
    let output = Command::new(binary("onboard"))
        .args([
            "run",
            "--robot",
            "g1",
            "--listen",
            &zconfig::free_local_endpoint().unwrap(),
        ])
        .arg("--keys")
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(
        stderr.contains("planner-g1.key") && stderr.contains("planner.key"),
        "{stderr}"
    );
}

/// Contract: with keys, a flood on the planner's lidar key (garbage, and well-formed frames
/// without a tag that show a wall 0.5 m ahead) neither pushes real frames out nor costs the
/// robot its planner: forged frames are refused by their tag before the planner's one-slot
/// queue, so every real frame is still answered, the guard never engages and the run passes.
/// (Before, the queue sat before decoding: garbage at 2k messages/s pushed out 15% of the
/// real frames, well-formed frames caused fallback engagements.)
#[test]
fn a_flood_on_the_lidar_key_pushes_out_no_real_frame() {
    let dir = tempfile::tempdir().unwrap();
    write_keys(dir.path());
    let keyring = auth::Keyring::load(dir.path()).unwrap();
    let (s, a) = attacked_run_by(keyring, flood);
    let r = &s.robots[0];
    let (rejected, unauthenticated, frames) = a.planner_rejected.unwrap();
    println!(
        "flood: {} messages sent; planner: {frames} frames processed, {rejected} rejected ({unauthenticated} unauthenticated); agent: {} frames published, {} commands applied, {} engagements, planner share {:.3}",
        a.forged_other, r.lidar_frames_published, r.commands_applied, r.fallback_engagements, r.planner_share
    );
    assert!(a.forged_other > 2000, "the flood ran");
    assert!(s.passed, "{}", s.human());
    assert_eq!(r.fallback_engagements, 0, "{}", s.human());
    assert!(r.planner_share >= 0.95, "{}", s.human());
    // The planner saw the flood, refused it, and processed no forged frame.
    assert!(
        rejected * 2 >= a.forged_other,
        "{rejected} of {} refused",
        a.forged_other
    );
    assert!(unauthenticated > 0);
    assert!(
        frames <= r.lidar_frames_published,
        "{frames} frames processed"
    );
    assert!(
        r.commands_applied * 100 >= r.lidar_frames_published * 95,
        "{} commands for {} frames",
        r.commands_applied,
        r.lidar_frames_published
    );
}
