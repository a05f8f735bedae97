//! How refusals of untrusted input reach the log: the first of a kind at once, then one line
//! per interval saying how many more came, so a hostile flood costs lines, not the log.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// At most one log line per kind of refusal in this long (after the first, at once).
pub const REFUSAL_LOG_INTERVAL: Duration = Duration::from_secs(10);

/// One kind of refusal's log throttle (thread-safe: subscriber callbacks share it).
#[derive(Debug, Default)]
pub struct RefusalLog {
    /// When the last line was written, and refusals not logged since.
    state: Mutex<Option<(Instant, u64)>>,
}

impl RefusalLog {
    /// A throttle that has logged nothing yet (usable in a `static`).
    pub const fn new() -> Self {
        Self {
            state: Mutex::new(None),
        }
    }

    /// Records one refusal at `now`. `Some(n)` when this one is to be logged, `n` being the
    /// refusals of this kind left out since the last line; `None` when it is only counted.
    pub fn note(&self, now: Instant) -> Option<u64> {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        match &mut *state {
            None => {
                *state = Some((now, 0));
                Some(0)
            }
            Some((last, left_out)) => {
                if now.saturating_duration_since(*last) >= REFUSAL_LOG_INTERVAL {
                    let n = *left_out;
                    *state = Some((now, 0));
                    Some(n)
                } else {
                    *left_out += 1;
                    None
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_refusal_is_logged_then_one_line_per_interval_with_the_count() {
        let log = RefusalLog::default();
        let t0 = Instant::now();
        assert_eq!(log.note(t0), Some(0));
        // A flood within the interval: counted, not logged.
        let step = REFUSAL_LOG_INTERVAL / 1000;
        assert!((1..1000).all(|k| log.note(t0 + step * k).is_none()));
        // The interval over: one line, saying how many were left out.
        assert_eq!(log.note(t0 + REFUSAL_LOG_INTERVAL), Some(999));
        assert_eq!(log.note(t0 + REFUSAL_LOG_INTERVAL + step), None);
        // After a quiet spell the next one is logged at once.
        assert_eq!(log.note(t0 + REFUSAL_LOG_INTERVAL * 5), Some(1));
    }
}
