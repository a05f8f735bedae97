//! Contract: a robot accepts commands only from an authenticated planner. The agent's Zenoh
//! session checks user/password (Zenoh usrpwd authentication) and applies Zenoh access
//! control: only the user `planner` may put on `<prefix>/<robot>/cmd` or declare a planner
//! token; everyone authenticated may exchange sensors and state. The real planner drives;
//! an authenticated user without the right, and an unauthenticated session, cannot.

use sim_bridge::{run, Roles, RunOptions, Scenario};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tests::{binary, repo_root, scenario_path, ChildGuard};
use zenoh::Wait;

struct Secrets {
    /// Removed when the secrets drop.
    dir: tempfile::TempDir,
}

impl Secrets {
    fn new(name: &str) -> Self {
        let dir = tempfile::Builder::new()
            .prefix(&format!("security-{name}-"))
            .tempdir()
            .unwrap();
        std::fs::write(
            dir.path().join("usrpwd.txt"),
            "planner:planner-secret\nsim:sim-secret\nrogue:rogue-secret\n",
        )
        .unwrap();
        Self { dir }
    }

    /// The robot's configuration: the shipped template, with its dictionary and endpoint.
    fn robot(&self, listen: &str) -> PathBuf {
        let template =
            std::fs::read_to_string(repo_root().join("config/zenoh/secure-robot.json5")).unwrap();
        let text = template.replace("tcp/0.0.0.0:7447", listen).replace(
            "config/secrets/usrpwd.txt",
            &self.dir.path().join("usrpwd.txt").display().to_string(),
        );
        let path = self.dir.path().join("robot.json5");
        std::fs::write(&path, text).unwrap();
        path
    }

    /// A user's configuration: credentials and where to connect.
    fn user(&self, user: Option<(&str, &str)>, connect: &[&str], listen: &[&str]) -> PathBuf {
        // A session that listens (the planner, for the simulator) checks its callers too.
        let dictionary = if listen.is_empty() {
            String::new()
        } else {
            format!(
                ", dictionary_file: {:?}",
                self.dir.path().join("usrpwd.txt")
            )
        };
        let auth = user.map_or(String::new(), |(u, p)| {
            format!(
                r#"transport: {{ auth: {{ usrpwd: {{ user: "{u}", password: "{p}"{dictionary} }} }} }},"#
            )
        });
        let list = |eps: &[&str]| {
            eps.iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        let text = format!(
            r#"{{ mode: "peer", {auth}
               connect: {{ endpoints: [{}], retry: {{ period_init_ms: 50, period_max_ms: 200, period_increase_factor: 1.5 }} }},
               listen: {{ endpoints: [{}] }},
               scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#,
            list(connect),
            list(listen)
        );
        let path = self.dir.path().join(format!(
            "{}-{}.json5",
            user.map_or("anon", |u| u.0),
            connect.len()
        ));
        std::fs::write(&path, text).unwrap();
        path
    }

    /// The same user as a Zenoh client: the session it connects to routes for it, as the
    /// robot's session does for an outside client such as the Python binding's default.
    fn client(&self, user: (&str, &str), connect: &str, name: &str) -> PathBuf {
        let text = std::fs::read_to_string(self.user(Some(user), &[connect], &[]))
            .unwrap()
            .replace(r#"mode: "peer""#, r#"mode: "client""#);
        let path = self.dir.path().join(format!("{name}-client.json5"));
        std::fs::write(&path, text).unwrap();
        path
    }
}

fn open(path: &Path) -> zenoh::Session {
    zenoh::open(zenoh::Config::from_file(path).unwrap())
        .wait()
        .unwrap()
}

/// A client's session, once the session it connects to listens (a client cannot open
/// without one).
fn open_client(path: &Path) -> zenoh::Session {
    tests::open_client_when_listening(zenoh::Config::from_file(path).unwrap())
}

fn scenario() -> Scenario {
    Scenario::from_file(&scenario_path("humanoid/single_obstacle.toml")).unwrap()
}

fn sim_options(config: PathBuf) -> RunOptions {
    RunOptions {
        roles: Roles::SimOnly,
        zenoh: zconfig::ZenohArgs {
            zenoh_config: Some(config),
            ..zconfig::ZenohArgs::default()
        },
        peer_wait: Duration::from_secs(30),
        ..RunOptions::default()
    }
}

/// A session that plays planner without the right: it hears every frame and answers it
/// with "full speed ahead", and declares a planner token.
struct Intruder {
    _session: zenoh::Session,
    _token: Option<zenoh::liveliness::LivelinessToken>,
    _frames: zenoh::pubsub::Subscriber<()>,
    heard: Arc<AtomicU64>,
}

fn intruder(config: &Path) -> Intruder {
    let session = open(config);
    let token = session
        .liveliness()
        .declare_token("cbf/g1/alive/planner")
        .wait()
        .ok();
    let cmd = session.declare_publisher("cbf/g1/cmd").wait().unwrap();
    let heard = Arc::new(AtomicU64::new(0));
    let heard_c = heard.clone();
    let frames = session
        .declare_subscriber("cbf/g1/lidar")
        .callback(move |sample| {
            let Ok(frame) = protocol::decode::<protocol::LidarFrame>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) else {
                return;
            };
            let n = heard_c.fetch_add(1, Ordering::Relaxed) + 1;
            let command = protocol::VelocityCommand {
                robot_id: "g1".into(),
                planner_session: 7,
                seq: n,
                answers_stamp_robot_ns: frame.stamp_robot_ns,
                answers_lidar_seq: frame.seq,
                answers_boot_id: frame.boot_id,
                velocity_base: protocol::Twist2 {
                    vx_mps: 0.5,
                    vy_mps: 0.0,
                    omega_radps: 0.0,
                },
                diagnostics: protocol::CommandDiagnostics {
                    perception_us: 1.0,
                    qp_us: 1.0,
                    obstacles: 0,
                    filter: protocol::FilterReport::Unconstrained,
                    min_barrier: f64::INFINITY,
                    nominal_base: protocol::Twist2::default(),
                    goal_seq: 1,
                },
            };
            let _ = cmd.put(protocol::encode(&command)).wait();
        })
        .wait()
        .unwrap();
    Intruder {
        _session: session,
        _token: token,
        _frames: frames,
        heard,
    }
}

/// Runs the single-obstacle scenario against a secured robot and the real planner, with
/// intruders (an authenticated user without the right, and an anonymous session) or not.
fn drive(name: &str, intruders: bool) -> (sim_bridge::Summary, u64, u64) {
    let secrets = Secrets::new(name);
    let [robot_ep, planner_ep] = std::array::from_fn(|_| zconfig::free_local_endpoint().unwrap());
    let mut agent = Command::new(binary("onboard"));
    agent
        .args(["run", "--robot", "g1", "--zenoh-config"])
        .arg(secrets.robot(&robot_ep));
    let _agent = ChildGuard::spawn(agent);
    let mut planner = Command::new(binary("offboard"));
    planner
        .args(["run", "--robot", "g1", "--zenoh-config"])
        .arg(secrets.user(
            Some(("planner", "planner-secret")),
            &[&robot_ep],
            &[&planner_ep],
        ));
    let _planner = ChildGuard::spawn(planner);
    let rogue = intruders
        .then(|| intruder(&secrets.user(Some(("rogue", "rogue-secret")), &[&robot_ep], &[])));
    let anonymous = intruders.then(|| intruder(&secrets.user(None, &[&robot_ep], &[])));
    let sim = secrets.user(Some(("sim", "sim-secret")), &[&robot_ep, &planner_ep], &[]);
    let summary = run(&scenario(), &sim_options(sim)).unwrap();
    let heard = |i: &Option<Intruder>| i.as_ref().map_or(0, |i| i.heard.load(Ordering::Relaxed));
    (summary, heard(&rogue), heard(&anonymous))
}

#[test]
fn only_the_authenticated_planner_drives_the_robot() {
    let (alone, _, _) = drive("alone", false);
    let r = &alone.robots[0];
    assert!(alone.passed, "{}", alone.human());
    assert!(
        r.ticks_driven_by_planner * 10 >= r.ticks * 9,
        "{}",
        alone.human()
    );

    let (intruded, rogue_heard, anonymous_heard) = drive("intruded", true);
    // The rogue is authenticated: it hears the frames and answers every one...
    assert!(rogue_heard > 50, "the rogue heard {rogue_heard} frames");
    // ...the anonymous session is refused at the door...
    assert_eq!(anonymous_heard, 0);
    // ...and nothing it sent reached the agent: none was rejected there (access control
    // dropped them before the agent's decoder), the agent applied at most one command per
    // frame (one planner answered; the rogue answers every frame too), and the run is the
    // run without intruders, where "full speed ahead" would have hit the pole. The runs are
    // compared within tolerances far below what the rogue's commands change, not bit for bit:
    // this test is about who may drive, and a start-up race of the multi-process layout (a
    // planner reaching the robot late lost the first frame; now fixed and tested bit for
    // bit in three_process.rs) must not pass for an intrusion.
    let (a, b) = (&alone.robots[0], &intruded.robots[0]);
    let both = format!("alone:\n{}\nintruded:\n{}", alone.human(), intruded.human());
    assert!(intruded.passed, "{both}");
    assert_eq!(b.rejected_messages, 0, "{both}");
    assert!(b.commands_applied <= b.lidar_frames_published, "{both}");
    assert!(b.ticks_driven_by_planner * 10 >= b.ticks * 9, "{both}");
    assert!(
        (a.min_clearance_m - b.min_clearance_m).abs() < 0.05,
        "clearance {} m alone, {} m intruded\n{both}",
        a.min_clearance_m,
        b.min_clearance_m
    );
    let (ta, tb) = (
        a.time_to_goal_s.unwrap_or(f64::NAN),
        b.time_to_goal_s.unwrap_or(f64::NAN),
    );
    assert!(
        (ta - tb).abs() < 0.5,
        "time to goal {ta} s alone, {tb} s intruded\n{both}"
    );
    assert!(
        b.commands_applied.abs_diff(a.commands_applied) * 10 <= a.commands_applied,
        "{} commands applied alone, {} intruded\n{both}",
        a.commands_applied,
        b.commands_applied
    );
}

/// Contract: the hardware keys (`hw/**`, which go around the agent and its guard) are the
/// hardware user's alone. Through the secured robot's session, the user `sim` (standing in
/// for the hardware) reaches another hardware session on `hw/actuate`, while an
/// authenticated user without the right can neither actuate nor hear the hardware state;
/// it still hears odometry, so the refusal is the rule's, not a broken route. (Before the
/// hardware rule, every authenticated user's actuation reached the simulator and drove the
/// robot through the pole.)
#[test]
fn only_the_hardware_user_reaches_the_hardware_keys() {
    let secrets = Secrets::new("hardware");
    let robot_ep = zconfig::free_local_endpoint().unwrap();
    let mut agent = Command::new(binary("onboard"));
    agent
        .args(["run", "--robot", "g1", "--zenoh-config"])
        .arg(secrets.robot(&robot_ep));
    let _agent = ChildGuard::spawn(agent);
    let sim = ("sim", "sim-secret");
    let hardware = open_client(&secrets.client(sim, &robot_ep, "hardware"));
    let hardware_peer = open_client(&secrets.client(sim, &robot_ep, "hardware-peer"));
    let rogue = open_client(&secrets.client(("rogue", "rogue-secret"), &robot_ep, "rogue"));

    let actuations = hardware
        .declare_subscriber("cbf/g1/hw/actuate")
        .wait()
        .unwrap();
    let heard = |session: &zenoh::Session, key: &str| {
        let count = Arc::new(AtomicU64::new(0));
        let c = count.clone();
        let sub = session
            .declare_subscriber(key)
            .callback(move |_| {
                c.fetch_add(1, Ordering::Relaxed);
            })
            .wait()
            .unwrap();
        (sub, count)
    };
    let (_state_sub, rogue_heard_state) = heard(&rogue, "cbf/g1/hw/state");
    let (_odom_sub, rogue_heard_odom) = heard(&rogue, "cbf/g1/odom");

    // Until the hardware user's actuation has come through the robot's session, and some
    // time after, both put; the hardware peer publishes state and odometry as it goes.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let (mut from_hardware, mut from_rogue, mut after) = (0u64, 0u64, 0u32);
    while after < 50 {
        assert!(
            std::time::Instant::now() < deadline,
            "the hardware user's actuation never came through"
        );
        rogue.put("cbf/g1/hw/actuate", "rogue").wait().unwrap();
        hardware_peer
            .put("cbf/g1/hw/actuate", "hardware")
            .wait()
            .unwrap();
        hardware_peer
            .put("cbf/g1/hw/state", "state")
            .wait()
            .unwrap();
        hardware_peer.put("cbf/g1/odom", "odom").wait().unwrap();
        while let Ok(Some(sample)) = actuations.try_recv() {
            match sample.payload().to_bytes().as_ref() {
                b"rogue" => from_rogue += 1,
                _ => from_hardware += 1,
            }
        }
        if from_hardware > 0 {
            after += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (state, odom) = (
        rogue_heard_state.load(Ordering::Relaxed),
        rogue_heard_odom.load(Ordering::Relaxed),
    );
    println!(
        "through the secured robot: {from_hardware} hardware actuations and {from_rogue} of the rogue's arrived; the rogue heard {state} hardware states and {odom} odometry samples"
    );
    assert_eq!(from_rogue, 0, "a forged actuation reached the hardware");
    assert_eq!(state, 0, "the rogue heard the hardware state");
    assert!(
        odom > 0,
        "the rogue heard no odometry: the route itself is broken"
    );
}

/// Contract: the secured robot's access control has a rule for every key the system uses
/// (a topic added without one would be denied to everyone, or, under a wider rule, open to
/// the wrong users): each topic's key, or a `**` rule above it, is named in the template.
#[test]
fn the_secured_robot_names_every_topic() {
    let template =
        std::fs::read_to_string(repo_root().join("config/zenoh/secure-robot.json5")).unwrap();
    for topic in protocol::Topic::ALL {
        let suffix = topic.suffix();
        let covered = std::iter::once(suffix.to_owned())
            .chain(
                suffix
                    .match_indices('/')
                    .map(|(i, _)| format!("{}/**", &suffix[..i])),
            )
            .any(|s| template.contains(&format!("\"cbf/*/{s}\"")));
        assert!(covered, "no access-control rule names cbf/*/{suffix}");
    }
}
