//! Rolling timing windows for the planner's stats queryable (microseconds).

use protocol::TimingSummaryUs;
use std::collections::VecDeque;

/// The last N timings.
#[derive(Clone, Debug)]
pub struct TimingWindow {
    samples_us: VecDeque<f64>,
    capacity: usize,
    count: u64,
}

impl TimingWindow {
    /// A window of `capacity` samples.
    pub fn new(capacity: usize) -> Self {
        Self {
            samples_us: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
            count: 0,
        }
    }

    /// Adds a sample.
    pub fn push(&mut self, us: f64) {
        if self.samples_us.len() == self.capacity {
            self.samples_us.pop_front();
        }
        self.samples_us.push_back(us);
        self.count += 1;
    }

    /// Nearest-rank p50 and p99.
    pub fn summary(&self) -> TimingSummaryUs {
        let mut sorted: Vec<f64> = self.samples_us.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let pick = |pct: f64| {
            if sorted.is_empty() {
                return 0.0;
            }
            let rank = ((pct / 100.0) * sorted.len() as f64).ceil() as usize;
            sorted[rank.clamp(1, sorted.len()) - 1]
        };
        TimingSummaryUs {
            p50: pick(50.0),
            p99: pick(99.0),
            count: self.count,
        }
    }
}
