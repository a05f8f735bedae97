//! Reading recordings back: the channels of an MCAP file with their schemas and counts, and
//! the inputs and commands of each robot in order, rebuilt exactly, for replay.

use crate::records::{CommandRecord, LidarMetaRecord, PlannerAliveRecord, PlannerConfigRecord};
use crate::topics;
use crate::TrueObstacle;
use foxglove::messages::PointCloud;
use foxglove::Decode;
use protocol::{Goal, LidarFrame, Odometry};
use std::collections::{BTreeMap, HashMap};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// Not MCAP, or damaged.
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message does not parse as its channel says.
    #[error("channel {topic}, message at {log_time_ns} ns: {reason}")]
    Message {
        /// Channel.
        topic: String,
        /// Log time of the message.
        log_time_ns: u64,
        /// Why.
        reason: String,
    },
}

/// One channel of a recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelSummary {
    /// Topic.
    pub topic: String,
    /// Schema name ("" without a schema).
    pub schema_name: String,
    /// Schema encoding (`protobuf`, `jsonschema`).
    pub schema_encoding: String,
    /// Message encoding (`protobuf`, `json`).
    pub message_encoding: String,
    /// Messages on the channel.
    pub messages: u64,
}

/// The channels of a recording, by topic.
pub fn read_channels(mcap_bytes: &[u8]) -> Result<BTreeMap<String, ChannelSummary>, ReadError> {
    let mut out: BTreeMap<String, ChannelSummary> = BTreeMap::new();
    for message in mcap::MessageStream::new(mcap_bytes)? {
        let message = message?;
        let c = &message.channel;
        out.entry(c.topic.clone())
            .or_insert_with(|| ChannelSummary {
                topic: c.topic.clone(),
                schema_name: c.schema.as_ref().map_or(String::new(), |s| s.name.clone()),
                schema_encoding: c
                    .schema
                    .as_ref()
                    .map_or(String::new(), |s| s.encoding.clone()),
                message_encoding: c.message_encoding.clone(),
                messages: 0,
            })
            .messages += 1;
    }
    Ok(out)
}

/// A recorded input or output of one robot's planner.
#[derive(Clone, Debug, PartialEq)]
pub enum ReplayEvent {
    /// The planner configuration the run used.
    Config(PlannerConfigRecord),
    /// The planner started (true) or stopped.
    PlannerAlive(bool),
    /// A goal.
    Goal(Goal),
    /// Odometry.
    Odometry(Odometry),
    /// A lidar frame, rebuilt from its points and metadata.
    Lidar(LidarFrame),
    /// A command the planner sent.
    Command(CommandRecord),
}

impl ReplayEvent {
    /// Within one instant: configuration, goal, odometry, frame, then the command answering it.
    fn rank(&self) -> u8 {
        match self {
            ReplayEvent::Config(_) | ReplayEvent::PlannerAlive(_) => 0,
            ReplayEvent::Goal(_) => 1,
            ReplayEvent::Odometry(_) => 2,
            ReplayEvent::Lidar(_) => 3,
            ReplayEvent::Command(_) => 4,
        }
    }
}

fn parse_json<T: serde::de::DeserializeOwned>(
    topic: &str,
    log_time_ns: u64,
    data: &[u8],
) -> Result<T, ReadError> {
    serde_json::from_slice(data).map_err(|e| ReadError::Message {
        topic: topic.to_owned(),
        log_time_ns,
        reason: e.to_string(),
    })
}

fn cloud_points(cloud: &PointCloud) -> Option<Vec<[f32; 3]>> {
    let offset = |name: &str| {
        cloud
            .fields
            .iter()
            .find(|f| f.name == name)
            .map(|f| f.offset as usize)
    };
    let (x, y, z) = (offset("x")?, offset("y")?, offset("z")?);
    let stride = cloud.point_stride as usize;
    if stride < 12 || x.max(y).max(z) + 4 > stride {
        return None;
    }
    let value = |chunk: &[u8], o: usize| {
        let mut b = [0u8; 4];
        b.copy_from_slice(&chunk[o..o + 4]);
        f32::from_le_bytes(b)
    };
    Some(
        cloud
            .data
            .chunks_exact(stride)
            .map(|c| [value(c, x), value(c, y), value(c, z)])
            .collect(),
    )
}

/// Every robot's planner inputs and commands, ordered by log time (robot clock), then by
/// [`ReplayEvent`] kind within an instant; the key is the robot id.
pub fn read_replay_events(
    mcap_bytes: &[u8],
) -> Result<BTreeMap<String, Vec<(u64, ReplayEvent)>>, ReadError> {
    let mut events: BTreeMap<String, Vec<(u64, ReplayEvent)>> = BTreeMap::new();
    // Points and metadata of a frame arrive on two channels; joined by (robot, stamp).
    let mut clouds: HashMap<(String, u64), Vec<[f32; 3]>> = HashMap::new();
    let mut metas: HashMap<(String, u64), LidarMetaRecord> = HashMap::new();
    for message in mcap::MessageStream::new(mcap_bytes)? {
        let message = message?;
        let topic = message.channel.topic.as_str();
        let t = message.log_time;
        if topic == topics::PLANNER_CONFIG {
            let c: PlannerConfigRecord = parse_json(topic, t, &message.data)?;
            events
                .entry(c.robot_id.clone())
                .or_default()
                .push((t, ReplayEvent::Config(c)));
            continue;
        }
        let Some((robot, name)) = topic
            .strip_prefix('/')
            .and_then(|rest| rest.split_once('/'))
        else {
            continue;
        };
        let event = match name {
            "goal" => ReplayEvent::Goal(parse_json(topic, t, &message.data)?),
            "planner_alive" => {
                let a: PlannerAliveRecord = parse_json(topic, t, &message.data)?;
                ReplayEvent::PlannerAlive(a.alive)
            }
            "odom" => ReplayEvent::Odometry(parse_json(topic, t, &message.data)?),
            "cmd" => ReplayEvent::Command(parse_json(topic, t, &message.data)?),
            "lidar_meta" => {
                let meta: LidarMetaRecord = parse_json(topic, t, &message.data)?;
                metas.insert((robot.to_owned(), meta.stamp_robot_ns), meta);
                continue;
            }
            "lidar" => {
                let bad = |reason: String| ReadError::Message {
                    topic: topic.to_owned(),
                    log_time_ns: t,
                    reason,
                };
                let cloud =
                    PointCloud::decode(message.data.as_ref()).map_err(|e| bad(e.to_string()))?;
                let points = cloud_points(&cloud)
                    .ok_or_else(|| bad("no float x, y, z fields".to_owned()))?;
                clouds.insert((robot.to_owned(), t), points);
                continue;
            }
            _ => continue,
        };
        events.entry(robot.to_owned()).or_default().push((t, event));
    }
    for ((robot, stamp), meta) in metas {
        let Some(points) = clouds.remove(&(robot.clone(), stamp)) else {
            tracing::warn!(%robot, stamp, "lidar metadata without points: frame skipped");
            continue;
        };
        let frame = LidarFrame {
            robot_id: robot.clone(),
            seq: meta.seq,
            stamp_robot_ns: stamp,
            boot_id: 0,
            base_from_lidar: meta.base_from_lidar,
            points_lidar_m: points,
        };
        events
            .entry(robot)
            .or_default()
            .push((stamp, ReplayEvent::Lidar(frame)));
    }
    for list in events.values_mut() {
        // Stable: messages of one kind and instant keep their recorded order.
        list.sort_by_key(|(t, e)| (*t, e.rank()));
    }
    Ok(events)
}

/// The messages of some topics, read in one pass over a recording (decompressing it once).
#[derive(Debug, Default)]
pub struct TopicMessages(HashMap<String, Vec<(u64, Vec<u8>)>>);

impl TopicMessages {
    /// Every message on `wanted` topics, with its log time, in recorded order.
    pub fn read(mcap_bytes: &[u8], wanted: &[String]) -> Result<Self, ReadError> {
        let mut out: HashMap<String, Vec<(u64, Vec<u8>)>> =
            wanted.iter().map(|t| (t.clone(), Vec::new())).collect();
        for message in mcap::MessageStream::new(mcap_bytes)? {
            let message = message?;
            if let Some(list) = out.get_mut(&message.channel.topic) {
                list.push((message.log_time, message.data.into_owned()));
            }
        }
        Ok(Self(out))
    }

    fn of(&self, topic: &str) -> &[(u64, Vec<u8>)] {
        self.0.get(topic).map_or(&[], Vec::as_slice)
    }

    /// The messages of a JSON channel, parsed.
    pub fn json<T: serde::de::DeserializeOwned>(
        &self,
        topic: &str,
    ) -> Result<Vec<(u64, T)>, ReadError> {
        self.of(topic)
            .iter()
            .map(|(t, data)| Ok((*t, parse_json(topic, *t, data)?)))
            .collect()
    }

    /// The simulator's true obstacles over time (`/world/obstacles`, if it was read).
    pub fn world(&self) -> Result<Vec<(u64, Vec<TrueObstacle>)>, ReadError> {
        use foxglove::messages::SceneUpdate;
        let mut out = Vec::new();
        for (log_time_ns, data) in self.of(topics::WORLD_OBSTACLES) {
            let update = SceneUpdate::decode(data.as_slice()).map_err(|e| ReadError::Message {
                topic: topics::WORLD_OBSTACLES.to_owned(),
                log_time_ns: *log_time_ns,
                reason: e.to_string(),
            })?;
            let xy = |p: &Option<foxglove::messages::Pose>| {
                p.as_ref()
                    .and_then(|p| p.position.as_ref())
                    .map_or([0.0; 2], |v| [v.x, v.y])
            };
            let yaw = |p: &Option<foxglove::messages::Pose>| {
                p.as_ref()
                    .and_then(|p| p.orientation.as_ref())
                    .map_or(0.0, |q| {
                        (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                    })
            };
            let mut obstacles = Vec::new();
            for e in &update.entities {
                for c in &e.cylinders {
                    let size = c.size.unwrap_or_default();
                    obstacles.push(TrueObstacle::Circle {
                        centre_m: xy(&c.pose),
                        radius_m: size.x / 2.0,
                        height_m: size.z,
                    });
                }
                for c in &e.cubes {
                    let size = c.size.unwrap_or_default();
                    obstacles.push(TrueObstacle::Box {
                        centre_m: xy(&c.pose),
                        size_m: [size.x, size.y],
                        yaw_rad: yaw(&c.pose),
                        height_m: size.z,
                    });
                }
            }
            out.push((*log_time_ns, obstacles));
        }
        Ok(out)
    }
}
