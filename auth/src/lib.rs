//! End-to-end message authentication: an HMAC-SHA256 tag over a message's key expression and
//! encoded bytes, carried in the Zenoh sample's attachment, and the keys that make and check it.
//!
//! A tag binds the bytes to the key they were published on (which names the robot and the
//! topic), so no hop in between (a router, a planner's listener, a user allowed on the
//! transport) can forge, alter or redirect a message without the key. Who holds which key:
//! the planner signs commands (`planner.key`), the robot signs its odometry and lidar
//! (`robot.key`), the operator signs goals (`operator.key`); a robot's own file
//! (`planner-<robot>.key`, `robot-<robot>.key`) takes precedence over the shared one.
#![warn(missing_docs)]

mod samples;

use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// First byte of every tag: the scheme (1: HMAC-SHA256 over [`DOMAIN`], key expression and
/// payload). A receiver refuses schemes it does not know.
pub const TAG_SCHEME_HMAC_SHA256: u8 = 1;
/// Bytes in a tag: the scheme byte and the 32-byte MAC.
pub const TAG_LEN: usize = 1 + 32;
/// Bytes in a key.
pub const KEY_BYTES: usize = 32;
/// What every MAC input starts with, so a tag made here means nothing to any other protocol.
pub const DOMAIN: &[u8] = b"cbf-zenoh message v1\0";

/// Why a key could not be had.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file is missing or unreadable.
    #[error("key file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What reading it said.
        source: std::io::Error,
    },
    /// The file does not hold 64 hex digits.
    #[error("key file {path}: {reason} (a key is {KEY_BYTES} bytes as 64 hex digits; scripts/make-credentials.sh writes them)")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A signed deployment lacks a key this process needs.
    #[error("no {role} key for robot {robot} in {dir}: expected {own} or {shared}")]
    Missing {
        /// Whose key.
        role: &'static str,
        /// For which robot.
        robot: String,
        /// The keys folder.
        dir: PathBuf,
        /// The robot's own file.
        own: String,
        /// The shared file.
        shared: String,
    },
}

/// Why a message was not believed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No tag on a message where one is required.
    #[error("unsigned message")]
    Unsigned,
    /// A tag of the wrong length or an unknown scheme.
    #[error("malformed tag ({0})")]
    MalformedTag(String),
    /// The tag does not match: forged, altered, replayed on another key, or another key.
    #[error("tag does not match")]
    Mismatch,
}

/// A secret key of [`KEY_BYTES`] bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct MessageKey([u8; KEY_BYTES]);

impl std::fmt::Debug for MessageKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MessageKey(..)")
    }
}

impl MessageKey {
    /// A key from its bytes.
    pub fn from_bytes(bytes: [u8; KEY_BYTES]) -> Self {
        Self(bytes)
    }

    /// A key from 64 hex digits (surrounding whitespace ignored).
    pub fn from_hex(text: &str) -> Result<Self, String> {
        let bytes = hex::decode(text.trim()).map_err(|e| e.to_string())?;
        let bytes: [u8; KEY_BYTES] = bytes
            .try_into()
            .map_err(|b: Vec<u8>| format!("{} bytes", b.len()))?;
        Ok(Self(bytes))
    }

    /// Reads a key file.
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let text = std::fs::read_to_string(path).map_err(|source| KeyError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_hex(&text).map_err(|reason| KeyError::Malformed {
            path: path.to_owned(),
            reason,
        })
    }

    fn mac(&self, key_expr: &str, payload: &[u8]) -> Hmac<Sha256> {
        // Any key length is valid for HMAC.
        let mut mac =
            <Hmac<Sha256> as Mac>::new_from_slice(&self.0).expect("HMAC takes keys of any length");
        mac.update(DOMAIN);
        mac.update(&(key_expr.len() as u32).to_le_bytes());
        mac.update(key_expr.as_bytes());
        mac.update(payload);
        mac
    }

    /// The tag for `payload` published on `key_expr`.
    pub fn tag(&self, key_expr: &str, payload: &[u8]) -> [u8; TAG_LEN] {
        let mut out = [0u8; TAG_LEN];
        out[0] = TAG_SCHEME_HMAC_SHA256;
        out[1..].copy_from_slice(&self.mac(key_expr, payload).finalize().into_bytes());
        out
    }

    /// Checks `tag` (a sample's attachment) against `payload` on `key_expr`, in constant time.
    pub fn check(
        &self,
        key_expr: &str,
        payload: &[u8],
        tag: Option<&[u8]>,
    ) -> Result<(), AuthError> {
        let tag = tag.ok_or(AuthError::Unsigned)?;
        if tag.len() != TAG_LEN {
            return Err(AuthError::MalformedTag(format!(
                "{} bytes, expected {TAG_LEN}",
                tag.len()
            )));
        }
        if tag[0] != TAG_SCHEME_HMAC_SHA256 {
            return Err(AuthError::MalformedTag(format!(
                "unknown scheme {}",
                tag[0]
            )));
        }
        self.mac(key_expr, payload)
            .verify_slice(&tag[1..])
            .map_err(|_| AuthError::Mismatch)
    }
}

/// Who signs a kind of message, and so which key file holds its key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Signer {
    /// Goals: the operator (the simulator stands in for one).
    Operator,
    /// Velocity commands: the planner.
    Planner,
    /// Odometry and lidar: the robot's agent.
    Robot,
}

impl Signer {
    /// The shared file's stem, and the prefix of a robot's own file.
    pub fn file_stem(self) -> &'static str {
        match self {
            Signer::Operator => "operator",
            Signer::Planner => "planner",
            Signer::Robot => "robot",
        }
    }
}

/// The keys a process was given (`--keys DIR`), or none: an unsigned deployment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Keyring {
    dir: Option<PathBuf>,
    shared: HashMap<Signer, MessageKey>,
    own: HashMap<(Signer, String), MessageKey>,
}

impl Keyring {
    /// No keys: messages go out untagged and are believed without a tag.
    pub fn unsigned() -> Self {
        Self::default()
    }

    /// Every key file in `dir`: `operator.key`, `planner.key`, `robot.key`, and a robot's own
    /// `planner-<robot>.key` and `robot-<robot>.key`. Other files are ignored; a folder that
    /// cannot be read, or a key file that does not parse, is an error.
    pub fn load(dir: &Path) -> Result<Self, KeyError> {
        let read_err = |source| KeyError::Read {
            path: dir.to_owned(),
            source,
        };
        let mut ring = Keyring {
            dir: Some(dir.to_owned()),
            ..Keyring::default()
        };
        for entry in std::fs::read_dir(dir).map_err(read_err)? {
            let path = entry.map_err(read_err)?.path();
            let Some(stem) = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix(".key"))
            else {
                continue;
            };
            for signer in [Signer::Operator, Signer::Planner, Signer::Robot] {
                let base = signer.file_stem();
                if stem == base {
                    ring.shared.insert(signer, MessageKey::from_file(&path)?);
                } else if let Some(robot) =
                    stem.strip_prefix(base).and_then(|r| r.strip_prefix('-'))
                {
                    ring.own
                        .insert((signer, robot.to_owned()), MessageKey::from_file(&path)?);
                }
            }
        }
        Ok(ring)
    }

    /// `--keys DIR` if given, else unsigned.
    pub fn from_option(dir: Option<&Path>) -> Result<Self, KeyError> {
        dir.map_or_else(|| Ok(Self::unsigned()), Self::load)
    }

    /// Whether this deployment signs and checks.
    pub fn is_signed(&self) -> bool {
        self.dir.is_some()
    }

    /// The key `signer` uses for `robot`'s messages: None when unsigned, an error when signed
    /// and the folder holds neither the robot's own file nor the shared one.
    pub fn key(&self, signer: Signer, robot: &str) -> Result<Option<MessageKey>, KeyError> {
        let Some(dir) = &self.dir else {
            return Ok(None);
        };
        if let Some(k) = self.own.get(&(signer, robot.to_owned())) {
            return Ok(Some(k.clone()));
        }
        if let Some(k) = self.shared.get(&signer) {
            return Ok(Some(k.clone()));
        }
        Err(KeyError::Missing {
            role: signer.file_stem(),
            robot: robot.to_owned(),
            dir: dir.clone(),
            own: format!("{}-{robot}.key", signer.file_stem()),
            shared: format!("{}.key", signer.file_stem()),
        })
    }

    /// The one line a deployment without keys says at start (once per process, however many
    /// agents and planners it runs).
    pub fn warn_if_unsigned(&self, process: &str) {
        static WARNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
        if !self.is_signed() && !WARNED.swap(true, std::sync::atomic::Ordering::Relaxed) {
            tracing::warn!(
                "{process}: no --keys: messages are neither signed nor checked (anyone who can reach the Zenoh keys can drive the robot)"
            );
        }
    }
}

/// Signs outgoing and checks incoming messages of one kind for one robot: with a key, every
/// message is tagged and only a matching tag is believed; without one, nothing is tagged and
/// everything is believed (an unsigned deployment).
#[derive(Clone, Debug, Default)]
pub struct Seal(Option<MessageKey>);

impl Seal {
    /// A seal with `key`, or the unsigned one.
    pub fn new(key: Option<MessageKey>) -> Self {
        Self(key)
    }

    /// The seal of `signer`'s messages for `robot` in `keys`.
    pub fn of(keys: &Keyring, signer: Signer, robot: &str) -> Result<Self, KeyError> {
        Ok(Self(keys.key(signer, robot)?))
    }

    /// Whether messages are tagged and checked.
    pub fn is_signed(&self) -> bool {
        self.0.is_some()
    }

    /// The attachment for `payload` on `key_expr` (None when unsigned).
    pub fn attachment(&self, key_expr: &str, payload: &[u8]) -> Option<[u8; TAG_LEN]> {
        self.0.as_ref().map(|k| k.tag(key_expr, payload))
    }

    /// Whether to believe `payload` on `key_expr` with attachment `tag`.
    pub fn admit(
        &self,
        key_expr: &str,
        payload: &[u8],
        tag: Option<&[u8]>,
    ) -> Result<(), AuthError> {
        match &self.0 {
            Some(k) => k.check(key_expr, payload, tag),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(b: u8) -> MessageKey {
        MessageKey::from_bytes([b; KEY_BYTES])
    }

    #[test]
    fn a_tag_holds_only_for_its_key_expression_bytes_and_key() {
        let k = key(7);
        let tag = k.tag("cbf/g1/cmd", b"body");
        assert_eq!(k.check("cbf/g1/cmd", b"body", Some(&tag)), Ok(()));
        assert_eq!(
            k.check("cbf/g2/cmd", b"body", Some(&tag)),
            Err(AuthError::Mismatch)
        );
        assert_eq!(
            k.check("cbf/g1/cmd", b"bodz", Some(&tag)),
            Err(AuthError::Mismatch)
        );
        assert_eq!(
            key(8).check("cbf/g1/cmd", b"body", Some(&tag)),
            Err(AuthError::Mismatch)
        );
        assert_eq!(
            k.check("cbf/g1/cmd", b"body", None),
            Err(AuthError::Unsigned)
        );
        assert!(matches!(
            k.check("cbf/g1/cmd", b"body", Some(&tag[..32])),
            Err(AuthError::MalformedTag(_))
        ));
        let mut other_scheme = tag;
        other_scheme[0] = 2;
        assert!(matches!(
            k.check("cbf/g1/cmd", b"body", Some(&other_scheme)),
            Err(AuthError::MalformedTag(_))
        ));
        // The key expression's length is in the input: moving bytes between key and body
        // gives another tag.
        assert_ne!(k.tag("cbf/g1/cm", b"dbody"), tag);
    }

    #[test]
    fn a_robots_own_key_comes_before_the_shared_one() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("planner.key"), hex::encode([1u8; 32])).unwrap();
        std::fs::write(
            dir.path().join("planner-g2.key"),
            hex::encode([2u8; 32]) + "\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("README"), "not a key").unwrap();
        let ring = Keyring::load(dir.path()).unwrap();
        assert!(ring.is_signed());
        assert_eq!(ring.key(Signer::Planner, "g1").unwrap(), Some(key(1)));
        assert_eq!(ring.key(Signer::Planner, "g2").unwrap(), Some(key(2)));
        let missing = ring.key(Signer::Robot, "g1").unwrap_err().to_string();
        assert!(
            missing.contains("robot-g1.key") && missing.contains("robot.key"),
            "{missing}"
        );
        assert_eq!(Keyring::unsigned().key(Signer::Robot, "g1").unwrap(), None);
    }

    #[test]
    fn a_bad_key_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("operator.key"), "abcd").unwrap();
        let e = Keyring::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("operator.key") && e.contains("2 bytes"), "{e}");
        let e = Keyring::load(&dir.path().join("nowhere"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nowhere"), "{e}");
    }

    #[test]
    fn an_unsigned_seal_tags_nothing_and_believes_everything() {
        let open = Seal::default();
        assert_eq!(open.attachment("k", b"x"), None);
        assert_eq!(open.admit("k", b"x", None), Ok(()));
        let sealed = Seal::new(Some(key(3)));
        let tag = sealed.attachment("k", b"x").unwrap();
        assert_eq!(sealed.admit("k", b"x", Some(&tag)), Ok(()));
        assert_eq!(sealed.admit("k", b"x", None), Err(AuthError::Unsigned));
    }
}
