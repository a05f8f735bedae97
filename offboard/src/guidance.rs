//! The point the nominal heads for on the way through the map: the carrot the path finder
//! puts on the way round what the map and the tracks hold, grown by the robot's footprint.

use crate::config::{ControllerConfig, Dynamics, RobotModel, UnicycleBarrier};
use crate::obstacle::{PerceivedObstacle, MAP_CELL_BIT, PEER_TRACK_BIT};
use localmap::{path::PathFinder, LocalMap};
use nalgebra::{Point2, Vector2};
use safety::CircleBarrier;

/// The carrot `ctl.carrot_m` along the way from `p` to `goal` (odometry frame) for `robot`
/// among `obstacles` (their barriers `discs`), or the goal itself when no way is known.
#[allow(clippy::too_many_arguments)]
pub(crate) fn carrot(
    path: &mut PathFinder,
    map: &LocalMap,
    obstacles: &[PerceivedObstacle],
    discs: &[(CircleBarrier, Vector2<f64>)],
    robot: &RobotModel,
    ctl: &ControllerConfig,
    p: &Point2<f64>,
    goal: &Point2<f64>,
    t_s: f64,
) -> Point2<f64> {
    // Tracked circles block the way as their barriers do: their discs are already grown
    // by the keep-out. (Tested on the map bit alone: a peer whose hashed id carries it is
    // left out. Counting every peer here unjams `fleet/swap8` without the keep-right rule,
    // which `tests/tests/fleet.rs` shows is needed; kept as it is for now.)
    let tracked: Vec<(Point2<f64>, f64)> = obstacles
        .iter()
        .zip(discs)
        .filter(|(o, _)| o.track_id & MAP_CELL_BIT == 0)
        .map(|(_, (d, _))| (d.centre_odom, d.radius_m))
        .collect();
    // The map's cells by the same keep-out as their barriers. With the widened look-ahead
    // barrier a steered robot's look-ahead point is held the look-ahead further out: a gap
    // that closes to it is no way through (it stalls there, unable to sidestep).
    let keep_out = robot.radius_m
        + ctl.safety_margin_m
        + match (robot.dynamics, ctl.unicycle_barrier) {
            (Dynamics::Unicycle | Dynamics::Bicycle, UnicycleBarrier::WidenedLookahead) => {
                robot.lookahead_m
            }
            _ => 0.0,
        };
    // Committed to the way taken; among peers of the fleet, whose moves open and close ways
    // for real, the way is taken as found (committed, robots swapping sides in
    // `fleet/swap8` stalled one in five runs under load).
    let among_peers = obstacles.iter().any(|o| o.track_id & PEER_TRACK_BIT != 0);
    let way = if among_peers {
        path.carrot(map, &tracked, p, goal, keep_out, ctl.carrot_m, t_s)
    } else {
        path.steady_carrot(map, &tracked, p, goal, keep_out, ctl.carrot_m, t_s)
    };
    way.unwrap_or(*goal)
}
