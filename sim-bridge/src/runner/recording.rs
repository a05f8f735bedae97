//! What the simulator adds to a recording (`--record`, `--live`): the true world and each
//! robot's true state per tick, and at the end a wait for messages still in flight.

use super::sim_robot::SimRobot;
use crate::report::TruthRecord;
use crate::world::World;
use protocol::{PlannerStats, RobotStatus};
use record::Recorder;
use std::time::Duration;

/// The true obstacles, as the recording shows them.
pub(super) fn true_obstacles(world: &World) -> Vec<record::TrueObstacle> {
    world
        .obstacles
        .iter()
        .map(|o| match o.box_size_m() {
            Some(size_m) => record::TrueObstacle::Box {
                centre_m: o.centre,
                size_m,
                yaw_rad: o.yaw_rad(),
                height_m: o.height_m,
            },
            None => record::TrueObstacle::Circle {
                centre_m: o.centre,
                radius_m: o.bounding_radius_m,
                height_m: o.height_m,
            },
        })
        .collect()
}

/// One tick's ground truth: the world and every robot present.
pub(super) fn record_tick(
    rec: &Recorder,
    now_ns: u64,
    t_s: f64,
    world: &World,
    robots: &[SimRobot],
) {
    rec.log_world(now_ns, &true_obstacles(world));
    for r in robots.iter().filter(|r| r.link.is_some()) {
        let clearance = r.clearance_m;
        rec.log_truth(
            r.spec.id.as_str(),
            now_ns,
            &TruthRecord {
                t_s,
                x_m: r.position[0],
                y_m: r.position[1],
                yaw_rad: r.yaw_rad,
                radius_m: r.spec.radius_m,
                goal_m: r.spec.goal,
                velocity_base: r.velocity_base,
                mode: r.mode,
                clearance_m: clearance.is_finite().then_some(clearance),
                command_age_ms: r.command_age_ms,
            },
        );
    }
}

/// Waits (at most 3 s) until the recording holds every lidar frame the agent of `id` says it
/// published and every command its planner says it sent: messages still in flight when the
/// run ended belong in it. Logs what is missing.
pub(super) fn wait_for_recorded(
    rec: &Recorder,
    id: &str,
    status: Option<&RobotStatus>,
    planner: Option<&PlannerStats>,
) {
    let wait = Duration::from_secs(3);
    let published = status.map_or(0, |s| s.counters.lidar_published);
    let mut complete = rec.wait_for_count(&record::topics::lidar(id), published, wait);
    if let Some(p) = planner {
        complete &= rec.wait_for_count(&record::topics::cmd(id), p.commands, wait);
    }
    if !complete {
        tracing::warn!(
            robot = id,
            "recording misses messages published during the run"
        );
    }
}
