//! `sim-bridge replay ROBOT.mcap` on a ROS 2 recording (rosbag2 MCAP, CDR): the robot's own
//! clouds, odometry and goals through the perception pipeline and the planner, frame by frame.

use offboard::{OdomHistory, PlannerConfig, RobotPlanner};
use protocol::{Goal, LidarFrame, Pose2, Pose3, Twist2};
use ros2::msgs::{self, PointCloud2, PoseStamped};
use ros2::{BagError, Ros2Config};
use serde::Serialize;
use std::fmt::Write as _;

/// What the planner made of one cloud.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameResult {
    /// Index of the cloud in the recording.
    pub frame: usize,
    /// Its log time, ns.
    pub log_time_ns: u64,
    /// Points kept.
    pub points: usize,
    /// Invalid (NaN, infinite) returns skipped.
    pub skipped_invalid: usize,
    /// The robot's pose at the cloud, odometry frame.
    pub pose: Pose2,
    /// The command the planner would have sent, base frame.
    pub velocity_base: Twist2,
    /// Obstacles it saw.
    pub obstacles: u32,
    /// Those obstacles, odometry frame: centre x, y and radius (m) of each wrapping circle,
    /// and its tracked velocity (m/s, zero until the track is trusted).
    pub obstacles_odom: Vec<ObstacleResult>,
    /// Smallest barrier value (m, > 0 outside every obstacle's margin).
    pub min_barrier: f64,
    /// Perception time for this cloud, us.
    pub perception_us: f64,
    /// QP time for this cloud, us.
    pub qp_us: f64,
    /// Why the cloud was not planned (it did not decode, or no odometry placed it).
    pub refused: Option<String>,
}

/// One obstacle the planner saw, odometry frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObstacleResult {
    /// Wrapping circle: centre x, y and radius, m.
    pub circle: [f64; 3],
    /// Tracked velocity, m/s.
    pub velocity_mps: [f64; 2],
    /// Track id.
    pub track_id: u64,
}

/// The replay of a ROS 2 recording.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Ros2Replay {
    /// The recording.
    pub recording: String,
    /// Its PointCloud2 topic.
    pub points_topic: String,
    /// Its Odometry topic.
    pub odom_topic: String,
    /// Its goal topic: each frame is planned for the last goal before it (or the one given).
    pub goal_topic: String,
    /// Clouds in the recording.
    pub clouds: usize,
    /// Odometry samples in the recording.
    pub odometry: usize,
    /// Goals in the recording.
    pub goals: usize,
    /// Clouds planned.
    pub planned: usize,
    /// Clouds refused (see each frame's `refused`).
    pub refused: usize,
    /// Perception + QP time per planned cloud, us: median.
    pub plan_us_p50: f64,
    /// The same, 99th percentile.
    pub plan_us_p99: f64,
    /// One entry per cloud.
    pub frames: Vec<FrameResult>,
}

impl Ros2Replay {
    /// Every cloud planned.
    pub fn complete(&self) -> bool {
        self.clouds > 0 && self.refused == 0
    }

    /// A few lines for people.
    pub fn human(&self) -> String {
        let mut out = format!(
            "replay of ROS 2 recording {}: {} clouds on {}, {} odometry on {}, {} goals on {}\n",
            self.recording,
            self.clouds,
            self.points_topic,
            self.odometry,
            self.odom_topic,
            self.goals,
            self.goal_topic
        );
        for f in &self.frames {
            let _ = match &f.refused {
                Some(why) => writeln!(out, "  frame {}: refused: {why}", f.frame),
                None => writeln!(
                    out,
                    "  frame {}: {} points, pose ({:.2}, {:.2}, {:.2}), {} obstacles, h {:.3}, command ({:.3}, {:.3}, {:.3}), {:.0} + {:.0} us",
                    f.frame, f.points, f.pose.x_m, f.pose.y_m, f.pose.yaw_rad, f.obstacles, f.min_barrier,
                    f.velocity_base.vx_mps, f.velocity_base.vy_mps, f.velocity_base.omega_radps,
                    f.perception_us, f.qp_us
                ),
            };
        }
        let _ = writeln!(
            out,
            "{} planned, {} refused; perception + QP p50 {:.0} us, p99 {:.0} us",
            self.planned, self.refused, self.plan_us_p50, self.plan_us_p99
        );
        out
    }
}

/// Whether `mcap_bytes` is a ROS 2 recording (CDR channels) rather than one of `run --record`.
pub fn is_ros2_recording(mcap_bytes: &[u8]) -> bool {
    record::read_channels(mcap_bytes)
        .map(|c| c.values().any(|ch| ch.message_encoding == "cdr"))
        .unwrap_or(false)
}

/// Plans every cloud of the recording with `planner` (the robot model and controller),
/// `ros2` (topics and lidar mount) and `goal_odom_m` if given instead of the recorded goals.
pub fn replay_ros2(
    name: &str,
    mcap_bytes: &[u8],
    ros2: &Ros2Config,
    planner: PlannerConfig,
    goal_odom_m: Option<[f64; 2]>,
) -> Result<Ros2Replay, BagError> {
    let clouds = ros2::read_topic::<PointCloud2>(
        mcap_bytes,
        &ros2.points_topic,
        &msgs::POINT_CLOUD2,
        ros2.max_cloud_bytes,
    )?;
    let odometry =
        ros2::read_topic::<msgs::Odometry>(mcap_bytes, &ros2.odom_topic, &msgs::ODOMETRY, 1 << 16)?;
    // A recording without goals is planned for the goal given (or for none).
    let goals = match ros2::read_topic::<PoseStamped>(
        mcap_bytes,
        &ros2.goal_topic,
        &msgs::POSE_STAMPED,
        1 << 16,
    ) {
        Ok(g) => g,
        Err(BagError::NoTopic { .. }) => Vec::new(),
        Err(e) => return Err(e),
    };
    // The robot's clock starts at the recording's first message.
    let t0 = clouds
        .first()
        .map(|m| m.log_time_ns)
        .into_iter()
        .chain(odometry.first().map(|m| m.log_time_ns))
        .min()
        .unwrap_or(0);
    let m = ros2.lidar_mount;
    let base_from_lidar = Pose3 {
        translation_m: [m[0], m[1], m[2]],
        rpy_rad: [m[3], m[4], m[5]],
    };
    let mut history = OdomHistory::default();
    let mut next_odom = 0;
    let mut next_goal = 0;
    let mut goal: Option<Goal> = goal_odom_m.map(|xy| Goal {
        robot_id: "ros2".into(),
        seq: 1,
        goal_odom_m: xy,
        tolerance_m: ros2.goal_tolerance_m,
    });
    let mut planner = RobotPlanner::new("ros2", planner, 1);
    let mut frames = Vec::with_capacity(clouds.len());
    for (i, cloud) in clouds.iter().enumerate() {
        let at = cloud.log_time_ns;
        while let Some(o) = odometry.get(next_odom).filter(|o| o.log_time_ns <= at) {
            if let Ok(o) = &o.message {
                let (p, q) = (o.pose.pose.position, o.pose.pose.orientation);
                let pose = Pose2 {
                    x_m: p.x,
                    y_m: p.y,
                    yaw_rad: q.yaw_rad(),
                };
                if [pose.x_m, pose.y_m, pose.yaw_rad]
                    .iter()
                    .all(|v| v.is_finite())
                {
                    history.push(odometry[next_odom].log_time_ns.saturating_sub(t0), pose);
                }
            }
            next_odom += 1;
        }
        while let Some(g) = goals.get(next_goal).filter(|g| g.log_time_ns <= at) {
            if let (Ok(g), None) = (&g.message, goal_odom_m) {
                goal = Some(Goal {
                    robot_id: "ros2".into(),
                    seq: next_goal as u64 + 1,
                    goal_odom_m: [g.pose.position.x, g.pose.position.y],
                    tolerance_m: ros2.goal_tolerance_m,
                });
            }
            next_goal += 1;
        }
        let mut result = FrameResult {
            frame: i,
            log_time_ns: at,
            points: 0,
            skipped_invalid: 0,
            pose: Pose2::default(),
            velocity_base: Twist2::default(),
            obstacles: 0,
            obstacles_odom: Vec::new(),
            min_barrier: f64::INFINITY,
            perception_us: 0.0,
            qp_us: 0.0,
            refused: None,
        };
        let points = match &cloud.message {
            Ok(c) => ros2::points(c, ros2.max_points).map_err(|e| e.to_string()),
            Err(e) => Err(e.to_string()),
        };
        let stamp = at.saturating_sub(t0);
        match (points, history.place(stamp)) {
            (Err(e), _) => result.refused = Some(e),
            (Ok(_), None) => result.refused = Some("no odometry before it".into()),
            (Ok(p), Some(pose)) => {
                result.points = p.points_m.len();
                result.skipped_invalid = p.skipped_invalid;
                let frame = LidarFrame {
                    robot_id: "ros2".into(),
                    seq: i as u64 + 1,
                    stamp_robot_ns: stamp,
                    boot_id: 0,
                    base_from_lidar,
                    points_lidar_m: p.points_m,
                };
                let out = planner.plan(&frame, &pose, goal.as_ref());
                let d = &out.command.diagnostics;
                result.pose = pose;
                result.velocity_base = out.command.velocity_base;
                result.obstacles = d.obstacles;
                result.obstacles_odom = out
                    .obstacles
                    .iter()
                    .map(|o| ObstacleResult {
                        circle: [o.circle.cx, o.circle.cy, o.circle.r],
                        velocity_mps: [o.velocity.x, o.velocity.y],
                        track_id: o.track_id,
                    })
                    .collect();
                result.min_barrier = d.min_barrier;
                result.perception_us = f64::from(d.perception_us);
                result.qp_us = f64::from(d.qp_us);
            }
        }
        frames.push(result);
    }
    let mut times: Vec<f64> = frames
        .iter()
        .filter(|f| f.refused.is_none())
        .map(|f| f.perception_us + f.qp_us)
        .collect();
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| {
        if times.is_empty() {
            0.0
        } else {
            times[((q * times.len() as f64).ceil() as usize).clamp(1, times.len()) - 1]
        }
    };
    let refused = frames.iter().filter(|f| f.refused.is_some()).count();
    Ok(Ros2Replay {
        recording: name.into(),
        points_topic: ros2.points_topic.clone(),
        odom_topic: ros2.odom_topic.clone(),
        goal_topic: ros2.goal_topic.clone(),
        clouds: clouds.len(),
        odometry: odometry.len(),
        goals: goals.len(),
        planned: frames.len() - refused,
        refused,
        plan_us_p50: pick(0.5),
        plan_us_p99: pick(0.99),
        frames,
    })
}
