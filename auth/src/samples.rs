//! The seal on Zenoh samples: a put carries its tag as attachment, a received sample is
//! believed by the tag in its attachment. One place for what every publisher and subscriber
//! of a signed message does.

use crate::{AuthError, Seal};
use zenoh::Wait;

impl Seal {
    /// Publishes `bytes` on `publisher` with this seal's tag as attachment (none unsigned).
    pub fn put(
        &self,
        publisher: &zenoh::pubsub::Publisher<'_>,
        bytes: Vec<u8>,
    ) -> zenoh::Result<()> {
        match self.attachment(publisher.key_expr().as_str(), &bytes) {
            Some(tag) => publisher.put(bytes).attachment(tag.to_vec()).wait(),
            None => publisher.put(bytes).wait(),
        }
    }

    /// Whether to believe `sample`, whose payload is `bytes`, by its key and attachment.
    pub fn admit_sample(
        &self,
        sample: &zenoh::sample::Sample,
        bytes: &[u8],
    ) -> Result<(), AuthError> {
        let tag = sample.attachment().map(|a| a.to_bytes());
        self.admit(sample.key_expr().as_str(), bytes, tag.as_deref())
    }
}
