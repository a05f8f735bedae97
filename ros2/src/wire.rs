//! Where ROS 2 topics live on Zenoh and what rides with each sample: rmw_zenoh's data keys,
//! attachments and liveliness tokens, and zenoh-bridge-ros2dds' plain keys.

use crate::msgs::RosType;

/// How the robot's ROS 2 topics reach Zenoh.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// ROS 2 Jazzy and later with rmw_zenoh: `<domain>/<topic>/<type>/<hash>` keys, an
    /// attachment on every sample, liveliness tokens for the ROS graph.
    RmwZenoh,
    /// zenoh-bridge-ros2dds in front of a DDS robot: `[<namespace>/]<topic>`, raw CDR.
    Bridge,
}

/// Which attachment rmw_zenoh puts on a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AttachmentForm {
    /// rmw_zenoh 0.2.4 and later (Jazzy, Kilted): 33 bytes, sequence, timestamp, GID.
    Current,
    /// rmw_zenoh 0.2.0 to 0.2.3: the keyed form of 77 bytes.
    Keyed,
}

/// A topic name without its leading and trailing '/', as keys carry it.
pub fn strip_slashes(topic: &str) -> &str {
    let t = topic.strip_prefix('/').unwrap_or(topic);
    t.strip_suffix('/').unwrap_or(t)
}

/// A name chunk of a liveliness token: every '/' is '%', and an empty name is "%".
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".into()
    } else {
        name.replace('/', "%")
    }
}

/// The data key of `topic` carrying `ty`, as rmw_zenoh declares it (`hash` None: `*`, which
/// also matches a Humble peer's `TypeHashNotSupported`).
pub fn rmw_key(domain: u32, topic: &str, ty: &RosType, exact_hash: bool) -> String {
    format!(
        "{domain}/{}/{}/{}",
        strip_slashes(topic),
        ty.dds_name,
        if exact_hash { ty.hash } else { "*" }
    )
}

/// The key zenoh-bridge-ros2dds routes `topic` on.
pub fn bridge_key(namespace: &str, topic: &str) -> String {
    let ns = strip_slashes(namespace);
    if ns.is_empty() {
        strip_slashes(topic).to_owned()
    } else {
        format!("{ns}/{}", strip_slashes(topic))
    }
}

/// What an entity token says of its QoS, rmw_zenoh's `R:D:H,depth:DLs,DLns:LSs,LSns:LV,LLs,LLns`.
pub mod qos {
    /// rclcpp's default (reliable, volatile, keep last 10).
    pub const DEFAULT: &str = "::,10:,:,:,,";
    /// SensorDataQoS (best effort, volatile, keep last 5).
    pub const SENSOR_DATA: &str = "2::,5:,:,:,,";
}

/// Kinds of graph entities.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Entity {
    Publisher,
    Subscription,
}

/// The liveliness tokens that make a node and its topics visible to `ros2 node list` and
/// `ros2 topic list`/`info` on the robot.
#[derive(Clone, Debug)]
pub struct Graph {
    pub domain: u32,
    /// The session's Zenoh id, lowercase hex as Zenoh prints it.
    pub zid: String,
    pub namespace: String,
    pub node: String,
}

impl Graph {
    fn node_chunks(&self) -> String {
        let ns = strip_slashes(&self.namespace);
        let ns = if ns.is_empty() {
            "%".to_owned()
        } else {
            mangle(&format!("/{ns}"))
        };
        format!("%/{ns}/{}", mangle(&self.node))
    }

    /// The node's token (`NN`, node id 0).
    pub fn node_token(&self) -> String {
        format!(
            "@ros2_lv/{}/{}/0/0/NN/{}",
            self.domain,
            self.zid,
            self.node_chunks()
        )
    }

    /// An entity's token; `id` is unique in the node (1, 2, ...).
    pub fn entity_token(
        &self,
        id: u32,
        kind: Entity,
        topic: &str,
        ty: &RosType,
        qos: &str,
    ) -> String {
        let kind = match kind {
            Entity::Publisher => "MP",
            Entity::Subscription => "MS",
        };
        format!(
            "@ros2_lv/{}/{}/0/{id}/{kind}/{}/{}/{}/{}/{qos}",
            self.domain,
            self.zid,
            self.node_chunks(),
            mangle(&format!("/{}", strip_slashes(topic))),
            ty.dds_name,
            ty.hash
        )
    }
}

/// A publisher's GID as rmw_zenoh computes it: XXH3-128 of its liveliness token.
pub fn gid(token: &str) -> [u8; 16] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// What rides with each rmw_zenoh sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// Per publisher, from 1, +1 per sample.
    pub sequence: i64,
    /// Source time, ns since the UNIX epoch.
    pub timestamp_ns: i64,
    pub gid: [u8; 16],
}

const KEYED: [&str; 3] = ["sequence_number", "source_timestamp", "source_gid"];

impl Attachment {
    /// The bytes in `form`.
    pub fn encode(&self, form: AttachmentForm) -> Vec<u8> {
        let mut out = Vec::with_capacity(77);
        let key = |out: &mut Vec<u8>, k: &str| {
            out.push(k.len() as u8);
            out.extend_from_slice(k.as_bytes());
        };
        if form == AttachmentForm::Keyed {
            key(&mut out, KEYED[0]);
        }
        out.extend_from_slice(&self.sequence.to_le_bytes());
        if form == AttachmentForm::Keyed {
            key(&mut out, KEYED[1]);
        }
        out.extend_from_slice(&self.timestamp_ns.to_le_bytes());
        if form == AttachmentForm::Keyed {
            key(&mut out, KEYED[2]);
        }
        out.push(16);
        out.extend_from_slice(&self.gid);
        out
    }

    /// Reads either form (extra trailing bytes are tolerated, as rmw_zenoh does); None when
    /// neither parses.
    pub fn decode(bytes: &[u8]) -> Option<(Self, AttachmentForm)> {
        fn take<'a>(b: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
            let (head, tail) = (b.get(..n)?, b.get(n..)?);
            *b = tail;
            Some(head)
        }
        fn i64_le(b: &mut &[u8]) -> Option<i64> {
            Some(i64::from_le_bytes(take(b, 8)?.try_into().ok()?))
        }
        fn gid(b: &mut &[u8]) -> Option<[u8; 16]> {
            (take(b, 1)? == [16]).then_some(())?;
            take(b, 16)?.try_into().ok()
        }
        let keyed = |mut b: &[u8]| -> Option<Self> {
            let key = |b: &mut &[u8], k: &str| -> Option<()> {
                let n = *take(b, 1)?.first()? as usize;
                (take(b, n)? == k.as_bytes()).then_some(())
            };
            key(&mut b, KEYED[0])?;
            let sequence = i64_le(&mut b)?;
            key(&mut b, KEYED[1])?;
            let timestamp_ns = i64_le(&mut b)?;
            key(&mut b, KEYED[2])?;
            Some(Self {
                sequence,
                timestamp_ns,
                gid: gid(&mut b)?,
            })
        };
        if bytes.first() == Some(&15) && bytes.get(1..16) == Some(KEYED[0].as_bytes()) {
            return keyed(bytes).map(|a| (a, AttachmentForm::Keyed));
        }
        let mut b = bytes;
        let sequence = i64_le(&mut b)?;
        let timestamp_ns = i64_le(&mut b)?;
        Some((
            Self {
                sequence,
                timestamp_ns,
                gid: gid(&mut b)?,
            },
            AttachmentForm::Current,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{POINT_CLOUD2, TWIST};

    #[test]
    fn keys_are_rmw_zenohs_and_the_bridges() {
        assert_eq!(
            rmw_key(0, "/cmd_vel", &TWIST, true),
            "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
        );
        assert_eq!(
            rmw_key(3, "/robot1/points/", &POINT_CLOUD2, false),
            "3/robot1/points/sensor_msgs::msg::dds_::PointCloud2_/*"
        );
        assert_eq!(bridge_key("", "/cmd_vel"), "cmd_vel");
        assert_eq!(bridge_key("/bot1", "/odom"), "bot1/odom");
    }

    #[test]
    fn tokens_mangle_names_as_rmw_zenoh_does() {
        let g = Graph {
            domain: 0,
            zid: "a1b2".into(),
            namespace: "/".into(),
            node: "agent".into(),
        };
        assert_eq!(g.node_token(), "@ros2_lv/0/a1b2/0/0/NN/%/%/agent");
        assert_eq!(
            g.entity_token(3, Entity::Publisher, "/cmd_vel", &TWIST, qos::DEFAULT),
            "@ros2_lv/0/a1b2/0/3/MP/%/%/agent/%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a/::,10:,:,:,,"
        );
        let ns = Graph {
            namespace: "/robot1".into(),
            ..g
        };
        assert_eq!(ns.node_token(), "@ros2_lv/0/a1b2/0/0/NN/%/%robot1/agent");
    }

    #[test]
    fn the_attachment_is_the_33_bytes_of_the_reference_example() {
        let gid: [u8; 16] = [
            0x50, 0x1f, 0x50, 0x5b, 0x57, 0x06, 0x35, 0xc3, 0x77, 0xd1, 0xc2, 0x87, 0x02, 0xbe,
            0xef, 0x0e,
        ];
        let a = Attachment {
            sequence: 1,
            timestamp_ns: 1_750_000_000_123_456_789,
            gid,
        };
        let bytes = a.encode(AttachmentForm::Current);
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex,
            "010000000000000015cd4a6cba3f491810501f505b570635c377d1c28702beef0e"
        );
        assert_eq!(
            Attachment::decode(&bytes),
            Some((a, AttachmentForm::Current))
        );
        let keyed = a.encode(AttachmentForm::Keyed);
        assert_eq!(keyed.len(), 77);
        assert_eq!(Attachment::decode(&keyed), Some((a, AttachmentForm::Keyed)));
        // Trailing bytes are tolerated; short or wrong GID lengths are not.
        let mut long = bytes.clone();
        long.push(9);
        assert_eq!(
            Attachment::decode(&long),
            Some((a, AttachmentForm::Current))
        );
        assert_eq!(Attachment::decode(&bytes[..32]), None);
        let mut odd = bytes.clone();
        odd[16] = 15;
        assert_eq!(Attachment::decode(&odd), None);
        assert_eq!(Attachment::decode(&keyed[..70]), None);
    }
}
