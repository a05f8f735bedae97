//! The planner's Zenoh edge for one robot: subscribes to its lidar, odometry and goal,
//! runs `RobotPlanner` on each frame in its own thread, publishes commands and answers stats.

use crate::config::PlannerConfig;
use crate::mailbox::Mailbox;
use crate::odom_history::OdomHistory;
use crate::peers::Peers;
use crate::planner::RobotPlanner;
use crate::stats::TimingWindow;
use protocol::{
    decode, encode, DecodeLimits, Goal, KeyScheme, LidarFrame, Monotonic, Odometry, PlannerStats,
    RefusalLog, RobotId, Topic, Verdict,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Planner node failures.
#[derive(Debug, thiserror::Error)]
pub enum PlannerNodeError {
    /// A Zenoh declaration failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A signing key this planner needs is missing or malformed.
    #[error(transparent)]
    Keys(#[from] auth::KeyError),
}

/// Largest step between consecutive goal sequence numbers that continues the operator's
/// stream (goals lost on the link make gaps).
const MAX_GOAL_SEQ_JUMP: u64 = 1_000;

/// The robot's current goal as the planner believes it: a newer goal replaces it (the same
/// sequence number again too: a re-sent goal); one forged far ahead (seq 2^62) does not shut
/// out the operator's next ones, and an operator that restarts from 1 is followed.
#[derive(Clone, Debug)]
pub struct GoalInbox {
    current: Option<Goal>,
    seqs: Monotonic,
    /// The newest goal not believed (an operator that restarted, or a forger).
    refused: Option<Goal>,
}

impl Default for GoalInbox {
    fn default() -> Self {
        Self {
            current: None,
            seqs: Monotonic::new(MAX_GOAL_SEQ_JUMP),
            refused: None,
        }
    }
}

impl GoalInbox {
    /// Takes `goal` if it is believed; false if it is not.
    pub fn offer(&mut self, goal: Goal) -> bool {
        let again = self.current.as_ref().is_some_and(|c| c.seq == goal.seq);
        if again || self.seqs.offer(goal.seq) != Verdict::Refused {
            self.current = Some(goal);
            self.refused = None;
            return true;
        }
        self.refused = Some(goal);
        false
    }

    /// The robot restarted: the current goal was in its old odometry frame. The newest goal
    /// offered since it was (one sent for the new run) is believed, and the sequence starts
    /// again from it.
    pub fn restart(&mut self) {
        let next = self.refused.take();
        *self = GoalInbox::default();
        if let Some(g) = next {
            self.offer(g);
        }
    }

    /// The believed goal.
    pub fn current(&self) -> Option<&Goal> {
        self.current.as_ref()
    }
}

fn zerr(e: impl std::fmt::Display) -> PlannerNodeError {
    PlannerNodeError::Zenoh(e.to_string())
}

struct StatsState {
    frames: u64,
    commands: u64,
    rejected: u64,
    unauthenticated: u64,
    infeasible: u64,
    perception_us: TimingWindow,
    qp_us: TimingWindow,
}

impl StatsState {
    fn snapshot(&self, robot_id: &str) -> PlannerStats {
        PlannerStats {
            robot_id: robot_id.to_owned(),
            frames: self.frames,
            commands: self.commands,
            rejected_frames: self.rejected,
            rejected_unauthenticated: self.unauthenticated,
            perception_us: self.perception_us.summary(),
            qp_us: self.qp_us.summary(),
            qp_infeasible: self.infeasible,
        }
    }
}

/// Whether `sample`'s tag checks against `seal`; a refusal is counted and logged once.
fn admitted(
    seal: &auth::Seal,
    sample: &zenoh::sample::Sample,
    bytes: &[u8],
    stats: &Mutex<StatsState>,
    logged: &RefusalLog,
    what: &str,
) -> bool {
    match seal.admit_sample(sample, bytes) {
        Ok(()) => true,
        Err(e) => {
            let mut s = lock(stats);
            s.rejected += 1;
            s.unauthenticated += 1;
            if let Some(left_out) = logged.note(Instant::now()) {
                tracing::warn!(error = %e, left_out, "{what} not authenticated, ignored (logged once per 10 s; left_out: since the last line)");
            } else {
                tracing::debug!(error = %e, "{what} not authenticated");
            }
            false
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running planner for one robot; stops when dropped.
pub struct PlannerNode {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<Mutex<StatsState>>,
    robot_id: RobotId,
}

/// A random 128-bit planner session id (a CSPRNG seeded by the operating system): another
/// sender cannot guess it, and with keys it cannot borrow it.
pub fn new_session_id() -> u128 {
    rand::random()
}

impl PlannerNode {
    /// Declares the node's Zenoh entities on `session` and starts its thread.
    pub fn spawn(
        session: &zenoh::Session,
        keys: &KeyScheme,
        robot_id: &RobotId,
        config: PlannerConfig,
    ) -> Result<Self, PlannerNodeError> {
        Self::spawn_in_fleet(session, keys, robot_id, config, None)
    }

    /// As [`PlannerNode::spawn`], one of several robots of a planner process that share
    /// `peers`: each publishes its odometry there and avoids the others.
    pub fn spawn_in_fleet(
        session: &zenoh::Session,
        keys: &KeyScheme,
        robot_id: &RobotId,
        config: PlannerConfig,
        peers: Option<Peers>,
    ) -> Result<Self, PlannerNodeError> {
        let peers = peers.filter(|_| config.fleet.avoid_robots);
        let limits = DecodeLimits::default();
        let stats = Arc::new(Mutex::new(StatsState {
            frames: 0,
            commands: 0,
            rejected: 0,
            unauthenticated: 0,
            infeasible: 0,
            perception_us: TimingWindow::new(100_000),
            qp_us: TimingWindow::new(100_000),
        }));
        let odom = Arc::new(Mutex::new(OdomHistory::default()));
        let goal: Arc<Mutex<GoalInbox>> = Arc::new(Mutex::new(GoalInbox::default()));
        let id = robot_id.to_string();

        // Odometry and goal land in shared cells from Zenoh's thread, in arrival order, so a
        // lidar frame published after its odometry always finds it.
        let (cell, stats_c, rid) = (odom.clone(), stats.clone(), id.clone());
        let odom_refusals = RefusalLog::default();
        let (peers_c, fleet_c, radius) =
            (peers.clone(), config.fleet.clone(), config.robot.radius_m);
        let sensor_seal = auth::Seal::of(&config.keyring, auth::Signer::Robot, robot_id.as_str())?;
        let command_seal =
            auth::Seal::of(&config.keyring, auth::Signer::Planner, robot_id.as_str())?;
        let goal_seal = auth::Seal::of(&config.keyring, auth::Signer::Operator, robot_id.as_str())?;
        let (seal, stats_a) = (sensor_seal.clone(), stats.clone());
        let odom_auth = RefusalLog::default();
        let odom_sub = session
            .declare_subscriber(keys.key(robot_id, Topic::Odom))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if !admitted(&seal, &sample, &bytes, &stats_a, &odom_auth, "odometry") {
                    return;
                }
                match decode::<Odometry>(&bytes, &limits) {
                    Ok(o) if o.robot_id == rid => {
                        let believed = lock(&cell).push(o.stamp_robot_ns, o.odom_from_base);
                        if let (true, Some(p)) = (believed, &peers_c) {
                            p.update(&rid, &fleet_c, radius, &o);
                        }
                    }
                    Ok(_) => lock(&stats_c).rejected += 1,
                    Err(e) => {
                        lock(&stats_c).rejected += 1;
                        if let Some(left_out) = odom_refusals.note(Instant::now()) {
                            tracing::warn!(error = %e, left_out, "odometry rejected (logged once per 10 s)");
                        } else {
                            tracing::debug!(error = %e, "odometry rejected");
                        }
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        let (cell, stats_c, rid) = (goal.clone(), stats.clone(), id.clone());
        let goal_refusals = RefusalLog::default();
        let (stats_a, goal_auth) = (stats.clone(), RefusalLog::default());
        let goal_sub = session
            .declare_subscriber(keys.key(robot_id, Topic::Goal))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if !admitted(&goal_seal, &sample, &bytes, &stats_a, &goal_auth, "goal") {
                    return;
                }
                match decode::<Goal>(&bytes, &limits) {
                    Ok(g) if g.robot_id == rid => {
                        lock(&cell).offer(g);
                    }
                    Ok(_) => lock(&stats_c).rejected += 1,
                    Err(e) => {
                        lock(&stats_c).rejected += 1;
                        if let Some(left_out) = goal_refusals.note(Instant::now()) {
                            tracing::warn!(error = %e, left_out, "goal rejected (logged once per 10 s)");
                        } else {
                            tracing::debug!(error = %e, "goal rejected");
                        }
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        // Only the newest frame matters: a planner that falls behind skips, never queues.
        // Frames are checked and decoded before the mailbox, so what is forged or garbled
        // cannot push a real frame out.
        let frames: Arc<Mailbox<LidarFrame>> = Arc::new(Mailbox::new());
        let (frames_c, stats_a, rid) = (frames.clone(), stats.clone(), id.clone());
        let (lidar_auth, lidar_refusals) = (RefusalLog::default(), RefusalLog::default());
        let lidar_sub = session
            .declare_subscriber(keys.key(robot_id, Topic::Lidar))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if !admitted(&sensor_seal, &sample, &bytes, &stats_a, &lidar_auth, "lidar frame") {
                    return;
                }
                match decode::<LidarFrame>(&bytes, &limits) {
                    Ok(f) if f.robot_id == rid => frames_c.put(f),
                    other => {
                        lock(&stats_a).rejected += 1;
                        if let Some(left_out) = lidar_refusals.note(Instant::now()) {
                            tracing::warn!(result = ?other.err(), left_out, "lidar frame rejected (logged once per 10 s)");
                        } else {
                            tracing::debug!(result = ?other.err(), "lidar frame rejected");
                        }
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        let cmd_pub = session
            .declare_publisher(keys.key(robot_id, Topic::Cmd))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(zerr)?;
        // Viewers only: never allowed to slow the command path.
        let obstacles_pub = session
            .declare_publisher(keys.key(robot_id, Topic::Obstacles))
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::DataLow)
            .wait()
            .map_err(zerr)?;
        let (stats_c, rid) = (stats.clone(), id.clone());
        let queryable = session
            .declare_queryable(keys.key(robot_id, Topic::PlannerStats))
            .callback(move |query| {
                let snapshot = lock(&stats_c).snapshot(&rid);
                if let Err(e) = query
                    .reply(query.key_expr().clone(), encode(&snapshot))
                    .wait()
                {
                    tracing::warn!(error = %e, "stats reply failed");
                }
            })
            .wait()
            .map_err(zerr)?;
        let token = session
            .liveliness()
            .declare_token(keys.key(robot_id, Topic::AlivePlanner))
            .wait()
            .map_err(zerr)?;

        let stop = Arc::new(AtomicBool::new(false));
        let (stop_c, stats_c) = (stop.clone(), stats.clone());
        let fleet = config.fleet.clone();
        let fresh_config = config.clone();
        let mut planner = RobotPlanner::new(&id, config, new_session_id());
        let mut seen_restarts = 0;
        let mut seen_boot: Option<u64> = None;
        let thread = std::thread::Builder::new()
            .name(format!("planner-{id}"))
            .spawn(move || {
                let _keep = (odom_sub, goal_sub, lidar_sub, queryable, token);
                while !stop_c.load(Ordering::Relaxed) {
                    let Some(frame) = frames.take_timeout(Duration::from_millis(100)) else {
                        continue;
                    };
                    let (placed, restarts) = {
                        let mut history = lock(&odom);
                        (
                            history.place(frame.stamp_robot_ns),
                            history.clock_restarts(),
                        )
                    };
                    // An agent's boot id says when the robot restarted; frames without one
                    // (0) tell it by their clock going backwards.
                    let restarted = if frame.boot_id != 0 {
                        seen_boot.is_some_and(|b| b != frame.boot_id)
                    } else {
                        restarts != seen_restarts
                    };
                    seen_boot = Some(frame.boot_id);
                    seen_restarts = restarts;
                    if restarted {
                        // The robot restarted: its tracks, map, progress and goal belong to
                        // the old clock and the old odometry frame.
                        tracing::warn!(
                            boot_id = frame.boot_id,
                            "the robot restarted (its clock went backwards or its boot id changed): planning afresh"
                        );
                        planner = RobotPlanner::new(&id, fresh_config.clone(), new_session_id());
                        lock(&goal).restart();
                    }
                    let Some(pose) = placed else {
                        lock(&stats_c).rejected += 1;
                        tracing::debug!(seq = frame.seq, "no odometry yet: frame skipped");
                        continue;
                    };
                    let current_goal = lock(&goal).current().cloned();
                    let others = peers
                        .as_ref()
                        .map(|p| p.obstacles_for(&id, &fleet, frame.stamp_robot_ns))
                        .unwrap_or_default();
                    let out = planner.plan_among(&frame, &pose, current_goal.as_ref(), &others);
                    if let Some(p) = &peers {
                        p.planned(&id, frame.stamp_robot_ns);
                    }
                    if let Err(e) = command_seal.put(&cmd_pub, encode(&out.command)) {
                        tracing::warn!(error = %e, "command publish failed");
                    }
                    let list = obstacle_list(&id, &frame, &out.obstacles);
                    if let Err(e) = obstacles_pub.put(encode(&list)).wait() {
                        tracing::debug!(error = %e, "obstacles publish failed");
                    }
                    let mut s = lock(&stats_c);
                    s.frames += 1;
                    s.commands += 1;
                    s.infeasible += u64::from(out.infeasible);
                    s.perception_us
                        .push(f64::from(out.command.diagnostics.perception_us));
                    s.qp_us.push(f64::from(out.command.diagnostics.qp_us));
                }
            })
            .map_err(zerr)?;
        Ok(Self {
            stop,
            thread: Some(thread),
            stats,
            robot_id: robot_id.clone(),
        })
    }

    /// Current figures.
    pub fn stats(&self) -> PlannerStats {
        lock(&self.stats).snapshot(self.robot_id.as_str())
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The wire form of one frame's obstacles.
pub fn obstacle_list(
    robot_id: &str,
    frame: &LidarFrame,
    obstacles: &[crate::planner::PerceivedObstacle],
) -> protocol::ObstacleList {
    protocol::ObstacleList {
        robot_id: robot_id.to_owned(),
        stamp_robot_ns: frame.stamp_robot_ns,
        lidar_seq: frame.seq,
        obstacles: obstacles
            .iter()
            .map(|o| protocol::TrackedObstacle {
                track_id: o.track_id,
                centre_odom_m: [o.circle.cx, o.circle.cy],
                radius_m: o.circle.r,
                velocity_odom_mps: [o.velocity.x, o.velocity.y],
                velocity_cov: [
                    o.velocity_cov[(0, 0)],
                    o.velocity_cov[(0, 1)],
                    o.velocity_cov[(1, 0)],
                    o.velocity_cov[(1, 1)],
                ],
                updates: o.updates,
                remembered: o.remembered,
                hull_odom_m: o.hull.clone(),
            })
            .collect(),
    }
}

impl Drop for PlannerNode {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_goal_forged_far_ahead_does_not_shut_out_the_operator() {
        let goal = |seq: u64, x: f64| Goal {
            robot_id: "g1".into(),
            seq,
            goal_odom_m: [x, 0.0],
            tolerance_m: 0.2,
        };
        let mut inbox = GoalInbox::default();
        assert!(inbox.offer(goal(1, 1.0)));
        assert!(!inbox.offer(goal(1 << 62, 99.0)));
        assert!(inbox.offer(goal(2, 2.0)));
        assert!(inbox.offer(goal(2, 2.0)), "a re-sent goal");
        assert!(!inbox.offer(goal(1, 1.0)), "an older goal");
        assert_eq!(inbox.current().unwrap().goal_odom_m, [2.0, 0.0]);
    }
}
