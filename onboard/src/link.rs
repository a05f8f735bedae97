//! Scripted link faults, applied in the agent's own message path to and from the planner:
//! outage, fixed delay, jitter, random loss and a delay ramp, each from a start time for a
//! duration, on robot time and with a seeded generator, so a simulated run is deterministic.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which way a fault acts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Robot -> planner and planner -> robot.
    #[default]
    Both,
    /// Robot -> planner (sensor data).
    Up,
    /// Planner -> robot (commands).
    Down,
}

/// One kind of fault.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FaultKind {
    /// Nothing gets through.
    Outage,
    /// Every message is held `delay_ms`.
    Delay {
        /// Delay, ms.
        delay_ms: f64,
    },
    /// Every message is held a uniform random time in [min_ms, max_ms].
    Jitter {
        /// Smallest delay, ms.
        min_ms: f64,
        /// Largest delay, ms.
        max_ms: f64,
    },
    /// Each message is lost with probability `probability`, the rest held [min_ms, max_ms].
    Loss {
        /// Loss probability in [0, 1].
        probability: f64,
        /// Smallest delay of the rest, ms.
        #[serde(default)]
        min_ms: f64,
        /// Largest delay of the rest, ms.
        #[serde(default)]
        max_ms: f64,
    },
    /// The delay grows linearly from `from_ms` to `to_ms` over the fault's duration.
    DelayRamp {
        /// Delay at the start, ms.
        from_ms: f64,
        /// Delay at the end, ms.
        to_ms: f64,
    },
    /// The planner process dies at the start and comes back after the duration (carried out
    /// by whoever runs the planner; the link itself is untouched).
    PlannerCrash,
}

/// A fault with its time window.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkFault {
    /// What happens.
    #[serde(flatten)]
    pub kind: FaultKind,
    /// Start, robot clock seconds.
    pub start_s: f64,
    /// Duration, seconds.
    pub duration_s: f64,
    /// Which way.
    #[serde(default)]
    pub direction: Direction,
}

impl LinkFault {
    /// Whether the fault is in force at `t_s`.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.start_s + self.duration_s
    }

    fn applies(&self, up: bool) -> bool {
        matches!(
            (self.direction, up),
            (Direction::Both, _) | (Direction::Up, true) | (Direction::Down, false)
        )
    }

    /// Checks ranges; names the field at fault.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !ok(self.start_s) || !ok(self.duration_s) {
            return Err("start_s and duration_s must be finite and >= 0".into());
        }
        match self.kind {
            FaultKind::Delay { delay_ms } if !ok(delay_ms) => Err("delay_ms must be >= 0".into()),
            FaultKind::Jitter { min_ms, max_ms } | FaultKind::Loss { min_ms, max_ms, .. }
                if !(ok(min_ms) && ok(max_ms) && min_ms <= max_ms) =>
            {
                Err("need 0 <= min_ms <= max_ms".into())
            }
            FaultKind::Loss { probability, .. } if !(0.0..=1.0).contains(&probability) => {
                Err("probability must be in [0, 1]".into())
            }
            FaultKind::DelayRamp { from_ms, to_ms } if !(ok(from_ms) && ok(to_ms)) => {
                Err("ramp delays must be >= 0".into())
            }
            _ => Ok(()),
        }
    }

    /// Parses the command-line form `KIND@START+DURATION[:ARGS][/DIR]`, e.g. `outage@5+3`,
    /// `delay@0+30:400`, `jitter@2+10:150-350`, `loss@0+20:0.3:5-80`, `ramp@4+6:0-500/down`,
    /// `crash@6+2`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let err =
            || format!("bad fault {text:?}: expected KIND@START+DURATION[:ARGS][/up|down|both]");
        let (body, direction) = match text.rsplit_once('/') {
            Some((b, "up")) => (b, Direction::Up),
            Some((b, "down")) => (b, Direction::Down),
            Some((b, "both")) => (b, Direction::Both),
            Some(_) => return Err(err()),
            None => (text, Direction::Both),
        };
        let (kind, rest) = body.split_once('@').ok_or_else(err)?;
        let mut parts = rest.split(':');
        let window = parts.next().ok_or_else(err)?;
        let (start, duration) = window.split_once('+').ok_or_else(err)?;
        let num = |s: &str| s.trim().parse::<f64>().map_err(|_| err());
        let range = |s: Option<&str>| -> Result<(f64, f64), String> {
            let s = s.ok_or_else(err)?;
            match s.split_once('-') {
                Some((a, b)) => Ok((num(a)?, num(b)?)),
                None => Ok((num(s)?, num(s)?)),
            }
        };
        let kind = match kind {
            "outage" => FaultKind::Outage,
            "crash" => FaultKind::PlannerCrash,
            "delay" => FaultKind::Delay {
                delay_ms: num(parts.next().ok_or_else(err)?)?,
            },
            "jitter" => {
                let (min_ms, max_ms) = range(parts.next())?;
                FaultKind::Jitter { min_ms, max_ms }
            }
            "loss" => {
                let probability = num(parts.next().ok_or_else(err)?)?;
                let (min_ms, max_ms) = match parts.next() {
                    Some(r) => range(Some(r))?,
                    None => (0.0, 0.0),
                };
                FaultKind::Loss {
                    probability,
                    min_ms,
                    max_ms,
                }
            }
            "ramp" => {
                let (from_ms, to_ms) = range(parts.next())?;
                FaultKind::DelayRamp { from_ms, to_ms }
            }
            _ => return Err(err()),
        };
        let fault = LinkFault {
            kind,
            start_s: num(start)?,
            duration_s: num(duration)?,
            direction,
        };
        fault
            .validate()
            .map_err(|e| format!("bad fault {text:?}: {e}"))?;
        Ok(fault)
    }
}

/// What the impairment decided for one message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// Deliver at this robot time (ns); equal to now when unimpaired.
    DeliverAt(u64),
    /// Lost.
    Drop,
}

/// A lidar frame's (sequence number, robot-clock stamp), kept with its held bytes.
pub type FrameTag = Option<(u64, u64)>;

/// The seeded impairment of one robot's link, with the messages it holds.
#[derive(Debug)]
pub struct Impairment {
    faults: Vec<LinkFault>,
    /// One stream per direction: commands arrive on Zenoh's thread while sensor data leaves
    /// from the control loop, and one shared stream would make the draws' order (and so a
    /// seeded run) depend on thread timing.
    rng_up: ChaCha8Rng,
    rng_down: ChaCha8Rng,
    held_up: VecDeque<(u64, Vec<u8>, FrameTag)>,
    held_down: VecDeque<(u64, Vec<u8>)>,
    /// Messages dropped so far.
    pub dropped: u64,
}

impl Impairment {
    /// An impairment following `faults`, drawing from `seed`.
    pub fn new(faults: Vec<LinkFault>, seed: u64) -> Self {
        Self {
            faults,
            rng_up: ChaCha8Rng::seed_from_u64(seed),
            rng_down: ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15),
            held_up: VecDeque::new(),
            held_down: VecDeque::new(),
            dropped: 0,
        }
    }

    /// Whether any fault is scripted.
    pub fn is_empty(&self) -> bool {
        self.faults
            .iter()
            .all(|f| f.kind == FaultKind::PlannerCrash)
    }

    /// The fate of a message sent at `now_ns` in direction `up`.
    pub fn judge(&mut self, now_ns: u64, up: bool) -> Verdict {
        let t_s = now_ns as f64 * 1e-9;
        let mut delay_ms: f64 = 0.0;
        let rng = if up {
            &mut self.rng_up
        } else {
            &mut self.rng_down
        };
        for f in self
            .faults
            .iter()
            .filter(|f| f.applies(up) && f.active(t_s))
        {
            match f.kind {
                FaultKind::Outage => return Verdict::Drop,
                FaultKind::PlannerCrash => {}
                FaultKind::Delay { delay_ms: d } => delay_ms = delay_ms.max(d),
                FaultKind::Jitter { min_ms, max_ms } => {
                    delay_ms = delay_ms.max(rng.random_range(min_ms..=max_ms))
                }
                FaultKind::Loss {
                    probability,
                    min_ms,
                    max_ms,
                } => {
                    if rng.random_bool(probability) {
                        return Verdict::Drop;
                    }
                    delay_ms = delay_ms.max(rng.random_range(min_ms..=max_ms));
                }
                FaultKind::DelayRamp { from_ms, to_ms } => {
                    let f_t = if f.duration_s > 0.0 {
                        (t_s - f.start_s) / f.duration_s
                    } else {
                        1.0
                    };
                    delay_ms = delay_ms.max(from_ms + f_t * (to_ms - from_ms));
                }
            }
        }
        Verdict::DeliverAt(now_ns + (delay_ms * 1e6).round() as u64)
    }

    /// Offers an outgoing message (`frame` is a lidar frame's (seq, stamp), kept with it);
    /// returns it back at once when it may go now, else holds (or drops) it.
    pub fn send(
        &mut self,
        now_ns: u64,
        bytes: Vec<u8>,
        frame: Option<(u64, u64)>,
    ) -> Option<Vec<u8>> {
        match self.judge(now_ns, true) {
            Verdict::Drop => {
                self.dropped += 1;
                None
            }
            Verdict::DeliverAt(t) if t <= now_ns && self.held_up.is_empty() => Some(bytes),
            Verdict::DeliverAt(t) => {
                self.held_up.push_back((t, bytes, frame));
                None
            }
        }
    }

    /// Held outgoing messages due at `now_ns`, in order.
    pub fn due_up(&mut self, now_ns: u64) -> Vec<(Vec<u8>, FrameTag)> {
        let mut out = Vec::new();
        // Keep FIFO order, as a real link does: a message waits for those before it.
        while self.held_up.front().is_some_and(|(t, _, _)| *t <= now_ns) {
            if let Some((_, b, l)) = self.held_up.pop_front() {
                out.push((b, l));
            }
        }
        out
    }

    /// Offers an incoming message that arrived at `now_ns`; returns it when it may be
    /// delivered now, else holds (or drops) it.
    pub fn receive(&mut self, now_ns: u64, bytes: Vec<u8>) -> Option<Vec<u8>> {
        match self.judge(now_ns, false) {
            Verdict::Drop => {
                self.dropped += 1;
                None
            }
            Verdict::DeliverAt(t) if t <= now_ns && self.held_down.is_empty() => Some(bytes),
            Verdict::DeliverAt(t) => {
                self.held_down.push_back((t, bytes));
                None
            }
        }
    }

    /// Held incoming messages due at `now_ns`, in order.
    pub fn due_down(&mut self, now_ns: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        while self.held_down.front().is_some_and(|(t, _)| *t <= now_ns) {
            if let Some((_, b)) = self.held_down.pop_front() {
                out.push(b);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn parses_the_command_line_form() {
        assert_eq!(
            LinkFault::parse("outage@5+3").unwrap(),
            LinkFault {
                kind: FaultKind::Outage,
                start_s: 5.0,
                duration_s: 3.0,
                direction: Direction::Both
            }
        );
        assert_eq!(
            LinkFault::parse("delay@0+30:400/down").unwrap().kind,
            FaultKind::Delay { delay_ms: 400.0 }
        );
        assert_eq!(
            LinkFault::parse("loss@0+20:0.3:5-80").unwrap().kind,
            FaultKind::Loss {
                probability: 0.3,
                min_ms: 5.0,
                max_ms: 80.0
            }
        );
        assert_eq!(
            LinkFault::parse("ramp@4+6:0-500").unwrap().kind,
            FaultKind::DelayRamp {
                from_ms: 0.0,
                to_ms: 500.0
            }
        );
        assert!(LinkFault::parse("loss@0+20:1.5").is_err());
        assert!(LinkFault::parse("flood@0+1").is_err());
        assert!(LinkFault::parse("jitter@1+2:300-100").is_err());
    }

    #[test]
    fn outage_drops_delay_holds_in_order() {
        let faults = vec![
            LinkFault {
                kind: FaultKind::Outage,
                start_s: 1.0,
                duration_s: 1.0,
                direction: Direction::Both,
            },
            LinkFault {
                kind: FaultKind::Delay { delay_ms: 100.0 },
                start_s: 3.0,
                duration_s: 1.0,
                direction: Direction::Down,
            },
        ];
        let mut imp = Impairment::new(faults, 1);
        assert_eq!(imp.send(500 * MS, vec![1], Some((1, 0))), Some(vec![1]));
        assert_eq!(imp.send(1500 * MS, vec![2], Some((2, 0))), None);
        assert_eq!(imp.dropped, 1);
        // Uplink untouched by a downlink delay.
        assert_eq!(imp.send(3100 * MS, vec![3], None), Some(vec![3]));
        assert_eq!(imp.receive(3100 * MS, vec![4]), None);
        assert_eq!(imp.receive(3150 * MS, vec![5]), None);
        assert!(imp.due_down(3199 * MS).is_empty());
        assert_eq!(imp.due_down(3200 * MS), vec![vec![4]]);
        assert_eq!(imp.due_down(3300 * MS), vec![vec![5]]);
    }

    #[test]
    fn loss_is_seeded_and_near_its_rate() {
        let fault = LinkFault {
            kind: FaultKind::Loss {
                probability: 0.3,
                min_ms: 0.0,
                max_ms: 0.0,
            },
            start_s: 0.0,
            duration_s: 100.0,
            direction: Direction::Both,
        };
        let run = |seed| {
            let mut imp = Impairment::new(vec![fault], seed);
            (0..10_000)
                .map(|i| imp.judge(i * MS, true) == Verdict::Drop)
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        let rate = a.iter().filter(|d| **d).count() as f64 / a.len() as f64;
        assert!((rate - 0.3).abs() < 0.02, "{rate}");
    }
}
