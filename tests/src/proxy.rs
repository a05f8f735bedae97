//! A TCP fault proxy on 127.0.0.1 for the real-socket tests: it sits between two Zenoh
//! endpoints and passes, delays, black-holes or resets the traffic, switchable at run time.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the proxy does to the traffic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProxyMode {
    /// Forward as is.
    Pass,
    /// Hold every chunk this long before forwarding (a delay line, not a throttle).
    Delay(Duration),
    /// Read and discard everything: the peer sees a silent, live connection.
    Blackhole,
    /// Close every connection and refuse new ones.
    Reset,
}

struct State {
    mode: Mutex<ProxyMode>,
    generation: AtomicU64,
    stop: AtomicBool,
}

/// A running proxy from `listen_endpoint` to an upstream address.
pub struct FaultProxy {
    state: Arc<State>,
    /// The endpoint to give the connecting side, `tcp/127.0.0.1:PORT`.
    pub listen_endpoint: String,
}

fn mode(state: &State) -> ProxyMode {
    *state.mode.lock().unwrap_or_else(|p| p.into_inner())
}

fn pump(state: Arc<State>, mut from: TcpStream, to: TcpStream, generation: u64) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let writer_state = state.clone();
    let mut writer_to = match to.try_clone() {
        Ok(s) => s,
        Err(_) => return,
    };
    std::thread::spawn(move || {
        while let Ok((due, chunk)) = rx.recv() {
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            if writer_state.generation.load(Ordering::Relaxed) != generation
                || writer_to.write_all(&chunk).is_err()
            {
                break;
            }
        }
        let _ = writer_to.shutdown(Shutdown::Both);
    });
    let _ = from.set_read_timeout(Some(Duration::from_millis(50)));
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        if state.stop.load(Ordering::Relaxed)
            || state.generation.load(Ordering::Relaxed) != generation
        {
            break;
        }
        match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                let due = match mode(&state) {
                    ProxyMode::Pass => Instant::now(),
                    ProxyMode::Delay(d) => Instant::now() + d,
                    ProxyMode::Blackhole => continue,
                    ProxyMode::Reset => break,
                };
                if tx.send((due, buf[..n].to_vec())).is_err() {
                    break;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(_) => break,
        }
    }
    let _ = from.shutdown(Shutdown::Both);
    let _ = to.shutdown(Shutdown::Both);
}

impl FaultProxy {
    /// Listens on a free port of 127.0.0.1 and forwards to `upstream` ("127.0.0.1:PORT").
    pub fn start(upstream: &str) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        let listen_endpoint = format!("tcp/127.0.0.1:{}", listener.local_addr()?.port());
        listener.set_nonblocking(true)?;
        let state = Arc::new(State {
            mode: Mutex::new(ProxyMode::Pass),
            generation: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let accept_state = state.clone();
        let upstream = upstream.to_owned();
        std::thread::spawn(move || {
            while !accept_state.stop.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((client, _)) => {
                        if mode(&accept_state) == ProxyMode::Reset {
                            let _ = client.shutdown(Shutdown::Both);
                            continue;
                        }
                        let _ = client.set_nonblocking(false);
                        let Ok(server) = TcpStream::connect(&upstream) else {
                            let _ = client.shutdown(Shutdown::Both);
                            continue;
                        };
                        let generation = accept_state.generation.load(Ordering::Relaxed);
                        let (Ok(c2), Ok(s2)) = (client.try_clone(), server.try_clone()) else {
                            continue;
                        };
                        let (a, b) = (accept_state.clone(), accept_state.clone());
                        std::thread::spawn(move || pump(a, client, server, generation));
                        std::thread::spawn(move || pump(b, s2, c2, generation));
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        // The listener is polled; accept has no timeout of its own.
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    Err(_) => break,
                }
            }
        });
        Ok(Self {
            state,
            listen_endpoint,
        })
    }

    /// Switches the mode; `Reset` closes every open connection at once.
    pub fn set_mode(&self, mode: ProxyMode) {
        *self.state.mode.lock().unwrap_or_else(|p| p.into_inner()) = mode;
        if mode == ProxyMode::Reset {
            self.state.generation.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Drop for FaultProxy {
    fn drop(&mut self) {
        self.state.stop.store(true, Ordering::Relaxed);
        self.state.generation.fetch_add(1, Ordering::Relaxed);
    }
}
