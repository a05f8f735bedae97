//! Counters that only grow (sequence numbers, robot-clock stamps) as a receiver believes
//! them: one value far ahead cannot push every later real one out, and a sender that restarts
//! from below is followed once it has continued for a few values.

/// How many values in a row an alternative stream needs before it replaces the believed one.
pub const CONFIRMING_VALUES: u32 = 3;

/// What [`Monotonic::offer`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Newer than the believed value by at most the allowed jump: believed.
    Accepted,
    /// An alternative stream (a restart from below, or a far jump) continued for
    /// [`CONFIRMING_VALUES`] values: believed from now on; what was kept for the old stream
    /// should be dropped.
    Rebased,
    /// Not newer than the believed value, or further ahead than the allowed jump, and not
    /// (yet) confirmed by the values after it: not believed.
    Refused,
}

/// The believed newest value of a counter that grows by at most `max_jump` per value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Monotonic {
    max_jump: u64,
    newest: Option<u64>,
    /// The last value of a stream that does not continue the believed one, and how many
    /// values in a row it has had.
    other: Option<(u64, u32)>,
}

impl Monotonic {
    /// A counter that may grow by up to `max_jump` from one value to the next.
    pub fn new(max_jump: u64) -> Self {
        Self {
            max_jump,
            newest: None,
            other: None,
        }
    }

    /// The believed newest value.
    pub fn newest(&self) -> Option<u64> {
        self.newest
    }

    /// Believes `value` from now on, whatever came before (another source confirmed it).
    pub fn rebase_to(&mut self, value: u64) {
        self.newest = Some(value);
        self.other = None;
    }

    /// Whether to believe `value`.
    pub fn offer(&mut self, value: u64) -> Verdict {
        let continues = |from: u64| value > from && value - from <= self.max_jump;
        match self.newest {
            None => {
                self.newest = Some(value);
                return Verdict::Accepted;
            }
            Some(n) if continues(n) => {
                self.newest = Some(value);
                self.other = None;
                return Verdict::Accepted;
            }
            Some(_) => {}
        }
        let count = match self.other {
            Some((last, count)) if continues(last) => count + 1,
            _ => 1,
        };
        if count >= CONFIRMING_VALUES {
            self.newest = Some(value);
            self.other = None;
            Verdict::Rebased
        } else {
            self.other = Some((value, count));
            Verdict::Refused
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn one_value_far_ahead_does_not_push_the_real_stream_out() {
        let mut m = Monotonic::new(1_000);
        for v in 1..=10 {
            assert_eq!(m.offer(v * 100), Verdict::Accepted);
        }
        assert_eq!(m.offer(1 << 63), Verdict::Refused);
        assert_eq!(m.offer(1_100), Verdict::Accepted);
        assert_eq!(m.newest(), Some(1_100));
    }

    #[test]
    fn a_restarted_sender_is_followed_after_a_few_values() {
        let mut m = Monotonic::new(1_000);
        m.offer(5_000_000);
        assert_eq!(m.offer(10), Verdict::Refused);
        assert_eq!(m.offer(20), Verdict::Refused);
        assert_eq!(m.offer(30), Verdict::Rebased);
        assert_eq!(m.offer(40), Verdict::Accepted);
        // A first value that was forged is outlived the same way.
        let mut m = Monotonic::new(1_000);
        m.offer(1 << 62);
        let verdicts: Vec<Verdict> = (1..=4).map(|v| m.offer(v)).collect();
        assert_eq!(verdicts[2], Verdict::Rebased);
        assert_eq!(verdicts[3], Verdict::Accepted);
    }

    proptest! {
        /// Whatever single value is slipped into a steadily growing stream (far off, or just
        /// ahead of it), fewer than CONFIRMING_VALUES real values after it are refused.
        #[test]
        fn a_single_forgery_costs_at_most_two_real_values(
            start in 0u64..1 << 40,
            step in 1u64..=1_000,
            at in 1usize..50,
            far in any::<u64>(),
            near in 0u64..3_000,
            near_not_far in any::<bool>(),
        ) {
            let mut m = Monotonic::new(1_000);
            let forged = if near_not_far { start + at as u64 * step + near } else { far };
            let mut refused = 0;
            for i in 0..100u64 {
                if i as usize == at {
                    m.offer(forged);
                }
                refused += u32::from(m.offer(start + i * step) == Verdict::Refused);
            }
            prop_assert!(refused < CONFIRMING_VALUES, "{} refused after forgery {}", refused, forged);
        }
    }
}
