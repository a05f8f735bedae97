//! The link-loss fallback rule, the robot's core safety rule: from the age of the newest
//! valid command, the latency budget and the recovery time, who drives and when that changes.
//!
//! Pure and synchronous: the robot clock's `now` is passed in on every step. NOMINAL ->
//! FALLBACK as soon as no command younger than the budget is in hand (so, checked every
//! control tick, the guard engages at most one tick after the budget runs out); FALLBACK ->
//! NOMINAL once commands have stayed fresh for the recovery time (hysteresis: a delay that
//! straddles the budget must not make the mode flap), at once for the very first command.

use protocol::DriveMode;

/// The rule's two durations, robot clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FallbackRule {
    /// A command older than this (now - its echoed sensor stamp) is stale, ns.
    pub budget_ns: u64,
    /// Commands must stay fresh this long before FALLBACK hands back to NOMINAL, ns.
    pub recovery_ns: u64,
}

/// A change of mode, with what caused it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transition {
    /// NOMINAL -> FALLBACK: no command younger than the budget. `command_age_ns` is the age
    /// of the newest command (now - its stamp; now itself when there never was one).
    Engaged {
        /// Age of the newest command, ns.
        command_age_ns: u64,
    },
    /// FALLBACK -> NOMINAL: commands have been fresh for `fresh_for_ns`. `first`: the first
    /// NOMINAL of the run (the start, not a recovery from a link loss).
    Recovered {
        /// How long commands have been fresh, ns.
        fresh_for_ns: u64,
        /// The run's first NOMINAL.
        first: bool,
    },
}

/// The outcome of one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Step {
    /// The newest command is younger than the budget.
    pub fresh: bool,
    /// The transition taken this step, if any.
    pub transition: Option<Transition>,
}

/// The fallback rule's state: the mode, since when commands have been fresh, and whether
/// the robot was ever in NOMINAL. Starts in FALLBACK: no command has been seen.
#[derive(Clone, Debug)]
pub struct ModeMachine {
    rule: FallbackRule,
    mode: DriveMode,
    fresh_since_ns: Option<u64>,
    ever_nominal: bool,
    /// The first step's time: the start-up, before any command, lasts at most a budget.
    first_step_ns: Option<u64>,
}

impl ModeMachine {
    /// In FALLBACK, before any command.
    pub fn new(rule: FallbackRule) -> Self {
        Self {
            rule,
            mode: DriveMode::Fallback,
            fresh_since_ns: None,
            ever_nominal: false,
            first_step_ns: None,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> DriveMode {
        self.mode
    }

    /// Whether the robot has been in NOMINAL at least once.
    pub fn ever_nominal(&self) -> bool {
        self.ever_nominal
    }

    /// Whether the guard is in charge for a reason (counted as fallback time): FALLBACK
    /// after the robot has been NOMINAL, or once the start-up has lasted longer than the
    /// budget without a fresh command (a planner that never answers leaves the guard to
    /// drive from the start). The start-up wait for the first command is not counted.
    pub fn guard_in_charge(&self, now_ns: u64) -> bool {
        self.mode == DriveMode::Fallback
            && (self.ever_nominal
                || self
                    .first_step_ns
                    .is_some_and(|t| now_ns.saturating_sub(t) > self.rule.budget_ns))
    }

    /// The rule.
    pub fn rule(&self) -> FallbackRule {
        self.rule
    }

    /// One control tick at robot time `now_ns`, with the echoed sensor stamp of the newest
    /// valid command (None before the first).
    pub fn step(&mut self, now_ns: u64, newest_command_stamp_ns: Option<u64>) -> Step {
        self.first_step_ns.get_or_insert(now_ns);
        let fresh = newest_command_stamp_ns
            .is_some_and(|stamp| now_ns.saturating_sub(stamp) <= self.rule.budget_ns);
        if fresh {
            self.fresh_since_ns.get_or_insert(now_ns);
        } else {
            self.fresh_since_ns = None;
        }
        let transition = match (self.mode, fresh) {
            (DriveMode::Nominal, false) => {
                self.mode = DriveMode::Fallback;
                Some(Transition::Engaged {
                    command_age_ns: now_ns.saturating_sub(newest_command_stamp_ns.unwrap_or(0)),
                })
            }
            (DriveMode::Fallback, true) => {
                let fresh_for_ns = now_ns.saturating_sub(self.fresh_since_ns.unwrap_or(now_ns));
                let first = !self.ever_nominal;
                (first || fresh_for_ns >= self.rule.recovery_ns).then(|| {
                    self.mode = DriveMode::Nominal;
                    self.ever_nominal = true;
                    Transition::Recovered {
                        fresh_for_ns,
                        first,
                    }
                })
            }
            _ => None,
        };
        Step { fresh, transition }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const RULE: FallbackRule = FallbackRule {
        budget_ns: 250 * MS,
        recovery_ns: 500 * MS,
    };

    /// A machine that has just gone NOMINAL on a command stamped at 0.
    fn nominal() -> ModeMachine {
        let mut m = ModeMachine::new(RULE);
        m.step(10 * MS, Some(0));
        assert_eq!(m.mode(), DriveMode::Nominal);
        m
    }

    #[test]
    fn starts_in_fallback_and_stays_there_without_commands() {
        let mut m = ModeMachine::new(RULE);
        assert_eq!(m.mode(), DriveMode::Fallback);
        for t in 0..100 {
            let step = m.step(t * 20 * MS, None);
            assert_eq!(
                step,
                Step {
                    fresh: false,
                    transition: None
                }
            );
        }
        assert!(!m.ever_nominal());
    }

    #[test]
    fn the_start_up_counts_as_fallback_only_past_the_budget() {
        let mut m = ModeMachine::new(RULE);
        m.step(1000 * MS, None);
        assert!(!m.guard_in_charge(1000 * MS));
        m.step(1250 * MS, None);
        assert!(!m.guard_in_charge(1250 * MS));
        m.step(1260 * MS, None);
        assert!(m.guard_in_charge(1260 * MS));
        // A command hands over; a later loss counts at once.
        m.step(1280 * MS, Some(1270 * MS));
        assert!(!m.guard_in_charge(1280 * MS));
        m.step(1600 * MS, Some(1270 * MS));
        assert!(m.guard_in_charge(1600 * MS));
    }

    #[test]
    fn the_first_fresh_command_hands_over_at_once() {
        let mut m = ModeMachine::new(RULE);
        let step = m.step(5_000 * MS, Some(4_900 * MS));
        assert_eq!(
            step.transition,
            Some(Transition::Recovered {
                fresh_for_ns: 0,
                first: true
            })
        );
        assert_eq!(m.mode(), DriveMode::Nominal);
        assert!(m.ever_nominal());
    }

    #[test]
    fn a_first_command_already_stale_does_not_hand_over() {
        let mut m = ModeMachine::new(RULE);
        let step = m.step(1_000 * MS, Some(1_000 * MS - RULE.budget_ns - 1));
        assert_eq!(step.transition, None);
        assert!(!step.fresh);
        assert_eq!(m.mode(), DriveMode::Fallback);
    }

    #[test]
    fn engages_on_the_first_tick_past_the_budget_and_not_before() {
        let mut m = nominal();
        // Exactly at the budget the command still counts.
        let at_budget = m.step(RULE.budget_ns, Some(0));
        assert_eq!(at_budget.transition, None);
        assert!(at_budget.fresh);
        // One nanosecond later it does not: engage, reporting the command's age.
        let past = m.step(RULE.budget_ns + 1, Some(0));
        assert_eq!(
            past.transition,
            Some(Transition::Engaged {
                command_age_ns: RULE.budget_ns + 1
            })
        );
        assert_eq!(m.mode(), DriveMode::Fallback);
        // Staying stale is no new transition.
        assert_eq!(m.step(RULE.budget_ns + 20 * MS, Some(0)).transition, None);
    }

    #[test]
    fn closed_loop_engagement_comes_within_budget_plus_one_tick() {
        // 50 Hz ticks, commands arriving every tick until the link dies at 3 s: the engaging
        // tick is the first whose now is past the newest stamp plus the budget.
        let tick = 20 * MS;
        let mut m = ModeMachine::new(RULE);
        let mut newest = None;
        let mut engaged_at = None;
        for k in 0..400u64 {
            let now = k * tick;
            if now < 3_000 * MS {
                newest = Some(now.saturating_sub(60 * MS));
            }
            if let Some(Transition::Engaged { command_age_ns }) = m.step(now, newest).transition {
                assert!(command_age_ns > RULE.budget_ns);
                assert!(command_age_ns <= RULE.budget_ns + tick, "{command_age_ns}");
                engaged_at.get_or_insert(now);
            }
        }
        let last_stamp = newest.expect("commands were sent");
        let engaged_at = engaged_at.expect("the guard engaged");
        assert!(engaged_at > last_stamp + RULE.budget_ns);
        assert!(engaged_at <= last_stamp + RULE.budget_ns + tick);
    }

    #[test]
    fn recovery_waits_for_the_recovery_time_of_fresh_commands() {
        let mut m = nominal();
        m.step(1_000 * MS, Some(0));
        assert_eq!(m.mode(), DriveMode::Fallback);
        // Fresh again from 2 s: not yet NOMINAL until 500 ms of fresh commands.
        let start = 2_000 * MS;
        let first = m.step(start, Some(start));
        assert!(first.fresh);
        assert_eq!(first.transition, None);
        let almost = m.step(
            start + RULE.recovery_ns - 1,
            Some(start + RULE.recovery_ns - 1),
        );
        assert_eq!(almost.transition, None);
        let done = m.step(start + RULE.recovery_ns, Some(start + RULE.recovery_ns));
        assert_eq!(
            done.transition,
            Some(Transition::Recovered {
                fresh_for_ns: RULE.recovery_ns,
                first: false
            })
        );
        assert_eq!(m.mode(), DriveMode::Nominal);
    }

    #[test]
    fn a_stale_tick_restarts_the_recovery_time() {
        let mut m = nominal();
        m.step(1_000 * MS, Some(0));
        let start = 2_000 * MS;
        m.step(start, Some(start));
        // One stale tick 400 ms in: the fresh time starts again.
        let stale_at = start + 400 * MS;
        assert!(!m.step(stale_at, Some(stale_at - RULE.budget_ns - 1)).fresh);
        let again = stale_at + 20 * MS;
        m.step(again, Some(again));
        // 500 ms after the first fresh tick, but only 480 ms after the second run began.
        assert_eq!(
            m.step(start + RULE.recovery_ns, Some(start + RULE.recovery_ns))
                .transition,
            None
        );
        assert_eq!(m.mode(), DriveMode::Fallback);
        let back = m.step(again + RULE.recovery_ns, Some(again + RULE.recovery_ns));
        assert!(matches!(
            back.transition,
            Some(Transition::Recovered { first: false, .. })
        ));
    }

    #[test]
    fn jitter_around_the_budget_does_not_flap() {
        // Command ages alternating 200 / 300 ms each tick, on a 250 ms budget: one
        // engagement, and no recovery while the link keeps straddling the budget.
        let tick = 20 * MS;
        let mut m = nominal();
        let (mut engagements, mut recoveries) = (0, 0);
        for k in 1..500u64 {
            let now = 1_000 * MS + k * tick;
            let age = if k % 2 == 0 { 200 * MS } else { 300 * MS };
            match m.step(now, Some(now - age)).transition {
                Some(Transition::Engaged { .. }) => engagements += 1,
                Some(Transition::Recovered { .. }) => recoveries += 1,
                None => {}
            }
        }
        assert_eq!((engagements, recoveries), (1, 0));
    }
}
