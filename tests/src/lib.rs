//! Helpers for the end-to-end tests: repository paths, the workspace's built binaries,
//! child processes that are killed when a test ends, bounded waits, and a TCP fault proxy.

pub mod forge;
pub mod proxy;

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A scenario file under `scenarios/`.
pub fn scenario_path(relative: &str) -> PathBuf {
    repo_root().join("scenarios").join(relative)
}

/// Every scenario file (`*.toml`) under `scenarios/DIR`, sorted.
pub fn scenario_files(dir: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(scenario_path(dir))
        .unwrap_or_else(|e| panic!("scenarios/{dir}: {e}"))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// A workspace binary built next to this test (`cargo test --workspace` builds the bins of
/// every package with integration tests: onboard, offboard and sim-bridge have some).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target directory");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace` (it builds the binaries)",
        path.display()
    );
    path
}

/// A Zenoh session that connects to `endpoints` which appear only once a run starts:
/// it retries every 20 ms (not zenoh's default second), so it is there for the whole of a
/// sub-second run.
pub fn session_connecting_early(endpoints: &[String]) -> zenoh::Session {
    use zenoh::Wait;
    let mut config = zconfig::ZenohArgs::endpoints(&[], endpoints)
        .to_config()
        .expect("a valid configuration");
    config
        .insert_json5(
            "connect/retry",
            r#"{ period_init_ms: 20, period_max_ms: 50, period_increase_factor: 1.0 }"#,
        )
        .expect("a valid retry setting");
    zenoh::open(config).wait().expect("a zenoh session")
}

/// A child process killed (and reaped) when dropped.
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    /// Starts `command` with piped output.
    pub fn spawn(mut command: Command) -> Self {
        let child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawning a workspace binary");
        Self(Some(child))
    }

    /// Waits at most `timeout` for the process to end and returns its output.
    pub fn wait_output(mut self, timeout: Duration) -> Output {
        let child = self.0.take().expect("child");
        let pid = child.id();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(child.wait_with_output());
        });
        match rx.recv_timeout(timeout) {
            Ok(output) => output.expect("waiting for the child"),
            Err(_) => {
                let _ = Command::new("kill").arg("-9").arg(pid.to_string()).status();
                panic!("process {pid} did not finish within {timeout:?}");
            }
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Runs `f` on a thread and fails if it does not return within `timeout`.
pub fn within<T: Send + 'static>(timeout: Duration, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(timeout) {
        Ok(v) => v,
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("did not finish within {timeout:?}"),
        Err(mpsc::RecvTimeoutError::Disconnected) => panic!("the test body panicked (see above)"),
    }
}

/// A Zenoh client's session, once the session it connects to listens (a client cannot open
/// without one; the run it attacks or watches may not be up yet). Waits at most 30 s.
pub fn open_client_when_listening(config: zenoh::Config) -> zenoh::Session {
    use zenoh::Wait;
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        match zenoh::open(config.clone()).wait() {
            Ok(session) => return session,
            Err(e) => {
                assert!(
                    std::time::Instant::now() < deadline,
                    "nothing to connect to: {e}"
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}
