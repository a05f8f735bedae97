//! The recorder: decodes wire messages from Zenoh (or takes the simulator's ground truth) and
//! logs them on Foxglove channels, which an MCAP file and a live WebSocket server both receive.

use crate::records::{
    any_object_schema, BarrierRecord, CommandRecord, LidarMetaRecord, PlannerAliveRecord,
    PlannerConfigRecord,
};
use crate::{frames, topics};
use foxglove::messages::{
    packed_element_field::NumericType, Color, CubePrimitive, CylinderPrimitive, FrameTransform,
    FrameTransforms, PackedElementField, PointCloud, Pose, PoseInFrame, Quaternion, SceneEntity,
    SceneUpdate, Timestamp, Vector3,
};
use foxglove::{
    Channel, Context, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel, Schema, WebSocketServerHandle,
};
use protocol::{
    decode, DecodeLimits, Goal, KeyScheme, LidarFrame, ObstacleList, Odometry, Pose3, RobotId,
    RobotStatus, Topic, VelocityCommand, WireMessage,
};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};

/// The wire topics a recorder subscribes to.
const RECORDED_TOPICS: [Topic; 6] = [
    Topic::Lidar,
    Topic::Odom,
    Topic::Cmd,
    Topic::Obstacles,
    Topic::Status,
    Topic::Goal,
];

/// Where a recorder sends what it logs.
#[derive(Clone, Debug, Default)]
pub struct RecorderOptions {
    /// An MCAP file to write (replaced if it exists).
    pub mcap: Option<PathBuf>,
    /// Serve live to Foxglove on 127.0.0.1 at this port (0 picks a free one).
    pub live_port: Option<u16>,
}

/// Why a recorder could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP file could not be created.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The Foxglove SDK failed (MCAP writer or WebSocket server).
    #[error("foxglove: {0}")]
    Foxglove(#[from] foxglove::FoxgloveError),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// What a recorder logged.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordingStats {
    /// Messages logged per channel topic.
    pub messages: BTreeMap<String, u64>,
    /// Wire messages that failed to decode (counted, not recorded).
    pub rejected: u64,
}

/// A true obstacle of the simulated world at one instant, world frame.
#[derive(Clone, Debug, PartialEq)]
pub enum TrueObstacle {
    /// A cylinder.
    Circle {
        /// Centre, m.
        centre_m: [f64; 2],
        /// Radius, m.
        radius_m: f64,
        /// Height, m.
        height_m: f64,
    },
    /// A box.
    Box {
        /// Centre, m.
        centre_m: [f64; 2],
        /// Size along its own x and y, m.
        size_m: [f64; 2],
        /// Rotation about z, rad.
        yaw_rad: f64,
        /// Height, m.
        height_m: f64,
    },
}

/// One robot's channels, created when its first message arrives.
struct RobotChannels {
    lidar: Channel<PointCloud>,
    pose: Channel<PoseInFrame>,
    obstacles: Channel<SceneUpdate>,
    json: HashMap<&'static str, Arc<RawChannel>>,
}

/// Logs a robot system's topics on Foxglove channels; see [`topics`] for the layout.
pub struct Recorder {
    context: Arc<Context>,
    mcap: Mutex<Option<McapWriterHandle<BufWriter<File>>>>,
    live: Mutex<Option<WebSocketServerHandle>>,
    tf: Channel<FrameTransforms>,
    world: Channel<SceneUpdate>,
    robots: Mutex<HashMap<String, Arc<RobotChannels>>>,
    other_json: Mutex<HashMap<String, Arc<RawChannel>>>,
    counts: Mutex<BTreeMap<String, u64>>,
    counted: Condvar,
    rejected: AtomicU64,
    /// The newest robot-clock stamp seen: the log time of messages that carry none.
    clock_ns: AtomicU64,
    limits: DecodeLimits,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn stamp(ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (ns % 1_000_000_000) as u32))
}

/// Rz(yaw) Ry(pitch) Rx(roll), the rotation of a `Pose3`, as Foxglove's quaternion.
fn quaternion_from_rpy([roll, pitch, yaw]: [f64; 3]) -> Quaternion {
    let q = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn pose(translation: [f64; 3], rpy: [f64; 3]) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: translation[0],
            y: translation[1],
            z: translation[2],
        }),
        orientation: Some(quaternion_from_rpy(rpy)),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn transform(t_ns: u64, parent: String, child: String, p: Pose3) -> FrameTransform {
    FrameTransform {
        timestamp: stamp(t_ns),
        parent_frame_id: parent,
        child_frame_id: child,
        translation: Some(Vector3 {
            x: p.translation_m[0],
            y: p.translation_m[1],
            z: p.translation_m[2],
        }),
        rotation: Some(quaternion_from_rpy(p.rpy_rad)),
    }
}

impl Recorder {
    /// Starts the sinks `options` asks for.
    pub fn start(options: &RecorderOptions) -> Result<Self, RecordError> {
        let context = Context::new();
        let mcap = match &options.mcap {
            Some(path) => {
                let file = File::create(path).map_err(|source| RecordError::File {
                    path: path.clone(),
                    source,
                })?;
                let write = McapWriteOptions::new().compression(Some(McapCompression::Lz4));
                Some(
                    context
                        .mcap_writer_with_options(write)
                        .create(BufWriter::new(file))?,
                )
            }
            None => None,
        };
        let live = match options.live_port {
            Some(port) => Some(
                context
                    .websocket_server()
                    .name("robot-safety")
                    .bind("127.0.0.1", port)
                    .start_blocking()?,
            ),
            None => None,
        };
        Ok(Self {
            tf: context.channel_builder(topics::TF).build(),
            world: context.channel_builder(topics::WORLD_OBSTACLES).build(),
            context,
            mcap: Mutex::new(mcap),
            live: Mutex::new(live),
            robots: Mutex::new(HashMap::new()),
            other_json: Mutex::new(HashMap::new()),
            counts: Mutex::new(BTreeMap::new()),
            counted: Condvar::new(),
            rejected: AtomicU64::new(0),
            clock_ns: AtomicU64::new(0),
            limits: DecodeLimits::default(),
        })
    }

    /// The live server's port, if one runs.
    pub fn live_port(&self) -> Option<u16> {
        lock(&self.live).as_ref().map(|s| s.port())
    }

    fn count(&self, topic: &str) {
        *lock(&self.counts).entry(topic.to_owned()).or_default() += 1;
        self.counted.notify_all();
    }

    fn advance_clock(&self, t_ns: u64) {
        self.clock_ns.fetch_max(t_ns, Ordering::Relaxed);
    }

    fn json_channel(&self, topic: &str, title: &str) -> Option<Arc<RawChannel>> {
        let mut map = lock(&self.other_json);
        if let Some(c) = map.get(topic) {
            return Some(c.clone());
        }
        let channel = self
            .context
            .channel_builder(topic)
            .message_encoding("json")
            .schema(Schema::new(title, "jsonschema", any_object_schema(title)))
            .build_raw()
            .inspect_err(|e| tracing::warn!(topic, error = %e, "channel not created"))
            .ok()?;
        map.insert(topic.to_owned(), channel.clone());
        Some(channel)
    }

    fn robot(&self, robot: &str) -> Arc<RobotChannels> {
        let mut map = lock(&self.robots);
        if let Some(c) = map.get(robot) {
            return c.clone();
        }
        let json = [
            ("lidar_meta", topics::lidar_meta(robot), "LidarMetaRecord"),
            ("odom", topics::odom(robot), "Odometry"),
            ("cmd", topics::cmd(robot), "CommandRecord"),
            ("barrier", topics::barrier(robot), "BarrierRecord"),
            ("tracks", topics::tracks(robot), "ObstacleList"),
            ("status", topics::status(robot), "RobotStatus"),
            ("goal", topics::goal(robot), "Goal"),
            ("truth", topics::truth(robot), "SimTruth"),
            (
                "planner_alive",
                topics::planner_alive(robot),
                "PlannerAliveRecord",
            ),
        ]
        .into_iter()
        .filter_map(|(name, topic, title)| Some((name, self.json_channel(&topic, title)?)))
        .collect();
        let channels = Arc::new(RobotChannels {
            lidar: self.context.channel_builder(topics::lidar(robot)).build(),
            pose: self.context.channel_builder(topics::pose(robot)).build(),
            obstacles: self
                .context
                .channel_builder(topics::obstacles(robot))
                .build(),
            json,
        });
        map.insert(robot.to_owned(), channels.clone());
        channels
    }

    fn log_raw(&self, channel: &RawChannel, t_ns: u64, value: &impl Serialize) {
        match serde_json::to_vec(value) {
            Ok(bytes) => {
                channel.log_with_meta(
                    &bytes,
                    PartialMetadata {
                        log_time: Some(t_ns),
                    },
                );
                self.count(channel.topic());
            }
            Err(e) => tracing::warn!(topic = channel.topic(), error = %e, "not recorded"),
        }
    }

    fn log_robot_json(&self, robot: &str, name: &str, t_ns: u64, value: &impl Serialize) {
        if let Some(channel) = self.robot(robot).json.get(name) {
            self.log_raw(channel, t_ns, value);
        }
    }

    /// Logs `value` as JSON on `topic` at `t_ns` (robot clock).
    pub fn log_json(&self, topic: &str, title: &str, t_ns: u64, value: &impl Serialize) {
        if let Some(channel) = self.json_channel(topic, title) {
            self.log_raw(&channel, t_ns, value);
        }
    }

    /// Records the planner configuration of `robot` (for replay).
    pub fn log_planner_config(&self, robot: &str, config: &impl Serialize) {
        match serde_json::to_value(config) {
            Ok(config) => self.log_json(
                topics::PLANNER_CONFIG,
                "PlannerConfigRecord",
                self.clock_ns.load(Ordering::Relaxed),
                &PlannerConfigRecord {
                    robot_id: robot.to_owned(),
                    config,
                },
            ),
            Err(e) => tracing::warn!(error = %e, "planner configuration not recorded"),
        }
    }

    /// Records the simulator's truth of one robot: its pose and anything serialisable.
    pub fn log_truth(&self, robot: &str, t_ns: u64, value: &impl Serialize) {
        self.advance_clock(t_ns);
        self.log_robot_json(robot, "truth", t_ns, value);
        // In the simulator each robot's odometry frame is the world frame.
        self.tf.log_with_time(
            &FrameTransforms {
                transforms: vec![transform(
                    t_ns,
                    frames::WORLD.into(),
                    frames::odom(robot),
                    Pose3::default(),
                )],
            },
            t_ns,
        );
        self.count(topics::TF);
    }

    /// Records the true obstacles of the simulated world.
    pub fn log_world(&self, t_ns: u64, obstacles: &[TrueObstacle]) {
        let entities = obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let mut e = SceneEntity {
                    timestamp: stamp(t_ns),
                    frame_id: frames::WORLD.into(),
                    id: format!("true-{i}"),
                    ..Default::default()
                };
                let grey = color(0.45, 0.45, 0.45, 0.9);
                match *o {
                    TrueObstacle::Circle {
                        centre_m,
                        radius_m,
                        height_m,
                    } => e.cylinders.push(CylinderPrimitive {
                        pose: pose([centre_m[0], centre_m[1], height_m / 2.0], [0.0; 3]),
                        size: Some(Vector3 {
                            x: 2.0 * radius_m,
                            y: 2.0 * radius_m,
                            z: height_m,
                        }),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color: grey,
                    }),
                    TrueObstacle::Box {
                        centre_m,
                        size_m,
                        yaw_rad,
                        height_m,
                    } => e.cubes.push(CubePrimitive {
                        pose: pose(
                            [centre_m[0], centre_m[1], height_m / 2.0],
                            [0.0, 0.0, yaw_rad],
                        ),
                        size: Some(Vector3 {
                            x: size_m[0],
                            y: size_m[1],
                            z: height_m,
                        }),
                        color: grey,
                    }),
                }
                e
            })
            .collect();
        self.world.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
            t_ns,
        );
        self.count(topics::WORLD_OBSTACLES);
    }

    fn decoded<M: WireMessage>(&self, key: &str, payload: &[u8]) -> Option<M> {
        match decode::<M>(payload, &self.limits) {
            Ok(m) => Some(m),
            Err(e) => {
                let n = self.rejected.fetch_add(1, Ordering::Relaxed);
                if n == 0 {
                    tracing::warn!(key, error = %e, "undecodable message not recorded (further ones counted only)");
                }
                None
            }
        }
    }

    /// Records one wire message published on `key`; keys outside `keys`' scheme, the
    /// simulator's hardware link and undecodable messages are skipped (the last counted).
    pub fn record_wire(&self, keys: &KeyScheme, key: &str, payload: &[u8]) {
        let Some((robot, topic)) = keys.parse(key) else {
            return;
        };
        match topic {
            Topic::Lidar => {
                if let Some(f) = self.decoded::<LidarFrame>(key, payload) {
                    self.record_lidar(&robot, &f);
                }
            }
            Topic::Odom => {
                if let Some(o) = self.decoded::<Odometry>(key, payload) {
                    self.record_odometry(&robot, &o);
                }
            }
            Topic::Cmd => {
                if let Some(c) = self.decoded::<VelocityCommand>(key, payload) {
                    self.record_command(&robot, &c);
                }
            }
            Topic::Obstacles => {
                if let Some(l) = self.decoded::<ObstacleList>(key, payload) {
                    self.record_obstacles(&robot, &l);
                }
            }
            Topic::Status => {
                if let Some(s) = self.decoded::<RobotStatus>(key, payload) {
                    self.advance_clock(s.stamp_robot_ns);
                    self.log_robot_json(robot.as_str(), "status", s.stamp_robot_ns, &s);
                }
            }
            Topic::Goal => {
                if let Some(g) = self.decoded::<Goal>(key, payload) {
                    let t = self.clock_ns.load(Ordering::Relaxed);
                    self.log_robot_json(robot.as_str(), "goal", t, &g);
                }
            }
            _ => {}
        }
    }

    /// Records a lidar frame: points for viewers, metadata for replay, the mount as a frame.
    pub fn record_lidar(&self, robot: &RobotId, f: &LidarFrame) {
        let r = robot.as_str();
        let t = f.stamp_robot_ns;
        self.advance_clock(t);
        let mut data = Vec::with_capacity(f.points_lidar_m.len() * 12);
        for p in &f.points_lidar_m {
            for c in p {
                data.extend_from_slice(&c.to_le_bytes());
            }
        }
        let field = |name: &str, offset| PackedElementField {
            name: name.into(),
            offset,
            r#type: NumericType::Float32 as i32,
        };
        let channels = self.robot(r);
        channels.lidar.log_with_time(
            &PointCloud {
                timestamp: stamp(t),
                frame_id: frames::lidar(r),
                pose: pose([0.0; 3], [0.0; 3]),
                point_stride: 12,
                fields: vec![field("x", 0), field("y", 4), field("z", 8)],
                data: data.into(),
            },
            t,
        );
        self.count(&topics::lidar(r));
        self.log_robot_json(
            r,
            "lidar_meta",
            t,
            &LidarMetaRecord {
                seq: f.seq,
                stamp_robot_ns: t,
                base_from_lidar: f.base_from_lidar,
                points: f.points_lidar_m.len() as u64,
            },
        );
        self.tf.log_with_time(
            &FrameTransforms {
                transforms: vec![transform(
                    t,
                    frames::base(r),
                    frames::lidar(r),
                    f.base_from_lidar,
                )],
            },
            t,
        );
        self.count(topics::TF);
    }

    /// Records odometry: exact JSON, a pose, and the odom -> base frame.
    pub fn record_odometry(&self, robot: &RobotId, o: &Odometry) {
        let r = robot.as_str();
        let t = o.stamp_robot_ns;
        self.advance_clock(t);
        self.log_robot_json(r, "odom", t, o);
        let p = o.odom_from_base;
        let base = Pose3 {
            translation_m: [p.x_m, p.y_m, 0.0],
            rpy_rad: [0.0, 0.0, p.yaw_rad],
        };
        self.robot(r).pose.log_with_time(
            &PoseInFrame {
                timestamp: stamp(t),
                frame_id: frames::odom(r),
                pose: pose(base.translation_m, base.rpy_rad),
            },
            t,
        );
        self.count(&topics::pose(r));
        self.tf.log_with_time(
            &FrameTransforms {
                transforms: vec![transform(t, frames::odom(r), frames::base(r), base)],
            },
            t,
        );
        self.count(topics::TF);
    }

    /// Records a command and its barrier figures, at the stamp of the frame it answers.
    pub fn record_command(&self, robot: &RobotId, c: &VelocityCommand) {
        let r = robot.as_str();
        let t = c.answers_stamp_robot_ns;
        let record = CommandRecord::from(c);
        self.log_robot_json(
            r,
            "barrier",
            t,
            &BarrierRecord {
                stamp_robot_ns: t,
                min_barrier: record.min_barrier,
                filter: record.filter,
                obstacles: record.obstacles,
            },
        );
        self.log_robot_json(r, "cmd", t, &record);
    }

    /// Records perceived obstacles: cylinders for viewers (remembered ones fainter), tracks.
    pub fn record_obstacles(&self, robot: &RobotId, list: &ObstacleList) {
        let r = robot.as_str();
        let t = list.stamp_robot_ns;
        self.log_robot_json(r, "tracks", t, list);
        let entities = list
            .obstacles
            .iter()
            .map(|o| SceneEntity {
                timestamp: stamp(t),
                frame_id: frames::odom(r),
                id: format!("track-{}", o.track_id),
                lifetime: Some(foxglove::messages::Duration::new(0, 200_000_000)),
                cylinders: vec![CylinderPrimitive {
                    pose: pose([o.centre_odom_m[0], o.centre_odom_m[1], 0.05], [0.0; 3]),
                    size: Some(Vector3 {
                        x: 2.0 * o.radius_m,
                        y: 2.0 * o.radius_m,
                        z: 0.1,
                    }),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: if o.remembered {
                        color(1.0, 0.6, 0.0, 0.3)
                    } else {
                        color(1.0, 0.2, 0.1, 0.5)
                    },
                }],
                ..Default::default()
            })
            .collect();
        self.robot(r).obstacles.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities,
            },
            t,
        );
        self.count(&topics::obstacles(r));
    }

    /// Records the recorded topics (lidar, odometry, commands, obstacles, status, goal) of
    /// every robot under `keys` that `session` receives, until the subscribers are dropped.
    pub fn subscribe(
        self: &Arc<Self>,
        session: &zenoh::Session,
        keys: &KeyScheme,
    ) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, RecordError> {
        self.subscribe_to(session, keys, |topic| keys.key_all_robots(topic))
    }

    /// As [`Recorder::subscribe`], for one robot only (the onboard agent's own recording).
    pub fn subscribe_robot(
        self: &Arc<Self>,
        session: &zenoh::Session,
        keys: &KeyScheme,
        robot: &RobotId,
    ) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, RecordError> {
        self.subscribe_to(session, keys, |topic| keys.key(robot, topic))
    }

    fn subscribe_to(
        self: &Arc<Self>,
        session: &zenoh::Session,
        keys: &KeyScheme,
        key_of: impl Fn(Topic) -> String,
    ) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, RecordError> {
        use zenoh::Wait;
        // A planner (re)starting: replay starts a fresh planner there, as the robot saw.
        let (me, scheme) = (self.clone(), keys.clone());
        let planners = session
            .liveliness()
            .declare_subscriber(key_of(Topic::AlivePlanner))
            .callback(move |sample| {
                if let Some((robot, _)) = scheme.parse(sample.key_expr().as_str()) {
                    let t = me.clock_ns.load(Ordering::Relaxed);
                    let alive = PlannerAliveRecord {
                        alive: sample.kind() == zenoh::sample::SampleKind::Put,
                    };
                    me.log_robot_json(robot.as_str(), "planner_alive", t, &alive);
                }
            })
            .wait()
            .map_err(|e| RecordError::Zenoh(e.to_string()))?;
        std::iter::once(Ok(planners))
            .chain(RECORDED_TOPICS.into_iter().map(|topic| {
                let (me, scheme) = (self.clone(), keys.clone());
                session
                    .declare_subscriber(key_of(topic))
                    .callback(move |sample| {
                        me.record_wire(
                            &scheme,
                            sample.key_expr().as_str(),
                            &sample.payload().to_bytes(),
                        )
                    })
                    .wait()
                    .map_err(|e| RecordError::Zenoh(e.to_string()))
            }))
            .collect()
    }

    /// Waits until `topic` has `n` messages or `timeout` passes; whether it got there.
    pub fn wait_for_count(&self, topic: &str, n: u64, timeout: std::time::Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        let mut counts = lock(&self.counts);
        loop {
            if counts.get(topic).copied().unwrap_or(0) >= n {
                return true;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return false;
            }
            counts = self
                .counted
                .wait_timeout(counts, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// What has been logged so far.
    pub fn stats(&self) -> RecordingStats {
        RecordingStats {
            messages: lock(&self.counts).clone(),
            rejected: self.rejected.load(Ordering::Relaxed),
        }
    }

    /// Closes the MCAP file (writing its index) and stops the live server.
    pub fn finish(&self) -> Result<RecordingStats, RecordError> {
        if let Some(mcap) = lock(&self.mcap).take() {
            mcap.close()?;
        }
        if let Some(live) = lock(&self.live).take() {
            // The handle's shutdown completes in the SDK's own runtime.
            drop(live.stop());
        }
        Ok(self.stats())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Err(e) = self.finish() {
            tracing::warn!(error = %e, "recording not closed cleanly");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_rotate_as_the_poses_do() {
        let half = std::f64::consts::FRAC_1_SQRT_2;
        let yaw = quaternion_from_rpy([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!(yaw.x.abs() < 1e-15 && yaw.y.abs() < 1e-15);
        assert!((yaw.z - half).abs() < 1e-15 && (yaw.w - half).abs() < 1e-15);
        let roll = quaternion_from_rpy([std::f64::consts::PI, 0.0, 0.0]);
        assert!((roll.x - 1.0).abs() < 1e-15 && roll.w.abs() < 1e-15);
    }
}
