//! `RobotIo` for a ROS 2 robot reached over Zenoh, without ROS: PointCloud2 and Odometry in,
//! Twist or TwistStamped out, goals from a PoseStamped topic, in rmw_zenoh's or the bridge's form.

use crate::io::{Actuation, RobotIo, RobotIoError, RobotTick};
use protocol::Twist2;
use protocol::{Goal, KeyScheme, LidarFrame, Odometry, Pose2, Pose3, RefusalLog, RobotId, Topic};
use ros2::msgs::{self, RosType};
use ros2::wire::{self, Entity, Graph};
use ros2::{CmdType, Format, Ros2Config};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Wait;

/// What arrived from the robot's ROS 2 topics, and what was refused, since the agent started.
#[derive(Debug, Default)]
pub struct Ros2Counters {
    /// Clouds turned into lidar frames.
    pub clouds: AtomicU64,
    /// Odometry samples believed.
    pub odometry: AtomicU64,
    /// Goals forwarded to the planner.
    pub goals: AtomicU64,
    /// Commands published on the cmd topic.
    pub commands: AtomicU64,
    /// Samples that did not decode as their topic's type (malformed CDR, another type).
    pub malformed: AtomicU64,
    /// Clouds over `max_cloud_bytes` or `max_points`.
    pub oversized: AtomicU64,
    /// Clouds without float x, y, z or whose layout does not fit their data.
    pub bad_layout: AtomicU64,
    /// NaN or infinite returns skipped.
    pub invalid_points: AtomicU64,
    /// Odometry or goals with non-finite values, or goals in a frame other than odometry's.
    pub refused_values: AtomicU64,
    /// Clouds that were replaced by a newer one before a tick took them.
    pub clouds_replaced: AtomicU64,
    /// Times odometry or clouds went silent past their timeout and the robot was stopped.
    pub sensor_stalls: AtomicU64,
}

impl Ros2Counters {
    /// Every refused sample.
    pub fn refused(&self) -> u64 {
        [
            &self.malformed,
            &self.oversized,
            &self.bad_layout,
            &self.refused_values,
        ]
        .iter()
        .map(|c| c.load(Ordering::Relaxed))
        .sum()
    }
}

/// The newest data from the robot, as the next tick takes it.
#[derive(Default)]
struct Inbox {
    /// Pose in the odometry frame and velocity in the base frame, with the odometry frame id.
    odom: Option<(Pose2, Twist2, String)>,
    /// Points (lidar frame) and when they arrived (agent clock, ns).
    cloud: Option<(Vec<[f32; 3]>, u64)>,
    /// When the newest odometry and the newest cloud arrived (agent clock, ns).
    odom_at_ns: u64,
    cloud_at_ns: Option<u64>,
}

type InboxCell = Arc<(Mutex<Inbox>, Condvar)>;

fn lock(cell: &InboxCell) -> MutexGuard<'_, Inbox> {
    cell.0.lock().unwrap_or_else(|p| p.into_inner())
}

/// Logs a refusal the first time of its kind, then once per 10 s.
struct Refusals {
    malformed: RefusalLog,
    oversized: RefusalLog,
    layout: RefusalLog,
    values: RefusalLog,
}

impl Refusals {
    fn new() -> Self {
        Self {
            malformed: RefusalLog::default(),
            oversized: RefusalLog::default(),
            layout: RefusalLog::default(),
            values: RefusalLog::default(),
        }
    }
}

fn log_refusal(log: &RefusalLog, topic: &str, what: &str, error: &dyn std::fmt::Display) {
    if let Some(left_out) = log.note(Instant::now()) {
        tracing::warn!(topic, %error, left_out, "{what} refused (logged once per 10 s)");
    }
}

/// The ROS 2 robot I/O of one agent.
pub struct Ros2Io {
    robot_id: RobotId,
    config: Ros2Config,
    start: Instant,
    period: Duration,
    next_tick_at: Instant,
    tick: u64,
    lidar_seq: u64,
    inbox: InboxCell,
    cmd_pub: zenoh::pubsub::Publisher<'static>,
    cmd_gid: [u8; 16],
    cmd_seq: i64,
    last_cmd: Option<(Instant, Twist2)>,
    /// The topic gone silent, while the robot is stopped for it.
    stalled_on: Option<String>,
    counters: Arc<Ros2Counters>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

fn now_ns(start: Instant) -> u64 {
    start.elapsed().as_nanos() as u64
}

fn system_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl Ros2Io {
    /// Subscribes the robot's cloud, odometry and goal topics, declares its command
    /// publisher (and, in rmw_zenoh form, the graph tokens); goals go to the planner on
    /// `keys`, sealed with `goal_seal` (the operator's key in a signed deployment).
    pub fn new(
        session: &zenoh::Session,
        keys: &KeyScheme,
        robot_id: &RobotId,
        config: Ros2Config,
        goal_seal: auth::Seal,
    ) -> Result<Self, RobotIoError> {
        let t = |e: zenoh::Error| RobotIoError::Transport(e.to_string());
        let key = |topic: &str, ty: &RosType, exact: bool| match config.format {
            Format::RmwZenoh => wire::rmw_key(config.domain, topic, ty, exact),
            Format::Bridge => wire::bridge_key(&config.bridge_namespace, topic),
        };
        let cmd_type = match config.cmd_type {
            CmdType::Twist => msgs::TWIST,
            CmdType::TwistStamped => msgs::TWIST_STAMPED,
        };
        let start = Instant::now();
        let inbox: InboxCell = Arc::default();
        let counters = Arc::new(Ros2Counters::default());
        // Each topic logs its own refusals once per kind.
        let refusals = || Arc::new(Refusals::new());
        let mut subscribers = Vec::new();

        let (cell, c, r, cfg) = (inbox.clone(), counters.clone(), refusals(), config.clone());
        subscribers.push(
            session
                .declare_subscriber(key(&config.points_topic, &msgs::POINT_CLOUD2, false))
                .callback(move |sample| on_cloud(&sample, &cfg, start, &cell, &c, &r))
                .wait()
                .map_err(t)?,
        );
        let (cell, c, r, topic) = (
            inbox.clone(),
            counters.clone(),
            refusals(),
            config.odom_topic.clone(),
        );
        subscribers.push(
            session
                .declare_subscriber(key(&config.odom_topic, &msgs::ODOMETRY, false))
                .callback(move |sample| on_odometry(&sample, &topic, start, &cell, &c, &r))
                .wait()
                .map_err(t)?,
        );
        let goal_pub = session
            .declare_publisher(keys.key(robot_id, Topic::Goal))
            .wait()
            .map_err(t)?;
        let (cell, c, r, rid) = (
            inbox.clone(),
            counters.clone(),
            refusals(),
            robot_id.clone(),
        );
        let (topic, tolerance) = (config.goal_topic.clone(), config.goal_tolerance_m);
        let as_odom = config.goal_frames_as_odom.clone();
        let taken_as_odom = RefusalLog::default();
        let goal_seq = AtomicU64::new(0);
        subscribers.push(
            session
                .declare_subscriber(key(&config.goal_topic, &msgs::POSE_STAMPED, false))
                .callback(move |sample| {
                    let frames = GoalFrames {
                        as_odom: &as_odom,
                        noted: &taken_as_odom,
                    };
                    let Some(xy) = goal_of(&sample, &topic, &frames, &cell, &c, &r) else {
                        return;
                    };
                    let goal = Goal {
                        robot_id: rid.to_string(),
                        seq: goal_seq.fetch_add(1, Ordering::Relaxed) + 1,
                        goal_odom_m: xy,
                        tolerance_m: tolerance,
                    };
                    match goal_seal.put(&goal_pub, protocol::encode(&goal)) {
                        Ok(()) => {
                            c.goals.fetch_add(1, Ordering::Relaxed);
                            tracing::info!(
                                x = xy[0],
                                y = xy[1],
                                "goal from {topic} sent to the planner"
                            );
                        }
                        Err(e) => tracing::warn!(error = %e, "goal not sent"),
                    }
                })
                .wait()
                .map_err(t)?,
        );

        let cmd_key = key(&config.cmd_topic, &cmd_type, true);
        let cmd_pub = session
            .declare_publisher(cmd_key)
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(t)?;
        let mut tokens = Vec::new();
        let mut cmd_gid = [0u8; 16];
        if config.format == Format::RmwZenoh {
            let graph = Graph {
                domain: config.domain,
                zid: session.zid().to_string(),
                namespace: config.namespace.clone(),
                node: config.node_name.clone(),
            };
            let cmd_token = graph.entity_token(
                4,
                Entity::Publisher,
                &config.cmd_topic,
                &cmd_type,
                wire::qos::DEFAULT,
            );
            cmd_gid = wire::gid(&cmd_token);
            for token in [
                graph.node_token(),
                graph.entity_token(
                    1,
                    Entity::Subscription,
                    &config.points_topic,
                    &msgs::POINT_CLOUD2,
                    wire::qos::SENSOR_DATA,
                ),
                graph.entity_token(
                    2,
                    Entity::Subscription,
                    &config.odom_topic,
                    &msgs::ODOMETRY,
                    wire::qos::DEFAULT,
                ),
                graph.entity_token(
                    3,
                    Entity::Subscription,
                    &config.goal_topic,
                    &msgs::POSE_STAMPED,
                    wire::qos::DEFAULT,
                ),
                cmd_token,
            ] {
                tokens.push(
                    session
                        .liveliness()
                        .declare_token(token)
                        .wait()
                        .map_err(t)?,
                );
            }
        }
        let period = Duration::from_secs_f64(1.0 / config.control_rate_hz);
        Ok(Self {
            robot_id: robot_id.clone(),
            config,
            start,
            period,
            next_tick_at: Instant::now() + period,
            tick: 0,
            lidar_seq: 0,
            inbox,
            cmd_pub,
            cmd_gid,
            cmd_seq: 0,
            last_cmd: None,
            stalled_on: None,
            counters,
            _subscribers: subscribers,
            _tokens: tokens,
        })
    }

    /// A sensor went silent: the robot gets a stop, and no tick runs until it speaks again
    /// (the guard must not drive on a pose that no longer moves, or on an old scan).
    fn stalled(&mut self, topic: &str, now: Instant) -> Result<Option<RobotTick>, RobotIoError> {
        self.next_tick_at = now + self.period;
        if self.stalled_on.is_none() {
            self.counters.sensor_stalls.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(
                topic,
                "no data within its timeout: the robot is stopped until it comes back"
            );
            self.stalled_on = Some(topic.to_owned());
        }
        if self.last_cmd.is_none_or(|(_, v)| v != Twist2::default()) {
            self.publish(Twist2::default())?;
            self.last_cmd = Some((now, Twist2::default()));
        }
        // Wait a period before asking again, as a tick would.
        std::thread::sleep(self.period);
        Ok(None)
    }

    /// What arrived and what was refused so far.
    pub fn counters(&self) -> Arc<Ros2Counters> {
        self.counters.clone()
    }

    fn base_from_lidar(&self) -> Pose3 {
        let m = self.config.lidar_mount;
        Pose3 {
            translation_m: [m[0], m[1], m[2]],
            rpy_rad: [m[3], m[4], m[5]],
        }
    }

    /// Publishes `velocity` on the cmd topic in the configured type and form.
    fn publish(&mut self, velocity: Twist2) -> Result<(), RobotIoError> {
        let twist = msgs::Twist {
            linear: msgs::Vector3 {
                x: velocity.vx_mps,
                y: velocity.vy_mps,
                z: 0.0,
            },
            angular: msgs::Vector3 {
                x: 0.0,
                y: 0.0,
                z: velocity.omega_radps,
            },
        };
        let stamp = system_ns();
        let bytes = match self.config.cmd_type {
            CmdType::Twist => ros2::encode(&twist),
            CmdType::TwistStamped => ros2::encode(&msgs::TwistStamped {
                header: msgs::Header {
                    stamp: msgs::Time {
                        sec: (stamp / 1_000_000_000) as i32,
                        nanosec: (stamp % 1_000_000_000) as u32,
                    },
                    frame_id: self.config.cmd_frame_id.clone(),
                },
                twist,
            }),
        };
        self.cmd_seq += 1;
        let put = self.cmd_pub.put(bytes);
        let put = match self.config.format {
            Format::RmwZenoh => put.attachment(
                wire::Attachment {
                    sequence: self.cmd_seq,
                    timestamp_ns: stamp,
                    gid: self.cmd_gid,
                }
                .encode(self.config.attachment),
            ),
            Format::Bridge => put,
        };
        put.wait()
            .map_err(|e| RobotIoError::Transport(e.to_string()))?;
        self.counters.commands.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

impl RobotIo for Ros2Io {
    /// A tick at the control rate, or at once when a cloud arrives (so a frame leaves
    /// within microseconds of its cloud); none before the first odometry.
    fn next_tick(&mut self) -> Result<Option<RobotTick>, RobotIoError> {
        let deadline = self
            .next_tick_at
            .min(Instant::now() + Duration::from_millis(100));
        let mut inbox = lock(&self.inbox);
        while inbox.cloud.is_none() || inbox.odom.is_none() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            inbox = self
                .inbox
                .1
                .wait_timeout(inbox, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        let now = Instant::now();
        let Some((pose, velocity)) = inbox.odom.as_ref().map(|(p, v, _)| (*p, *v)) else {
            return Ok(None);
        };
        let t = now_ns(self.start);
        let age_s = |at: u64| t.saturating_sub(at) as f64 * 1e-9;
        let silent = if age_s(inbox.odom_at_ns) > self.config.odom_timeout_s {
            Some(self.config.odom_topic.clone())
        } else {
            inbox
                .cloud_at_ns
                .filter(|at| age_s(*at) > self.config.cloud_timeout_s)
                .map(|_| self.config.points_topic.clone())
        };
        if let Some(topic) = silent {
            drop(inbox);
            return self.stalled(&topic, now);
        }
        self.stalled_on = None;
        let cloud = if now >= self.next_tick_at {
            inbox.cloud.take()
        } else {
            match inbox.cloud.take() {
                Some(c) => Some(c),
                None => return Ok(None),
            }
        };
        drop(inbox);
        if now >= self.next_tick_at {
            // Periodic ticks keep their phase; a late tick does not make up missed ones.
            self.next_tick_at += self.period;
            if self.next_tick_at < now {
                self.next_tick_at = now + self.period;
            }
        }
        self.tick += 1;
        let stamp_robot_ns = now_ns(self.start);
        let lidar = cloud.map(|(points, _received_ns)| {
            self.lidar_seq += 1;
            LidarFrame {
                robot_id: self.robot_id.to_string(),
                seq: self.lidar_seq,
                stamp_robot_ns,
                boot_id: 0,
                base_from_lidar: self.base_from_lidar(),
                points_lidar_m: points,
            }
        });
        Ok(Some(RobotTick {
            tick: self.tick,
            stamp_robot_ns,
            odometry: Odometry {
                robot_id: self.robot_id.to_string(),
                seq: self.tick,
                stamp_robot_ns,
                boot_id: 0,
                odom_from_base: pose,
                velocity_base: velocity,
            },
            lidar,
            lockstep: false,
            final_tick: false,
        }))
    }

    /// Sends the tick's velocity at the command rate, and a stop at once.
    fn apply(&mut self, _tick: u64, actuation: &Actuation) -> Result<(), RobotIoError> {
        let v = actuation.velocity_base;
        let stop = Twist2::default();
        let due = match (self.last_cmd, self.config.cmd_rate_hz) {
            (None, _) | (Some(_), None) => true,
            (Some((at, last)), Some(rate)) => {
                at.elapsed().as_secs_f64() >= 1.0 / rate || (v == stop && last != stop)
            }
        };
        if due {
            self.publish(v)?;
            self.last_cmd = Some((Instant::now(), v));
        }
        Ok(())
    }
}

impl Drop for Ros2Io {
    /// The base keeps its last command until its own timeout: leave it a stop.
    fn drop(&mut self) {
        for _ in 0..3 {
            if self.publish(Twist2::default()).is_err() {
                break;
            }
        }
    }
}

fn on_cloud(
    sample: &Sample,
    config: &Ros2Config,
    start: Instant,
    inbox: &InboxCell,
    counters: &Ros2Counters,
    refusals: &Refusals,
) {
    let topic = config.points_topic.as_str();
    let bytes = sample.payload().to_bytes();
    if bytes.len() > config.max_cloud_bytes {
        counters.oversized.fetch_add(1, Ordering::Relaxed);
        let e = format!(
            "{} bytes, over max_cloud_bytes {}",
            bytes.len(),
            config.max_cloud_bytes
        );
        return log_refusal(&refusals.oversized, topic, "oversized cloud", &e);
    }
    let cloud = match ros2::decode_cloud(&bytes, config.max_cloud_bytes) {
        Ok(c) => c,
        Err(e) => {
            counters.malformed.fetch_add(1, Ordering::Relaxed);
            return log_refusal(&refusals.malformed, topic, "PointCloud2", &e);
        }
    };
    let points = match ros2::points_of(&cloud.view(), config.max_points) {
        Ok(p) => p,
        Err(e @ ros2::CloudError::TooManyPoints { .. }) => {
            counters.oversized.fetch_add(1, Ordering::Relaxed);
            return log_refusal(&refusals.oversized, topic, "oversized cloud", &e);
        }
        Err(e) => {
            counters.bad_layout.fetch_add(1, Ordering::Relaxed);
            return log_refusal(&refusals.layout, topic, "cloud layout", &e);
        }
    };
    counters
        .invalid_points
        .fetch_add(points.skipped_invalid as u64, Ordering::Relaxed);
    counters.clouds.fetch_add(1, Ordering::Relaxed);
    let mut held = lock(inbox);
    if held.cloud.is_some() {
        counters.clouds_replaced.fetch_add(1, Ordering::Relaxed);
    }
    let at = now_ns(start);
    held.cloud = Some((points.points_m, at));
    held.cloud_at_ns = Some(at);
    drop(held);
    inbox.1.notify_all();
}

fn on_odometry(
    sample: &Sample,
    topic: &str,
    start: Instant,
    inbox: &InboxCell,
    counters: &Ros2Counters,
    refusals: &Refusals,
) {
    let odom: msgs::Odometry = match ros2::decode(&sample.payload().to_bytes(), 1 << 16) {
        Ok(o) => o,
        Err(e) => {
            counters.malformed.fetch_add(1, Ordering::Relaxed);
            return log_refusal(&refusals.malformed, topic, "Odometry", &e);
        }
    };
    let (p, q, tw) = (
        odom.pose.pose.position,
        odom.pose.pose.orientation,
        odom.twist.twist,
    );
    let pose = Pose2 {
        x_m: p.x,
        y_m: p.y,
        yaw_rad: q.yaw_rad(),
    };
    let velocity = Twist2 {
        vx_mps: tw.linear.x,
        vy_mps: tw.linear.y,
        omega_radps: tw.angular.z,
    };
    let values = [
        pose.x_m,
        pose.y_m,
        pose.yaw_rad,
        velocity.vx_mps,
        velocity.vy_mps,
        velocity.omega_radps,
    ];
    if values.iter().any(|v| !v.is_finite()) {
        counters.refused_values.fetch_add(1, Ordering::Relaxed);
        return log_refusal(
            &refusals.values,
            topic,
            "Odometry",
            &"a non-finite pose or twist",
        );
    }
    counters.odometry.fetch_add(1, Ordering::Relaxed);
    let mut held = lock(inbox);
    held.odom = Some((pose, velocity, odom.header.frame_id));
    held.odom_at_ns = now_ns(start);
}

/// The goal's position in the odometry frame, if it is one the agent can believe.
/// Which goal frames are believed besides the odometry's, and the note that one was.
struct GoalFrames<'a> {
    as_odom: &'a [String],
    noted: &'a RefusalLog,
}

fn goal_of(
    sample: &Sample,
    topic: &str,
    frames: &GoalFrames<'_>,
    inbox: &InboxCell,
    counters: &Ros2Counters,
    refusals: &Refusals,
) -> Option<[f64; 2]> {
    let goal: msgs::PoseStamped = match ros2::decode(&sample.payload().to_bytes(), 1 << 16) {
        Ok(g) => g,
        Err(e) => {
            counters.malformed.fetch_add(1, Ordering::Relaxed);
            log_refusal(&refusals.malformed, topic, "PoseStamped", &e);
            return None;
        }
    };
    let xy = [goal.pose.position.x, goal.pose.position.y];
    if xy.iter().any(|v| !v.is_finite()) {
        counters.refused_values.fetch_add(1, Ordering::Relaxed);
        log_refusal(&refusals.values, topic, "goal", &"a non-finite position");
        return None;
    }
    // Without TF the agent knows one frame: odometry's. A goal in another frame would send
    // the robot somewhere else, unless that frame is the odometry's under another name
    // (`map` on a robot without localization, what RViz sends by default).
    let odom_frame = lock(inbox).odom.as_ref().map(|o| o.2.clone());
    let frame = &goal.header.frame_id;
    if let Some(odom_frame) = odom_frame {
        if !frame.is_empty() && *frame != odom_frame {
            if !frames.as_odom.contains(frame) {
                counters.refused_values.fetch_add(1, Ordering::Relaxed);
                let e = format!("frame {frame:?}, not the odometry frame {odom_frame:?} (goal_frames_as_odom lists the frames taken as it)");
                log_refusal(&refusals.values, topic, "goal", &e);
                return None;
            }
            if let Some(left_out) = frames.noted.note(Instant::now()) {
                tracing::warn!(topic, frame = %frame, odom_frame = %odom_frame, left_out, "goal taken in odometry coordinates (goal_frames_as_odom; the agent has no TF)");
            }
        }
    }
    Some(xy)
}
