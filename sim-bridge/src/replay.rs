//! `sim-bridge replay`: feeds a recording's odometry, goals and lidar frames through the
//! planner on the recorded clock and compares each command with the recorded one.

use crate::runner::planner_config_for;
use crate::scenario::Scenario;
use offboard::{OdomHistory, PlannerConfig, RobotPlanner};
use protocol::{Goal, Twist2};
use record::{CommandRecord, ReplayEvent};
use serde::Serialize;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// Why a recording could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The recording is not readable.
    #[error("{0}")]
    Read(#[from] record::ReadError),
    /// No planner configuration for a robot, or a recorded one that does not parse.
    #[error("robot {robot}: {reason}")]
    Config {
        /// Robot.
        robot: String,
        /// Why.
        reason: String,
    },
}

/// The replay of one robot.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RobotReplay {
    /// Robot.
    pub robot: String,
    /// Lidar frames in the recording.
    pub frames_recorded: u64,
    /// Frames the recorded planner answered (and the replay planned).
    pub frames_replayed: u64,
    /// Frames without a recorded command (the planner skipped them, or was down).
    pub frames_without_command: u64,
    /// Commands compared.
    pub commands_compared: u64,
    /// Commands identical in velocity, nominal, filter outcome, obstacles and barrier value.
    pub commands_identical: u64,
    /// Largest difference of (vx, vy, omega) between replayed and recorded commands.
    pub max_abs_diff: [f64; 3],
    /// Planner sessions seen (a restarted planner starts afresh in replay too).
    pub planner_sessions: u64,
    /// Commands missing from the recording (gaps in a session's sequence numbers): the
    /// replayed planner then misses frames the recorded one saw, and may differ after them.
    pub commands_missing: u64,
    /// The first difference, described.
    pub first_mismatch: Option<String>,
}

/// The replay of a recording.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ReplayReport {
    /// The recording.
    pub recording: String,
    /// One entry per robot.
    pub robots: Vec<RobotReplay>,
}

impl ReplayReport {
    /// Commands were compared and every one was identical.
    pub fn identical(&self) -> bool {
        !self.robots.is_empty()
            && self
                .robots
                .iter()
                .all(|r| r.commands_compared > 0 && r.commands_identical == r.commands_compared)
    }

    /// A few lines for people.
    pub fn human(&self) -> String {
        let mut out = format!("replay of {}\n", self.recording);
        for r in &self.robots {
            let _ = writeln!(
                out,
                "  {}: {}/{} commands identical ({} frames recorded, {} without command, {} planner session(s)); max |dv| = [{:.2e}, {:.2e}, {:.2e}]",
                r.robot,
                r.commands_identical,
                r.commands_compared,
                r.frames_recorded,
                r.frames_without_command,
                r.planner_sessions,
                r.max_abs_diff[0],
                r.max_abs_diff[1],
                r.max_abs_diff[2]
            );
            if r.commands_missing > 0 {
                let _ = writeln!(
                    out,
                    "    the recording misses {} command(s): those frames are planned again uncompared",
                    r.commands_missing
                );
            }
            if let Some(m) = &r.first_mismatch {
                let _ = writeln!(out, "    first difference: {m}");
            }
        }
        let _ = writeln!(
            out,
            "{}",
            if self.identical() {
                "IDENTICAL"
            } else {
                "DIFFERENT"
            }
        );
        out
    }
}

fn twist_diff(a: &Twist2, b: &Twist2) -> [f64; 3] {
    [
        (a.vx_mps - b.vx_mps).abs(),
        (a.vy_mps - b.vy_mps).abs(),
        (a.omega_radps - b.omega_radps).abs(),
    ]
}

/// What differs between a replayed and a recorded command, if anything.
fn difference(replayed: &CommandRecord, recorded: &CommandRecord) -> Option<String> {
    let mut what = Vec::new();
    if replayed.velocity_base != recorded.velocity_base {
        what.push(format!(
            "velocity {:?} vs recorded {:?}",
            replayed.velocity_base, recorded.velocity_base
        ));
    }
    if replayed.nominal_base != recorded.nominal_base {
        what.push("nominal".to_owned());
    }
    if replayed.filter != recorded.filter {
        what.push(format!(
            "filter {:?} vs {:?}",
            replayed.filter, recorded.filter
        ));
    }
    if replayed.obstacles != recorded.obstacles {
        what.push(format!(
            "{} obstacles vs {}",
            replayed.obstacles, recorded.obstacles
        ));
    }
    if replayed.goal_seq != recorded.goal_seq {
        what.push(format!(
            "goal {} vs {}",
            replayed.goal_seq, recorded.goal_seq
        ));
    }
    if replayed.min_barrier != recorded.min_barrier {
        what.push(format!(
            "h {:?} vs {:?}",
            replayed.min_barrier, recorded.min_barrier
        ));
    }
    (!what.is_empty()).then(|| {
        format!(
            "lidar frame {}: {}",
            recorded.answers_lidar_seq,
            what.join(", ")
        )
    })
}

/// Replays one robot's events with `config`, alone.
pub fn replay_robot(
    robot: &str,
    events: &[(u64, ReplayEvent)],
    config: &PlannerConfig,
) -> RobotReplay {
    replay_robot_among(robot, events, config, &FleetRecord::default())
}

/// One robot's odometry as its fleet's planner process heard it: the recording's time, the
/// robot, its footprint radius (metres) and the sample.
pub type FleetOdometry<'a> = (u64, &'a str, f64, &'a protocol::Odometry);

/// A robot's frame that the planner process answered: (its stamp, robot), sorted by stamp.
pub type FleetPlanned<'a> = (u64, &'a str);

/// What a recording holds of the fleet a robot's planner process served.
#[derive(Clone, Debug, Default)]
pub struct FleetRecord<'a> {
    /// Every robot's odometry, sorted by stamp.
    pub odometry: Vec<FleetOdometry<'a>>,
    /// Every robot's answered frames, sorted by stamp.
    pub planned: Vec<FleetPlanned<'a>>,
    /// Each robot's last frame or answer in the recording, its stamp.
    pub last_ns: HashMap<&'a str, u64>,
}

/// Replays one robot's events with `config`, among the `fleet` (the robot's own entries
/// are skipped): before each frame, the peers' odometry and their frames stamped before it are known, which is
/// all the live planner process went by (see [`offboard::Peers`]). A later planner session
/// of the robot is another process (a takeover, a restart), which hears the others afresh.
pub fn replay_robot_among(
    robot: &str,
    events: &[(u64, ReplayEvent)],
    config: &PlannerConfig,
    fleet: &FleetRecord<'_>,
) -> RobotReplay {
    let planned = &fleet.planned;
    let mut peers = offboard::Peers::new();
    let (mut heard, mut answered, mut fresh_from_ns) = (0, 0, 0);
    let own_answered: std::collections::HashSet<u64> = planned
        .iter()
        .filter(|(_, r)| *r == robot)
        .map(|(stamp, _)| *stamp)
        .collect();
    let mut out = RobotReplay {
        robot: robot.to_owned(),
        ..RobotReplay::default()
    };
    let recorded: HashMap<u64, &CommandRecord> = events
        .iter()
        .rev()
        .filter_map(|(_, e)| match e {
            ReplayEvent::Command(c) => Some((c.answers_lidar_seq, c)),
            _ => None,
        })
        .collect();
    // Which goal a planner had when it planned is in its command: a restarted planner may
    // or may not have heard the goal published just after it started.
    let goals: HashMap<u64, &Goal> = events
        .iter()
        .filter_map(|(_, e)| match e {
            ReplayEvent::Goal(g) => Some((g.seq, g)),
            _ => None,
        })
        .collect();
    let mut odom = OdomHistory::default();
    let mut goal = offboard::node::GoalInbox::default();
    let mut planner: Option<(u128, RobotPlanner)> = None;
    let mut last_seq: Option<u64> = None;
    for (_, event) in events {
        match event {
            ReplayEvent::Odometry(o) => {
                odom.push(o.stamp_robot_ns, o.odom_from_base);
            }
            ReplayEvent::Goal(g) => {
                goal.offer(g.clone());
            }
            ReplayEvent::Lidar(frame) => {
                out.frames_recorded += 1;
                let expected = recorded.get(&frame.seq).copied();
                let at_ns = frame.stamp_robot_ns;
                if let (Some(e), Some((session, _))) = (expected, &planner) {
                    if e.planner_session != *session {
                        peers = offboard::Peers::new();
                        fresh_from_ns = at_ns;
                    }
                }
                while let Some((.., peer, radius_m, o)) = fleet
                    .odometry
                    .get(heard)
                    .filter(|(.., o)| o.stamp_robot_ns < at_ns)
                {
                    if o.stamp_robot_ns >= fresh_from_ns {
                        peers.update(peer, &config.fleet, *radius_m, o);
                    }
                    heard += 1;
                }
                while let Some((stamp, peer)) =
                    planned.get(answered).filter(|(stamp, _)| *stamp < at_ns)
                {
                    if *stamp >= fresh_from_ns {
                        peers.planned(peer, *stamp);
                    }
                    answered += 1;
                }
                // A peer with no frame from this frame's stamp on has left: the live process
                // stopped its loop, and forgot it, before then.
                for (peer, last_ns) in &fleet.last_ns {
                    if *peer != robot && *last_ns < at_ns {
                        peers.forget(peer);
                    }
                }
                // A frame whose command the recording missed, though the planner answered it
                // (its session's sequence skips there), is planned again uncompared, so the
                // replay follows the planner past it.
                let uncompared = expected.is_none()
                    && planner.is_some()
                    && own_answered.contains(&frame.stamp_robot_ns);
                if expected.is_none() && !uncompared {
                    out.frames_without_command += 1;
                    continue;
                }
                // As the live planner places a frame: one that only a restarted clock's
                // odometry places makes that clock's the history, and drops the old goal.
                let restarts = odom.clock_restarts();
                let placed = odom.place(frame.stamp_robot_ns);
                if odom.clock_restarts() != restarts {
                    goal.restart();
                }
                let Some(pose) = placed else {
                    out.frames_without_command += 1;
                    continue;
                };
                let Some(expected) = expected else {
                    out.frames_without_command += 1;
                    if let Some((_, p)) = planner.as_mut() {
                        let others =
                            peers.obstacles_for(robot, &config.fleet, frame.stamp_robot_ns);
                        p.plan_among(frame, &pose, goal.current(), &others);
                    }
                    continue;
                };
                // A new planner session (a restart) starts with fresh tracks and integrators.
                if planner
                    .as_ref()
                    .is_none_or(|(s, _)| *s != expected.planner_session)
                {
                    out.planner_sessions += 1;
                    last_seq = None;
                    planner = Some((
                        expected.planner_session,
                        RobotPlanner::new(robot, config.clone(), expected.planner_session),
                    ));
                }
                let Some((_, p)) = planner.as_mut() else {
                    continue;
                };
                let expected_seq = last_seq.map_or(1, |s| s + 1);
                out.commands_missing += expected.seq.saturating_sub(expected_seq);
                last_seq = Some(expected.seq);
                let planned_goal = match expected.goal_seq {
                    0 => None,
                    seq => goals.get(&seq).copied().or(goal.current()),
                };
                let others = peers.obstacles_for(robot, &config.fleet, frame.stamp_robot_ns);
                let replayed =
                    CommandRecord::from(&p.plan_among(frame, &pose, planned_goal, &others).command);
                out.frames_replayed += 1;
                out.commands_compared += 1;
                let d = twist_diff(&replayed.velocity_base, &expected.velocity_base);
                for (m, d) in out.max_abs_diff.iter_mut().zip(d) {
                    *m = m.max(d);
                }
                match difference(&replayed, expected) {
                    None => out.commands_identical += 1,
                    Some(m) => {
                        if out.first_mismatch.is_none() {
                            out.first_mismatch = Some(m);
                        }
                    }
                }
            }
            // A restart shows in the commands' planner session, which starts a fresh planner.
            ReplayEvent::PlannerAlive(_) | ReplayEvent::Config(_) | ReplayEvent::Command(_) => {}
        }
    }
    out
}

/// The stamps of the frames a robot's planner answered: those with a recorded command,
/// and those between two commands of one planner session whose sequence numbers skip (the
/// recording missed the command, the planner did not).
fn answered_frames(events: &[(u64, ReplayEvent)]) -> Vec<u64> {
    let mut commands: Vec<&CommandRecord> = events
        .iter()
        .filter_map(|(_, e)| match e {
            ReplayEvent::Command(c) => Some(c),
            _ => None,
        })
        .collect();
    commands.sort_by_key(|c| (c.planner_session, c.seq));
    let frames: Vec<u64> = events
        .iter()
        .filter_map(|(_, e)| match e {
            ReplayEvent::Lidar(f) => Some(f.stamp_robot_ns),
            _ => None,
        })
        .collect();
    let mut out: Vec<u64> = commands.iter().map(|c| c.answers_stamp_robot_ns).collect();
    for pair in commands.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if a.planner_session == b.planner_session && b.seq > a.seq + 1 {
            let (from, to) = (a.answers_stamp_robot_ns, b.answers_stamp_robot_ns);
            out.extend(frames.iter().filter(|&&f| from < f && f < to));
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// Replays every robot of the recording at `path`, with the recorded planner configuration or
/// the one `scenario` gives for a robot of the same id.
pub fn replay_file(path: &Path, scenario: Option<&Scenario>) -> Result<ReplayReport, ReplayError> {
    let bytes = std::fs::read(path).map_err(|source| ReplayError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let events = record::read_replay_events(&bytes)?;
    let mut report = ReplayReport {
        recording: path.display().to_string(),
        robots: Vec::new(),
    };
    let mut configs = Vec::new();
    for (robot, list) in &events {
        let config = match scenario {
            Some(s) => s
                .robots
                .iter()
                .find(|r| r.id.as_str() == robot)
                .map(|r| planner_config_for(s, r))
                .ok_or_else(|| ReplayError::Config {
                    robot: robot.clone(),
                    reason: "not in the given scenario".to_owned(),
                })?,
            None => {
                let recorded = list.iter().find_map(|(_, e)| match e {
                    ReplayEvent::Config(c) => Some(c.config.clone()),
                    _ => None,
                });
                let value = recorded.ok_or_else(|| ReplayError::Config {
                    robot: robot.clone(),
                    reason: "the recording has no planner configuration; pass --config".to_owned(),
                })?;
                serde_json::from_value(value).map_err(|e| ReplayError::Config {
                    robot: robot.clone(),
                    reason: format!("recorded planner configuration: {e}"),
                })?
            }
        };
        configs.push((robot, list, config));
    }
    // The planner process served every robot of the recording (the simulator's in-process
    // planner): each knew the others from their odometry.
    let mut odometry: Vec<FleetOdometry<'_>> = configs
        .iter()
        .flat_map(|(robot, list, config)| {
            list.iter().filter_map(|(t, e)| match e {
                ReplayEvent::Odometry(o) => Some((*t, robot.as_str(), config.robot.radius_m, o)),
                _ => None,
            })
        })
        .collect();
    odometry.sort_by_key(|(t, .., o)| (o.stamp_robot_ns, *t));
    let mut planned: Vec<FleetPlanned<'_>> = configs
        .iter()
        .flat_map(|(robot, list, _)| {
            answered_frames(list)
                .into_iter()
                .map(|stamp| (stamp, robot.as_str()))
        })
        .collect();
    planned.sort();
    let last_ns = configs
        .iter()
        .map(|(robot, list, _)| {
            let last = list
                .iter()
                .filter_map(|(_, e)| match e {
                    ReplayEvent::Lidar(f) => Some(f.stamp_robot_ns),
                    ReplayEvent::Command(c) => Some(c.answers_stamp_robot_ns),
                    _ => None,
                })
                .max()
                .unwrap_or(0);
            (robot.as_str(), last)
        })
        .collect();
    let fleet = FleetRecord {
        odometry,
        planned,
        last_ns,
    };
    for (robot, list, config) in &configs {
        report
            .robots
            .push(replay_robot_among(robot, list, config, &fleet));
    }
    Ok(report)
}
