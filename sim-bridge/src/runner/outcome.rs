//! The run's summary: per robot, what the simulator measured with the agent's and the
//! planner's own stats, the planner's timings, and the verdict of every `[expect]` rule.

use super::membership::query_stats;
use super::recording::wait_for_recorded;
use super::sim_robot::SimRobot;
use super::RunOptions;
use crate::clock::ClockMode;
use crate::scenario::Scenario;
use crate::summary::{Percentiles, Summary};
use protocol::KeyScheme;
use record::Recorder;
use std::time::Instant;

/// Everything the summary is made from besides the robots.
pub(super) struct RunEnd<'a> {
    pub(super) scenario: &'a Scenario,
    pub(super) options: &'a RunOptions,
    pub(super) session: &'a zenoh::Session,
    pub(super) keys: &'a KeyScheme,
    pub(super) recorder: Option<&'a Recorder>,
    /// Control ticks run (the final one included).
    pub(super) ticks: u64,
    pub(super) dt_s: f64,
    pub(super) sim_time_s: f64,
    /// Per robot, the report of the newest command published for it.
    pub(super) planner_sessions: &'a super::PlannerWatch,
    pub(super) wall_start: Instant,
}

impl RunEnd<'_> {
    /// The summary of the run of `robots`.
    pub(super) fn summarise(&self, robots: &[SimRobot]) -> Summary {
        let mut summaries = Vec::new();
        let mut failures = Vec::new();
        let (mut perception, mut qp, mut infeasible) =
            (Percentiles::default(), Percentiles::default(), 0);
        for r in robots {
            let (status, planner) = match &r.stats_at_leave {
                Some(stats) => stats.clone(),
                None => query_stats(self.session, self.keys, &r.spec.id),
            };
            if let (Some(rec), None) = (self.recorder, &r.left_s) {
                wait_for_recorded(rec, r.spec.id.as_str(), status.as_ref(), planner.as_ref());
            }
            if status.is_none() {
                failures.push(format!(
                    "robot {}: the onboard agent did not answer its stats query",
                    r.spec.id
                ));
            }
            if let Some(p) = &planner {
                perception.p50 = perception.p50.max(p.perception_us.p50);
                perception.p99 = perception.p99.max(p.perception_us.p99);
                qp.p50 = qp.p50.max(p.qp_us.p50);
                qp.p99 = qp.p99.max(p.qp_us.p99);
                infeasible += p.qp_infeasible;
            }
            // Sessions whose commands the agent applied: a forger's, refused, do not count.
            let sessions = status
                .as_ref()
                .map_or(0, |s| s.counters.planner_sessions_applied);
            let report = self
                .planner_sessions
                .last_report
                .get(r.spec.id.as_str())
                .copied();
            summaries.push(r.summary(status.as_ref(), self.ticks, self.dt_s, sessions, report));
        }
        // The invariant of the fallback, checked in every run: engagement within the budget
        // plus one control tick.
        let engage_limit_ms = self.scenario.link.budget_ms + self.dt_s * 1e3 + 1e-6;
        for s in &summaries {
            failures.extend(self.scenario.expect.failures(s, engage_limit_ms));
        }
        Summary {
            scenario: self.scenario.name.clone(),
            sim_time_s: self.sim_time_s,
            passed: failures.is_empty(),
            failures,
            robots: summaries,
            perception_us: perception,
            qp_us: qp,
            qp_infeasible: infeasible,
            clock: match self.options.clock {
                ClockMode::Simulated => "simulated".into(),
                ClockMode::Realtime => "realtime".into(),
            },
            wall_time_s: self.wall_start.elapsed().as_secs_f64(),
            signed: self.options.keyring.is_signed(),
        }
    }
}
