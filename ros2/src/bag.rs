//! rosbag2 recordings in MCAP: the CDR messages of one topic, in log-time order, so a
//! robot's own bag can be run through the perception pipeline and the planner.

use crate::msgs::{CdrError, RosType};
use serde::de::DeserializeOwned;

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("no topic {topic:?} in the recording (it has {found})")]
    NoTopic { topic: String, found: String },
    #[error("topic {topic:?} carries {found:?} ({encoding}), not {wanted} in CDR")]
    WrongType {
        topic: String,
        found: String,
        encoding: String,
        wanted: &'static str,
    },
}

/// One message of the topic: its log time and what its bytes decoded to.
#[derive(Debug)]
pub struct BagMessage<T> {
    pub log_time_ns: u64,
    pub message: Result<T, CdrError>,
}

/// Every message on `topic`, which must carry `ty` in CDR; a message that does not decode
/// (or is over `limit` bytes) is kept as its error, so the caller counts it and goes on.
pub fn read_topic<T: DeserializeOwned>(
    mcap_bytes: &[u8],
    topic: &str,
    ty: &RosType,
    limit: usize,
) -> Result<Vec<BagMessage<T>>, BagError> {
    let mut out = Vec::new();
    let mut topics = std::collections::BTreeSet::new();
    for message in mcap::MessageStream::new(mcap_bytes)? {
        let message = message?;
        let c = &message.channel;
        topics.insert(c.topic.clone());
        if c.topic != topic {
            continue;
        }
        let schema = c.schema.as_ref().map_or("", |s| s.name.as_str());
        if schema != ty.name || c.message_encoding != "cdr" {
            return Err(BagError::WrongType {
                topic: topic.into(),
                found: schema.into(),
                encoding: c.message_encoding.clone(),
                wanted: ty.name,
            });
        }
        out.push(BagMessage {
            log_time_ns: message.log_time,
            message: crate::decode(&message.data, limit),
        });
    }
    if out.is_empty() && !topics.contains(topic) {
        return Err(BagError::NoTopic {
            topic: topic.into(),
            found: format!("{topics:?}"),
        });
    }
    out.sort_by_key(|m| m.log_time_ns);
    Ok(out)
}
