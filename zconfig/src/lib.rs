//! Shared Zenoh connection flags (`--listen`, `--connect`, `--zenoh-config`, `--mode`) for the
//! three binaries, the one function that turns them into a `zenoh::Config`, and their logging.
#![warn(missing_docs)]

use std::path::PathBuf;

/// Zenoh connection flags shared by `onboard`, `offboard` and `sim-bridge`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct ZenohArgs {
    /// Zenoh config file (JSON5); the flags below override its values.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. tcp/192.168.1.10:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh mode: peer, client or router (default: the config file's, else peer).
    #[arg(long)]
    pub mode: Option<String>,
    /// Turn multicast scouting on (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Turn gossip scouting on (off by default: with it, peers learn each other's endpoints
    /// and may connect around the links you configured, e.g. around a proxy).
    #[arg(long)]
    pub gossip: bool,
}

/// Why a Zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read or parsed.
    #[error("zenoh config file {path}: {message}")]
    File {
        /// File.
        path: PathBuf,
        /// Zenoh's message.
        message: String,
    },
    /// A value was refused.
    #[error("zenoh config key {key}: {message}")]
    Key {
        /// Key.
        key: &'static str,
        /// Zenoh's message.
        message: String,
    },
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|e| format!("{e:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl ZenohArgs {
    /// Flags for a session that listens on `listen` and connects to `connect`.
    pub fn endpoints(listen: &[String], connect: &[String]) -> Self {
        Self {
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            mode: Some("peer".into()),
            ..Self::default()
        }
    }

    /// The Zenoh config: the file if given, then the flags. A session given only
    /// `--connect` listens nowhere (a peer would otherwise listen on tcp/[::]:0).
    pub fn to_config(&self) -> Result<zenoh::Config, ConfigError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| ConfigError::File {
                path: path.clone(),
                message: e.to_string(),
            })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &'static str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| ConfigError::Key {
                    key,
                    message: e.to_string(),
                })
        };
        match (&self.mode, &self.zenoh_config) {
            (Some(mode), _) => set("mode", format!("{mode:?}"))?,
            (None, None) => set("mode", "\"peer\"".into())?,
            (None, Some(_)) => {}
        }
        if self.zenoh_config.is_none() || self.multicast_scouting {
            set(
                "scouting/multicast/enabled",
                self.multicast_scouting.to_string(),
            )?;
        }
        if self.zenoh_config.is_none() || self.gossip {
            set("scouting/gossip/enabled", self.gossip.to_string())?;
        }
        if !self.listen.is_empty() || (self.zenoh_config.is_none() && !self.connect.is_empty()) {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
            // Come back fast when the other side restarts (default retry is ~1 s).
            set(
                "connect/retry",
                "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}".into(),
            )?;
        }
        Ok(config)
    }
}

/// Logging for the three binaries: to stderr, `RUST_LOG` if set, else warnings (with two
/// noisy Zenoh start-up messages about options we turn off on purpose kept at error).
pub fn init_logging() {
    init_logging_at("warn");
}

/// Like [`init_logging`] with another default level (`error` for campaigns of many runs,
/// whose per-run warnings would drown the aggregate); `RUST_LOG` still wins.
pub fn init_logging_at(default_level: &str) {
    let default = format!(
        "{default_level},zenoh::net::runtime::orchestrator=error,zenoh::net::routing::hat::peer=error"
    );
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default.into()),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// Waits until `publisher` has a matching subscriber or `deadline` passes; true if matched.
/// The listener is declared before the status is read, so a subscription arriving in
/// between is not missed.
pub fn wait_for_subscriber(
    publisher: &zenoh::pubsub::Publisher<'_>,
    deadline: std::time::Instant,
) -> Result<bool, zenoh::Error> {
    use zenoh::Wait;
    let listener = publisher.matching_listener().wait()?;
    if publisher.matching_status().wait()?.matching() {
        return Ok(true);
    }
    loop {
        match listener.recv_deadline(deadline)? {
            Some(status) if status.matching() => return Ok(true),
            Some(_) => continue,
            None => return Ok(false),
        }
    }
}

/// Queries `key` and returns the first reply that decodes as `M` and that `accept` takes,
/// within `timeout`; replies that do not decode are logged and skipped.
pub fn query_first<M: protocol::WireMessage>(
    session: &zenoh::Session,
    key: &str,
    timeout: std::time::Duration,
    accept: impl Fn(&M) -> bool,
) -> Option<M> {
    use zenoh::Wait;
    let replies = session.get(key).timeout(timeout).wait().ok()?;
    while let Ok(reply) = replies.recv() {
        match reply.result() {
            Ok(sample) => match protocol::decode::<M>(
                &sample.payload().to_bytes(),
                &protocol::DecodeLimits::default(),
            ) {
                Ok(m) if accept(&m) => return Some(m),
                Ok(_) => tracing::warn!(key, "{} reply refused", M::NAME),
                Err(e) => tracing::warn!(key, error = %e, "{} reply rejected", M::NAME),
            },
            Err(e) => tracing::warn!(key, error = ?e.payload(), "query failed"),
        }
    }
    None
}

/// A TCP endpoint on 127.0.0.1 with a port that was free a moment ago.
///
/// The port is drawn below the kernel's ephemeral range (Linux:
/// `ip_local_port_range`), so neither an outgoing connection nor another `bind(0)` takes it
/// in the moment before the caller listens on it (with many sessions connecting in parallel,
/// `bind(0)`'s port was sometimes taken by then).
pub fn free_local_endpoint() -> std::io::Result<String> {
    use std::hash::{BuildHasher, Hasher};
    static DRAWS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let (low, high) = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| {
            let mut it = s.split_whitespace().map(|v| v.parse::<u32>().ok());
            Some((it.next()??, it.next()??))
        })
        .unwrap_or((32768, 60999));
    let (start, end) = if low >= 11_000 {
        (10_000, low)
    } else {
        (high + 1, 65_536)
    };
    if end > start + 1000 {
        let span = u64::from(end - start);
        // One random offset per process, then a walk that visits every port of the span once
        // (the step is odd and coprime with the span): no two calls in a process draw the
        // same port, and processes start at random places.
        static WALK: std::sync::OnceLock<(u64, u64)> = std::sync::OnceLock::new();
        let (offset, step) = *WALK.get_or_init(|| {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u32(std::process::id());
            let step = (1..span)
                .map(|k| 7919 + 2 * k)
                .find(|s| gcd(*s, span) == 1)
                .unwrap_or(1);
            (h.finish() % span, step)
        });
        for _ in 0..64 {
            let k = DRAWS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let port = start + ((offset + (k % span) * step) % span) as u32;
            if !reserve(port as u16) {
                continue;
            }
            if let Ok(listener) = std::net::TcpListener::bind(("127.0.0.1", port as u16)) {
                return Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()));
            }
        }
    }
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(format!("tcp/127.0.0.1:{}", listener.local_addr()?.port()))
}

/// How many of its latest draws a process keeps reserved against other processes' draws:
/// a port is listened on moments after its draw, and then the bind check sees it taken.
const RESERVED_DRAWS: usize = 64;

/// Reserves `port` against draws by other processes (tests run in parallel, and processes
/// they start draw too) with an advisory lock on a file per port, held while it is among
/// this process's latest draws and released when the process ends; false if another
/// process holds it. Where no lock can be taken, the bind check alone decides.
fn reserve(port: u16) -> bool {
    static HELD: std::sync::Mutex<std::collections::VecDeque<std::fs::File>> =
        std::sync::Mutex::new(std::collections::VecDeque::new());
    let dir = std::env::temp_dir().join("cbf-ports");
    let file = std::fs::create_dir_all(&dir).and_then(|()| {
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(format!("{port}.lock")))
    });
    let Ok(file) = file else { return true };
    match file.try_lock() {
        Ok(()) => {
            let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
            if held.len() >= RESERVED_DRAWS {
                held.pop_front();
            }
            held.push_back(file);
            true
        }
        Err(std::fs::TryLockError::WouldBlock) => false,
        Err(std::fs::TryLockError::Error(_)) => true,
    }
}

/// Whether a Zenoh error says a listener's port was already taken (EADDRINUSE), as when a
/// port from [`free_local_endpoint`] was taken by another process before the listen.
pub fn is_address_in_use(zenoh_error: &str) -> bool {
    let e = zenoh_error.to_ascii_lowercase();
    e.contains("address already in use") || e.contains("os error 98")
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_drawn_in_one_process_never_repeat() {
        let ports: std::collections::HashSet<String> =
            (0..500).map(|_| free_local_endpoint().unwrap()).collect();
        assert_eq!(ports.len(), 500);
    }

    #[test]
    fn a_port_reserved_by_another_process_is_not_drawn() {
        // The lock is per open file: a file opened and locked here stands for another
        // process's draw of the same port.
        let port = 10_007;
        let dir = std::env::temp_dir().join("cbf-ports");
        std::fs::create_dir_all(&dir).unwrap();
        let other = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(format!("{port}.lock")))
            .unwrap();
        other.lock().unwrap();
        assert!(
            !reserve(port),
            "a port another process holds is reserved again"
        );
        drop(other);
        assert!(reserve(port), "a port nobody holds is refused");
    }

    #[test]
    fn a_taken_port_is_told_from_other_listen_errors() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let ep = format!("tcp/127.0.0.1:{}", taken.local_addr().unwrap().port());
        let config = ZenohArgs::endpoints(&[ep], &[]).to_config().unwrap();
        let err = zenoh::Wait::wait(zenoh::open(config))
            .map(|_| ())
            .expect_err("the port is taken");
        assert!(is_address_in_use(&err.to_string()), "{err}");
        assert!(!is_address_in_use("Connection refused (os error 111)"));
    }

    #[test]
    fn flags_become_config_values() {
        let args = ZenohArgs::endpoints(&[], &["tcp/127.0.0.1:7447".into()]);
        let config = args.to_config().unwrap();
        let text = format!("{config}");
        assert!(text.contains("127.0.0.1:7447"), "{text}");
    }

    #[test]
    fn bad_endpoint_is_a_clear_error() {
        let args = ZenohArgs::endpoints(&["not-an-endpoint".into()], &[]);
        let err = args.to_config().unwrap_err().to_string();
        assert!(err.contains("listen/endpoints"), "{err}");
    }

    #[test]
    fn missing_file_names_the_file() {
        let args = ZenohArgs {
            zenoh_config: Some("/nonexistent/z.json5".into()),
            ..ZenohArgs::default()
        };
        let err = args.to_config().unwrap_err().to_string();
        assert!(err.contains("/nonexistent/z.json5"), "{err}");
    }
}
