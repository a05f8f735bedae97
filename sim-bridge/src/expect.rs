//! The `[expect]` rules of a scenario, checked by [`Expect`] itself against one robot's
//! summary, with the invariants every run is held to.

use crate::fields::{finite, positive_opt};
use crate::summary::RobotSummary;
use serde::{Deserialize, Deserializer};

/// The share of its ticks the planner must drive a robot in a scenario without link faults
/// of its own.
pub const DEFAULT_PLANNER_SHARE: f64 = 0.8;

/// What the run must achieve; `[expect]` in the file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// Every robot reaches its goal within this simulated time, seconds.
    #[serde(default, deserialize_with = "positive_opt")]
    pub reach_goal_within_s: Option<f64>,
    /// The smallest footprint-to-obstacle distance over the run is at least this, metres.
    #[serde(default, deserialize_with = "finite")]
    pub min_clearance_m: f64,
    /// At most this many control ticks in contact (clearance < 0).
    #[serde(default)]
    pub max_collision_ticks: u64,
    /// The run must end with every robot stuck short of its goal (a trap), if set.
    #[serde(default)]
    pub stuck: Option<bool>,
    /// At least this many FALLBACK engagements per robot.
    #[serde(default)]
    pub min_fallback_engagements: Option<u64>,
    /// At most this many FALLBACK engagements per robot (no flapping).
    #[serde(default)]
    pub max_fallback_engagements: Option<u64>,
    /// The mode every robot must end in: `nominal` or `fallback`.
    #[serde(default)]
    pub end_mode: Option<protocol::DriveMode>,
    /// Every robot spends at least this long in FALLBACK, s.
    #[serde(default)]
    pub min_fallback_time_s: Option<f64>,
    /// Every robot is driven by commands from at least this many planner sessions (2: it
    /// was taken over).
    #[serde(default)]
    pub min_planner_sessions: Option<u64>,
    /// Every robot is driven by the planner for at least this fraction of the ticks it is
    /// there (0-1). Default: [`DEFAULT_PLANNER_SHARE`] for a scenario without
    /// `[[link.faults]]`, not checked for one with them.
    #[serde(default, deserialize_with = "fraction_opt")]
    pub min_planner_share: Option<f64>,
    /// At least this many FALLBACK -> NOMINAL recoveries per robot.
    #[serde(default)]
    pub min_recoveries: Option<u64>,
    /// At most this many reversal ticks per robot (the summary's `reversals`: the direction
    /// of travel swung back by more than 120 degrees within 0.5 s, leading no nearer the
    /// goal).
    #[serde(default)]
    pub max_reversals: Option<u64>,
}

impl Default for Expect {
    fn default() -> Self {
        Self {
            reach_goal_within_s: None,
            min_clearance_m: 0.0,
            max_collision_ticks: 0,
            stuck: None,
            min_fallback_engagements: None,
            max_fallback_engagements: None,
            end_mode: None,
            min_fallback_time_s: None,
            min_planner_sessions: None,
            min_planner_share: None,
            min_recoveries: None,
            max_reversals: None,
        }
    }
}

fn fraction_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    let v = f64::deserialize(d)?;
    if (0.0..=1.0).contains(&v) {
        Ok(Some(v))
    } else {
        Err(serde::de::Error::custom(format!(
            "must be a fraction from 0 to 1, got {v}"
        )))
    }
}

impl Expect {
    /// One sentence per rule `s` breaks, in a fixed order. Besides the `[expect]` rules, every
    /// run is held to three invariants: FALLBACK engages within `engage_limit_ms` of the last
    /// fresh command's stamp (the budget plus one control tick); no tick in NOMINAL applies a
    /// command older than the budget, by the simulator's own clock; and the planner stops a
    /// robot's control loop once the robot has left.
    pub fn failures(&self, s: &RobotSummary, engage_limit_ms: f64) -> Vec<String> {
        let mut failures = Vec::new();
        if s.loop_stopped_on_leave == Some(false) {
            failures.push(format!(
                "robot {}: its planner still ran a control loop 3 s after the robot left",
                s.id
            ));
        }
        if let Some(n) = self.min_planner_sessions {
            if s.planner_sessions < n {
                failures.push(format!(
                    "robot {}: commanded by {} planner session(s), expected at least {n}",
                    s.id, s.planner_sessions
                ));
            }
        }
        // A robot that left short of its goal is judged on what it did while there.
        let left_early = s.left_s.is_some() && s.time_to_goal_s.is_none();
        if let Some(limit) = self.reach_goal_within_s.filter(|_| !left_early) {
            match s.time_to_goal_s {
                Some(t) if t <= limit => {}
                Some(t) => failures.push(format!(
                    "robot {}: reached its goal at {t:.2} s, later than {limit} s",
                    s.id
                )),
                None => failures.push(format!(
                    "robot {}: did not reach its goal within {limit} s (ended {:.2} m from it)",
                    s.id, s.final_distance_to_goal_m
                )),
            }
        }
        if s.min_clearance_m < self.min_clearance_m {
            failures.push(format!(
                "robot {}: min clearance {:.3} m is below the expected {:.3} m",
                s.id, s.min_clearance_m, self.min_clearance_m
            ));
        }
        if s.max_engage_delay_ms > engage_limit_ms {
            failures.push(format!(
                "robot {}: FALLBACK engaged {:.1} ms after the last fresh command's stamp, over budget + one tick ({engage_limit_ms:.1} ms)",
                s.id, s.max_engage_delay_ms
            ));
        }
        let e = self;
        if e.min_fallback_engagements
            .is_some_and(|n| s.fallback_engagements < n)
        {
            failures.push(format!(
                "robot {}: {} FALLBACK engagements, expected at least {}",
                s.id,
                s.fallback_engagements,
                e.min_fallback_engagements.unwrap_or(0)
            ));
        }
        if e.max_fallback_engagements
            .is_some_and(|n| s.fallback_engagements > n)
        {
            failures.push(format!(
                "robot {}: {} FALLBACK engagements (flapping), expected at most {}",
                s.id,
                s.fallback_engagements,
                e.max_fallback_engagements.unwrap_or(0)
            ));
        }
        if e.min_fallback_time_s.is_some_and(|t| s.fallback_time_s < t) {
            failures.push(format!(
                "robot {}: {:.2} s in FALLBACK, expected at least {:.2} s",
                s.id,
                s.fallback_time_s,
                e.min_fallback_time_s.unwrap_or(0.0)
            ));
        }
        if let Some(mode) = e.end_mode.filter(|_| s.left_s.is_none()) {
            if s.end_mode != mode {
                failures.push(format!(
                    "robot {}: ended in {:?}, expected {mode:?}",
                    s.id, s.end_mode
                ));
            }
        }
        if let Some(expected) = self.stuck {
            if s.stuck != expected {
                failures.push(format!(
                    "robot {}: stuck is {}, expected {expected}",
                    s.id, s.stuck
                ));
            }
        }
        if let Some(share) = self.min_planner_share {
            if s.planner_share < share {
                failures.push(format!(
                    "robot {}: the planner drove {:.1}% of its ticks, expected at least {:.1}%",
                    s.id,
                    100.0 * s.planner_share,
                    100.0 * share
                ));
            }
        }
        if let Some(n) = self.min_recoveries {
            if s.recoveries < n {
                failures.push(format!(
                    "robot {}: {} recoveries to NOMINAL, expected at least {n}",
                    s.id, s.recoveries
                ));
            }
        }
        if let Some(n) = self.max_reversals {
            if s.reversals > n {
                failures.push(format!(
                    "robot {}: {} reversal ticks (swinging between ways), expected at most {n}",
                    s.id, s.reversals
                ));
            }
        }
        if s.stale_nominal_ticks > 0 {
            failures.push(format!(
                "robot {}: {} ticks in NOMINAL applied a command older than the budget (by the simulator's clock)",
                s.id, s.stale_nominal_ticks
            ));
        }
        if s.collision_ticks > self.max_collision_ticks {
            failures.push(format!(
                "robot {}: {} collision ticks (at most {} expected)",
                s.id, s.collision_ticks, self.max_collision_ticks
            ));
        }
        failures
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::DriveMode;

    /// A robot that reached its goal at 10 s, clear of everything, NOMINAL at the end.
    fn good() -> RobotSummary {
        serde_json::from_value(serde_json::json!({
            "id": "g1", "reached_goal": true, "time_to_goal_s": 10.0, "min_clearance_m": 0.3,
            "collision_ticks": 0, "collision_ticks_approaching": 0, "collisions_at_fault": 0, "commands_applied": 100,
            "fallback_engagements": 1, "fallback_time_s": 1.0,
            "latency_ms": {"p50": 0.4, "p99": 1.0, "max": 2.0}, "rejected_messages": 0,
            "rejected": {"decode": 0, "wrong_robot": 0, "out_of_order": 0, "out_of_limits": 0},
            "final_distance_to_goal_m": 0.05, "odom_error_m": 0.0, "lidar_frames_published": 200,
            "ticks_driven_by_planner": 400, "ticks": 500, "lockstep_timeouts": 0,
            "missing_actuations": 0, "stuck": false, "max_engage_delay_ms": 260.0,
            "min_clearance_in_fallback_m": 0.4, "recoveries": 1, "end_mode": "nominal",
            "guard_vetoes": 0, "impairment_dropped": 0,
            "command_age_ms": {"p50": 50.0, "p99": 60.0, "max": 70.0}, "joined_s": 0.0,
            "left_s": null, "planner_sessions": 1, "loop_stopped_on_leave": null,
            "planner_share": 0.9, "stale_nominal_ticks": 0
        }))
        .expect("a complete robot summary")
    }

    const LIMIT_MS: f64 = 270.0;

    #[test]
    fn a_good_run_meets_the_defaults_and_every_rule_it_satisfies() {
        assert!(Expect::default().failures(&good(), LIMIT_MS).is_empty());
        let all = Expect {
            reach_goal_within_s: Some(10.0),
            min_clearance_m: 0.3,
            max_collision_ticks: 0,
            stuck: Some(false),
            min_fallback_engagements: Some(1),
            max_fallback_engagements: Some(1),
            end_mode: Some(DriveMode::Nominal),
            min_fallback_time_s: Some(1.0),
            min_planner_sessions: Some(1),
            min_planner_share: Some(0.9),
            min_recoveries: Some(1),
            max_reversals: Some(0),
        };
        assert_eq!(all.failures(&good(), LIMIT_MS), Vec::<String>::new());
    }

    /// Each rule, broken by one field, gives exactly one failure naming it.
    #[test]
    fn each_rule_fails_on_its_own() {
        type Breaks = Box<dyn Fn(&mut RobotSummary)>;
        let cases: Vec<(Expect, Breaks, &str)> = vec![
            (
                Expect {
                    reach_goal_within_s: Some(9.0),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "later than 9 s",
            ),
            (
                Expect {
                    reach_goal_within_s: Some(20.0),
                    ..Expect::default()
                },
                Box::new(|s| s.time_to_goal_s = None),
                "did not reach its goal within 20 s",
            ),
            (
                Expect::default(),
                Box::new(|s| s.min_clearance_m = -0.01),
                "min clearance",
            ),
            (
                Expect::default(),
                Box::new(|s| s.collision_ticks = 1),
                "collision ticks",
            ),
            (
                Expect {
                    max_reversals: Some(10),
                    ..Expect::default()
                },
                Box::new(|s| s.reversals = 11),
                "11 reversal ticks",
            ),
            (
                Expect {
                    stuck: Some(true),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "stuck is false, expected true",
            ),
            (
                Expect {
                    min_fallback_engagements: Some(2),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "expected at least 2",
            ),
            (
                Expect {
                    max_fallback_engagements: Some(0),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "(flapping)",
            ),
            (
                Expect {
                    end_mode: Some(DriveMode::Fallback),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "expected Fallback",
            ),
            (
                Expect {
                    min_fallback_time_s: Some(2.0),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "s in FALLBACK",
            ),
            (
                Expect {
                    min_planner_sessions: Some(2),
                    ..Expect::default()
                },
                Box::new(|_| {}),
                "planner session(s)",
            ),
            (
                Expect::default(),
                Box::new(|s| s.max_engage_delay_ms = 280.0),
                "over budget + one tick",
            ),
            (
                Expect::default(),
                Box::new(|s| {
                    s.left_s = Some(5.0);
                    s.loop_stopped_on_leave = Some(false);
                }),
                "still ran a control loop",
            ),
        ];
        for (expect, breaks, says) in cases {
            let mut s = good();
            breaks(&mut s);
            let failures = expect.failures(&s, LIMIT_MS);
            assert_eq!(failures.len(), 1, "{says}: {failures:?}");
            assert!(failures[0].contains(says), "{says}: {failures:?}");
            assert!(failures[0].starts_with("robot g1: "), "{failures:?}");
        }
    }

    #[test]
    fn a_robot_that_left_is_judged_on_what_it_did_while_there() {
        let expect = Expect {
            reach_goal_within_s: Some(5.0),
            end_mode: Some(DriveMode::Fallback),
            ..Expect::default()
        };
        let mut s = good();
        s.time_to_goal_s = None;
        s.left_s = Some(4.0);
        s.loop_stopped_on_leave = Some(true);
        assert!(expect.failures(&s, LIMIT_MS).is_empty());
    }
}
