//! Contract: `onboard run --io ros2` drives a ROS 2 robot over Zenoh without ROS. A robot
//! in this test speaks the robot's side of the wire (PointCloud2 and Odometry in CDR, in
//! rmw_zenoh's keyed form with attachments, or the bridge's plain keys), integrates the
//! Twist or TwistStamped commands it receives, and is sent a goal 3 m ahead on /goal_pose
//! past a pole 1 m ahead: the agent and the planner (real processes) take it there without
//! touching the pole, and the agent shows itself in the ROS graph. Malformed CDR, a wrong
//! type, an oversized cloud and a goal in a frame the agent cannot place are refused and
//! the run goes on; a goal in `map` (RViz's default) is taken in odometry coordinates.

use ros2::msgs::{self, Header, Odometry, PoseStamped, Quaternion, Time, Vector3};
use ros2::wire::{self, Attachment, AttachmentForm};
use std::process::Command;
use std::time::{Duration, Instant};
use tests::{binary, ChildGuard};
use zenoh::Wait;

const POLE: [f64; 2] = [1.0, 0.05];
const POLE_RADIUS_M: f64 = 0.15;
const ROBOT_RADIUS_M: f64 = 0.25;
const MOUNT_Z_M: f64 = 0.5;
const GOAL: [f64; 2] = [3.0, 0.0];

struct Form {
    format: &'static str,
    cmd_type: &'static str,
    attachment: &'static str,
    /// The goal's header.frame_id: the odometry's, or `map` as RViz sends by default.
    goal_frame: &'static str,
    /// Odometry stops once the robot is past this x (m): its driver died.
    silence_odom_at_x: Option<f64>,
}

impl Form {
    fn key(&self, topic: &str, ty: &msgs::RosType) -> String {
        match self.format {
            "rmw_zenoh" => wire::rmw_key(0, topic, ty, true),
            _ => wire::bridge_key("", topic),
        }
    }

    fn cmd_ty(&self) -> msgs::RosType {
        match self.cmd_type {
            "Twist" => msgs::TWIST,
            _ => msgs::TWIST_STAMPED,
        }
    }
}

/// The lidar's view of the pole from `pose` (x, y, yaw): rays every 0.5 degrees at four
/// heights, in the lidar frame (mounted `MOUNT_Z_M` above the base).
fn scan(pose: [f64; 3]) -> Vec<[f32; 3]> {
    let mut pts = Vec::new();
    for k in 0..720 {
        let a = pose[2] + (k as f64 * 0.5).to_radians();
        let (dx, dy) = (a.cos(), a.sin());
        let (ox, oy) = (pose[0] - POLE[0], pose[1] - POLE[1]);
        let b = ox * dx + oy * dy;
        let c = ox * ox + oy * oy - POLE_RADIUS_M * POLE_RADIUS_M;
        let disc = b * b - c;
        if disc < 0.0 {
            continue;
        }
        let t = -b - disc.sqrt();
        if !(0.05..20.0).contains(&t) {
            continue;
        }
        let rel = a - pose[2];
        for h in [0.2, 0.5, 0.8, 1.1] {
            pts.push([
                (t * rel.cos()) as f32,
                (t * rel.sin()) as f32,
                (h - MOUNT_Z_M) as f32,
            ]);
        }
    }
    // A few no-returns, as real drivers send in organized clouds.
    pts.push([f32::NAN, f32::NAN, f32::NAN]);
    pts
}

fn header(frame: &str) -> Header {
    Header {
        stamp: Time::default(),
        frame_id: frame.into(),
    }
}

fn odometry(pose: [f64; 3], v: [f64; 3]) -> Odometry {
    Odometry {
        header: header("odom"),
        child_frame_id: "base_link".into(),
        pose: msgs::PoseWithCovariance {
            pose: msgs::Pose {
                position: Vector3 {
                    x: pose[0],
                    y: pose[1],
                    z: 0.0,
                },
                orientation: Quaternion::from_yaw(pose[2]),
            },
            covariance: [0.0; 36],
        },
        twist: msgs::TwistWithCovariance {
            twist: msgs::Twist {
                linear: Vector3 {
                    x: v[0],
                    y: v[1],
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: v[2],
                },
            },
            covariance: [0.0; 36],
        },
    }
}

struct Outcome {
    /// The agent's exit summary and warnings.
    agent_stderr: String,
    /// With odometry silenced: commands that still moved the robot 0.7 s after the silence
    /// began (the timeout is 0.5 s), and zero commands since it began.
    moving_after_silence: u64,
    stops_after_silence: u64,
    reached: bool,
    min_clearance_m: f64,
    commands: u64,
    bad_attachments: u64,
    graph: Vec<String>,
}

fn drive(form: &Form) -> Outcome {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("ros2.toml");
    std::fs::write(
        &config,
        format!(
            "[ros2]\nformat = \"{}\"\ncmd_type = \"{}\"\nattachment = \"{}\"\nlidar_mount = [0.0, 0.0, {MOUNT_Z_M}, 0.0, 0.0, 0.0]\n",
            form.format, form.cmd_type, form.attachment
        ),
    )
    .unwrap();
    let agent_ep = zconfig::free_local_endpoint().unwrap();
    let mut agent = Command::new(binary("onboard"));
    agent
        .args([
            "run", "--robot", "g1", "--io", "ros2", "--listen", &agent_ep,
        ])
        .arg("--ros2-config")
        .arg(&config);
    let agent = ChildGuard::spawn(agent);
    let mut planner = Command::new(binary("offboard"));
    planner.args(["run", "--robot", "g1", "--connect", &agent_ep]);
    let _planner = ChildGuard::spawn(planner);
    let session = tests::session_connecting_early(std::slice::from_ref(&agent_ep));

    let cmd_key = form.key("/cmd_vel", &form.cmd_ty());
    let commands = session.declare_subscriber(&cmd_key).wait().unwrap();
    let points_pub = session
        .declare_publisher(form.key("/points", &msgs::POINT_CLOUD2))
        .wait()
        .unwrap();
    let odom_pub = session
        .declare_publisher(form.key("/odom", &msgs::ODOMETRY))
        .wait()
        .unwrap();
    let goal_pub = session
        .declare_publisher(form.key("/goal_pose", &msgs::POSE_STAMPED))
        .wait()
        .unwrap();
    // The agent is up once it subscribes the cloud; the planner once a command comes back.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !zconfig::wait_for_subscriber(&points_pub, deadline).unwrap() {
        assert!(
            Instant::now() < deadline,
            "the agent never subscribed /points"
        );
    }
    let graph: Vec<String> = if form.format == "rmw_zenoh" {
        session
            .liveliness()
            .get("@ros2_lv/0/**")
            .timeout(Duration::from_secs(5))
            .wait()
            .unwrap()
            .iter()
            .filter_map(|r| r.into_result().ok().map(|s| s.key_expr().to_string()))
            .collect()
    } else {
        Vec::new()
    };

    let dt = 0.02;
    let (mut pose, mut v) = ([0.0f64, 0.0, 0.0], [0.0f64; 3]);
    let (mut last_cmd_at, mut last_seq) = (Instant::now(), 0i64);
    let (mut commands_seen, mut bad_attachments) = (0u64, 0u64);
    let mut min_clearance = f64::INFINITY;
    let mut goal_sent_at: Option<Instant> = None;
    let mut reached = false;
    let mut silent_since: Option<Instant> = None;
    let (mut moving_after_silence, mut stops_after_silence) = (0u64, 0u64);
    let hostile_at = 40;
    let started = Instant::now();
    let mut tick = 0u64;
    while started.elapsed() < Duration::from_secs(60) {
        tick += 1;
        let wake = Instant::now() + Duration::from_secs_f64(dt);
        while let Ok(Some(sample)) = commands.try_recv() {
            let bytes = sample.payload().to_bytes();
            let twist = match form.cmd_type {
                "Twist" => ros2::decode::<msgs::Twist>(&bytes, 1024).unwrap(),
                _ => {
                    let s: msgs::TwistStamped = ros2::decode(&bytes, 1024).unwrap();
                    assert_eq!(s.header.frame_id, "base_link");
                    s.twist
                }
            };
            if form.format == "rmw_zenoh" {
                let form_wanted = match form.attachment {
                    "keyed" => AttachmentForm::Keyed,
                    _ => AttachmentForm::Current,
                };
                match sample
                    .attachment()
                    .and_then(|a| Attachment::decode(&a.to_bytes()))
                {
                    Some((a, f)) if f == form_wanted && a.sequence == last_seq + 1 => {
                        last_seq = a.sequence;
                    }
                    other => {
                        bad_attachments += 1;
                        last_seq = other.map_or(last_seq, |(a, _)| a.sequence);
                    }
                }
            } else if sample.attachment().is_some() {
                bad_attachments += 1;
            }
            commands_seen += 1;
            v = [twist.linear.x, twist.linear.y, twist.angular.z];
            if let Some(t) = silent_since {
                if v.iter().all(|x| *x == 0.0) {
                    stops_after_silence += 1;
                } else if t.elapsed() > Duration::from_millis(700) {
                    moving_after_silence += 1;
                }
            }
            last_cmd_at = Instant::now();
        }
        // The base's own watchdog: no command for 0.5 s, it stops.
        if last_cmd_at.elapsed() > Duration::from_millis(500) {
            v = [0.0; 3];
        }
        let (c, s) = (pose[2].cos(), pose[2].sin());
        pose[0] += (c * v[0] - s * v[1]) * dt;
        pose[1] += (s * v[0] + c * v[1]) * dt;
        pose[2] += v[2] * dt;
        let d = ((pose[0] - POLE[0]).powi(2) + (pose[1] - POLE[1]).powi(2)).sqrt();
        min_clearance = min_clearance.min(d - POLE_RADIUS_M - ROBOT_RADIUS_M);
        if silent_since.is_none() && form.silence_odom_at_x.is_some_and(|x| pose[0] > x) {
            silent_since = Some(Instant::now());
        }
        if silent_since.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
            break;
        }
        if silent_since.is_none() {
            odom_pub
                .put(ros2::encode(&odometry(pose, v)))
                .wait()
                .unwrap();
        }
        if tick.is_multiple_of(5) {
            let cloud = ros2::cloud::xyzi_cloud(&scan(pose), "lidar");
            points_pub.put(ros2::encode(&cloud)).wait().unwrap();
        }
        // Until the robot moves, the goal is sent again every 2 s (the planner may not have
        // been listening yet); the agent numbers each, so the newest is believed.
        let moved = pose[0].hypot(pose[1]) > 0.3;
        if tick == 10
            || (!moved && goal_sent_at.is_some_and(|t| t.elapsed() > Duration::from_secs(2)))
        {
            let goal = PoseStamped {
                header: header(form.goal_frame),
                pose: msgs::Pose {
                    position: Vector3 {
                        x: GOAL[0],
                        y: GOAL[1],
                        z: 0.0,
                    },
                    orientation: Quaternion::default(),
                },
            };
            goal_pub.put(ros2::encode(&goal)).wait().unwrap();
            goal_sent_at = Some(Instant::now());
        }
        if tick == 5 {
            // A goal in a frame the agent cannot place (no TF): refused, never driven to.
            let decoy = PoseStamped {
                header: header("base_link"),
                pose: msgs::Pose {
                    position: Vector3 {
                        x: -3.0,
                        y: 0.0,
                        z: 0.0,
                    },
                    orientation: Quaternion::default(),
                },
            };
            goal_pub.put(ros2::encode(&decoy)).wait().unwrap();
        }
        if tick == hostile_at {
            // Malformed CDR, an Odometry on the cloud topic, a cloud over the size limit.
            points_pub.put(vec![0u8, 1, 0, 0, 9, 9]).wait().unwrap();
            points_pub
                .put(ros2::encode(&odometry(pose, v)))
                .wait()
                .unwrap();
            odom_pub.put(vec![7u8; 3]).wait().unwrap();
            // Blocking, as a reliable ROS 2 publisher does: a 17 MiB sample dropped on a
            // full queue would test nothing.
            session
                .put(points_pub.key_expr().clone(), vec![0u8; 17 << 20])
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .unwrap();
        }
        let to_goal = ((pose[0] - GOAL[0]).powi(2) + (pose[1] - GOAL[1]).powi(2)).sqrt();
        if to_goal < 0.25 && v.iter().all(|x| x.abs() < 0.05) && commands_seen > 0 {
            reached = true;
            break;
        }
        std::thread::sleep(wake.saturating_duration_since(Instant::now()));
    }
    println!(
        "{} {} ({}): reached {reached} in {:.1} s at ({:.2}, {:.2}), clearance {min_clearance:.3} m, {commands_seen} commands, {bad_attachments} bad attachments, {} graph tokens",
        form.format,
        form.cmd_type,
        form.attachment,
        started.elapsed().as_secs_f64(),
        pose[0],
        pose[1],
        graph.len()
    );
    // A stopped agent leaves the base a stop, and says what it refused.
    while let Ok(Some(_)) = commands.try_recv() {}
    let pid = agent.0.as_ref().map(|c| c.id()).unwrap();
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let output = agent.wait_output(Duration::from_secs(20));
    let agent_stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "{agent_stderr}");
    let mut last = None;
    while let Ok(Some(sample)) = commands.recv_timeout(Duration::from_millis(500)) {
        let bytes = sample.payload().to_bytes();
        last = Some(match form.cmd_type {
            "Twist" => ros2::decode::<msgs::Twist>(&bytes, 1024).unwrap(),
            _ => {
                ros2::decode::<msgs::TwistStamped>(&bytes, 1024)
                    .unwrap()
                    .twist
            }
        });
    }
    assert_eq!(
        last,
        Some(msgs::Twist::default()),
        "the agent's last command"
    );
    drop(session);
    Outcome {
        agent_stderr,
        moving_after_silence,
        stops_after_silence,
        reached,
        min_clearance_m: min_clearance,
        commands: commands_seen,
        bad_attachments,
        graph,
    }
}

impl Outcome {
    /// The goal was reached without touching the pole, on commands that decoded with the
    /// form's attachment, and the hostile samples were refused.
    fn was_driven_to_the_goal(&self) {
        assert!(self.reached, "the goal was not reached");
        assert!(
            self.min_clearance_m > 0.0,
            "clearance {}",
            self.min_clearance_m
        );
        assert!(self.commands > 50);
        assert_eq!(self.bad_attachments, 0);
        refusals_were_counted_and_logged_once(&self.agent_stderr);
    }
}

#[test]
fn an_rmw_zenoh_robot_is_driven_past_the_pole_with_twist() {
    let o = drive(&Form {
        format: "rmw_zenoh",
        cmd_type: "Twist",
        attachment: "current",
        goal_frame: "odom",
        silence_odom_at_x: None,
    });
    o.was_driven_to_the_goal();
    // `ros2 node list` and `ros2 topic info -v` see the agent.
    let has = |suffix: &str| o.graph.iter().any(|k| k.ends_with(suffix));
    assert!(has("/NN/%/%/cbf_agent"), "{:?}", o.graph);
    assert!(
        o.graph.iter().any(|k| k
            .contains("/MP/%/%/cbf_agent/%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45")),
        "{:?}",
        o.graph
    );
    assert!(
        o.graph
            .iter()
            .any(|k| k.contains("/MS/%/%/cbf_agent/%points/sensor_msgs::msg::dds_::PointCloud2_/")),
        "{:?}",
        o.graph
    );
}

#[test]
fn a_bridged_dds_robot_is_driven_past_the_pole_with_twist_stamped() {
    let o = drive(&Form {
        format: "bridge",
        cmd_type: "TwistStamped",
        attachment: "current",
        goal_frame: "map",
        silence_odom_at_x: None,
    });
    o.was_driven_to_the_goal();
    assert_eq!(
        o.agent_stderr
            .matches("goal taken in odometry coordinates")
            .count(),
        1,
        "{}",
        o.agent_stderr
    );
}

/// The hostile samples were each refused, counted and logged once per kind, and the run
/// went on (the goal was reached after them).
fn refusals_were_counted_and_logged_once(stderr: &str) {
    let summary = stderr
        .lines()
        .find(|l| l.starts_with("onboard: ros2:"))
        .unwrap_or_else(|| panic!("no ros2 summary in\n{stderr}"));
    println!("{summary}");
    let count = |what: &str| -> u64 {
        let at = summary
            .find(what)
            .unwrap_or_else(|| panic!("{what} in {summary}"));
        summary[..at]
            .rsplit(' ')
            .next()
            .and_then(|n| n.parse().ok())
            .unwrap()
    };
    // Malformed: the 6-byte cloud, the Odometry on the cloud topic, the 3-byte odometry.
    assert!(count(" malformed") >= 2, "{summary}");
    assert_eq!(count(" oversized"), 1, "{summary}");
    assert!(count(" invalid points skipped") > 0, "{summary}");
    // The goal in base_link was refused; the robot went to the one after it.
    assert_eq!(count(" bad values"), 1, "{summary}");
    assert_eq!(stderr.matches("goal refused").count(), 1, "{stderr}");
    for kind in [
        "PointCloud2 refused",
        "oversized cloud refused",
        "Odometry refused",
    ] {
        assert_eq!(stderr.matches(kind).count(), 1, "{kind}:\n{stderr}");
    }
}

/// Contract: when the robot's odometry goes silent (its driver died) while it drives, the
/// agent sends a stop within the timeout (0.5 s) and nothing but stops after it, though
/// clouds still come: the guard must not drive on a pose that no longer moves.
#[test]
fn silent_odometry_stops_the_robot() {
    let o = drive(&Form {
        format: "rmw_zenoh",
        cmd_type: "Twist",
        attachment: "current",
        goal_frame: "odom",
        silence_odom_at_x: Some(0.5),
    });
    assert!(!o.reached);
    assert_eq!(o.moving_after_silence, 0, "{}", o.agent_stderr);
    assert!(o.stops_after_silence > 0, "{}", o.agent_stderr);
    assert!(
        o.agent_stderr.contains("1 sensor stalls"),
        "{}",
        o.agent_stderr
    );
}
