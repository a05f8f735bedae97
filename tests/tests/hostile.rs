//! Hostile and malformed traffic on a robot's command key is counted and dropped while the
//! robot keeps driving to its goal: garbage bytes, truncated and wrong-version messages,
//! NaN velocities, commands for another robot, beyond the limits, or answering no frame.

use protocol::{
    encode, CommandDiagnostics, FilterReport, KeyScheme, RobotId, Topic, Twist2, VelocityCommand,
};
use sim_bridge::{run, RunOptions, Scenario};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::{scenario_path, within};
use zenoh::Wait;

fn command(robot: &str, vx: f64, answers: u64) -> Vec<u8> {
    encode(&VelocityCommand {
        robot_id: robot.into(),
        planner_session: 666,
        seq: 1,
        // Not the stamp of any frame (frames are stamped on 20 ms ticks): forged answers
        // cannot end a lock-step wait for a real frame.
        answers_stamp_robot_ns: 12_345,
        answers_lidar_seq: answers,
        answers_boot_id: 0,
        velocity_base: Twist2 {
            vx_mps: vx,
            vy_mps: 0.0,
            omega_radps: 0.0,
        },
        diagnostics: CommandDiagnostics {
            perception_us: 0.0,
            qp_us: 0.0,
            obstacles: 0,
            filter: FilterReport::Unconstrained,
            min_barrier: f64::INFINITY,
            nominal_base: Twist2::default(),
            goal_seq: 0,
        },
    })
}

#[test]
fn garbage_and_nan_commands_are_counted_and_dropped() {
    let scenario = Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap();
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    // On the robot's clock: the run lasts its 7 s of wall time, so the flood (which connects
    // and waits for the agent first) reaches it however loaded the machine is; a simulated
    // run can end in a fraction of a second, before the flooder is there.
    let options = RunOptions {
        agent_listen: vec![agent_ep.clone()],
        clock: sim_bridge::ClockMode::Realtime,
        ..RunOptions::default()
    };

    let stop = Arc::new(AtomicBool::new(false));
    let rogue_stop = stop.clone();
    let rogue = std::thread::spawn(move || {
        let config = zconfig::ZenohArgs::endpoints(&[], &[agent_ep])
            .to_config()
            .unwrap();
        let session = zenoh::open(config).wait().unwrap();
        let keys = KeyScheme::default();
        let id = RobotId::new("g1").unwrap();
        let alive = session
            .liveliness()
            .declare_subscriber(keys.key(&id, Topic::AliveAgent))
            .history(true)
            .wait()
            .unwrap();
        // The agent starts with the run: wait for its token (an event), bounded.
        let _ = alive.recv_timeout(Duration::from_secs(30));
        let publisher = session
            .declare_publisher(keys.key(&id, Topic::Cmd))
            .wait()
            .unwrap();
        let good = command("g1", 0.1, 1);
        let mut wrong_version = good.clone();
        wrong_version[2] = 77;
        let payloads: Vec<Vec<u8>> = vec![
            b"\xde\xad\xbe\xef garbage".to_vec(),
            good[..good.len() / 2].to_vec(),
            wrong_version,
            command("g1", f64::NAN, 1),
            command("g1", f64::INFINITY, 1),
            command("g2", 0.1, 1),
            command("g1", 50.0, 1),
            command("g1", 0.1, 1_000_000),
        ];
        let oversize = vec![0u8; 5 * 1024 * 1024];
        let mut sent = 0u64;
        let mut round = 0u64;
        while !rogue_stop.load(Ordering::Relaxed) {
            if round.is_multiple_of(100) {
                let _ = publisher.put(oversize.clone()).wait();
            }
            round += 1;
            for p in &payloads {
                let _ = publisher.put(p.clone()).wait();
                sent += 1;
            }
            // Pace the flood so it does not starve the run on a 2-core machine.
            std::thread::sleep(Duration::from_millis(2));
        }
        sent
    });
    let summary = within(Duration::from_secs(120), move || {
        run(&scenario, &options).expect("run completes")
    });
    stop.store(true, Ordering::Relaxed);
    let sent = rogue.join().unwrap();

    let r = &summary.robots[0];
    assert!(summary.passed, "{}", summary.human());
    assert!(r.reached_goal && r.collision_ticks == 0);
    assert!(sent > 0);
    assert!(r.rejected.decode > 0, "{:?}", r.rejected);
    assert!(r.rejected.wrong_robot > 0, "{:?}", r.rejected);
    assert!(r.rejected.out_of_limits > 0, "{:?}", r.rejected);
    assert!(r.rejected.out_of_order > 0, "{:?}", r.rejected);
    assert_eq!(
        r.rejected_messages,
        r.rejected.decode
            + r.rejected.wrong_robot
            + r.rejected.out_of_limits
            + r.rejected.out_of_order
    );
    // The planner kept driving: never a fallback, every tick after the start-up wait for the
    // first command on a genuine one.
    assert_eq!(r.fallback_engagements, 0, "{}", summary.human());
    assert_eq!(r.fallback_time_s, 0.0, "{}", summary.human());
    assert!(r.planner_share >= 0.95, "{}", summary.human());
}
