//! The run's clock: simulated (each tick is taken as soon as the loop allows, time is
//! tick x dt exactly) or real time (ticks wait for the wall clock). Same loop for both.

use std::time::{Duration, Instant};

/// Which clock drives a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockMode {
    /// Deterministic simulated time, as fast as the loop allows.
    Simulated,
    /// Wall-clock time.
    Realtime,
}

/// A robot clock in nanoseconds since the start of the run.
#[derive(Debug)]
pub struct RunClock {
    mode: ClockMode,
    start: Instant,
    sim_ns: u64,
}

impl RunClock {
    /// A clock at zero.
    pub fn new(mode: ClockMode) -> Self {
        Self {
            mode,
            start: Instant::now(),
            sim_ns: 0,
        }
    }

    /// The mode.
    pub fn mode(&self) -> ClockMode {
        self.mode
    }

    /// Now, nanoseconds.
    pub fn now_ns(&self) -> u64 {
        match self.mode {
            ClockMode::Simulated => self.sim_ns,
            ClockMode::Realtime => self.start.elapsed().as_nanos() as u64,
        }
    }

    /// Moves to `ns`: the simulated clock jumps, the real clock sleeps until then.
    pub fn advance_to(&mut self, ns: u64) {
        match self.mode {
            ClockMode::Simulated => self.sim_ns = self.sim_ns.max(ns),
            ClockMode::Realtime => {
                let target = self.start + Duration::from_nanos(ns);
                let now = Instant::now();
                if target > now {
                    std::thread::sleep(target - now);
                }
            }
        }
    }

    /// The wall-clock instant at which robot time `ns` is due (real time), or `now + slack`
    /// (simulated: the wait is bounded by `slack` only).
    pub fn wall_deadline(&self, ns: u64, slack: Duration) -> Instant {
        match self.mode {
            ClockMode::Simulated => Instant::now() + slack,
            ClockMode::Realtime => self.start + Duration::from_nanos(ns),
        }
    }
}
