//! Rolling latency figures over the last N samples, milliseconds.
//! Sorting a copy on demand is cheap at a status rate of 1 Hz.

use protocol::LatencySummaryMs;
use std::collections::VecDeque;

/// The last `capacity` latency samples.
#[derive(Clone, Debug)]
pub struct LatencyWindow {
    samples_ms: VecDeque<f64>,
    capacity: usize,
    max_ever_ms: f64,
    count: u64,
}

impl LatencyWindow {
    /// A window of `capacity` samples.
    pub fn new(capacity: usize) -> Self {
        Self {
            samples_ms: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
            max_ever_ms: 0.0,
            count: 0,
        }
    }

    /// Adds one sample.
    pub fn push(&mut self, ms: f64) {
        if self.samples_ms.len() == self.capacity {
            self.samples_ms.pop_front();
        }
        self.samples_ms.push_back(ms);
        self.max_ever_ms = self.max_ever_ms.max(ms);
        self.count += 1;
    }

    /// p50 and p99 over the window (nearest rank), the largest sample ever, the count.
    pub fn summary(&self) -> LatencySummaryMs {
        if self.samples_ms.is_empty() {
            return LatencySummaryMs::default();
        }
        let mut sorted: Vec<f64> = self.samples_ms.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        LatencySummaryMs {
            p50: percentile(&sorted, 50.0),
            p99: percentile(&sorted, 99.0),
            max: self.max_ever_ms,
            count: self.count,
        }
    }
}

/// Nearest-rank percentile of sorted samples.
pub fn percentile(sorted: &[f64], pct: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((pct / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_hand() {
        let mut w = LatencyWindow::new(100);
        for i in 1..=100 {
            w.push(i as f64);
        }
        let s = w.summary();
        assert_eq!((s.p50, s.p99, s.max, s.count), (50.0, 99.0, 100.0, 100));
        w.push(1000.0);
        assert_eq!(w.summary().max, 1000.0);
        assert_eq!(w.summary().p50, 51.0);
    }
}
