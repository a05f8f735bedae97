//! The head-on tie-break: robot, obstacle and goal in a row, where every CBF filter stalls,
//! the nominal aims beside the obstacle instead, on a side kept until it is passed.

use nalgebra::{Point2, Vector2};
use safety::CircleBarrier;

/// The point 1.5 R to the left of `disc`'s centre, looking from `origin` toward `goal`.
fn detour_point(origin: &Point2<f64>, goal: &Point2<f64>, disc: &CircleBarrier) -> Point2<f64> {
    let to_goal = goal - origin;
    let dir = to_goal / to_goal.norm().max(1e-9);
    disc.centre_odom + Vector2::new(-dir.y, dir.x) * (1.5 * disc.radius_m)
}

/// The nearest obstacle exactly head-on: its centre ahead within `band_m` of the segment
/// from `origin` to `goal`, its keep-out disc ending before the goal. None otherwise.
fn head_on_obstacle(
    origin: &Point2<f64>,
    goal: &Point2<f64>,
    discs: &[(CircleBarrier, Vector2<f64>)],
    band_m: f64,
) -> Option<CircleBarrier> {
    let to_goal = goal - origin;
    let length = to_goal.norm();
    if length < 1e-9 || band_m <= 0.0 {
        return None;
    }
    let dir = to_goal / length;
    discs
        .iter()
        .filter_map(|(disc, _)| {
            let rel = disc.centre_odom - origin;
            let ahead = rel.dot(&dir);
            let lateral = dir.x * rel.y - dir.y * rel.x;
            // Only an obstacle wholly before the goal: one parked on the goal is waited for.
            (ahead > 0.0 && ahead + disc.radius_m < length && lateral.abs() < band_m)
                .then_some((ahead, disc))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, disc)| *disc)
}

/// The head-on tie-break with hysteresis: once a detour round an obstacle is chosen, it is
/// kept (the same point, the same side) until the obstacle is passed, out of range, or the
/// detour point is reached, so noise that moves the obstacle in and out of the band does
/// not flip the nominal every frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct HeadOnLatch {
    latched: Option<(CircleBarrier, Point2<f64>)>,
}

/// A latched detour is dropped once its obstacle is this far away, metres.
const HEAD_ON_RANGE_M: f64 = 3.0;

impl HeadOnLatch {
    /// The detour point for the robot at `origin` heading for `goal`, if any.
    pub fn detour(
        &mut self,
        origin: &Point2<f64>,
        goal: &Point2<f64>,
        discs: &[(CircleBarrier, Vector2<f64>)],
        band_m: f64,
        free: impl Fn(&Point2<f64>) -> bool,
    ) -> Option<Point2<f64>> {
        let to_goal = goal - origin;
        if let Some((disc, point)) = self.latched {
            let rel = disc.centre_odom - origin;
            let passed = rel.dot(&to_goal) <= 0.0;
            let far = rel.norm() > HEAD_ON_RANGE_M;
            let reached = (point - origin).norm() < 0.5 * disc.radius_m;
            if !(passed || far || reached || band_m <= 0.0) {
                return Some(point);
            }
            self.latched = None;
        }
        let disc = head_on_obstacle(origin, goal, discs, band_m)?;
        let point = detour_point(origin, goal, &disc);
        if !free(&point) {
            return None;
        }
        self.latched = Some((disc, point));
        Some(point)
    }
}
